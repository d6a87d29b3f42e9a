"""The dashboard's emergency stop in real headless Chromium: a red ESTOP button visible on every tab;
pressed during a run it puts the simulated controller in ESTOP and ends the run failed; Reset appears
while stopped and releases it."""

from __future__ import annotations

import pytest

from drivers.sim.robot import RobotState
from tests.system.browser.chromium import dashboard_page
from tests.system.conftest import FAST_RUN, LiveServerFactory, SettingsFactory

pytestmark = [pytest.mark.browser, pytest.mark.asyncio]


async def test_the_estop_button_is_on_every_tab_and_stops_the_arm(live_server: LiveServerFactory,
                                                                  make_settings: SettingsFactory) -> None:
    import httpx
    from playwright.async_api import expect

    async with live_server(make_settings(time_scale=2.0)) as host:
        svc = host.services
        async with dashboard_page(host, viewport={"width": 1024, "height": 768}) as (page, errors):
            estop = page.locator("#estop")
            tabs = page.locator("#tabs button")
            await expect(tabs.first).to_be_visible(timeout=10_000)
            for i in range(await tabs.count()):
                await tabs.nth(i).click()
                await expect(estop).to_be_visible()
                await expect(estop).to_be_enabled()
                colour = await estop.evaluate("(b) => getComputedStyle(b).backgroundColor")
                assert colour == "rgb(207, 34, 46)", colour  # var(--bad)
            await expect(page.locator("#estop-reset")).to_be_hidden()

            async with httpx.AsyncClient(base_url=f"http://{host}") as client:
                run = (await client.post("/api/runs", json=FAST_RUN)).json()
                await estop.click()
                await expect(page.locator("#estop-reset")).to_be_visible(timeout=5_000)
                await expect(page.locator("#estop-state")).to_contain_text("EMERGENCY STOP")
                assert svc.cell.cell.world.robot.state is RobotState.ESTOP
                assert svc.cell.emergency.engaged
                for _ in range(300):
                    body = (await client.get(f"/api/runs/{run['id']}")).json()
                    if body["state"] != "running":
                        break
                    await page.wait_for_timeout(50)
                assert body["state"] == "failed" and "emergency stop" in body["reason"], body

                await page.locator("#estop-reset").click()
                await expect(page.locator("#estop-reset")).to_be_hidden(timeout=5_000)
                assert not svc.cell.emergency.engaged
                assert svc.cell.cell.world.robot.state is not RobotState.ESTOP
            assert errors == []
