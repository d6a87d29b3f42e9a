"""Headless Chromium for the browser tests: its launch arguments, and a page on a live server."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import AsyncIterator
from typing import Any

from tests.conftest import require_or_skip

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
]


EXPECT_TIMEOUT_MS = 15_000


def launch_args() -> dict[str, Any]:
    return {"executable_path": shutil.which("chromium") or CHROMIUM, "args": CHROMIUM_ARGS, "headless": True}


@contextlib.asynccontextmanager
async def dashboard_page(host: str, **page_options: Any) -> AsyncIterator[tuple[Any, list[str]]]:
    """The dashboard at `host` in a fresh Chromium: (page, the page's uncaught errors so far). Without
    Chromium the test skips, and fails under CI=true. `page_options` go to `new_page` (viewport, ...)."""
    require_or_skip(shutil.which("chromium") is not None, "chromium")
    from playwright.async_api import async_playwright, expect

    # an assertion's default wait is 5 s: beside two busy processes the sign-in test took 65 s instead of
    # 18, and a check without its own timeout failed in a loaded CI run
    expect.set_options(timeout=EXPECT_TIMEOUT_MS)
    async with async_playwright() as pw:
        browser = await pw.chromium.launch(**launch_args())
        try:
            page = await browser.new_page(**page_options)
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            await page.goto(f"http://{host}/")
            yield page, errors
        finally:
            await browser.close()
