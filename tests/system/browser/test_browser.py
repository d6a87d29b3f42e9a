"""The dashboard in real headless Chromium (the system's, driven by Playwright): start a run from the
form, see its mode and phase from the first status and its points drawn on the canvas, stop it, and find
it in the history with its parameters and local start time; axes with units and tick labels that are
neither clipped nor overlapping; canvases sized by the device pixel ratio; the layout at 1024 px; fits
listed, downloadable and flagged when they draw stray loops; the bend calibration's progress."""

from __future__ import annotations

import asyncio
import itertools
import json
import re
import shutil
import time
from datetime import datetime
from typing import Any
from zoneinfo import ZoneInfo

import httpx
import pytest

from fitting.library import get_builtin
from tests.conftest import require_or_skip
from tests.system.browser.chromium import launch_args
from tests.system.conftest import (
    JSON_HEADERS,
    LiveServerFactory,
    SettingsFactory,
    StoredRun,
)

ZONE = "Europe/Berlin"  # the browser's time zone: UTC+01:00 in December, so local time differs from UTC
SHORT_CALIBRATION = {"directions_deg": [180.0, 225.0], "step_mm": 0.02, "settle_s": 0.05, "samples_per_step": 5}

# Every change of the elements' texts, as [id, text] pairs, from the moment it is installed.
RECORD_TEXTS = """(ids) => {
  window.__seen = window.__seen || [];
  for (const id of ids) {
    const el = document.getElementById(id);
    new MutationObserver(() => window.__seen.push([id, el.textContent])).observe(el, {childList: true, characterData: true, subtree: true});
  }
}"""
# Each render of the run's phase, with the state and mode shown beside it then.
RECORD_PHASES = """() => {
  window.__phases = [];
  const el = document.getElementById('run-phase');
  new MutationObserver(() => window.__phases.push([document.getElementById('run-state').textContent,
    document.getElementById('c-mode').textContent, el.textContent])).observe(el, {childList: true, subtree: true});
}"""
# A canvas whose backing store is its CSS box times the device pixel ratio (and has been drawn).
SIZED_BY_DPR = """(id) => {
  const c = document.getElementById(id), dpr = window.devicePixelRatio;
  return c.clientWidth > 0 && c.width === Math.round(c.clientWidth * dpr) && c.height === Math.round(c.clientHeight * dpr)
    && !!c.dataset.labels;
}"""


async def axis_labels(page: Any, canvas_id: str) -> dict[str, Any]:
    """The canvas's axis titles and where its tick labels went (static/canvas.js records them)."""
    return await page.evaluate(
        "(id) => { const d = document.getElementById(id).dataset;"
        " return {x: d.xLabel, y: d.yLabel, boxes: JSON.parse(d.labels || 'null')}; }", canvas_id)


def assert_tick_labels_clear(boxes: dict[str, Any]) -> None:
    """Every tick label inside the canvas, none overlapping the next, and the world views' labels in
    their margins, off the plot area where the trace is."""
    assert boxes["x"] and boxes["y"], boxes
    for axis in ("x", "y"):
        for b in boxes[axis]:
            assert b["left"] >= 0 and b["right"] <= boxes["W"] and b["top"] >= 0 and b["bottom"] <= boxes["H"], b
    xs = sorted(boxes["x"], key=lambda b: b["left"])
    assert all(a["right"] < b["left"] for a, b in itertools.pairwise(xs)), xs
    ys = sorted(boxes["y"], key=lambda b: b["top"])
    assert all(a["bottom"] <= b["top"] for a, b in itertools.pairwise(ys)), ys
    area = boxes.get("plot")
    if area:
        assert all(b["top"] >= area["bottom"] for b in boxes["x"]) and all(b["right"] <= area["left"] for b in boxes["y"])


def local(iso: str) -> str:
    """An API time as the dashboard shows it in the ZONE browser."""
    return datetime.fromisoformat(iso).astimezone(ZoneInfo(ZONE)).strftime("%Y-%m-%d %H:%M:%S")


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
async def test_dashboard_runs_draws_stops_and_lists(live_server: LiveServerFactory,
                                                    make_settings: SettingsFactory) -> None:
    require_or_skip(shutil.which("chromium") is not None, "chromium")
    from playwright.async_api import async_playwright, expect

    # a gentler time scale than the other tests: Chromium shares the CPU with the control loop
    async with live_server(make_settings(time_scale=2.0)) as host:
        async with async_playwright() as pw:
            browser = await pw.chromium.launch(**launch_args())
            try:
                page = await browser.new_page(viewport={"width": 1400, "height": 1000}, timezone_id=ZONE)
                errors: list[str] = []
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                await page.goto(f"http://{host}/")
                await expect(page.locator("#dev-robot")).to_have_class("badge on", timeout=10_000)
                await expect(page.locator("#shape option")).to_have_count(7)
                await page.select_option("#shape", "ellipse")
                await page.fill("#speed", "5")
                blue_before = await page.evaluate(COUNT_BLUE)
                await page.evaluate(RECORD_PHASES)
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
                # from the first status on, the Mode and the phase say what happens: approach first
                phases = [p for p in await page.evaluate("() => window.__phases") if p[0] == "running"]
                assert phases and all(mode != "–" and text for _, mode, text in phases), phases
                assert phases[0][1] == "approach" and "approaching" in phases[0][2], phases[:3]
                assert any(mode == "track" for _, mode, _ in phases), phases[-3:]
                # units on every axis, tick labels inside the canvas, apart, and off the trace
                await page.wait_for_function(f"() => ({SIZED_BY_DPR})('plot-speed')", timeout=10_000)
                for canvas_id, x_title, y_title in (("contour", "x (mm)", "y (mm)"),
                                                    ("plot-speed", "arc length s (mm)", "speed (mm/s)"),
                                                    ("plot-curvature", "arc length s (mm)", "curvature κ (1/mm)")):
                    labels = await axis_labels(page, canvas_id)
                    assert (labels["x"], labels["y"]) == (x_title, y_title)
                    assert_tick_labels_clear(labels["boxes"])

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
                # the run's parameters, and its start in local time under a header that says so
                async with httpx.AsyncClient(base_url=f"http://{host}", headers=JSON_HEADERS) as rest:
                    run = (await rest.get("/api/runs/1")).json()
                    default_estimator = (await rest.get("/api/estimators")).json()["default"]
                    spec = (await rest.get("/openapi.json")).json()
                # a download per format the points route offers (CAD exports once the API lists them)
                param = next(p for p in spec["paths"]["/api/runs/{run_id}/points"]["get"]["parameters"]
                             if p["name"] == "format")
                offered = [f.upper() for f in ("dxf", "svg", "ply") if f in param["schema"]["enum"]]
                await expect(row.locator("td.actions a")).to_have_text(["CSV", *offered])
                headers = [h.strip() for h in await page.locator("#history thead th").all_inner_texts()]
                cells = [c.strip() for c in await row.locator("td").all_inner_texts()]
                by_header = dict(zip(headers, cells, strict=True))
                assert by_header["Speed (mm/s)"] == "5.0"
                assert by_header["Estimator"] == run["params"]["estimator"] == default_estimator
                # the simulated cell came up calibrated (its first-start calibration, #1) and the run used it
                assert run["calibrated"] is True and run["calibration_id"] == 1
                assert by_header["Calibrated"] == "yes (#1)"
                started = next(h for h in headers if h.startswith("Started"))
                assert started == "Started (local time, UTC+01:00)"
                assert by_header[started] == local(run["created_at"]) != run["created_at"][:19].replace("T", " ")
                assert errors == []
            finally:
                await browser.close()


@pytest.mark.browser
@pytest.mark.asyncio
@pytest.mark.timeout(300)  # a fit and a bend calibration in real time, beside Chromium, on a loaded host
async def test_dashboard_at_1024_px_dpr_2_fits_and_the_bend_calibration(make_settings: SettingsFactory,
                                                                        stored_run: StoredRun,
                                                                        live_server: LiveServerFactory) -> None:
    require_or_skip(shutil.which("chromium") is not None, "chromium")
    from playwright.async_api import Route, async_playwright, expect

    settings = make_settings(device_timeout_s=5.0)  # patient: Chromium shares the two cores
    _, outline = get_builtin("bean").curve.sample(0.5)
    run_id = await stored_run(settings.db_path, "bean", outline)
    async with live_server(settings) as host:
        async with httpx.AsyncClient(base_url=f"http://{host}", timeout=30, headers=JSON_HEADERS) as rest:
            # plain 3L at degree 8 on this contour: two loops of zero set far from the part
            fit = (await rest.post(f"/api/runs/{run_id}/fits", json={"method": "3l", "degree": 8})).json()
            # the fit worker runs niced below everything else: generous on a loaded host (at SCHED_IDLE it
            # got no CPU beside two busy processes and this waited out its old 60 s)
            deadline = time.monotonic() + 120
            while fit["state"] in ("queued", "running") and time.monotonic() < deadline:
                await asyncio.sleep(0.1)  # polling the fit's state
                fit = (await rest.get(f"/api/fits/{fit['id']}")).json()
            assert fit["state"] == "done" and fit["quality"]["n_spurious_components"] >= 1, fit.get("quality")
            spec = (await rest.get("/openapi.json")).json()
        # the CAD export routes are not served yet (issue 13 item 3): an OpenAPI that lists them shows
        # that the page offers their downloads as soon as the service does
        points_format = next(p for p in spec["paths"]["/api/runs/{run_id}/points"]["get"]["parameters"]
                             if p["name"] == "format")
        points_format["schema"]["enum"] = sorted({*points_format["schema"]["enum"], "dxf", "svg", "ply"})
        spec["paths"]["/api/fits/{fit_id}/zero-set"] = {"get": {"parameters": [
            {"name": "format", "in": "query", "schema": {"enum": ["dxf", "svg"], "type": "string"}}]}}
        async with async_playwright() as pw:
            browser = await pw.chromium.launch(**launch_args())
            try:
                page = await browser.new_page(viewport={"width": 1024, "height": 768}, device_scale_factor=2,
                                              timezone_id=ZONE)
                errors: list[str] = []
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                await page.route("**/openapi.json", lambda route: route.fulfill(json=spec))
                await page.goto(f"http://{host}/")
                await expect(page.locator("#dev-robot")).to_have_class("badge on", timeout=10_000)
                # crisp: every visible canvas's backing store is its CSS box times 2, drawn
                for canvas_id in ("contour", "plot-speed", "plot-curvature"):
                    await page.wait_for_function(f"() => ({SIZED_BY_DPR})('{canvas_id}')", timeout=10_000)
                # the form beside the view, not above it: the whole view and Start are in the viewport
                for sel in ("#contour", "#start"):
                    box = await page.locator(sel).bounding_box()
                    assert box is not None
                    assert box["x"] >= 0 and box["y"] >= 0, (sel, box)
                    assert box["x"] + box["width"] <= 1024 and box["y"] + box["height"] <= 768, (sel, box)
                assert await page.evaluate("() => document.documentElement.scrollWidth") <= 1024
                await expect(page.locator("#cal-state")).to_contain_text("no bend calibration")

                # the run's fits, listed and downloadable; the stray loops of this one are pointed out
                await page.click("#tabs button:has-text('History')")
                await expect(page.locator(f"#history tbody tr[data-run-id='{run_id}']")).to_have_count(1, timeout=10_000)
                assert await page.evaluate(  # every column of the runs at 1024 px, no sideways scrolling
                    "() => document.getElementById('history').scrollWidth <= document.querySelector('.table-wrap').clientWidth")
                await page.locator(f"#history tbody tr[data-run-id='{run_id}'] button:has-text('Fits')").click()
                fit_row = page.locator(f"tr.fits-row tr[data-fit-id='{fit['id']}']")
                await expect(fit_row).to_contain_text("3l", timeout=10_000)
                await expect(fit_row).to_contain_text(local(fit["created_at"]))
                assert await fit_row.locator("a:has-text('JSON')").get_attribute("href") == f"/api/fits/{fit['id']}/json"
                await expect(fit_row.locator("a")).to_have_text(["JSON", "DXF", "SVG"])
                assert await fit_row.locator("a:has-text('SVG')").get_attribute("href") == \
                    f"/api/fits/{fit['id']}/zero-set?format=svg"
                run_links = page.locator(f"#history tbody tr[data-run-id='{run_id}'] td.actions a")
                await expect(run_links).to_have_text(["CSV", "DXF", "SVG", "PLY"])
                assert await run_links.nth(1).get_attribute("href") == f"/api/runs/{run_id}/points?format=dxf"
                await fit_row.locator("button:has-text('Show')").click()
                await expect(page.locator("#fit-hint")).to_be_visible(timeout=10_000)
                await expect(page.locator("#fit-hint")).to_contain_text("stray loop")
                assert await page.evaluate("() => window.touchtrace.state.zeroSets.length") == len(fit["zero_set_mm"])

                # the bend calibration (shortened to two sides): the button held, progress and phase shown
                # and kept until the end, then its table plotted against grams
                async def shorter(route: Route) -> None:
                    if route.request.method == "POST":
                        await route.continue_(post_data=json.dumps({"procedure": SHORT_CALIBRATION}))
                    else:
                        await route.continue_()

                await page.route("**/api/calibrations", shorter)
                await page.click("#tabs button:has-text('Calibration')")
                await expect(page.locator("#calibration-message")).to_contain_text("no calibration yet")
                await page.evaluate(RECORD_TEXTS, ["calibration-message"])
                await page.click("#calibrate")
                await expect(page.locator("#calibrate")).to_be_disabled(timeout=5_000)
                msg = page.locator("#calibration-message")
                await expect(msg).to_have_text(re.compile(r"calibration #1 running \d+ % — side [12] of 2 "), timeout=30_000)
                await expect(page.locator("#cal-progress")).to_be_visible()
                await expect(msg).to_contain_text("completed", timeout=90_000)
                await expect(page.locator("#calibrate")).to_be_enabled()
                await expect(page.locator("#cal-progress")).to_be_hidden()
                seen = [text for _, text in await page.evaluate("() => window.__seen")]
                end = next(i for i, t in enumerate(seen) if "completed" in t)
                running = [t for t in seen[:end] if t]
                assert running and all("running" in t or t.startswith("starting") for t in running), running
                percents = [int(m.group(1)) for t in running if (m := re.search(r"running (\d+) %", t))]
                assert len(set(percents)) >= 3 and percents == sorted(percents), percents  # progress, never back
                await page.wait_for_function(f"() => ({SIZED_BY_DPR})('plot-calibration')", timeout=10_000)
                labels = await axis_labels(page, "plot-calibration")
                assert (labels["x"], labels["y"]) == ("force ‖f‖ (g)", "bend δ (mm)")
                assert_tick_labels_clear(labels["boxes"])
                await expect(page.locator("#calibrations tbody tr")).to_have_count(1)
                await page.click("#tabs button:has-text('Live')")
                await expect(page.locator("#cal-state")).to_contain_text("bend calibration #1")
                assert errors == []
            finally:
                await browser.close()


@pytest.mark.browser
@pytest.mark.asyncio
async def test_jog_panel_moves_the_stick_saves_a_position_and_starts_a_run_from_it(
    live_server: LiveServerFactory, make_settings: SettingsFactory,
) -> None:
    require_or_skip(shutil.which("chromium") is not None, "chromium")
    from playwright.async_api import async_playwright, expect

    async with live_server(make_settings(time_scale=2.0)) as host:
        sim = host.services.cell.sim
        async with async_playwright() as pw:
            browser = await pw.chromium.launch(**launch_args())
            try:
                page = await browser.new_page(viewport={"width": 1400, "height": 1000}, timezone_id=ZONE)
                errors: list[str] = []
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                await page.goto(f"http://{host}/")
                await page.click("#tabs button:has-text('Jog')")
                await expect(page.locator("#jog-state")).to_have_text("IDLE", timeout=10_000)
                x0 = float(await page.locator("#jog-x").inner_text())
                true_x0 = sim.true_pose()[0]
                assert abs(x0 - true_x0) < 0.05
                await page.fill("#jog-step", "5")
                await expect(page.locator("#jog-xp")).to_be_enabled()
                await page.click("#jog-xp")
                await expect(page.locator("#jog-message")).to_contain_text("arrived", timeout=15_000)
                await page.wait_for_function(
                    f"() => Math.abs(Number(document.getElementById('jog-x').textContent) - {x0 + 5}) < 0.05",
                    timeout=10_000)
                assert abs(sim.true_pose()[0] - (true_x0 + 5.0)) < 0.05  # the arm itself moved the step

                # go below the circle, save the pose there, start a run of an "unknown" part from it
                sim.set_part(get_builtin("circle"))
                await page.fill("#jog-goto-x", "380")
                await page.fill("#jog-goto-y", "-70")
                await page.fill("#jog-speed", "50")
                await page.click("#jog-goto button[type=submit]")
                await expect(page.locator("#jog-message")).to_contain_text("arrived", timeout=15_000)
                await page.fill("#pos-name", "below circle")
                await page.click("#pos-form button[type=submit]")
                row = page.locator("#positions tbody tr[data-name='below circle']")
                await expect(row).to_have_count(1, timeout=10_000)
                shown = [float(await row.locator("td").nth(i).inner_text()) for i in (1, 2)]
                assert abs(shown[0] - 380.0) <= 0.05 and abs(shown[1] + 70.0) <= 0.05, shown  # WHERE: ±0.02 mm
                await page.select_option("#jog-run-from", "below circle")
                await page.fill("#jog-run-approach", "90")
                await page.click("#jog-run-start")
                await expect(page.locator("#run-state")).to_have_text("running", timeout=10_000)
                await expect(page.locator("#view-title")).to_contain_text("unknown part")
                async with httpx.AsyncClient(base_url=f"http://{host}", headers=JSON_HEADERS) as rest:
                    run = (await rest.get("/api/runs/1")).json()
                    saved = (await rest.get("/api/positions/below circle")).json()
                    assert run["shape"] is None and run["params"]["start_mm"] == [saved["x_mm"], saved["y_mm"]]
                    assert run["params"]["approach_deg"] == 90
                    assert (await rest.post("/api/runs/1/stop")).status_code == 200
                await expect(page.locator("#run-state")).to_have_text("stopped", timeout=15_000)
                await page.click("#tabs button:has-text('Jog')")
                await page.click("#positions tbody tr[data-name='below circle'] button:has-text('Delete')")
                await expect(page.locator("#positions tbody tr")).to_have_count(0, timeout=10_000)
                assert errors == []
            finally:
                await browser.close()
