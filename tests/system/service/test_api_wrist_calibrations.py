"""POST/GET /api/calibrations/wrist: the wrist's calibration spline measured through the drivers against
the simulated fixture (seed 001 §2.2, with Figure 6's verification), or uploaded; bad options refused
before anything moves; stop; one procedure holds the robot."""

from __future__ import annotations


import pytest
from app.settings import Settings
from tests.system.conftest import ApiClientFactory, RobotAtRest, UploadCalibration, WaitDone
from typing import Any



@pytest.mark.asyncio
async def test_a_measured_wrist_calibration_passes_its_verification_and_is_used(api_client: ApiClientFactory,
                                                                                loc_settings: Settings,
                                                                                wait_done: WaitDone) -> None:
    async with api_client(loc_settings) as client:
        health = (await client.get("/api/health")).json()
        assert health["devices"]["wrist"]["connected"] is True
        r = await client.post("/api/calibrations/wrist", json={})
        assert r.status_code == 202, r.text
        cal = r.json()
        assert cal["state"] == "running" and cal["source"] == "measured" and cal["simulated"]
        busy = await client.post("/api/calibrations/wrist", json={})
        assert busy.status_code == 409 and "wrist calibration" in busy.json()["detail"]
        done = await wait_done(client, f"/api/calibrations/wrist/{cal['id']}")
        assert done["state"] == "completed", done["reason"]
        v = done["verification"]
        assert v["positions_mm"] == [-40.0 + 5.0 * i for i in range(17)]
        assert len(v["estimated_mm"]) == 17
        assert v["summary"]["max_abs_error_mm"] < 1.0 and v["summary"]["rms_error_mm"] < 0.5
        assert max(abs(e) for e in v["errors_mm"]) == pytest.approx(v["summary"]["max_abs_error_mm"], abs=1e-3)
        phases = [p["phase"] for p in done["points"]]
        assert phases.count("calibration") == 11 and phases.count("verification") == 17
        assert done["progress"] == 1.0
        assert client.services.cell.cell.world.part is None  # type: ignore[attr-defined]  (fixture removed)
        listed = (await client.get("/api/calibrations/wrist")).json()
        assert [c["id"] for c in listed] == [cal["id"]]
        loc = await client.post("/api/localizations", json={"shape": "bean"})
        assert loc.status_code == 201 and loc.json()["calibration_id"] == cal["id"]
        await client.post(f"/api/localizations/{loc.json()['id']}/stop")


@pytest.mark.asyncio
async def test_bad_wrist_calibration_requests_are_refused_and_nothing_moves(api_client: ApiClientFactory,
                                                                            loc_settings: Settings,
                                                                            calibration_json: dict[str, Any],
                                                                            robot_at_rest: RobotAtRest) -> None:
    async with api_client(loc_settings) as client:
        before = await robot_at_rest(client)
        pose0 = (before.x_mm, before.y_mm, before.yaw_deg)
        broken = {**calibration_json, "ratios": [0.1, 0.2]}
        cases = [
            ({"positions_mm": [-60, -30, 0, 30, 60]}, "±50 mm"),
            ({"verify_positions_mm": [0, 55]}, "±5 cm"),
            ({"positions_mm": [0, 10, 5, 20]}, "must increase"),
            ({"outputs_per_point": 1}, "outputs_per_point"),
            ({"contact_mm": [400, 20], "yaw_deg": 0}, "own fixture"),
            ({"calibration": broken}, "invalid wrist calibration"),
            ({"calibration": calibration_json, "outputs_per_point": 30}, "no measuring options"),
        ]
        for body, words in cases:
            r = await client.post("/api/calibrations/wrist", json=body)
            assert r.status_code == 422, (body, r.text)
            assert words in str(r.json()["detail"]), (body, r.json())
        r = await client.post("/api/calibrations/wrist", json={"bogus": 1})
        assert r.status_code == 422
        assert (await client.get("/api/calibrations/wrist")).json() == []
        assert (await client.get("/api/calibrations/wrist/5")).status_code == 404
        after = await robot_at_rest(client)
        assert (after.x_mm, after.y_mm, after.yaw_deg) == pose0


@pytest.mark.asyncio
async def test_an_uploaded_calibration_survives_a_restart(loc_settings: Settings,
                                                          api_client: ApiClientFactory,
                                                          upload_calibration: UploadCalibration,
                                                          calibration_json: dict[str, Any]) -> None:
    settings = loc_settings
    async with api_client(settings) as client:
        cal_id = await upload_calibration(client)
    async with api_client(settings) as client:
        cal = (await client.get(f"/api/calibrations/wrist/{cal_id}")).json()
        assert cal["state"] == "completed" and cal["source"] == "uploaded"
        assert cal["calibration"]["ratios"] == calibration_json["ratios"]
        assert cal["verification"]["summary"]["positions"] == 17
        # the bend calibrations are a different list: only the one measured at the first start
        assert [c["source"] for c in (await client.get("/api/calibrations")).json()] == ["measured"]


@pytest.mark.asyncio
async def test_stopping_a_wrist_calibration_halts_the_robot_and_removes_the_fixture(api_client: ApiClientFactory,
                                                                                    loc_settings: Settings,
                                                                                    wait_done: WaitDone,
                                                                                    robot_at_rest: RobotAtRest) -> None:
    async with api_client(loc_settings) as client:
        cal = (await client.post("/api/calibrations/wrist", json={})).json()
        r = await client.post(f"/api/calibrations/wrist/{cal['id']}/stop")
        assert r.status_code == 200
        done = await wait_done(client, f"/api/calibrations/wrist/{cal['id']}", timeout_s=10)
        assert done["state"] == "stopped" and done["verification"] is None
        assert (await robot_at_rest(client)).state.value == "IDLE"
        assert client.services.cell.cell.world.part is None  # type: ignore[attr-defined]
        assert (await client.post(f"/api/calibrations/wrist/{cal['id']}/stop")).status_code == 409
        r = await client.post("/api/localizations", json={"shape": "bean"})
        assert r.status_code == 409 and "not calibrated" in r.json()["detail"]


@pytest.mark.asyncio
async def test_a_status_read_as_the_end_is_stored_shows_the_stored_result(api_client: ApiClientFactory,
                                                                           loc_settings: Settings,
                                                                           wait_done: WaitDone) -> None:
    """A GET that lands after the end is stored but before the procedure lets go of the robot sees the
    stored record (its verification), not the live overlay of the points measured so far."""
    async with api_client(loc_settings) as client:
        manager = client.services.wrist_calibrations  # type: ignore[attr-defined]
        store_end = manager._store_end
        seen: list[dict[str, Any]] = []

        async def store_then_read(live: Any) -> None:
            await store_end(live)
            assert manager.active is live  # still the running one: the window a client can hit
            seen.append(await manager.status(live.id))

        manager._store_end = store_then_read
        r = await client.post("/api/calibrations/wrist", json={})
        assert r.status_code == 202, r.text
        done = await wait_done(client, f"/api/calibrations/wrist/{r.json()['id']}")
        assert done["state"] == "completed", done["reason"]
        assert len(seen) == 1
        assert seen[0]["state"] == "completed" and seen[0]["verification"] == done["verification"]
        assert seen[0]["verification"] is not None

