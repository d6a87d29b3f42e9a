"""POST/GET /api/localizations and the matching alone: a known part found by rolling the jaw through the
real drivers on the simulated cell, its live stream, stop, faults, and every bad input refused before
anything moves."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.asyncio.client import connect

from fitting.library import get_builtin
from fitting.segments import curve_boundary, total_curvature_between
from app.settings import Settings
from tests.system.conftest import (
    LOC_TIME_SCALE, ApiClientFactory, LiveServerFactory, RobotAtRest, SettingsFactory, StoredRun,
    UploadCalibration, WaitDone, WaitRolls,
)


# -- the matching alone ---------------------------------------------------------------------------------
@pytest.mark.asyncio
async def test_segments_finds_the_stretch_it_was_given_and_every_other_match(api_client: ApiClientFactory,
                                                                             settings: Settings) -> None:
    part = get_builtin("bean")
    a, length = 40.013, 35.0  # off the 0.05 mm grid, so no grid point is an exact root
    theta = float(total_curvature_between(part.curve, a, length))
    async with api_client(settings) as client:
        r = await client.post("/api/shapes/bean/segments", json={"length_mm": length, "total_curvature_rad": theta})
        assert r.status_code == 200, r.text
        body = r.json()
    assert body["shape"] == "bean" and body["perimeter_mm"] == pytest.approx(part.perimeter_mm)
    starts = [s["start_s_mm"] for s in body["segments"]]
    assert min(abs(s - a) for s in starts) < 0.05
    hit = min(body["segments"], key=lambda s: abs(s["start_s_mm"] - a))
    assert np.allclose(hit["start_mm"], part.curve.point(a), atol=0.05)
    assert np.allclose(hit["end_mm"], part.curve.point(a + length), atol=0.05)
    assert hit["end_s_mm"] - hit["start_s_mm"] == pytest.approx(length)
    # every answer really turns by θ over L (none is spurious), and the count matches a brute-force scan
    b = curve_boundary(part.curve)
    for s in body["segments"]:
        assert abs(float(total_curvature_between(b, s["start_s_mm"], length)) - theta) < 1e-3
    grid = np.arange(0.0, part.perimeter_mm, 0.05)
    g = np.asarray(total_curvature_between(b, grid, length)) - theta
    sign_changes = int(np.sum(np.sign(g) != np.sign(np.roll(g, -1))))
    assert len(body["segments"]) == sign_changes


@pytest.mark.asyncio
async def test_segments_refuses_bad_lengths_and_unknown_shapes(api_client: ApiClientFactory,
                                                               settings: Settings) -> None:
    async with api_client(settings) as client:
        perimeter = (await client.get("/api/shapes/cam")).json()["perimeter_mm"]
        for length, words in ((0.0, "> 0"), (-5.0, "> 0"), (perimeter + 1.0, "perimeter"), (perimeter, "perimeter")):
            r = await client.post("/api/shapes/cam/segments", json={"length_mm": length, "total_curvature_rad": 0.5})
            assert r.status_code == 422, (length, r.text)
            assert words in r.json()["detail"]
        r = await client.post("/api/shapes/no-such-part/segments", json={"length_mm": 10, "total_curvature_rad": 0.1})
        assert r.status_code == 404 and "unknown shape" in r.json()["detail"]
        r = await client.post("/api/shapes/cam/segments", json={"length_mm": 10})
        assert r.status_code == 422


# -- bad input: a clear error, and nothing moves ------------------------------------------------------------
@pytest.mark.asyncio
async def test_bad_localization_requests_are_refused_and_nothing_moves(api_client: ApiClientFactory,
                                                                       loc_settings: Settings,
                                                                       robot_at_rest: RobotAtRest,
                                                                       upload_calibration: UploadCalibration) -> None:
    async with api_client(loc_settings) as client:
        before = await robot_at_rest(client)
        pose0 = (before.x_mm, before.y_mm, before.yaw_deg)
        r = await client.post("/api/localizations", json={"shape": "bean"})
        assert r.status_code == 409 and "not calibrated" in r.json()["detail"]
        await upload_calibration(client)
        cases = [
            ({"shape": "no-such-part"}, 404, "unknown shape"),
            ({"run_id": 999}, 404, "no run 999"),
            ({}, 422, "exactly one of shape"),
            ({"shape": "bean", "run_id": 1}, 422, "exactly one of shape"),
            ({"shape": "bean", "start_contact_mm": 60.0}, 422, "±50 mm"),
            ({"shape": "bean", "start_contact_mm": -51.0}, 422, "±5 cm"),
            ({"shape": "bean", "method": "magic"}, 422, "method"),
            ({"shape": "bean", "uncertainty_mm": 0}, 422, "uncertainty_mm"),
            ({"shape": "bean", "calibration_id": 77}, 409, "calibration 77"),
            ({"shape": "bean", "placement": {"rotation_deg": 0, "shift_mm": [80, 0]}}, 422, "50 mm"),
        ]
        for body, code, words in cases:
            r = await client.post("/api/localizations", json=body)
            assert r.status_code == code, (body, r.text)
            assert words in json.dumps(r.json()["detail"], ensure_ascii=False), (body, r.json())
        assert (await client.get("/api/localizations")).json() == []
        after = await robot_at_rest(client)
        assert (after.x_mm, after.y_mm, after.yaw_deg) == pose0
        assert client.services.lease.holder is None  # type: ignore[attr-defined]


@pytest.mark.asyncio
async def test_localizing_the_contour_of_an_unfinished_run_is_refused(api_client: ApiClientFactory,
                                                                      loc_settings: Settings,
                                                                      upload_calibration: UploadCalibration) -> None:
    async with api_client(loc_settings) as client:
        await upload_calibration(client)
        storage = client.services.storage  # type: ignore[attr-defined]
        run_id = await storage.create_run(shape="bean", part={}, params={}, simulated=True, calibration_id=None)
        await storage.finish_run(run_id, state="failed", reason="lost contact", figures=None)
        r = await client.post("/api/localizations", json={"run_id": run_id})
        assert r.status_code == 404 and "only a completed run" in r.json()["detail"]


# -- a localization end to end ------------------------------------------------------------------------------
async def _stream(host: str, loc_id: int) -> list[dict[str, Any]]:
    out = []
    async with connect(f"ws://{host}/api/localizations/{loc_id}/stream", max_size=None) as ws:
        async for raw in ws:
            out.append(json.loads(raw))
            if out[-1]["type"] == "end":
                break
    return out


@pytest.mark.asyncio
async def test_a_localization_finds_the_part_streams_its_rolls_and_is_stored(loc_settings: Settings,
                                                                             live_server: LiveServerFactory,
                                                                             upload_calibration: UploadCalibration,
                                                                             wait_rolls: WaitRolls,
                                                                             wait_done: WaitDone) -> None:
    settings = loc_settings
    async with live_server(settings) as host:
        import httpx

        async with httpx.AsyncClient(base_url=f"http://{host}", timeout=30) as client:
            client.services = host.services  # type: ignore[attr-defined]
            cal_id = await upload_calibration(client)
            r = await client.post("/api/localizations", json={"shape": "bean", "placement_seed": 3,
                                                                "approach_yaw_deg": 30.0})
            assert r.status_code == 201, r.text
            started = r.json()
            assert started["state"] == "running" and started["calibration_id"] == cal_id
            early = asyncio.create_task(_stream(host, started["id"]))
            busy = await client.post("/api/runs", json={"shape": "bean", "speed_mm_s": 10})
            assert busy.status_code == 409 and "localization" in busy.json()["detail"]
            again = await client.post("/api/localizations", json={"shape": "bean"})
            assert again.status_code == 409
            await wait_rolls(client, started["id"], 1)
            late = asyncio.create_task(_stream(host, started["id"]))
            final = await wait_done(client, f"/api/localizations/{started['id']}")
            early_msgs, late_msgs = await asyncio.wait_for(asyncio.gather(early, late), 30)
            listed = (await client.get("/api/localizations")).json()
    assert final["state"] == "completed", final["reason"]
    assert final["truth"]["success"] and final["truth"]["error_mm"] < 2.0
    assert final["truth"]["pose_angle_error_deg"] < 2.0 and final["truth"]["pose_shift_error_mm"] < 2.0
    est = final["estimate"]
    assert est["chosen"] is not None and est["confidence"] >= 0.99
    assert final["pose"] == est["candidates"][est["chosen"]]["pose"]
    assert len(final["rolls"]) >= 2 and final["counters"]["rolls"] == len(final["rolls"])
    # the procedure's time is robot time: the cell runs LOC_TIME_SCALE times faster than the wall clock
    assert final["figures"]["duration_s"] > 0.6 * LOC_TIME_SCALE * final["figures"]["wall_s"] > final["figures"]["wall_s"]
    assert all(r["length_mm"] > 0 and math.isfinite(r["theta_rad"]) for r in final["rolls"])
    assert final["part"]["perimeter_mm"] == pytest.approx(get_builtin("bean").perimeter_mm, rel=1e-6)
    assert len(final["part"]["outline_mm"]) > 200
    assert [x["id"] for x in listed] == [final["id"]] and listed[0]["part"] is None
    for msgs in (early_msgs, late_msgs):
        assert msgs[0]["type"] == "snapshot" and msgs[-1]["type"] == "end"
        assert msgs[-1]["localization"]["state"] == "completed"
        events = msgs[0]["events"] + msgs[1:-1]
        rolls = [m for m in events if m["type"] == "roll"]
        assert [m["index"] for m in rolls] == [r["index"] for r in final["rolls"]]
        beliefs = [m for m in events if m["type"] == "belief"]
        assert len(beliefs) == len(final["rolls"]) and beliefs[-1]["next_roll"] is None
        steps = [m for m in events if m["type"] == "roll_step"]
        assert len(steps) == final["counters"]["roll_steps"] > 0
        fractions = [m["fraction"] for m in events if m["type"] == "progress"]
        assert fractions == sorted(fractions)
    # the late client joined after the first roll: its snapshot already held that roll
    assert any(m["type"] == "roll" for m in late_msgs[0]["events"])


@pytest.mark.asyncio
async def test_a_traced_runs_contour_is_a_known_part(tmp_path: Path, stored_run: StoredRun,
                                                     api_client: ApiClientFactory, loc_settings: Settings,
                                                     upload_calibration: UploadCalibration,
                                                     wait_done: WaitDone) -> None:
    part = get_builtin("wooden-b")
    _, outline = part.curve.sample(0.5)
    rng = np.random.default_rng(5)
    traced = outline + rng.normal(0.0, 0.03, outline.shape)  # a trace within the tracker's 0.1 mm
    run_id = await stored_run(tmp_path / "touchtrace.sqlite3", "wooden-b", traced)
    async with api_client(loc_settings) as client:
        await upload_calibration(client)
        r = await client.post("/api/localizations", json={"run_id": run_id, "placement_seed": 11})
        assert r.status_code == 201, r.text
        assert r.json()["part_source"] == "run" and r.json()["run_id"] == run_id
        final = await wait_done(client, f"/api/localizations/{r.json()['id']}")
    assert final["state"] == "completed", final["reason"]
    assert final["truth"]["success"], final["truth"]


# -- stop, faults, shutdown ------------------------------------------------------------------------------------
@pytest.mark.asyncio
async def test_stop_halts_the_robot_and_keeps_the_rolls(api_client: ApiClientFactory,
                                                        loc_settings: Settings, upload_calibration: UploadCalibration,
                                                        wait_rolls: WaitRolls, wait_done: WaitDone,
                                                        robot_at_rest: RobotAtRest) -> None:
    async with api_client(loc_settings) as client:
        await upload_calibration(client)
        loc = (await client.post("/api/localizations", json={"shape": "cam", "placement_seed": 1})).json()
        await wait_rolls(client, loc["id"], 1)
        r = await client.post(f"/api/localizations/{loc['id']}/stop")
        assert r.status_code == 200
        final = await wait_done(client, f"/api/localizations/{loc['id']}")
        assert final["state"] == "stopped" and final["reason"] == "stopped on request"
        assert len(final["rolls"]) >= 1 and final["estimate"] is not None
        robot = await robot_at_rest(client)
        assert robot.state.value == "IDLE"
        assert (await client.post(f"/api/localizations/{loc['id']}/stop")).status_code == 409
        assert (await client.post("/api/localizations/999/stop")).status_code == 404
        # the robot is free again
        assert (await client.post("/api/localizations", json={"shape": "cam"})).status_code == 201


@pytest.mark.asyncio
async def test_a_silent_wrist_daq_fails_the_localization_and_stops_the_robot(api_client: ApiClientFactory,
                                                                             make_loc_settings: SettingsFactory,
                                                                             upload_calibration: UploadCalibration,
                                                                             wait_rolls: WaitRolls, wait_done: WaitDone,
                                                                             robot_at_rest: RobotAtRest) -> None:
    async with api_client(make_loc_settings(device_timeout_s=5.0)) as client:  # a busy host answers in 5 s
        await upload_calibration(client)
        loc = (await client.post("/api/localizations", json={"shape": "cam", "placement_seed": 2})).json()
        live = await wait_rolls(client, loc["id"], 1)
        assert live["state"] == "running", live["reason"]
        client.services.cell.daq.pause()  # type: ignore[attr-defined]
        final = await wait_done(client, f"/api/localizations/{loc['id']}", timeout_s=30)
        assert final["state"] in ("stopped", "failed")
        assert "device failure" in final["reason"] and "DeviceTimeout" in final["reason"]
        assert len(final["rolls"]) >= 1
        assert (await robot_at_rest(client)).state.value == "IDLE"
        assert client.services.lease.holder is None  # type: ignore[attr-defined]


@pytest.mark.asyncio
async def test_shutdown_during_a_localization_marks_it_interrupted(loc_settings: Settings,
                                                                   api_client: ApiClientFactory,
                                                                   upload_calibration: UploadCalibration,
                                                                   wait_rolls: WaitRolls) -> None:
    settings = loc_settings
    async with api_client(settings) as client:
        await upload_calibration(client)
        loc = (await client.post("/api/localizations", json={"shape": "cam", "placement_seed": 4})).json()
        await wait_rolls(client, loc["id"], 1)
    async with api_client(settings) as client:
        final = (await client.get(f"/api/localizations/{loc['id']}")).json()
    assert final["state"] == "interrupted" and "shut down" in final["reason"]
    assert len(final["rolls"]) >= 1


@pytest.mark.asyncio
async def test_the_seed_method_runs_through_the_service_with_its_two_rolls(api_client: ApiClientFactory,
                                                                           loc_settings: Settings,
                                                                           upload_calibration: UploadCalibration,
                                                                           wait_done: WaitDone) -> None:
    async with api_client(loc_settings) as client:
        await upload_calibration(client)
        r = await client.post("/api/localizations", json={"shape": "wooden-b", "method": "seed", "placement_seed": 3})
        assert r.status_code == 201, r.text
        final = await wait_done(client, f"/api/localizations/{r.json()['id']}")
    assert final["state"] == "completed", final["reason"]
    assert final["method"] == "seed" and final["estimate"]["method"] == "seed"
    assert len(final["rolls"]) == 2
    assert sum(abs(roll["theta_rad"]) for roll in final["rolls"]) == pytest.approx(math.radians(90.0), abs=0.01)
    # when the rolls measured no (L1, theta1) that wooden-b has, say what they measured
    assert final["estimate"]["candidates"], (final["estimate"]["message"], final["estimate"]["rolls"])
    assert final["truth"] is not None
