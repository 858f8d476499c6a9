"""The sandbox in physics mode: the shipped walk expert drives the character; pushes over HTTP."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request

import pytest

from conftest import ROOT, free_port

EXPERT = ROOT / "checkpoints" / "experts" / "walk.pt"


def _get(url):
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


def _post(url, body):
    req = urllib.request.Request(url, data=json.dumps(body).encode(), headers={"content-type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


@pytest.fixture
def physics_sandbox():
    port, api_port = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app.main", "--port", str(port), "--api-port", str(api_port),
                             "--checkpoint", str(EXPERT)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    api = f"http://127.0.0.1:{api_port}"
    deadline = time.time() + 90
    while True:
        try:
            if _get(f"{api}/api/state").get("mode") == "physics":
                break
        except (OSError, ValueError):
            pass
        if proc.poll() is not None or time.time() > deadline:
            proc.kill()
            pytest.fail(f"the sandbox did not start:\n{proc.stdout.read()}")
        time.sleep(0.3)
    yield api
    proc.terminate()
    proc.wait(timeout=10)


def _lateral_offset(state):
    return state["qpos"][1] - state["reference_qpos"][1]  # pelvis y minus the reference's


def test_physics_mode_steps_in_real_time_and_a_push_moves_the_pelvis(physics_sandbox):
    api = physics_sandbox
    s0 = _get(f"{api}/api/state")
    time.sleep(1.0)
    s1 = _get(f"{api}/api/state")
    assert s1["time"] > s0["time"] + 0.5  # the simulation advances with the wall clock
    assert s1["control_hz"] == 30.0 and s1["policy_ms"] > 0
    before = _lateral_offset(s1)
    status, _ = _post(f"{api}/api/push", {"direction_deg": 90.0, "fraction": 0.3, "duration": 0.4})
    assert status == 200
    time.sleep(1.0)
    s2 = _get(f"{api}/api/state")
    assert s2["pushes"] == 1
    assert _lateral_offset(s2) - before > 0.1  # pushed towards +y, away from the reference


def test_bad_pushes_get_a_clear_4xx_and_the_simulation_keeps_stepping(physics_sandbox):
    api = physics_sandbox
    for body, word in (({"direction_deg": 0, "fraction": 1e9, "duration": 0.3}, "fraction"),
                       ({"direction_deg": 0, "fraction": 0.1, "duration": 100}, "duration"),
                       ({"direction_deg": "NaN", "fraction": 0.1, "duration": 0.3}, "direction")):
        status, reply = _post(f"{api}/api/push", body)
        assert status == 422 and word in json.dumps(reply)
    t = _get(f"{api}/api/state")["time"]
    time.sleep(0.5)
    assert _get(f"{api}/api/state")["time"] > t


def test_a_wrong_checkpoint_is_one_clear_error(tmp_path):
    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    r = subprocess.run([sys.executable, "-m", "app.main", "--checkpoint", str(bad)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "x.pt" in r.stderr and "Traceback" not in r.stderr
