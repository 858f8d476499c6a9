"""Screenshot the sandbox with a pushed character and its foot-contact plot (headless Chromium).

    python scripts/screenshot.py docs/sandbox.png [--checkpoint checkpoints/experts/walk.pt]
    python scripts/screenshot.py docs/screenshot.png --kinematic --clip cartwheel

Starts its own `pdp-sandbox` on free ports, opens one tab, pushes the pelvis by clicking the
character, waits while the push acts (the red arrow) and the feet land, then saves the page.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("out", type=Path)
    p.add_argument("--checkpoint", default=str(ROOT / "checkpoints" / "experts" / "walk.pt"))
    p.add_argument("--kinematic", action="store_true", help="the kinematic viewer (no push)")
    p.add_argument("--clip", default=None)
    p.add_argument("--push-seconds", type=float, default=1.2)
    args = p.parse_args()
    port, api_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "app.main", "--port", str(port), "--api-port", str(api_port),
           "--recordings", tempfile.mkdtemp()]
    cmd += ["--clip", args.clip] if args.clip else []
    cmd += [] if args.kinematic else ["--checkpoint", args.checkpoint]
    server = subprocess.Popen(cmd, cwd=ROOT)
    api = httpx.Client(base_url=f"http://127.0.0.1:{api_port}", timeout=10)
    try:
        for _ in range(300):
            try:
                api.get("/api/health")
                break
            except httpx.TransportError:
                time.sleep(0.3)
        with tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
            browser = pw.chromium.launch_persistent_context(
                profile, executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS, viewport={"width": 1400, "height": 1000})
            page = browser.new_page()
            page.goto(f"http://127.0.0.1:{port}", timeout=60000)
            page.get_by_text("Connected", exact=True).wait_for(timeout=60000)
            page.get_by_text("Push the pelvis").wait_for(timeout=60000)
            for folder in ("Prompt", "Recording"):  # folded, so the contact plot is in view
                page.get_by_text(folder, exact=True).first.click()
            page.wait_for_timeout(3000)
            close = page.locator(".mantine-Notification-closeButton")  # "software WebGL" notice of headless Chromium
            if close.count():
                close.first.click()
            if not args.kinematic:
                sid = api.get("/api/sessions").json()[0]["session"]
                page.get_by_text("Duration (s)").first.wait_for()
                # A long, gentle push from the right (the camera's side), so the arrow and the first
                # steps after it show together.
                api.post("/api/push", params={"session": sid},
                         json={"direction_deg": 90, "fraction": 0.1, "duration": args.push_seconds, "relative": True})
                page.wait_for_timeout(int(1000 * (args.push_seconds - 0.2)))
            page.screenshot(path=str(args.out))
            browser.close()
    finally:
        api.close()
        server.terminate()
        server.wait(timeout=15)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
