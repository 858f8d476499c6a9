"""The sandbox's HTTP API (httpx) against a real server process running the shipped walk expert."""

from __future__ import annotations

import json
import os
import threading
import time

import httpx

import numpy as np
import pytest

from app.store import load_recording
from conftest import ROOT, Sandbox

EXPERT = ROOT / "checkpoints" / "experts" / "walk.pt"
PUSH_EXPERT = ROOT / "checkpoints" / "experts" / "push.pt"


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory):
    box = Sandbox("--checkpoint", str(EXPERT), "--checkpoint", str(PUSH_EXPERT), "--max-sessions", "3",
                  "--fall-reset", "0.5", recordings=tmp_path_factory.mktemp("recordings"))
    yield box
    box.close()


@pytest.fixture
def session(sandbox):
    """A fresh API session (closed afterwards), so each test starts from a standing character."""
    r = sandbox.api.post("/api/sessions")
    assert r.status_code == 201, r.text
    sid = r.json()["session"]
    yield sid
    sandbox.api.delete(f"/api/sessions/{sid}")


def _state(sandbox, sid):
    r = sandbox.api.get("/api/state", params={"session": sid})
    assert r.status_code == 200, r.text
    return r.json()


def _post(sandbox, route, sid, body=None):
    return sandbox.api.post(route, params={"session": sid}, json=body)


def _offset(state, axis=1):
    return state["qpos"][axis] - state["reference_qpos"][axis]


def _error(r, status: int) -> str:
    """The ``detail`` of an error response, after checking it has the one error shape."""
    assert r.status_code == status, (r.status_code, r.text)
    body = r.json()
    assert set(body) == {"detail", "problems"} and isinstance(body["detail"], str) and body["detail"], body
    return body["detail"]


def test_health_openapi_and_session_addressing(sandbox):
    health = sandbox.api.get("/api/health").json()
    assert health["status"] == "ok" and health["mode"] == "physics" and health["checkpoints"] == ["walk", "push"]
    assert health["load"]["cpus"] == os.cpu_count() and health["load"]["sessions"] == 0
    paths = sandbox.api.get("/openapi.json").json()["paths"]
    for route in ("/api/health", "/api/state", "/api/push", "/api/prompt", "/api/reset", "/api/recordings",
                  "/api/recordings/{recording_id}", "/api/sessions"):
        assert route in paths
    assert b"3D view" in sandbox.api.get("/").content
    assert "POST /api/sessions" in _error(sandbox.api.get("/api/state"), 404)  # no session yet
    assert "api-999" in _error(sandbox.api.get("/api/state", params={"session": "api-999"}), 404)
    assert "session" in _error(sandbox.api.get("/api/state", params={"session": "nope"}), 422)  # not an id
    spec = sandbox.api.get("/openapi.json").json()
    push = spec["paths"]["/api/push"]["post"]
    assert {"400", "404", "409", "422"} <= set(push["responses"])
    assert push["responses"]["422"]["content"]["application/json"]["schema"]["$ref"].endswith("/ApiError")
    assert [p["name"] for p in push["parameters"]] == ["session"]
    body = spec["components"]["schemas"]["PushRequest"]
    assert body["additionalProperties"] is False and body["properties"]["fraction"]["maximum"] == 1.0
    assert spec["components"]["schemas"]["CheckpointRequest"]["properties"]["name"]["enum"] == ["walk", "push"]
    clips = sandbox.api.get("/api/clips").json()
    assert len(clips) == 15 and all(c["captions"] for c in clips)


def test_the_simulation_runs_in_real_time_and_a_push_moves_the_pelvis(sandbox, session):
    s0 = _state(sandbox, session)
    time.sleep(1.5)
    s1 = _state(sandbox, session)
    assert s1["time"] > s0["time"] + 0.8  # follows the wall clock (slower only on an overloaded machine)
    assert s1["control_hz"] == 30.0 and s1["policy_ms"] > 0 and s1["real_time_factor"] > 0
    assert isinstance(s1["behind_real_time"], bool)
    load = sandbox.api.get("/api/health").json()["load"]
    assert load["sessions"] == 1 and session in load["real_time_factors"]
    assert set(s1["stage_ms"]) >= {"observation", "policy", "physics"}
    before = _offset(s1)
    assert abs(before) < 0.1  # the expert tracks its reference when nobody pushes
    r = _post(sandbox, "/api/push", session, {"direction_deg": 90.0, "fraction": 0.3, "duration": 0.4})
    assert r.status_code == 200, r.text
    pushed = sandbox.wait_for(lambda: _state(sandbox, session)["pushing"], what="the push to act")
    assert pushed
    time.sleep(0.8)
    s2 = _state(sandbox, session)
    assert s2["pushes"] == 1 and _offset(s2) - before > 0.1  # pushed towards +y, away from the reference


def test_bad_inputs_get_a_clear_4xx_and_the_simulation_keeps_stepping(sandbox, session):
    bad = [
        ("/api/push", {"direction_deg": 0, "fraction": 1e9, "duration": 0.3}, 422, "fraction"),  # ~10^11 N
        ("/api/push", {"direction_deg": 0, "fraction": 0.1, "duration": 100}, 422, "duration"),
        ("/api/push", {"direction_deg": "NaN", "fraction": 0.1, "duration": 0.3}, 422, "direction"),
        ("/api/push", {"direction_deg": 0, "fraction": "x", "duration": 0.3}, 422, "fraction"),
        ("/api/prompt", {"text": "a" * 100_000}, 422, "at most 500"),
        ("/api/prompt", {"text": "line\nbreak"}, 422, "text"),
        ("/api/push", {"direction_deg": 0, "fraction": "0.1", "duration": 0.3}, 422, "fraction"),  # a string
        ("/api/push", {"fractoin": 0.3}, 422, "fractoin"),  # a typo is an error, not the default push
        ("/api/reset", {"clip": "moonwalk"}, 409, "moonwalk"),  # any name: a session may hold uploads
        ("/api/reset", {"clip": "walk; rm -rf"}, 422, "clip"),
        ("/api/seek", {"time": -1}, 422, "time"),
        ("/api/speed", {"factor": 100}, 422, "factor"),
        ("/api/checkpoint", {"name": "nope"}, 422, "nope"),
        ("/api/pause", {"paused": "yes"}, 422, "paused"),
    ]
    for route, body, code, word in bad:
        detail = _error(_post(sandbox, route, session, body), code)
        assert word in detail, (route, body, detail)
    r = sandbox.api.post("/api/push", params={"session": session}, headers={"content-type": "application/json"},
                         content=b"\xff{not json")
    assert "JSON" in _error(r, 400)
    # A library clip that the walk expert does not track: the request is valid, the state forbids it.
    assert "switch the checkpoint" in _error(_post(sandbox, "/api/reset", session, {"clip": "cartwheel"}), 409)
    # A clip of one's own for a checkpoint that follows only its own clips: valid, and refused by the state.
    from pdp.motion.bvh import write_bvh
    from pdp.motion.library import MotionLibrary

    write_bvh(MotionLibrary.default().get("kick"), sandbox.recordings / "k.bvh")
    up = sandbox.api.post("/api/clips", params={"session": session, "filename": "k.bvh"},
                          content=(sandbox.recordings / "k.bvh").read_bytes())
    assert "follows only its own clips" in _error(up, 409)
    # Raw NaN in the JSON body, as json.dumps writes it.
    r = sandbox.api.post("/api/push", params={"session": session}, headers={"content-type": "application/json"},
                         content=json.dumps({"direction_deg": float("nan"), "fraction": 0.1, "duration": 0.3}))
    assert r.status_code == 422 and "direction" in r.text
    assert sandbox.api.get("/api/recordings/20991231-000000-abcd").status_code == 404
    assert sandbox.api.get("/api/recordings/..%2F..%2Fetc").status_code == 404
    t = _state(sandbox, session)["time"]
    time.sleep(0.5)
    s = _state(sandbox, session)
    assert s["time"] > t and s["pushes"] == 0


def test_controls_pause_step_seek_speed_prompt_and_checkpoint_switch(sandbox, session):
    assert _post(sandbox, "/api/pause", session, {"paused": True}).status_code == 200
    paused = sandbox.wait_for(lambda: _state(sandbox, session)["paused"], what="pause")
    assert paused
    t = _state(sandbox, session)["time"]
    time.sleep(0.3)
    assert _state(sandbox, session)["time"] == t
    _post(sandbox, "/api/step", session)
    sandbox.wait_for(lambda: abs(_state(sandbox, session)["time"] - (t + 1 / 30)) < 1e-6, what="one step")
    _post(sandbox, "/api/seek", session, {"time": 0.6})
    s = sandbox.wait_for(lambda: (lambda s: s if abs(s["clip_time"] - 0.6) < 0.02 else None)(_state(sandbox, session)),
                         what="the seek")
    assert np.allclose(s["qpos"][7:], s["reference_qpos"][7:], atol=1e-6)  # the character is put on the reference
    _post(sandbox, "/api/speed", session, {"factor": 0.5})
    assert sandbox.wait_for(lambda: _state(sandbox, session)["speed"] == 0.5, what="the speed")
    _post(sandbox, "/api/prompt", session, {"text": "  a person   dances "})
    assert sandbox.wait_for(lambda: _state(sandbox, session)["prompt"] == "a person dances", what="the prompt")
    _post(sandbox, "/api/checkpoint", session, {"name": "push"})
    assert sandbox.wait_for(lambda: _state(sandbox, session)["checkpoint"] == "push", what="the switch")
    _post(sandbox, "/api/pause", session, {"paused": False})
    t = _state(sandbox, session)["time"]
    time.sleep(0.5)
    assert _state(sandbox, session)["time"] > t


def test_a_fall_resets_the_character(sandbox, session):
    _post(sandbox, "/api/push", session, {"direction_deg": 0.0, "fraction": 1.0, "duration": 1.5})
    assert sandbox.wait_for(lambda: _state(sandbox, session)["fallen"], timeout=20, what="the fall")
    s = sandbox.wait_for(lambda: (lambda s: s if s["resets"] >= 1 and not s["fallen"] else None)(
        _state(sandbox, session)), timeout=20, what="the automatic reset")
    assert s["time"] < 1.0  # started again


def test_session_cap_refuses_clearly_and_frees_slots(sandbox):
    made = []
    try:
        while True:
            r = sandbox.api.post("/api/sessions")
            if r.status_code != 201:
                break
            made.append(r.json()["session"])
            assert len(made) <= 3
        assert "--max-sessions" in _error(r, 503) and len(made) == 3
        assert "?session=" in _error(sandbox.api.get("/api/state"), 409)  # which one?
        assert _state(sandbox, made[1])["session"] == made[1]  # ?session= picks one
        assert len(sandbox.api.get("/api/sessions").json()) == 3
        assert sandbox.api.delete(f"/api/sessions/{made.pop()}").status_code == 200
        r = sandbox.api.post("/api/sessions")
        assert r.status_code == 201
        made.append(r.json()["session"])
    finally:
        for sid in made:
            sandbox.api.delete(f"/api/sessions/{sid}")
    assert sandbox.api.delete("/api/sessions/api-999").status_code == 404


def test_a_recording_downloads_as_npz_bvh_and_mp4(sandbox, session):
    from pdp.motion.bvh import load_bvh

    _post(sandbox, "/api/prompt", session, {"text": "a person walks forward"})
    _post(sandbox, "/api/recording", session, {"on": True})
    sandbox.wait_for(lambda: _state(sandbox, session)["recorded_steps"] > 20, what="recorded steps")
    _post(sandbox, "/api/push", session, {"direction_deg": 45.0, "fraction": 0.15, "duration": 0.3})
    time.sleep(0.5)
    r = _post(sandbox, "/api/recording", session, {"on": False})
    assert r.status_code == 200, r.text
    done = r.json()["saved"]  # the stop answers once the recording is saved
    assert done["session"] == session
    listed = sandbox.api.get("/api/recordings").json()
    assert done["id"] in [r["id"] for r in listed]
    assert _post(sandbox, "/api/recording", session, {"on": False}).json()["saved"] is None  # nothing recording
    r = sandbox.api.get(f"/api/recordings/{done['id']}", params={"format": "npz"})
    assert r.status_code == 200 and "attachment" in r.headers["content-disposition"]
    path = sandbox.recordings / "downloaded.npz"
    path.write_bytes(r.content)
    rec = load_recording(path)
    assert len(rec["qpos"]) == done["steps"] > 20 and rec["qpos"].shape[1] == 35
    assert np.abs(rec["push_force"]).max() > 0  # the push is in it
    assert "a person walks forward" in list(rec["prompts"])
    r = sandbox.api.get(f"/api/recordings/{done['id']}", params={"format": "bvh"})
    assert r.status_code == 200 and r.content.startswith(b"HIERARCHY")
    (sandbox.recordings / "downloaded.bvh").write_bytes(r.content)
    assert len(load_bvh(sandbox.recordings / "downloaded.bvh").joints) == done["steps"]
    # The MP4 is a job: not there before it is rendered, then progress, then the file.
    assert "POST /api/recordings" in _error(sandbox.api.get(f"/api/recordings/{done['id']}",
                                                            params={"format": "mp4"}), 409)
    r = sandbox.api.post(f"/api/recordings/{done['id']}/mp4")
    assert r.status_code == 202 and r.json()["status"] in ("queued", "running", "done"), r.text
    job = r.json()
    assert sandbox.api.post(f"/api/recordings/{done['id']}/mp4").json()["job"] == job["job"]  # one render
    seen = []
    job = sandbox.wait_for(lambda: (lambda j: seen.append(j["progress"]) or (j if j["status"] in ("done", "failed")
                                                                               else None))(
        sandbox.api.get(job["url"]).json()), timeout=120, what="the MP4 job")
    assert seen == sorted(seen)  # progress only grows
    if job["status"] == "failed":
        assert os.environ.get("CI") != "true", f"CI needs offscreen rendering: {job['error']}"
        assert "MUJOCO_GL" in job["error"] or "render" in job["error"]
    else:
        assert job["progress"] == 1.0
        r = sandbox.api.get(job["download"])
        assert r.status_code == 200 and r.content[4:8] == b"ftyp"
    assert "nope" not in _error(sandbox.api.get("/api/jobs/0123456789ab"), 404)
    assert sandbox.api.get(f"/api/recordings/{done['id']}", params={"format": "gif"}).status_code == 422


def test_a_killed_server_loses_no_finished_recording(tmp_path):
    box = Sandbox("--checkpoint", str(EXPERT), recordings=tmp_path)
    try:
        sid = box.api.post("/api/sessions").json()["session"]
        box.api.post("/api/recording", params={"session": sid}, json={"on": True})
        box.wait_for(lambda: box.api.get("/api/state", params={"session": sid}).json()["recorded_steps"] > 10,
                     what="recorded steps")
        done = box.api.post("/api/recording", params={"session": sid}, json={"on": False}).json()["saved"]
        box.api.post("/api/recording", params={"session": sid}, json={"on": True})  # still open when killed
        time.sleep(0.5)
    finally:
        box.close(kill=True)
    box = Sandbox("--checkpoint", str(EXPERT), recordings=tmp_path)
    try:
        listed = box.api.get("/api/recordings").json()
        assert [r["id"] for r in listed] == [done["id"]]
        path = tmp_path / "downloaded.npz"
        path.write_bytes(box.api.get(f"/api/recordings/{done['id']}").content)
        rec = load_recording(path)
        assert len(rec["time"]) == done["steps"]
    finally:
        box.close()


def test_the_kinematic_viewer_has_no_physics_to_push(tmp_path):
    from pdp.cli import main

    assert main(["stitch", "--clips", "walk", "run", "--plan", "--seconds", "4", "--out", str(tmp_path / "seq.npz")]) == 0
    box = Sandbox("--kinematic", "--clip-file", str(tmp_path / "seq.npz"), recordings=tmp_path)
    try:
        assert "seq" in [c["name"] for c in box.api.get("/api/clips").json()]  # --clip-file: in the picker
        assert box.api.get("/api/health").json()["mode"] == "kinematic"
        sid = box.api.post("/api/sessions").json()["session"]
        s = box.api.get("/api/state", params={"session": sid}).json()
        assert s["mode"] == "kinematic" and s["clip"] == "walk" and len(s["body_pos"]) == 15
        assert "--checkpoint" in _error(box.api.post("/api/push", params={"session": sid}, json={}), 409)
        box.api.post("/api/reset", params={"session": sid}, json={"clip": "run"})
        assert box.wait_for(lambda: box.api.get("/api/state", params={"session": sid}).json()["clip"] == "run",
                            what="the clip switch")
        box.api.post("/api/reset", params={"session": sid}, json={"clip": "seq"})
        assert box.wait_for(lambda: box.api.get("/api/state", params={"session": sid}).json()["clip"] == "seq",
                            what="the stitched sequence")
        # Bring your own motion: a BVH as the body of POST /api/clips; the session switches to it.
        assert main(["export", "kick", "--out", str(tmp_path / "kick.bvh")]) == 0
        up = box.api.post("/api/clips", params={"session": sid, "filename": "my-kick.bvh"},
                          content=(tmp_path / "kick.bvh").read_bytes(),
                          headers={"content-type": "application/octet-stream"})
        assert up.status_code == 201, up.text
        added = up.json()
        assert added["clip"] == "my-kick" and "my-kick" in added["clips"] and added["frames"] > 40
        assert box.api.get("/api/state", params={"session": sid}).json()["clip"] == "my-kick"
        assert "junk.bvh" in _error(box.api.post("/api/clips", params={"session": sid, "filename": "junk.bvh"},
                                                 content=b"\xff" * 1000), 422)
        assert "filename" in _error(box.api.post("/api/clips", params={"session": sid, "filename": "x.exe"},
                                                 content=b"MZ"), 422)
        # A path in the name, a skeleton of names nothing maps, 50 MB of junk: one line each.
        assert "filename" in _error(box.api.post("/api/clips", params={"session": sid, "filename": "../../etc/x.bvh"},
                                                 content=b"HIERARCHY"), 422)
        odd = (tmp_path / "kick.bvh").read_text()
        for ours in ("pelvis", "chest", "neck", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
                     "right_ankle", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow"):
            odd = odd.replace(f"JOINT {ours}\n", f"JOINT bone_{ours[::-1]}\n").replace(f"ROOT {ours}\n", "ROOT b0\n")
        detail = _error(box.api.post("/api/clips", params={"session": sid, "filename": "odd.bvh"},
                                     content=odd.encode()), 422)
        assert "odd.bvh" in detail and "--map" in detail
        junk = os.urandom(1 << 20) * 50
        assert "32 MiB" in _error(box.api.post("/api/clips", params={"session": sid, "filename": "big.npz"},
                                               content=junk), 413)
        assert box.api.get("/api/state", params={"session": sid}).json()["clip"] == "my-kick"  # nothing changed
    finally:
        box.close()


def test_without_flags_the_shipped_checkpoints_load(tmp_path):
    box = Sandbox(recordings=tmp_path)
    try:
        health = box.api.get("/api/health").json()
        assert health["mode"] == "physics" and health["checkpoints"] == ["text", "track", "push", "walk"]
        sid = box.api.post("/api/sessions").json()["session"]
        s = box.wait_for(lambda: (lambda s: s if s["time"] > 0.5 else None)(
            box.api.get("/api/state", params={"session": sid}).json()), what="the text policy to step")
        # It opens on the text policy, walking under its walking caption.
        assert s["checkpoint"] == "text" and s["uses_prompt"] and s["prompt"] == "a person walks forward"
        assert not s["fallen"]
    finally:
        box.close()


def test_a_wrong_checkpoint_is_one_clear_error(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    r = subprocess.run([sys.executable, "-m", "app.main", "--checkpoint", str(bad)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "x.pt" in r.stderr and "Traceback" not in r.stderr


def test_an_idle_api_session_ends_saving_its_recording_and_frees_its_slot(tmp_path):
    idle = 3.0  # long enough that the quiet session outlives building the busy one on a loaded machine
    box = Sandbox("--checkpoint", str(EXPERT), "--max-sessions", "2", "--session-idle", str(idle), recordings=tmp_path)
    try:
        busy = box.api.post("/api/sessions").json()["session"]
        stop = threading.Event()
        with httpx.Client(base_url=box.api.base_url, timeout=30.0) as other:  # keeps busy alive meanwhile
            def keep_busy():
                while not stop.wait(0.2):
                    other.get("/api/state", params={"session": busy})

            keeper = threading.Thread(target=keep_busy)
            keeper.start()
            try:
                quiet = box.api.post("/api/sessions").json()["session"]
                r = box.api.post("/api/recording", params={"session": quiet}, json={"on": True})
                assert r.status_code == 200, r.text
                assert "--max-sessions" in _error(box.api.post("/api/sessions"), 503)  # both slots taken
            finally:
                stop.set()
                keeper.join()
        box.wait_for(lambda: box.api.get("/api/state", params={"session": quiet}).json()["recorded_steps"] > 5,
                     what="recorded steps")
        seen = 0  # how often the busy session was addressed while the quiet one idled away

        def quiet_ended():
            nonlocal seen
            assert box.api.get("/api/state", params={"session": busy}).status_code == 200  # keeps it alive
            seen += 1
            return quiet not in [s["session"] for s in box.api.get("/api/sessions").json()]  # listing is no request

        box.wait_for(quiet_ended, timeout=idle + 15, what="the idle session to end")
        assert "--session-idle" in _error(box.api.get("/api/state", params={"session": quiet}), 404)
        saved = [r for r in box.api.get("/api/recordings").json() if r["session"] == quiet]
        assert len(saved) == 1 and saved[0]["steps"] > 5  # the recording in progress was saved
        assert len(load_recording(tmp_path / f"{saved[0]['id']}.npz")["time"]) == saved[0]["steps"]
        # Addressed all along, the busy session lives on, past many idle periods if the quiet one took long.
        assert [s["session"] for s in box.api.get("/api/sessions").json()] == [busy] and seen > 1
        r = box.api.post("/api/sessions")  # the slot is free
        assert r.status_code == 201, r.text
        assert box.api.get("/api/health").json()["load"]["expired"] >= 1
    finally:
        box.close()
