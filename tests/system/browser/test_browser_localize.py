"""The dashboard's Localize tab in real headless Chromium (the system's, driven by Playwright): a 409's
detail shown and cleared once the wrist is calibrated, an uploaded wrist calibration's Figure 6
verification, a localization of the bean started from the form with its phase shown from the start, its
rolls and candidates drawn on the canvas (seed Figure 9), its next roll in words, its stream dropped and
resumed without loss, its pose as the offset from the nominal placement, its end in the history in local
time, the matching alone, and the Calibrate button's progress."""

from __future__ import annotations

import json
import math
import re
import shutil
from typing import Any

import httpx
import pytest

from fitting.library import get_builtin
from tests.conftest import require_or_skip
from tests.system.browser.chromium import launch_args
from tests.system.browser.test_browser import RECORD_TEXTS, ZONE, axis_labels, local
from tests.system.conftest import (
    JSON_HEADERS,
    LiveServerFactory,
    SettingsFactory,
    StoredRun,
    WaitDone,
)

# Canvas pixels close to a colour: the candidates' orange (#e36209), the contacts' blue (#1f6feb).
COUNT_COLOUR = """([id, r, g, b]) => {
  const c = document.getElementById(id);
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 0; i < d.length; i += 4) {
    if (Math.abs(d[i] - r) < 40 && Math.abs(d[i + 1] - g) < 40 && Math.abs(d[i + 2] - b) < 40) n++;
  }
  return n;
}"""
ORANGE = (0xE3, 0x62, 0x09)
BLUE = (0x1F, 0x6F, 0xEB)
LOC = "window.touchtrace.loc"


@pytest.mark.browser
@pytest.mark.asyncio
@pytest.mark.timeout(300)  # a whole localization at the jaw tests' gentle time scale, beside Chromium
async def test_localize_panel_calibrates_localizes_draws_and_lists(make_loc_settings: SettingsFactory,
                                                                   stored_run: StoredRun,
                                                                   live_server: LiveServerFactory, wait_done: WaitDone,
                                                                   calibration_json: dict[str, Any]) -> None:
    require_or_skip(shutil.which("chromium") is not None, "chromium")
    from playwright.async_api import Route, async_playwright, expect
    from playwright.async_api import TimeoutError as PageTimeout

    # Chromium shares the two cores with the simulated cell and the service: a longer device timeout
    # than the lab's 1 s, so a busy machine does not fail the procedure with a late reply
    settings = make_loc_settings(device_timeout_s=5.0)
    _, outline = get_builtin("bean").curve.sample(0.5)
    run_id = await stored_run(settings.db_path, "bean", outline)  # a traced contour to offer as a known part
    async with live_server(settings) as host:
        rest = httpx.AsyncClient(base_url=f"http://{host}", timeout=30, headers=JSON_HEADERS)
        async with async_playwright() as pw:
            browser = await pw.chromium.launch(**launch_args())
            try:
                page = await browser.new_page(viewport={"width": 1400, "height": 1100}, timezone_id=ZONE)
                errors: list[str] = []
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                await page.goto(f"http://{host}/")
                await expect(page.locator("#dev-wrist")).to_have_class("badge on", timeout=10_000)
                await page.click("#tabs button:has-text('Localize')")
                await expect(page.locator("#loc-part option[value='shape:bean']")).to_have_count(1)
                await expect(page.locator(f"#loc-part option[value='run:{run_id}']")).to_have_text(
                    f"contour of run #{run_id} (bean)")
                await expect(page.locator("#loc-seed-label")).to_be_visible()  # simulated cell

                # no wrist calibration yet: the API's 409 detail is shown, nothing starts
                await page.select_option("#loc-part", "shape:bean")
                await page.click("#loc-start")
                msg = page.locator("#loc-message")
                await expect(msg).to_contain_text("409", timeout=10_000)
                await expect(msg).to_contain_text("not calibrated")
                await expect(msg).to_have_class("message error")
                assert (await rest.get("/api/localizations")).json() == []

                # a calibration measured elsewhere, uploaded: its Figure 6 verification is shown
                r = await rest.post("/api/calibrations/wrist", json={"calibration": calibration_json})
                assert r.status_code == 201, r.text
                uploaded = r.json()
                await expect(page.locator("#wrist-summary")).to_contain_text(f"#{uploaded['id']}", timeout=10_000)
                await expect(page.locator("#wrist-verification tbody tr")).to_have_count(17)
                shown = await page.evaluate(f"() => {LOC}.wrist.verification")
                summary = uploaded["verification"]["summary"]
                assert shown["max_error_mm"] == pytest.approx(summary["max_abs_error_mm"])
                assert shown["rms_error_mm"] == pytest.approx(summary["rms_error_mm"])
                # the refusal no longer holds: not left red on the page
                await expect(msg).not_to_have_class(re.compile("error"), timeout=10_000)
                await expect(msg).to_contain_text("calibrated")
                labels = await axis_labels(page, "plot-wrist-errors")
                assert (labels["x"], labels["y"]) == ("actual place on the jaw (mm)", "error (mm)")

                # a localization of the bean from the form, at a fixed (seeded) hidden placement
                orange0 = await page.evaluate(COUNT_COLOUR, ["loc-canvas", *ORANGE])
                await page.select_option("#loc-method", "ours")
                await page.fill("#loc-yaw", "15")
                await page.fill("#loc-seed", "1")
                watched = ["loc-c-phase", "loc-c-progress", "loc-c-next", "loc-symmetry", "loc-reason", "loc-message"]
                await page.evaluate(RECORD_TEXTS, watched)
                await page.click("#loc-start")
                await expect(page.locator("#loc-state")).to_have_text("running", timeout=10_000)
                await expect(page.locator("#loc-stop")).to_be_enabled()
                loc_id = (await rest.get("/api/localizations")).json()[0]["id"]
                params = (await rest.get(f"/api/localizations/{loc_id}")).json()["params"]
                assert params["approach_yaw_deg"] == 15 and params["method"] == "ours"
                try:
                    await page.wait_for_function(
                        f"() => {LOC}.rollsDrawn >= 1 && {LOC}.candidatesDrawn >= 1", timeout=60_000)
                except PageTimeout:
                    seen = await page.evaluate(
                        f"() => ({{rolls: {LOC}.rolls.length, drawn: {LOC}.candidatesDrawn,"
                        f" stream: {LOC}.streamStatus, events: {LOC}.events.length}})")
                    status = (await rest.get(f"/api/localizations/{loc_id}")).json()
                    raise AssertionError(f"no rolls or candidates drawn: {seen}, page errors {errors}, localization"
                                         f" {status['state']}: {status.get('reason')}") from None
                # the server drops the stream at once (one roll is never enough here, but the next one
                # takes only a second or so): the page reconnects and its new snapshot carries on
                channel = await host.services.localizations.channel(loc_id)
                assert channel.end_message is None and channel.subscribers
                for sub in list(channel.subscribers):
                    sub.drop("dropped by the test")
                await page.wait_for_function(f"() => {LOC}.reconnects >= 1", timeout=10_000)
                # drawing is throttled: poll the canvas for the rolls (orange) and the part (blue)
                await _wait_for_colour(page, "loc-canvas", ORANGE, orange0 + 50)
                await _wait_for_colour(page, "loc-canvas", BLUE, 50)
                assert await page.locator("#loc-candidates tbody tr").count() >= 1
                await expect(page.locator("#loc-candidates tbody tr.chosen")).to_have_count(1)

                # the end: drawn as Figure 9, in the history with its state and the simulation's truth
                await page.wait_for_function(f"() => {LOC}.ended", timeout=60_000)
                final = await wait_done(rest, f"/api/localizations/{loc_id}", timeout_s=10)
                await expect(page.locator("#loc-state")).to_have_text(final["state"])
                assert final["state"] == "completed", final["reason"]
                assert await page.evaluate(f"() => {LOC}.events.length") == len(channel.events)  # none lost or doubled
                assert await page.evaluate(f"() => {LOC}.rolls.length") == final["counters"]["rolls"]
                assert await page.evaluate(f"() => {LOC}.rollsDrawn") == final["counters"]["rolls"]
                await expect(page.locator("#loc-rolls tbody tr")).to_have_count(final["counters"]["rolls"])
                est = final["estimate"]
                await expect(page.locator("#loc-candidates tbody tr")).to_have_count(len(est["candidates"]))
                assert await page.evaluate(f"() => {LOC}.candidatesDrawn") == len(est["candidates"])
                truth = final["truth"]
                await expect(page.locator("#loc-c-truth")).to_contain_text("success" if truth["success"] else "miss")
                await expect(page.locator("#loc-start")).to_be_enabled()
                row = page.locator("#loc-history tbody tr").first
                await expect(row).to_contain_text(f"#{loc_id}", timeout=10_000)
                for text in ("bean", final["state"], "ours", "yes" if truth["success"] else "no"):
                    await expect(row).to_contain_text(text)
                await expect(row).to_contain_text(local(final["created_at"]))
                await expect(page.locator("#loc-history thead")).to_contain_text("Started (local time, UTC+01:00)")
                await _check_live_texts(page, est)

                # the matching alone: every segment the API returns, highlighted on the outline
                await page.select_option("#match-shape", "bean")
                await page.fill("#match-length", "30")
                await page.fill("#match-theta", "0.5")
                orange0 = await page.evaluate(COUNT_COLOUR, ["match-canvas", *ORANGE])
                await page.click("#match-run")
                expected = (await rest.post("/api/shapes/bean/segments",
                                            json={"length_mm": 30, "total_curvature_rad": 0.5})).json()
                n = len(expected["segments"])
                assert n >= 2
                await expect(page.locator("#match-message")).to_contain_text(f"{n} segments")
                assert await page.evaluate(f"() => {LOC}.matching.segments.length") == n
                await _wait_for_colour(page, "match-canvas", ORANGE, orange0 + 50)
                await page.fill("#match-length", "0")
                await page.click("#match-run")
                await expect(page.locator("#match-message")).to_contain_text("422")
                await expect(page.locator("#match-message")).to_have_class("message error")
                # last, the Calibrate button: a measured calibration and its progress over /api/events,
                # stopped after a while to keep the test short. Its request is lengthened (twice the outputs
                # per point: about a minute of wall time at the jaw tests' time scale of 2, its first point in
                # a few seconds) so that it is still running when the busy check below comes, however slow the
                # browser is.
                async def longer(route: Route) -> None:
                    if route.request.method == "POST":
                        await route.continue_(post_data=json.dumps({"outputs_per_point": 180}))
                    else:
                        await route.continue_()

                await page.route("**/api/calibrations/wrist", longer)
                await page.click("#wrist-calibrate")
                await expect(page.locator("#wrist-progress")).to_be_visible(timeout=10_000)
                await expect(page.locator("#wrist-calibrate")).to_be_disabled()
                await page.wait_for_function(f"() => {LOC}.wrist.progress > 0", timeout=20_000)
                await expect(page.locator("#wrist-message")).to_contain_text("running")
                # meanwhile a localization of the traced contour is refused (the robot is busy): the
                # request names the run, the page shows the 409's detail
                await page.select_option("#loc-part", f"run:{run_id}")
                async with page.expect_request(
                    lambda q: q.url.endswith("/api/localizations") and q.method == "POST"
                ) as request:
                    await page.click("#loc-start")
                body = (await request.value).post_data_json
                assert body["run_id"] == run_id and "shape" not in body
                await expect(msg).to_contain_text("409", timeout=10_000)
                await expect(msg).to_contain_text("busy")
                measuring = (await rest.get("/api/calibrations/wrist")).json()[0]
                assert measuring["state"] == "running" and measuring["params"]["outputs_per_point"] == 180
                cal_id = measuring["id"]
                r = await rest.post(f"/api/calibrations/wrist/{cal_id}/stop")
                assert r.status_code == 200, r.text
                await expect(page.locator("#wrist-message")).to_contain_text(f"#{cal_id} stopped", timeout=10_000)
                await expect(page.locator("#wrist-progress")).to_be_hidden()
                await expect(page.locator("#wrist-summary")).to_contain_text(f"#{uploaded['id']}")  # still the newest completed

                assert errors == []
            finally:
                await browser.close()
                await rest.aclose()


async def _check_live_texts(page: Any, est: dict[str, Any]) -> None:
    """What the live counters said along the way, and the final pose as the offset from the nominal place."""
    seen: dict[str, list[str]] = {}
    for element, text in await page.evaluate("() => window.__seen"):
        seen.setdefault(element, []).append(text)
    phases = [t for t in seen["loc-c-phase"] if t != "–"]
    # a phase from the start: the first ones before any roll, then rolls counted in good English
    assert phases[0] in ("moving to the start pose", "approaching the part with the jaw"), phases[:3]
    assert any(t.startswith("rolling: roll 1") for t in phases) and any(t.startswith("rolling: roll 2") for t in phases)
    # the service says "not sure after 1 rolls" (fitting/localization.py); the page reads it right
    assert any("after 1 roll:" in t for t in seen["loc-symmetry"]), seen["loc-symmetry"]
    assert "0 %" not in seen["loc-c-progress"] and "before the first roll" in seen["loc-c-progress"]
    nexts = [t for t in seen["loc-c-next"] if t != "–"]
    assert nexts and all(re.fullmatch(r"\d+° (counter-)?clockwise", t) for t in nexts), nexts
    every = [t for texts in seen.values() for t in texts]
    assert not [t for t in every if re.search(r"\b1 (roll|candidate)s\b", t)]
    # the pose: turned and shifted from the nominal place, as the chosen candidate's pose says
    pose = est["candidates"][est["chosen"]]["pose"]
    outline = await page.evaluate(f"() => {LOC}.part.outline_mm")
    cx = sum(p[0] for p in outline) / len(outline)
    cy = sum(p[1] for p in outline) / len(outline)
    a = math.radians(pose["angle_deg"])
    dx = math.cos(a) * cx - math.sin(a) * cy + pose["tx_mm"] - cx
    dy = math.sin(a) * cx + math.cos(a) * cy + pose["ty_mm"] - cy
    text = await page.locator("#loc-c-pose").inner_text()
    number = r"([+−]?[\d.]+)"
    m = re.fullmatch(rf"turned {number}°\nshifted {number} mm \({number}, {number}\) mm\nfrom its nominal place", text)
    assert m is not None, text
    turn, dist, sx, sy = (float(v.replace("−", "-")) for v in m.groups())
    assert turn == pytest.approx((pose["angle_deg"] + 180) % 360 - 180, abs=0.051)
    assert (sx, sy, dist) == pytest.approx((dx, dy, math.hypot(dx, dy)), abs=0.051)


async def _wait_for_colour(page: Any, canvas_id: str, colour: tuple[int, int, int], more_than: int) -> None:
    """Wait (drawing is throttled) until the canvas has more than `more_than` pixels of `colour`."""
    await page.wait_for_function(f"([id, r, g, b, n]) => ({COUNT_COLOUR})([id, r, g, b]) > n",
                                 arg=[canvas_id, *colour, more_than], timeout=10_000)
