"""Tracking and the bend calibration on a cell's devices: build the core, hand it to the one loop.

`run_tracking` and `run_calibration` take any `ForceSensor` and `Robot` (drivers.interfaces): the
lab's serial joystick and Adept controller, or the virtual cell (virtual/ builds one for virtual
time). With a simulated cell running `time_scale` times faster than the wall clock, pass the same
`time_scale` so the core sees world time (its latency, safety timers and limits are in world s).
How failures end a run, and the STOP on the way out, are tracking.drive's.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from drivers.interfaces import ForceSensor, Robot, SimulatedCell
from tracking.adjustment import BendCalibration
from tracking.calibration import (
    CalibrationOutcome,
    CalibrationParams,
    CalibrationProcedure,
    fixture_part,
)
from tracking.cores import TrackerCore, tracking_progress
from tracking.drive import (
    IO_TIMEOUT_S,
    Clock,
    DriveStats,
    ForceSamples,
    HostClock,
    drive,
    each_event,
    every,
)
from tracking.params import TrackingParams
from tracking.result import ResultCollector, TrackingResult
from tracking.tracker import Tracker
from tracking.types import Event, RunState

__all__ = ["TrackingResult", "calibrate", "run_calibration", "run_tracking", "track"]


def tracking_result(tracker: Tracker, collector: ResultCollector, stats: DriveStats, calibrated: bool) -> TrackingResult:
    return TrackingResult(
        state=tracker.state,
        reason=tracker.reason,
        points=collector.points,
        tangent_updates=collector.tangent_updates,
        duration_s=stats.t_s,
        calibrated=calibrated,
        samples=tracker.samples,
        corrections=tracker.corrections,
        mode_changes=collector.mode_changes,
        wall_s=stats.wall_s,
        compute_s=stats.compute_s,
        arm_stops=list(stats.arm_stops),
        renewals=stats.renewals,
    )


async def track(
    joystick: ForceSensor,
    robot: Robot,
    clock: Clock,
    params: TrackingParams,
    *,
    calibration: BendCalibration | None = None,
    tip_radius_mm: float = 2.5,
    on_event: Callable[[Event], None] | None = None,
    stop: asyncio.Event | None = None,
    progress: Callable[[float], None] | None = None,
    progress_every: int = 1,
    io_timeout_s: float | None = IO_TIMEOUT_S,
    time_limit_s: float | None = None,
) -> TrackingResult:
    """One tracking run on these devices. Bad parameters (a speed above `robot.spec`'s limit too)
    raise ValueError before anything moves. `progress(fraction)` every `progress_every` samples and
    once at the end."""
    tracker = Tracker(params, calibration, tip_radius_mm, robot_max_speed_mm_s=robot.spec.max_speed_mm_s)
    collector = ResultCollector(on_event)
    report = progress
    tick = None if report is None else every(progress_every, lambda: report(tracking_progress(tracker)))
    stats = await drive(TrackerCore(tracker), ForceSamples(joystick), robot, clock, on_events=collector.add,
                        stop=stop, progress=tick, io_timeout_s=io_timeout_s, time_limit_s=time_limit_s)
    if progress is not None:  # the end: all of it, or how far it got
        progress(1.0 if tracker.state is RunState.COMPLETED else tracking_progress(tracker))
    return tracking_result(tracker, collector, stats, calibration is not None)


async def run_tracking(
    joystick: ForceSensor,
    robot: Robot,
    params: TrackingParams,
    *,
    calibration: BendCalibration | None = None,
    on_event: Callable[[Event], None] | None = None,
    stop: asyncio.Event | None = None,
    tip_radius_mm: float = 2.5,
    time_scale: float = 1.0,
    io_timeout_s: float = IO_TIMEOUT_S,
    progress: Callable[[float], None] | None = None,
) -> TrackingResult:
    """One tracking run in real time (core time = host time x `time_scale`)."""
    return await track(joystick, robot, HostClock(time_scale), params, calibration=calibration,
                       tip_radius_mm=tip_radius_mm, on_event=on_event, stop=stop, progress=progress,
                       io_timeout_s=io_timeout_s)


async def calibrate(
    joystick: ForceSensor,
    robot: Robot,
    clock: Clock,
    params: CalibrationParams | None = None,
    *,
    stop: asyncio.Event | None = None,
    on_event: Callable[[Event], None] | None = None,
    progress: Callable[[float], None] | None = None,
    progress_every: int = 1,
    io_timeout_s: float | None = IO_TIMEOUT_S,
    time_limit_s: float | None = None,
) -> tuple[CalibrationProcedure, DriveStats]:
    """The bend calibration on these devices; the fixture pin must be in place (by hand on a real
    cell, through the cell's `SimulatedCell` capability in simulation). Returns the core and the
    loop's figures; `outcome()` turns them into a CalibrationOutcome."""
    core = CalibrationProcedure(params)
    report = progress
    tick = None if report is None else every(progress_every, lambda: report(core.progress))
    stats = await drive(core, ForceSamples(joystick), robot, clock, on_events=each_event(on_event), stop=stop,
                        progress=tick, io_timeout_s=io_timeout_s, time_limit_s=time_limit_s)
    return core, stats


def outcome(core: CalibrationProcedure, duration_s: float, wall_s: float) -> CalibrationOutcome:
    figures = core.figures()
    figures.update(duration_s=duration_s, wall_s=wall_s)
    return CalibrationOutcome(core.state.value, core.reason, core.calibration, figures, core.records)


async def run_calibration(
    joystick: ForceSensor,
    robot: Robot,
    params: CalibrationParams | None = None,
    *,
    stop: asyncio.Event | None = None,
    sim: SimulatedCell | None = None,
    time_scale: float = 1.0,
    io_timeout_s: float = IO_TIMEOUT_S,
    on_event: Callable[[Event], None] | None = None,
) -> CalibrationOutcome:
    """The calibration procedure in real time. On a simulated cell (`sim`) the pin is placed in its
    world first and taken out at the end; on a real cell it is placed by hand and `sim` is None."""
    params = (params or CalibrationParams()).validate()
    if sim is not None:
        sim.set_part(fixture_part(params))
    try:
        core, stats = await calibrate(joystick, robot, HostClock(time_scale), params, stop=stop, on_event=on_event,
                                      io_timeout_s=io_timeout_s)
    finally:
        if sim is not None:
            sim.set_part(None)
    return outcome(core, stats.t_s, stats.wall_s)
