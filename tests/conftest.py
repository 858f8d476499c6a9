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
