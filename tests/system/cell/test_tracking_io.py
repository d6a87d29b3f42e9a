"""The tracker in real time through the real drivers, against an in-process simulated cell.

At time scale 1: these tests assert complete traces and faults handled, which a real cell does at the
wall clock's pace. A time-scaled run through the real drivers asks the host for several times the real
cell's rate; on a loaded 2-core machine that is a benchmark scenario (bench/real_cell.py), not a
correctness test."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from drivers.adept import AdeptClient
from drivers.joystick import JoystickClient
from drivers.sim.cell import SimCell
from drivers.sim.config import CellConfig
from drivers.sim.joystick import JoystickPhysics
from fitting.library import get_builtin
from tracking.adjustment import BendCalibration
from tracking.params import TrackingParams
from tracking.runner import run_calibration, run_tracking
from tracking.types import ContactPoint, RunState

SCALE = 1.0  # world time runs at the clock's pace, as on the real cell
START = (380.0 - 45.0 - 6.0, 0.0)  # beside the circle, toward the robot base


def ideal_calibration() -> BendCalibration:
    js = JoystickPhysics(CellConfig().joystick, np.random.default_rng(0))
    f = np.linspace(20.0, 170.0, 31)
    return BendCalibration(f, np.array([js.bend_of_force(v) for v in f]))


async def track(cell: SimCell, params: TrackingParams, **kw):
    async with JoystickClient(cell.serial_url) as js, AdeptClient(*cell.adept_address) as robot:
        return await run_tracking(js, robot, params, calibration=ideal_calibration(), time_scale=SCALE, **kw)


@pytest.mark.asyncio
async def test_short_real_time_run_traces_the_part() -> None:
    part = get_builtin("circle")
    async with SimCell(part=part, time_scale=SCALE, adept_port=0) as cell:
        result = await track(cell, TrackingParams(speed_mm_s=10.0, start_mm=START, approach_deg=0.0,
                                                  max_length_mm=25.0))
        assert result.state is RunState.COMPLETED and "length limit" in result.reason
        assert len(result.points) > 50
        d = np.abs(part.curve.project(result.points_xy).signed_distance_mm)
        assert d.max() <= 0.1
        await asyncio.sleep(0.1)
        world = cell.world
        assert np.hypot(world.robot.vx_mm_s, world.robot.vy_mm_s) == 0.0  # stopped on the way out


@pytest.mark.asyncio
async def test_stop_event_stops_the_run_and_keeps_the_points() -> None:
    part = get_builtin("circle")
    stop = asyncio.Event()
    seen: list[ContactPoint] = []

    def on_event(e: object) -> None:
        if isinstance(e, ContactPoint):
            seen.append(e)
            if len(seen) == 40:
                stop.set()

    async with SimCell(part=part, time_scale=SCALE, adept_port=0) as cell:
        result = await track(cell, TrackingParams(speed_mm_s=10.0, start_mm=START, approach_deg=0.0),
                             on_event=on_event, stop=stop)
        assert result.state is RunState.STOPPED and result.reason == "stopped on request"
        assert len(result.points) >= 40 and result.points[:40] == seen[:40]
        await asyncio.sleep(0.1)
        assert np.hypot(cell.world.robot.vx_mm_s, cell.world.robot.vy_mm_s) == 0.0


@pytest.mark.asyncio
async def test_sensor_silence_fails_the_run_with_the_points_kept() -> None:
    part = get_builtin("circle")
    async with SimCell(part=part, time_scale=SCALE, adept_port=0) as cell:
        count = 0

        def on_event(e: object) -> None:
            nonlocal count
            if isinstance(e, ContactPoint):
                count += 1
                if count == 30:
                    cell.pause_sensor()

        result = await track(cell, TrackingParams(speed_mm_s=10.0, start_mm=START, approach_deg=0.0),
                             on_event=on_event, io_timeout_s=0.3)
        assert result.state is RunState.FAILED and "device failure" in result.reason
        assert len(result.points) >= 30
        await asyncio.sleep(0.1)
        assert np.hypot(cell.world.robot.vx_mm_s, cell.world.robot.vy_mm_s) == 0.0


@pytest.mark.asyncio
async def test_bad_parameters_refused_before_anything_moves() -> None:
    async with SimCell(part=get_builtin("circle"), time_scale=SCALE, adept_port=0) as cell:
        before = (cell.world.robot.x_mm, cell.world.robot.y_mm)
        with pytest.raises(ValueError, match="above the robot's limit"):
            await track(cell, TrackingParams(speed_mm_s=900.0))
        assert (cell.world.robot.x_mm, cell.world.robot.y_mm) == before


@pytest.mark.asyncio
async def test_calibration_through_the_drivers() -> None:
    async with SimCell(part=None, time_scale=SCALE, adept_port=0) as cell:
        async with JoystickClient(cell.serial_url) as js, AdeptClient(*cell.adept_address) as robot:
            from tracking.calibration import CalibrationParams

            params = CalibrationParams(directions_deg=(180.0,), samples_per_step=6, settle_s=0.05, step_mm=0.02)
            out = await run_calibration(js, robot, params, sim=cell, time_scale=SCALE)
        assert out.state == "completed", out.reason
        assert cell.world.part is None  # the fixture left the world
        js_phys = JoystickPhysics(CellConfig().joystick, np.random.default_rng(0))
        top = float(np.max(out.calibration.force_g))
        assert top >= 120.0  # the table covers most of the range a run uses
        f = np.linspace(40.0, min(140.0, top), 6)  # a table says nothing of forces beyond what it measured
        truth = np.array([js_phys.bend_of_force(v) for v in f])
        assert np.max(np.abs(out.calibration.delta_mm_of(f) - truth)) < 0.03
