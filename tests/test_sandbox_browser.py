"""The sandbox driven for real in headless Chromium (Playwright): one tab, one character."""

from __future__ import annotations

import os
import re
import tempfile
import time

import numpy as np
import pytest

from app.store import load_recording
from conftest import CHROMIUM_ARGS, ROOT, Sandbox

EXPERT = ROOT / "checkpoints" / "experts" / "walk.pt"


@pytest.fixture
def sandbox(tmp_path):
    box = Sandbox("--checkpoint", str(EXPERT), "--max-sessions", "1", recordings=tmp_path)
    yield box
    box.close()


def _widget(page, label: str, role: str = "input"):
    """The input of the viser GUI row labelled ``label``."""
    row = page.locator("div.mantine-Flex-root", has=page.locator("label", has_text=re.compile(f"^{re.escape(label)}$")))
    return row.locator(role).first


def _browse(sandbox, chromium_path, scenario) -> None:
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    last_error = None
    for _attempt in range(3):  # the websocket can drop under load: retry the whole session
        try:
            with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
                browser = p.chromium.launch_persistent_context(
                    profile, executable_path=chromium_path, args=CHROMIUM_ARGS, accept_downloads=True,
                    viewport={"width": 1280, "height": 900})
                try:
                    page = browser.new_page()
                    page.goto(sandbox.viewer, timeout=60000)
                    page.get_by_text("Connected", exact=True).wait_for(timeout=60000)
                    page.get_by_text("Push the pelvis").wait_for(timeout=60000)
                    scenario(browser, page)
                    return
                finally:
                    browser.close()
        except PlaywrightError as e:
            last_error = e
    pytest.fail(f"browser session failed 3 times: {last_error}")


def test_prompt_scrub_click_push_record_and_download(sandbox, chromium_path):
    api = sandbox.api

    def state():
        return api.get("/api/state").json()

    def scenario(browser, page):
        sessions = sandbox.wait_for(lambda: api.get("/api/sessions").json(), what="the tab's session")
        assert len(sessions) == 1 and sessions[0]["browser"]

        # Typing a prompt reaches the session (applied once typing pauses).
        _widget(page, "Prompt").fill("a person dances")
        sandbox.wait_for(lambda: state()["prompt"] == "a person dances", what="the prompt to reach the session")

        # Scrubbing the timeline (paused) moves the ghost, and the character with it.
        _widget(page, "Pause").click()
        sandbox.wait_for(lambda: state()["paused"], what="pause")
        before = state()
        target_end = before["clip_time"] < before["duration"] / 2
        slider = _widget(page, "Clip time (s)", "[role=slider]")
        target = before["duration"] if target_end else 0.0
        after = None
        for _ in range(3):  # a key press can land before the slider holds the focus: press again
            slider.focus()
            page.keyboard.press("End" if target_end else "Home")
            deadline = time.time() + 10.0
            while after is None and time.time() < deadline:
                s = state()
                after = s if abs(s["clip_time"] - target) < 0.05 else None
                time.sleep(0.1)
            if after is not None:
                break
        assert after is not None, f"the clip time never reached the scrubbed {target:.2f} s"
        ghost_shift = np.abs(np.array(after["reference_body_pos"]) - np.array(before["reference_body_pos"])).max()
        assert ghost_shift > 0.05
        slider.blur()  # a focused slider shows its value label, which can cover the checkbox above it
        _widget(page, "Pause").click()
        sandbox.wait_for(lambda: not state()["paused"], what="play")

        # Clicking the character pushes its pelvis along the click ray, away from the reference
        # track that the unpushed expert follows.
        time.sleep(1.0)
        s0 = state()
        box = page.locator("canvas").first.bounding_box()
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)  # the camera aims at the pelvis
        sandbox.wait_for(lambda: state()["pushes"] == 1, what="the click to push")
        pushed = sandbox.wait_for(lambda: (lambda s: s if not s["pushing"] else None)(state()), what="the push to end")
        force = np.array(pushed["push_force"] or [0, 0])
        s1 = sandbox.wait_for(lambda: (lambda s: s if s["time"] >= pushed["time"] + 0.5 else None)(state()),
                              what="0.5 s of simulation after the push")  # not wall time: a loaded machine steps slower
        camera = np.array([1.6, -2.4])  # the view looks from here towards the pelvis at the origin
        d = -camera / np.linalg.norm(camera)
        off0 = np.array(s0["qpos"][:2]) - np.array(s0["reference_qpos"][:2])
        off1 = np.array(s1["qpos"][:2]) - np.array(s1["reference_qpos"][:2])
        assert np.linalg.norm(off0) < 0.15, "unpushed, the expert tracks its reference"  # 0.11 m seen under load
        assert (off1 - off0) @ d > 0.1, f"the pelvis did not move along the click ray ({off0} -> {off1}, {force})"

        # Record, stop, download the npz from the panel's link and read it back with our reader.
        page.get_by_role("button", name="Start recording").click()
        sandbox.wait_for(lambda: state()["recorded_steps"] > 15, what="recorded steps")
        page.get_by_role("button", name="Stop recording").click()
        done = sandbox.wait_for(lambda: state()["last_recording"], what="the saved recording")
        link = page.get_by_role("link", name="npz").first
        link.wait_for(timeout=30000)
        with page.expect_download(timeout=30000) as download:
            link.click()
        path = sandbox.recordings / "from-browser.npz"
        download.value.save_as(path)
        rec = load_recording(path)
        assert rec["meta"]["id"] == done["id"] and len(rec["time"]) == done["steps"] > 15
        assert "a person dances" in list(rec["prompts"])

        # The panel renders the MP4 as a job: progress, then the link to the file.
        page.get_by_role("button", name="Render the newest as MP4").click()
        mp4 = page.get_by_role("link", name="mp4", exact=True).first
        mp4.or_(page.get_by_text("mp4 failed")).first.wait_for(timeout=180000)
        if mp4.count():
            assert done["id"] in mp4.get_attribute("href")
            assert api.get(mp4.get_attribute("href")).content[4:8] == b"ftyp"
        else:
            assert os.environ.get("CI") != "true", "CI needs offscreen rendering for the MP4"

        # The tab after the cap gets a clear message instead of a character.
        other = browser.new_page()
        other.goto(sandbox.viewer, timeout=60000)
        other.get_by_text("PDP Sandbox is full").wait_for(timeout=60000)
        assert len(api.get("/api/sessions").json()) == 1

    _browse(sandbox, chromium_path, scenario)


UNIVERSAL = ROOT / "checkpoints" / "wip" / "universal.pt"


def test_a_bvh_uploaded_from_the_panel_is_tracked_by_the_character(tmp_path, chromium_path):
    """Bring your own motion in the browser: the panel's upload button takes a BVH file, the
    session switches to it, and the character (a checkpoint that tracks any reference) follows it."""
    from pdp.motion.bvh import write_bvh
    from pdp.motion.clip import MotionClip
    from pdp.motion.library import MotionLibrary

    walk = MotionLibrary.default().get("walk")  # 8 s of the cyclic walk, as a file of one's own holds a take
    q = walk.sample_qpos(np.arange(0.0, 8.0, 1.0 / walk.fps))
    mine = write_bvh(MotionClip("take", walk.fps, q[:, :3], q[:, 3:7], q[:, 7:]), tmp_path / "my-walk.bvh")
    box = Sandbox("--checkpoint", str(UNIVERSAL), "--max-sessions", "1", recordings=tmp_path / "rec")
    api = box.api

    def state():
        return api.get("/api/state").json()

    def scenario(browser, page):
        assert state()["clip"] != "my-walk"
        with page.expect_file_chooser(timeout=30000) as chooser:
            page.get_by_text("Upload a clip (.bvh, .npz)").click()
        chooser.value.set_files(str(mine))
        box.wait_for(lambda: state()["clip"] == "my-walk", timeout=60, what="the session to switch to the upload")
        page.get_by_text("tracking it as").wait_for(timeout=30000)  # the panel says what it did
        start = box.wait_for(lambda: (lambda s: s if s["clip"] == "my-walk" and s["time"] >= 0.5 else None)(state()),
                             what="0.5 s of the uploaded clip")
        end = box.wait_for(lambda: (lambda s: s if s["time"] >= start["time"] + 3.0 else None)(state()), timeout=120,
                           what="3 s of simulation along the upload")  # not wall time: a loaded machine steps slower
        travelled = np.linalg.norm(np.array(end["qpos"][:2]) - np.array(start["qpos"][:2]))
        gap = np.linalg.norm(np.array(end["qpos"][:2]) - np.array(end["reference_qpos"][:2]))
        assert end["clip"] == "my-walk" and end["qpos"][2] > 0.7, "the character stands along the uploaded walk"
        assert travelled > 2.0, f"the character walked {travelled:.2f} m in 3 s"
        assert gap < 0.3, f"the character is {gap:.2f} m from the uploaded reference's pelvis"

    try:
        _browse(box, chromium_path, scenario)
    finally:
        box.close()


TEXT = ROOT / "checkpoints" / "text.pt"


def test_typing_a_person_dances_makes_the_character_dance(tmp_path, chromium_path):
    """The user's own example: type "a person dances" in the panel, record what follows, and the
    judge of the text evaluation names a dance over 6 s, with the character standing. The
    path from the panel to the motion is what this tests, in up to five recordings one after
    another (a fall resets the character); how often a dance succeeds is the card's figure, over
    20 episodes a prompt (90 %, 10 % falling: five tries all failing is rare if the tries are
    alike; with an older text.pt's 30-35 % of dances falling, three tries all fell in one of two
    runs here)."""
    from pdp.character import CONTROL_HZ
    from pdp.eval.judge import Judge, motion_features
    from pdp.motion.kinematics import ForwardKinematics
    from pdp.policy.controller import load_controller

    if not {"dance_a", "dance_b"} & set(load_controller(TEXT).clips):
        pytest.skip("the shipped text.pt knows no dance (walk, kick, punch)")
    box = Sandbox("--checkpoint", str(TEXT), "--max-sessions", "1", recordings=tmp_path)
    api = box.api

    def state():
        return api.get("/api/state").json()

    def scenario(browser, page):
        _widget(page, "Prompt").fill("a person dances")
        box.wait_for(lambda: state()["prompt"] == "a person dances", what="the prompt to reach the session")
        seen, judge = [], Judge.from_library()
        for _ in range(5):
            before = state()["last_recording"]
            page.get_by_role("button", name="Start recording").click()
            box.wait_for(lambda: state()["recorded_steps"] >= 6 * CONTROL_HZ, timeout=180, what="6 s recorded")
            page.get_by_role("button", name="Stop recording").click()
            done = box.wait_for(lambda: (state()["last_recording"] or None) != before and state()["last_recording"],
                                what="the saved recording")
            rec = load_recording(box.recordings / f"{done['id']}.npz")
            qpos = rec["qpos"][: 6 * CONTROL_HZ]
            body = ForwardKinematics().body_pos(qpos)
            judged = judge.classify(motion_features(body, qpos[:, 3:7], CONTROL_HZ))
            seen.append(f"{judged}{'' if body[:, 0, 2].min() > 0.5 else ' and fell'}")
            if judged in ("dance_a", "dance_b") and body[:, 0, 2].min() > 0.5:
                return
        raise AssertionError(f"after 'a person dances' the judge saw {', '.join(seen)} in five recordings")

    try:
        _browse(box, chromium_path, scenario)
    finally:
        box.close()
