"""Jog and teach through the API on the simulated cell: a step moves the arm by the step (checked on the
simulator's true pose), the bounds (422 naming the field, nothing moves), the lease (409 both ways), a
stop, an ESTOPped controller, saved positions and a run started from one."""

from __future__ import annotations

import asyncio
import math
import socket
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.procedures.jog import JOG_FORCE_LIMIT_G, MAX_STEP_MM
from drivers.sim.config import RobotConfig
from drivers.sim.robot import RobotState
from fitting.library import get_builtin
from app.settings import Settings
from tests.system.conftest import FAST_RUN, ApiClientFactory, SettingsFactory, WaitForState

REPEATABILITY_MM = RobotConfig().repeatability_mm  # WHERE reports within this of the truth


def true_xy(client: httpx.AsyncClient) -> tuple[float, float]:
    x, y, _, _ = client.services.cell.sim.true_pose()  # type: ignore[attr-defined]
    return x, y


async def wait_for(predicate: Any, what: str, timeout_s: float = 20.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = await predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not seen within {timeout_s} s")
        await asyncio.sleep(0.02)


@pytest.mark.asyncio
async def test_a_step_moves_the_robot_by_the_step(api_client: ApiClientFactory, settings: Settings) -> None:
    async with api_client(settings) as client:
        robot = (await client.get("/api/robot")).json()
        assert robot["connected"] and robot["state"] == "IDLE" and robot["holder"] is None
        assert robot["jog"]["max_step_mm"] == MAX_STEP_MM
        x0, y0 = true_xy(client)
        assert math.hypot(robot["pose"]["x_mm"] - x0, robot["pose"]["y_mm"] - y0) <= REPEATABILITY_MM * math.sqrt(2)
        for dx, dy in ((5.0, 0.0), (0.0, -3.5), (-7.0, 12.0)):
            r = await client.post("/api/robot/jog", json={"dx_mm": dx, "dy_mm": dy, "speed_mm_s": 20})
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["outcome"] == "arrived" and body["reason"] == ""
            x1, y1 = true_xy(client)
            # the step is taken from where WHERE said the arm was: off the truth by the repeatability at most
            assert math.hypot(x1 - (x0 + dx), y1 - (y0 + dy)) <= REPEATABILITY_MM * math.sqrt(2) + 1e-6
            assert abs(body["moved_mm"] - math.hypot(dx, dy)) <= 3 * REPEATABILITY_MM
            assert client.services.cell.sim.true_pose()[3] == RobotState.IDLE.value  # type: ignore[attr-defined]
            x0, y0 = x1, y1
        after = (await client.get("/api/robot")).json()
        assert after["holder"] is None and math.hypot(after["pose"]["x_mm"] - x0, after["pose"]["y_mm"] - y0) <= 0.05


@pytest.mark.asyncio
async def test_a_target_jog_goes_there_and_refuses_what_it_cannot_reach(api_client: ApiClientFactory,
                                                                        settings: Settings) -> None:
    async with api_client(settings) as client:
        r = await client.post("/api/robot/jog", json={"x_mm": 330.0, "y_mm": -80.0, "speed_mm_s": 40})
        assert r.status_code == 200 and r.json()["outcome"] == "arrived", r.text
        x, y = true_xy(client)
        assert math.hypot(x - 330.0, y + 80.0) <= 1e-6  # a MOVE ends exactly at its target
        bad: list[tuple[dict[str, Any], str]] = [
            ({"dx_mm": 15.0, "dy_mm": 15.0}, f"at most {MAX_STEP_MM:g} mm"),
            ({"dx_mm": 0.0}, "the step is zero"),
            ({"dx_mm": 1.0, "x_mm": 300.0, "y_mm": 0.0}, "one of the two"),
            ({}, "one of the two"),
            ({"x_mm": 300.0}, "both x_mm and y_mm"),
            ({"dx_mm": 1.0, "speed_mm_s": 80.0}, "speed_mm_s"),
            ({"dx_mm": 1.0, "speed_mm_s": 0}, "speed_mm_s"),
            ({"x_mm": 700.0, "y_mm": 0.0}, "outside the robot's workspace"),
            ({"x_mm": 100.0, "y_mm": 0.0}, "outside the robot's workspace"),
            ({"x_mm": -330.0, "y_mm": 80.0}, "inner limit"),  # straight through the base
            ({"dx_mm": 1.0, "warp": 1}, "warp"),
        ]
        for body, detail in bad:
            r = await client.post("/api/robot/jog", json=body)
            assert r.status_code == 422, (body, r.text)
            assert detail in str(r.json()["detail"]), (body, r.json())
        assert true_xy(client) == (x, y)  # nothing moved
        # a step that would leave the workspace, refused from where the arm is
        await client.post("/api/robot/jog", json={"x_mm": 595.0, "y_mm": 0.0, "speed_mm_s": 50})
        r = await client.post("/api/robot/jog", json={"dx_mm": 10.0})
        assert r.status_code == 422 and "outside the robot's workspace" in r.json()["detail"]


@pytest.mark.asyncio
async def test_jogging_and_runs_exclude_each_other_and_a_jog_can_be_stopped(api_client: ApiClientFactory,
                                                                            settings: Settings) -> None:
    async with api_client(settings) as client:
        run = (await client.post("/api/runs", json=FAST_RUN)).json()
        r = await client.post("/api/robot/jog", json={"dx_mm": 2.0})
        assert r.status_code == 409 and f"run {run['id']}" in r.json()["detail"]
        seen = (await client.get("/api/robot")).json()
        assert seen["holder"] == "run" and seen["pose"] is None
        stopped = (await client.post(f"/api/runs/{run['id']}/stop")).json()
        assert stopped["state"] in ("stopped", "completed"), stopped["reason"]

        # a long jog (160 mm at 10 mm/s) holds the robot: a run is refused, then the jog is stopped
        await client.post("/api/robot/jog", json={"x_mm": 300.0, "y_mm": -110.0, "speed_mm_s": 50})
        jog = asyncio.create_task(client.post("/api/robot/jog", json={"x_mm": 460.0, "y_mm": -110.0}))

        async def jogging() -> dict[str, Any] | None:
            view = (await client.get("/api/robot")).json()
            return view if view["holder"] == "jog" and view["pose"] is not None else None

        view = await wait_for(jogging, "the jog holding the robot")
        assert view["state"] == "MOVING"
        busy = await client.post("/api/runs", json=FAST_RUN)
        assert busy.status_code == 409 and "jog" in busy.json()["detail"]
        again = await client.post("/api/robot/jog", json={"dx_mm": 1.0})
        assert again.status_code == 409
        assert (await client.post("/api/robot/jog/stop")).status_code == 202
        r = await jog
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["outcome"] == "stopped" and "jog/stop" in body["reason"]
        assert 0 < body["moved_mm"] < 160.0

        async def at_rest() -> bool:
            return bool(client.services.cell.sim.true_pose()[3] == RobotState.IDLE.value)  # type: ignore[attr-defined]

        await wait_for(at_rest, "the arm at rest")
        x, y = true_xy(client)
        assert math.hypot(x - body["pose"]["x_mm"], y - body["pose"]["y_mm"]) <= 0.05
        assert (await client.get("/api/robot")).json()["holder"] is None
        assert (await client.post("/api/robot/jog/stop")).status_code == 409  # none running


@pytest.mark.asyncio
async def test_an_estopped_controller_refuses_the_jog(api_client: ApiClientFactory, settings: Settings) -> None:
    async with api_client(settings) as client:
        robot = client.services.cell.robot  # type: ignore[attr-defined]
        before = true_xy(client)
        await robot.estop()
        r = await client.post("/api/robot/jog", json={"dx_mm": 3.0})
        assert r.status_code == 409 and "ESTOP" in r.json()["detail"]
        assert true_xy(client) == before and (await client.get("/api/robot")).json()["state"] == "ESTOP"
        # released as an operator does: on a loaded host the service may have reconnected meanwhile, found
        # the controller in ESTOP and latched it (adopted), and only POST /api/reset releases that
        assert (await client.post("/api/reset")).status_code == 200
        r = await client.post("/api/robot/jog", json={"dx_mm": 3.0})
        assert r.status_code == 200 and r.json()["outcome"] == "arrived"


@pytest.mark.asyncio
async def test_positions_are_saved_listed_and_deleted(api_client: ApiClientFactory, settings: Settings) -> None:
    async with api_client(settings) as client:
        x, y = true_xy(client)
        r = await client.post("/api/positions", json={"name": "near fixture"})
        assert r.status_code == 201, r.text
        saved = r.json()
        assert saved["name"] == "near fixture"
        assert math.hypot(saved["x_mm"] - x, saved["y_mm"] - y) <= REPEATABILITY_MM * math.sqrt(2)
        r = await client.post("/api/positions", json={"name": "corner", "x_mm": 320.0, "y_mm": 40.0})
        assert r.status_code == 201 and r.json()["yaw_deg"] is None
        assert [p["name"] for p in (await client.get("/api/positions")).json()] == ["corner", "near fixture"]
        assert (await client.get("/api/positions/near fixture")).json() == saved

        dup = await client.post("/api/positions", json={"name": "corner", "x_mm": 330.0, "y_mm": 40.0})
        assert dup.status_code == 409 and "replace" in dup.json()["detail"]
        r = await client.post("/api/positions", json={"name": "corner", "x_mm": 330.0, "y_mm": 40.0, "replace": True})
        assert r.status_code == 201 and r.json()["x_mm"] == 330.0
        for body, detail in (
            ({"name": "far", "x_mm": 900.0, "y_mm": 0.0}, "outside the robot's workspace"),
            ({"name": "half", "x_mm": 300.0}, "both x_mm and y_mm"),
            ({"name": "a/b"}, "without '/'"),
            ({"name": "   "}, "not blank"),
            ({"name": "x" * 65}, "name"),
        ):
            r = await client.post("/api/positions", json=body)
            assert r.status_code == 422 and detail in str(r.json()["detail"]), (body, r.text)

        assert (await client.delete("/api/positions/corner")).status_code == 204
        gone = await client.delete("/api/positions/corner")
        assert gone.status_code == 404 and "no saved position named 'corner'" in gone.json()["detail"]
        assert (await client.get("/api/positions/corner")).status_code == 404
        assert [p["name"] for p in (await client.get("/api/positions")).json()] == ["near fixture"]

    async with api_client(settings) as client:  # kept in the database across restarts
        assert [p["name"] for p in (await client.get("/api/positions")).json()] == ["near fixture"]


@pytest.mark.asyncio
async def test_a_run_starts_from_a_saved_position(api_client: ApiClientFactory, settings: Settings,
                                                  wait_for_state: WaitForState) -> None:
    async with api_client(settings) as client:
        # the circle: centre (380, 0), radius 45; 25 mm below it, approaching up (+y)
        await client.post("/api/positions", json={"name": "below circle", "x_mm": 380.0, "y_mm": -70.0})
        r = await client.post("/api/runs", json={**FAST_RUN, "start_position": "below circle", "max_length_mm": 15.0})
        assert r.status_code == 201, r.text
        run = r.json()
        assert run["shape"] == "circle" and run["params"]["start_mm"] == [380.0, -70.0]
        final = await wait_for_state(client, run["id"])
        assert final["state"] == "completed", final["reason"]
        first = (await client.get(f"/api/runs/{run['id']}/points")).json()[0]
        assert math.hypot(first["x_mm"] - 380.0, first["y_mm"] + 45.0) < 3.0  # it met the part below its centre

        # without a shape (the part placed in the simulator is the truth): from the position, along +y
        await client.post("/api/robot/jog", json={"x_mm": 380.0, "y_mm": -80.0, "speed_mm_s": 50})
        r = await client.post("/api/runs", json={"speed_mm_s": 10.0, "start_position": "below circle",
                                                 "approach_deg": 90, "max_length_mm": 15.0})
        assert r.status_code == 201, r.text
        shapeless = r.json()
        assert shapeless["shape"] is None and shapeless["params"]["approach_deg"] == 90
        final = await wait_for_state(client, shapeless["id"])
        assert final["state"] == "completed", final["reason"]
        assert final["figures"]["errors"]["max_error_mm"] < 0.5  # scored against the simulator's part

        for body, code, detail in (
            ({**FAST_RUN, "start_position": "nowhere"}, 404, "no saved position named 'nowhere'"),
            ({**FAST_RUN, "start_position": "below circle", "start_mm": [380, -70]}, 422, "not both"),
        ):
            r = await client.post("/api/runs", json=body)
            assert r.status_code == code and detail in str(r.json()["detail"]), r.text


@pytest.mark.asyncio
async def test_a_jog_into_the_part_stops_where_the_stick_touches_it(api_client: ApiClientFactory,
                                                                    make_settings: SettingsFactory) -> None:
    # in real time: the touch is seen between two polls, and a scaled clock would scale that distance too
    async with api_client(make_settings(time_scale=1.0)) as client:
        client.services.cell.sim.set_part(get_builtin("circle"))  # type: ignore[attr-defined]
        await client.post("/api/robot/jog", json={"x_mm": 380.0, "y_mm": -60.0, "speed_mm_s": 50})
        r = await client.post("/api/robot/jog", json={"dy_mm": 15.0, "speed_mm_s": 5})  # would end 3.5 mm inside
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["outcome"] == "touched" and body["force_g"] >= JOG_FORCE_LIMIT_G, body
        x, y = true_xy(client)
        tip = client.services.cell.sim_config().joystick.tip_radius_mm  # type: ignore[attr-defined]
        assert abs(math.hypot(x - 380.0, y) - (45.0 + tip)) < 1.0  # stopped at the part, not 3.5 mm into it
        assert client.services.cell.sim.true_pose()[3] == RobotState.IDLE.value  # type: ignore[attr-defined]
        away = await client.post("/api/robot/jog", json={"dy_mm": -5.0})  # and it can be jogged away
        assert away.status_code == 200 and away.json()["outcome"] == "arrived"


@pytest.mark.asyncio
async def test_without_a_robot_jogs_get_503_and_given_positions_still_save(tmp_path: Path,
                                                                           make_settings: SettingsFactory,
                                                                           api_client: ApiClientFactory) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        closed_port = s.getsockname()[1]
    settings = make_settings(hardware="real", serial_url=str(tmp_path / "no-such-tty"),
                             adept_port=closed_port, device_timeout_s=0.2, reconnect_interval_s=60)
    async with api_client(settings) as client:
        robot = (await client.get("/api/robot")).json()
        assert robot["connected"] is False and robot["pose"] is None and "not connected" in robot["detail"]
        r = await client.post("/api/robot/jog", json={"dx_mm": 1.0})
        assert r.status_code == 503 and "robot is not connected" in r.json()["detail"]
        r = await client.post("/api/positions", json={"name": "here"})
        assert r.status_code == 503
        r = await client.post("/api/positions", json={"name": "taught", "x_mm": 350.0, "y_mm": 20.0, "yaw_deg": 5})
        assert r.status_code == 201 and r.json()["yaw_deg"] == 5.0
        assert (await client.get("/api/robot")).json()["holder"] is None  # nothing left holding the robot


@pytest.mark.asyncio
async def test_the_emergency_stop_ends_a_jog_and_refuses_the_next_until_reset(api_client: ApiClientFactory,
                                                                              settings: Settings) -> None:
    async with api_client(settings) as client:
        await client.post("/api/robot/jog", json={"x_mm": 300.0, "y_mm": -110.0, "speed_mm_s": 50})
        jog = asyncio.create_task(client.post("/api/robot/jog", json={"x_mm": 460.0, "y_mm": -110.0}))

        async def jogging() -> bool:
            view = (await client.get("/api/robot")).json()
            return bool(view["holder"] == "jog" and view["pose"] is not None)

        await wait_for(jogging, "the jog holding the robot")
        assert (await client.post("/api/estop", json={})).status_code == 200
        r = await jog
        assert r.status_code in (200, 409), r.text  # stopped by the latch, or the controller's ESTOP seen first
        assert ("emergency stop" in r.json()["reason"]) if r.status_code == 200 else ("ESTOP" in r.json()["detail"])

        async def at_rest() -> bool:
            return bool(client.services.cell.sim.true_pose()[3] != RobotState.MOVING.value)  # type: ignore[attr-defined]

        await wait_for(at_rest, "the arm at rest")
        x, y = true_xy(client)
        refused = await client.post("/api/robot/jog", json={"dx_mm": 1.0})
        assert refused.status_code == 409 and "emergency stop is engaged" in refused.json()["detail"]
        assert true_xy(client) == (x, y)
        assert (await client.post("/api/reset", json={})).status_code == 200
        r = await client.post("/api/robot/jog", json={"dx_mm": 1.0})
        assert r.status_code == 200 and r.json()["outcome"] == "arrived", r.text
