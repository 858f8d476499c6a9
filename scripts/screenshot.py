"""Take a screenshot of a running sandbox's 3D view with headless Chromium (Playwright).

    python scripts/screenshot.py http://127.0.0.1:8080 docs/screenshot.png
"""

import sys
import tempfile

from playwright.sync_api import sync_playwright

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main(url: str, out: str, wait_ms: int = 6000) -> None:
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as p:
        browser = p.chromium.launch_persistent_context(
            profile, executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS, viewport={"width": 1280, "height": 720})
        page = browser.new_page()
        page.goto(url)
        page.wait_for_selector("canvas", timeout=60000)
        page.wait_for_timeout(wait_ms)
        page.screenshot(path=out)
        browser.close()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
