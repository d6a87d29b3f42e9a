"""Runs of unknown parts. On a real cell (here `touchtrace sim --shape circle` as its own process, the
service with hardware=real pointed at it, as at a lab) a run needs no shape: a start and an approach
direction. The server has no truth, so the test compares the contour with the simulator's part itself.
Also: the 422s, a shapeless run in simulation (the placed part is its truth), and an older database."""

from __future__ import annotations

import asyncio
import os
import sqlite3
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from app.store.storage import Storage
from drivers.sim.config import JoystickConfig
from drivers.sim.joystick import JoystickPhysics
from fitting.library import get_builtin
from tests.system.cell.test_sim_cli import start_sim
from tracking.metrics import contour_errors
from app.settings import Settings
from tests.system.conftest import ApiClientFactory, SettingsFactory, WaitForPoints, WaitForState

CIRCLE = get_builtin("circle")  # centre (380, 0), radius 45
BELOW = [380.0, -70.0]  # 25 mm below the circle: approach up, +y
TOLERANCE_MM = 0.1


def bend_table() -> dict[str, list[float]]:
    """The simulated stick's δ(‖f‖), as a lab uploads a bend calibration measured on the bench: without
    it every point lies a bend (about 0.2 mm at the band's force) inside the part."""
    physics = JoystickPhysics(JoystickConfig(), np.random.default_rng(0))
    forces = [float(f) for f in range(20, 171, 10)]
    return {"force_g": forces, "delta_mm": [physics.bend_of_force(f) for f in forces]}


@pytest.fixture
def real_cell(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """`touchtrace sim --shape circle` as a separate process; the settings of a service pointed at it."""
    proc, device, (host, port) = start_sim("--shape", "circle", "--seed", "5")
    try:
        yield {"hardware": "real", "serial_url": device, "adept_host": host, "adept_port": port}
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate(timeout=10)


async def calibrate(client: httpx.AsyncClient) -> None:
    """A real cell refuses runs without a bend calibration (409): upload the simulated stick's."""
    cal = await client.post("/api/calibrations", json={"table": bend_table()})
    assert cal.status_code == 201, cal.text


async def wait_for_fit(client: httpx.AsyncClient, fit_id: int, timeout_s: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        fit: dict[str, Any] = (await client.get(f"/api/fits/{fit_id}")).json()
        if fit["state"] in ("done", "failed"):
            return fit
        if time.monotonic() > deadline:
            raise TimeoutError(f"fit {fit_id} still {fit['state']} after {timeout_s} s")
        await asyncio.sleep(0.1)


@pytest.mark.asyncio
async def test_a_run_of_an_unknown_part_on_a_real_cell_traces_it(real_cell: dict[str, Any],
                                                                 api_client: ApiClientFactory,
                                                                 make_settings: SettingsFactory,
                                                                 wait_for_state: WaitForState) -> None:
    async with api_client(make_settings(**real_cell)) as client:
        assert client.services.cell.sim is None  # type: ignore[attr-defined]
        await calibrate(client)
        r = await client.post("/api/runs", json={"speed_mm_s": 20, "start_mm": BELOW, "approach_deg": 90})
        assert r.status_code == 201, r.text
        run = r.json()
        assert run["shape"] is None and run["simulated"] is False and run["calibrated"] is True
        assert run["params"]["start_mm"] == BELOW and run["params"]["approach_deg"] == 90
        final = await wait_for_state(client, run["id"], timeout_s=120)
        assert final["state"] == "completed", final["reason"]
        assert final["figures"]["errors"] is None  # no truth on a real cell: null, not 0

        points = (await client.get(f"/api/runs/{run['id']}/points")).json()
        xy = np.array([[p["x_mm"], p["y_mm"]] for p in points])
        errors = contour_errors(xy, CIRCLE.curve)  # the test knows the part the simulator holds
        assert errors["max_error_mm"] <= TOLERANCE_MM, {k: errors[k] for k in ("max_error_mm", "p99_error_mm", "worst_xy_mm")}
        assert errors["coverage_gap_mm"] < 5.0, errors  # all the way round
        csv = await client.get(f"/api/runs/{run['id']}/points", params={"format": "csv"})
        assert csv.status_code == 200 and len(csv.text.splitlines()) == len(points) + 1

        r = await client.post(f"/api/runs/{run['id']}/fits", json={"method": "rr3l", "degree": 4})
        assert r.status_code == 202, r.text
        fit = await wait_for_fit(client, r.json()["id"])
        assert fit["state"] == "done", fit["error"]
        assert fit["zero_set_mm"], fit  # a zero set, fitted without any truth


def freeze_this_process(seconds: float) -> None:
    """SIGSTOP this whole process (the service, every thread) for `seconds`, from a child that wakes it."""
    pid = os.getpid()
    waker = subprocess.Popen(["sh", "-c", f"kill -STOP {pid}; sleep {seconds}; kill -CONT {pid}"])
    assert waker.wait(timeout=seconds + 30) == 0


@pytest.mark.asyncio
async def test_a_service_stalled_longer_than_a_second_keeps_its_frame_times(
        real_cell: dict[str, Any], api_client: ApiClientFactory, make_settings: SettingsFactory,
        wait_for_state: WaitForState, wait_for_points: WaitForPoints) -> None:
    # The simulator (its own process) goes on sending frames while the service is stopped; they wait in
    # the pty and arrive at once. A stall over the sensor line's silence limit (1 s) once made the frame
    # clock start afresh, so the backlog and the next 2 s of frames were paired with positions up to
    # 0.6 s old: points 3 mm off. And every device wait whose deadline the stall spanned failed "no reply
    # within 1 s" although the reply was waiting unread (drivers/deadlines.py): the lab's 1 s timeout here.
    # The controller's lease stops the arm; the run carries on.
    async with api_client(make_settings(**real_cell, device_timeout_s=1.0)) as client:
        await calibrate(client)
        r = await client.post("/api/runs", json={"speed_mm_s": 20, "start_mm": BELOW, "approach_deg": 90})
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        status = await wait_for_points(client, run_id, 300, timeout_s=60)  # tracking, in contact
        assert status["state"] == "running", status["reason"]
        freeze_this_process(1.5)
        final = await wait_for_state(client, run_id, timeout_s=120)
        assert final["state"] == "completed", final["reason"]
        xy = np.array([[p["x_mm"], p["y_mm"]] for p in (await client.get(f"/api/runs/{run_id}/points")).json()])
        errors = contour_errors(xy, CIRCLE.curve)
        assert errors["max_error_mm"] <= TOLERANCE_MM, {k: errors[k] for k in ("max_error_mm", "p99_error_mm", "worst_xy_mm")}
        assert errors["coverage_gap_mm"] < 5.0, errors


@pytest.mark.asyncio
async def test_consecutive_shapeless_runs_need_no_jogging(real_cell: dict[str, Any],
                                                          api_client: ApiClientFactory, make_settings: SettingsFactory,
                                                          wait_for_state: WaitForState,
                                                          wait_for_points: WaitForPoints) -> None:
    async with api_client(make_settings(**real_cell)) as client:
        await calibrate(client)
        r = await client.post("/api/runs", json={"speed_mm_s": 20, "start_mm": BELOW, "approach_deg": 90,
                                                 "max_length_mm": 20})
        first = await wait_for_state(client, r.json()["id"], timeout_s=60)
        assert first["state"] == "completed", first["reason"]  # it ended touching the part
        # the next run right away, no jogging in between: the exact body of the issue
        r = await client.post("/api/runs", json={"speed_mm_s": 10, "start_mm": BELOW, "approach_deg": 90})
        assert r.status_code == 201, r.text
        second = r.json()
        status = await wait_for_points(client, second["id"], 50, timeout_s=60)
        assert status["state"] == "running", f"the second run ended {status['state']}: {status['reason']}"
        stopped = (await client.post(f"/api/runs/{second['id']}/stop")).json()
        assert stopped["state"] == "stopped" and stopped["counters"]["points"] >= 50


@pytest.mark.asyncio
async def test_a_shapeless_run_starts_where_the_stick_is(real_cell: dict[str, Any],
                                                         api_client: ApiClientFactory, make_settings: SettingsFactory,
                                                         wait_for_state: WaitForState) -> None:
    async with api_client(make_settings(**real_cell)) as client:
        await calibrate(client)
        jog = await client.post("/api/robot/jog", json={"x_mm": 380.0, "y_mm": -60.0, "speed_mm_s": 50})
        assert jog.status_code == 200 and jog.json()["outcome"] == "arrived", jog.text
        r = await client.post("/api/runs", json={"speed_mm_s": 20, "approach_deg": 90, "max_length_mm": 20})
        assert r.status_code == 201, r.text
        assert r.json()["params"]["start_mm"] is None
        final = await wait_for_state(client, r.json()["id"], timeout_s=60)
        assert final["state"] == "completed", final["reason"]
        first = (await client.get(f"/api/runs/{final['id']}/points")).json()[0]
        assert abs(first["x_mm"] - 380.0) < 3.0 and abs(first["y_mm"] + 45.0) < 0.5  # met the part above the stick


@pytest.mark.asyncio
async def test_shapeless_requests_are_checked_before_anything_moves(real_cell: dict[str, Any],
                                                                    api_client: ApiClientFactory,
                                                                    make_settings: SettingsFactory) -> None:
    async with api_client(make_settings(**real_cell)) as client:
        for body, detail in (
            ({"speed_mm_s": 10, "start_mm": BELOW}, "approach_deg is required without a shape"),
            ({"speed_mm_s": 10, "start_mm": [700, 0], "approach_deg": 90}, "start_mm: Value error, (700, 0) mm lies outside the robot's workspace"),
            ({"speed_mm_s": 10, "start_mm": [0, 50], "approach_deg": 90}, "start_mm"),
            ({"speed_mm_s": 10, "start_mm": [380, "x"], "approach_deg": 90}, "start_mm"),
            ({"speed_mm_s": 10, "approach_deg": "up"}, "approach_deg"),
        ):
            r = await client.post("/api/runs", json=body)
            assert r.status_code == 422, (body, r.text)
            assert detail in str(r.json()["detail"]), (body, r.json())
        assert (await client.get("/api/runs")).json() == []


@pytest.mark.asyncio
async def test_in_simulation_a_shapeless_run_traces_the_placed_part(api_client: ApiClientFactory,
                                                                    settings: Settings,
                                                                    wait_for_state: WaitForState) -> None:
    async with api_client(settings) as client:
        r = await client.post("/api/runs", json={"speed_mm_s": 10, "start_mm": BELOW, "approach_deg": 90})
        assert r.status_code == 422 and "no part is placed" in r.json()["detail"]
        client.services.cell.sim.set_part(get_builtin("ellipse"))  # type: ignore[attr-defined]
        r = await client.post("/api/runs", json={"speed_mm_s": 10, "start_mm": [380, -70], "approach_deg": 90,
                                                 "max_length_mm": 30})
        assert r.status_code == 201, r.text
        final = await wait_for_state(client, r.json()["id"])
        assert final["state"] == "completed" and final["shape"] is None, final["reason"]
        assert final["figures"]["errors"]["max_error_mm"] < 0.5  # against the placed part, the truth
        record = await client.services.storage.get_run(final["id"])  # type: ignore[attr-defined]
        assert record["part"]["name"] == "ellipse"  # kept for fits and localizations as the truth


@pytest.mark.asyncio
async def test_an_older_database_gets_positions_and_shapeless_runs(tmp_path: Path) -> None:
    db = tmp_path / "old.sqlite3"
    conn = sqlite3.connect(db)
    conn.executescript("""
        CREATE TABLE runs (id INTEGER PRIMARY KEY AUTOINCREMENT, shape TEXT NOT NULL, part_json TEXT NOT NULL,
            params_json TEXT NOT NULL, state TEXT NOT NULL, reason TEXT NOT NULL DEFAULT '',
            simulated INTEGER NOT NULL, calibration_id INTEGER, created_at TEXT NOT NULL, ended_at TEXT,
            figures_json TEXT);
        CREATE TABLE fits (id INTEGER PRIMARY KEY AUTOINCREMENT, run_id INTEGER NOT NULL REFERENCES runs(id),
            method TEXT NOT NULL, degree INTEGER NOT NULL, state TEXT NOT NULL, error TEXT NOT NULL DEFAULT '',
            created_at TEXT NOT NULL, ended_at TEXT, result_json BLOB);
        INSERT INTO runs (shape, part_json, params_json, state, simulated, created_at)
            VALUES ('circle', '{}', '{"speed_mm_s": 5}', 'completed', 1, '2026-01-01T00:00:00.000+00:00');
        INSERT INTO fits (run_id, method, degree, state, created_at) VALUES (1, 'rr3l', 4, 'done', 'x');
    """)
    conn.close()
    store = await Storage.open(db)
    try:
        old = await store.get_run(1)
        assert old is not None and old["shape"] == "circle" and old["state"] == "completed"
        new_id = await store.create_run(shape=None, part=None, params={"speed_mm_s": 5}, simulated=False,
                                        calibration_id=None)
        assert new_id == 2
        new = await store.get_run(new_id)
        assert new is not None and new["shape"] is None and new["part"] is None
        assert [f["run_id"] for f in await store.list_fits(1)] == [1]  # the fit still points at its run
        await store.execute("INSERT INTO positions (name, x_mm, y_mm, created_at) VALUES ('p', 1, 2, 'now')")
    finally:
        await store.close()
