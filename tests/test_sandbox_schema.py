"""The sandbox's OpenAPI spec tells the truth: schemathesis, with all its checks, against a live
server gives no failure (every accepted request, status code and response as the spec says).

In CI (CI=true) it generates at least ``CI_MIN_CASES`` cases; elsewhere fewer, to iterate faster.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import pytest

from conftest import ROOT, Sandbox

pytest.importorskip("schemathesis")

EXPERT = ROOT / "checkpoints" / "experts" / "walk.pt"
PUSH_EXPERT = ROOT / "checkpoints" / "experts" / "push.pt"
CI = os.environ.get("CI") == "true"
CI_MIN_CASES = 1000
EXAMPLES_PER_OPERATION = 60 if CI else 15  # 60 gives ~1,700 cases over the 20 operations
SEED = 26
# "The sandbox is full" is a 503 by design (--max-sessions); every other 5xx is a failure. An
# upload's body is any bytes to the spec, and whether they hold a motion no schema can say:
# bytes that are not a clip are a 422 (the importer's one line), which is no failure there.
CONFIG = """
[[operations]]
include-name = "POST /api/sessions"
checks.not_a_server_error.expected-statuses = ["2xx", "4xx", "503"]

[[operations]]
include-name = "POST /api/clips"
checks.positive_data_acceptance.expected-statuses = ["2xx", "404", "409", "413", "422"]
"""


def _schemathesis() -> list[str]:
    exe = shutil.which("schemathesis", path=os.path.dirname(sys.executable)) or shutil.which("schemathesis")
    if exe is None:
        pytest.fail("schemathesis is installed as a module but its command is not on PATH")
    return [exe]


def test_schemathesis_finds_no_failure_against_a_live_server(tmp_path):
    # Two sessions at most, ending 5 s after their last request: the stateful phase makes sessions
    # and walks away from them, as abandoned clients do.
    box = Sandbox("--checkpoint", str(EXPERT), "--checkpoint", str(PUSH_EXPERT), "--max-sessions", "2",
                  "--session-idle", "5", recordings=tmp_path / "recordings")
    try:
        # A live session, so that requests without ?session= reach a character and not only a 404.
        assert box.api.post("/api/sessions").status_code == 201
        config = tmp_path / "schemathesis.toml"
        config.write_text(CONFIG)
        cmd = [*_schemathesis(), "--config-file", str(config), "--no-color", "run",
               f"{box.api.base_url}/openapi.json", "--checks", "all", "--max-examples", str(EXAMPLES_PER_OPERATION),
               "--seed", str(SEED), "--workers", "1", "--request-timeout", "20"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    finally:
        box.close()
    out = done.stdout + done.stderr
    cases = re.search(r"(\d+) generated", out)
    assert cases, out[-4000:]
    assert done.returncode == 0 and "failure" not in out.split("SUMMARY")[-1].lower(), out[-8000:]
    print(f"schemathesis: {cases.group(1)} generated cases, no failure")
    if CI:
        assert int(cases.group(1)) >= CI_MIN_CASES, out[-2000:]
