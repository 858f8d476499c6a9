"""The kinematic viewer, driven for real in headless Chromium (Playwright)."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
import urllib.request

import numpy as np
import pytest

from conftest import CHROMIUM_ARGS, free_port


def _get(url: str, timeout: float = 2.0) -> dict:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return json.loads(r.read())


@pytest.fixture
def sandbox():
    port, api_port = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app.main", "--port", str(port), "--api-port", str(api_port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    api = f"http://127.0.0.1:{api_port}"
    deadline = time.time() + 60
    while True:
        try:
            _get(f"{api}/api/health")
            break
        except OSError:
            if proc.poll() is not None or time.time() > deadline:
                proc.kill()
                pytest.fail(f"the sandbox did not start:\n{proc.stdout.read()}")
            time.sleep(0.3)
    yield f"http://127.0.0.1:{port}", api
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


def _wait_for(pred, timeout=30.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.2)
    return None


def test_http_api_reports_the_pose(sandbox):
    _, api = sandbox
    state = _get(f"{api}/api/state")
    assert state["clip"] == "walk" and len(state["qpos"]) == 35 and len(state["body_pos"]) == 15
    clips = _get(f"{api}/api/clips")
    assert len(clips) == 15
    with urllib.request.urlopen(f"{api}/", timeout=2) as r:
        assert b"3D view" in r.read()
    req = urllib.request.Request(f"{api}/api/push", data=b"{}", headers={"content-type": "application/json"})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=2)
    assert e.value.code == 409 and b"--checkpoint" in e.value.read()


def test_page_shows_scene_picker_and_slider_scrubs_the_pose(sandbox, chromium_path):
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    viewer, api = sandbox
    last_error = None
    for _attempt in range(3):  # the websocket can drop under load: retry the whole session
        try:
            with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
                browser = p.chromium.launch_persistent_context(
                    profile, executable_path=chromium_path, args=CHROMIUM_ARGS, viewport={"width": 1200, "height": 800})
                try:
                    page = browser.new_page()
                    page.goto(viewer, timeout=60000)
                    page.wait_for_selector("canvas", timeout=60000)
                    page.get_by_text("Clip", exact=True).wait_for(timeout=60000)
                    assert page.locator("canvas").count() >= 1
                    # Pause playback from the browser, so only the slider moves the pose.
                    page.get_by_role("checkbox").first.click()
                    assert _wait_for(lambda: not _get(f"{api}/api/state")["playing"]), "pause did not reach the server"
                    before = _get(f"{api}/api/state")
                    slider = page.get_by_role("slider").first
                    slider.focus()
                    target = 0.0 if before["time"] > before["duration"] / 2 else before["duration"]
                    page.keyboard.press("Home" if target == 0.0 else "End")

                    def moved():
                        s = _get(f"{api}/api/state")
                        return s if abs(s["time"] - target) < 0.05 else None

                    after = _wait_for(moved)
                    assert after, "the slider did not move the server's playback time"
                    shift = np.abs(np.array(after["body_pos"]) - np.array(before["body_pos"])).max()
                    assert shift > 0.05  # the character's pose changed
                    return
                finally:
                    browser.close()
        except PlaywrightError as e:
            last_error = e
    pytest.fail(f"browser session failed 3 times: {last_error}")
