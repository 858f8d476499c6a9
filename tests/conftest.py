"""Shared fixtures: paths to ../shared data, free ports, headless Chromium."""

from __future__ import annotations

import os
import shutil
import socket
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
CMU_WALK = SHARED / "data" / "bvh" / "cmu_131_01_walk.bvh"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cmu_walk() -> Path:
    if not CMU_WALK.exists():
        pytest.skip(f"{CMU_WALK} is absent (it lives in ../shared, outside the project)")
    return CMU_WALK


@pytest.fixture
def chromium_path() -> str:
    """Debian's Chromium. In CI (CI=true) its absence is a failure, not a skip."""
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI") == "true":
            pytest.fail("CI needs Chromium for the browser tests: apt-get install -y chromium")
        pytest.skip("Chromium is not installed (apt-get install -y chromium)")
    return CHROMIUM


class Sandbox:
    """A `pdp-sandbox` server in a subprocess, with its 3D view and API URLs."""

    def __init__(self, *args: str, recordings: Path) -> None:
        import subprocess
        import sys
        import time

        import httpx

        self.port, self.api_port = free_port(), free_port()
        self.recordings = recordings
        self.proc = subprocess.Popen([sys.executable, "-m", "app.main", "--port", str(self.port), "--api-port",
                                      str(self.api_port), "--recordings", str(recordings), *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.viewer = f"http://127.0.0.1:{self.port}"
        self.api = httpx.Client(base_url=f"http://127.0.0.1:{self.api_port}", timeout=30.0)
        deadline = time.time() + 120
        while True:
            try:
                if self.api.get("/api/health").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if self.proc.poll() is not None or time.time() > deadline:
                self.proc.kill()
                pytest.fail(f"the sandbox did not start:\n{self.proc.stdout.read()}")
            time.sleep(0.3)

    def wait_for(self, predicate, timeout: float = 30.0, what: str = "a condition"):
        """Poll ``predicate()`` until it returns something truthy (returned), else fail naming ``what``."""
        import time

        deadline = time.time() + timeout
        while time.time() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(0.1)
        pytest.fail(f"timed out after {timeout} s waiting for {what}")

    def close(self, kill: bool = False) -> None:
        import subprocess

        self.api.close()
        if kill:
            self.proc.kill()
        else:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
