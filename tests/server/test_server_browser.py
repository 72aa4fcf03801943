"""The operator page in a real browser (Playwright driving Debian Chromium, headless): load the
page, set the target, plan, see the live iterates and the result; a screenshot is kept in
artifacts/server/operator_page.png."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts" / "server"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason="/usr/bin/chromium is missing: install it with `apt-get install -y chromium` "
    "(the Makefile's chromium target)",
)


def test_operator_page_plans_in_the_browser(live_server, idle):
    from playwright.sync_api import expect, sync_playwright

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 1400})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(live_server + "/", wait_until="networkidle")
            expect(page.locator("#status")).to_contain_text("connected", timeout=15_000)
            expect(page.locator("#scene")).to_contain_text("clutter-5-a")

            # A target off the table is refused with the server's message.
            page.fill("#target-x", "3.0")
            page.click("#set-target")
            expect(page.locator("#message")).to_contain_text("off the table")

            page.fill("#target-x", "0.60")
            page.fill("#target-y", "0.22")
            page.fill("#target-yaw", "20")
            page.fill("#alpha", "2")
            page.click("#set-target")
            expect(page.locator("#message")).to_have_text("")
            # The page clears the message as it sends the request: wait for the server's state.
            t0 = time.monotonic()
            while not (idle.target.x == 0.6 and idle.target.y == 0.22 and idle.alpha == 2.0):
                assert time.monotonic() - t0 < 15, (idle.target, idle.alpha)
                time.sleep(0.05)

            page.select_option("#method", "joint")
            page.click("#plan")
            expect(page.locator("#it-iteration")).not_to_have_text("-", timeout=120_000)
            expect(page.locator("#result")).to_contain_text("feasible", timeout=240_000)
            expect(page.locator("#plan")).to_be_enabled()
            assert page.locator("#it-F").inner_text() != "-"
            expect(page.locator("#history tbody tr").first).to_contain_text("done")
            page.screenshot(path=str(ARTIFACTS / "operator_page.png"), full_page=True)
            assert not errors, errors
        finally:
            browser.close()
    assert (ARTIFACTS / "operator_page.png").stat().st_size > 10_000
