"""The dashboard in real headless Chromium (the system's, driven by Playwright): start a run from the
form, see its points drawn on the canvas, stop it, and find it in the history."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.conftest import require_or_skip
from tests.svc_support import fast_settings, live_server

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
]

# Count the canvas pixels drawn in the contact points' blue (#1f6feb).
COUNT_BLUE = """() => {
  const c = document.getElementById('contour');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 0; i < d.length; i += 4) {
    if (Math.abs(d[i] - 31) < 40 && Math.abs(d[i + 1] - 111) < 40 && d[i + 2] > 200) n++;
  }
  return n;
}"""


@pytest.mark.browser
@pytest.mark.asyncio
async def test_dashboard_runs_draws_stops_and_lists(tmp_path: Path) -> None:
    require_or_skip(shutil.which("chromium") is not None, "chromium")
    from playwright.async_api import async_playwright, expect

    # a gentler time scale than the other tests: Chromium shares the CPU with the control loop
    async with live_server(fast_settings(tmp_path, time_scale=2.0)) as host:
        async with async_playwright() as pw:
            browser = await pw.chromium.launch(executable_path=shutil.which("chromium") or CHROMIUM,
                                               args=CHROMIUM_ARGS, headless=True)
            try:
                page = await browser.new_page(viewport={"width": 1400, "height": 1000})
                errors: list[str] = []
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                await page.goto(f"http://{host}/")
                await expect(page.locator("#dev-robot")).to_have_class("badge on", timeout=10_000)
                await expect(page.locator("#shape option")).to_have_count(7)
                await page.select_option("#shape", "ellipse")
                await page.fill("#speed", "5")
                blue_before = await page.evaluate(COUNT_BLUE)
                await page.click("#start")
                await expect(page.locator("#run-state")).to_have_text("running", timeout=10_000)
                try:
                    await page.wait_for_function(
                        "() => window.touchtrace.state.points.length > 100", timeout=30_000
                    )
                except Exception:
                    seen = await page.evaluate(
                        "() => ({points: window.touchtrace.state.points.length, run: window.touchtrace.state.run,"
                        " stream: window.touchtrace.state.streamStatus, id: window.touchtrace.state.runId})"
                    )
                    raise AssertionError(f"no points drawn: {seen}, page errors {errors}") from None
                # drawing is throttled to 20 Hz: wait for the frame that shows them
                await page.wait_for_function(f"() => ({COUNT_BLUE})() > {blue_before + 50}", timeout=10_000)
                await page.wait_for_function(
                    "() => Number(document.getElementById('c-points').textContent) > 100", timeout=10_000)

                # the stream drops (here: the server gives up on the client): the page reconnects and
                # its new snapshot carries on from everything so far
                channel = await host.services.runs.channel(1)
                for sub in list(channel.subscribers):
                    sub.drop("dropped by the test")
                await page.wait_for_function("() => window.touchtrace.state.reconnects >= 1", timeout=10_000)
                n_before = await page.evaluate("() => window.touchtrace.state.points.length")
                await page.wait_for_function(
                    f"() => window.touchtrace.state.points.length > {n_before + 20}"
                    " && window.touchtrace.state.streamStatus === 'live'", timeout=20_000,
                )
                seqs = await page.evaluate("() => window.touchtrace.state.points.map(p => p.seq)")
                assert seqs == list(range(len(seqs)))  # nothing lost or doubled across the reconnect

                # pan and zoom
                box = await page.locator("#contour").bounding_box()
                assert box is not None
                cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
                scale0 = await page.evaluate("() => window.touchtrace.view.scale")
                await page.mouse.move(cx, cy)
                await page.mouse.wheel(0, -400)  # the wheel event is dispatched without waiting for it
                await page.wait_for_function(f"() => window.touchtrace.view.scale > {scale0 * 1.5}", timeout=5_000)
                x0 = await page.evaluate("() => window.touchtrace.view.cx")
                await page.mouse.down()
                await page.mouse.move(cx + 100, cy, steps=5)
                await page.mouse.up()
                # dragged right: the view moves left
                await page.wait_for_function(f"() => window.touchtrace.view.cx < {x0}", timeout=5_000)
                await page.click("#stop")
                await expect(page.locator("#run-state")).to_have_text("stopped", timeout=15_000)
                await page.click("#tabs button:has-text('History')")
                row = page.locator("#history tbody tr").first
                await expect(row).to_contain_text("#1", timeout=10_000)
                await expect(row).to_contain_text("ellipse")
                await expect(row).to_contain_text("stopped")
                csv = row.locator("a:has-text('CSV')")
                assert await csv.get_attribute("href") == "/api/runs/1/points?format=csv"
                assert errors == []
            finally:
                await browser.close()
