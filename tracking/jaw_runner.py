"""Jaw procedures in real time through the drivers: the wrist DAQ and the Adept controller.

One sample per DAQ output: the output, then WHERE and STATE (which also feed the controller's
watchdog while a velocity is held). Each command goes to the robot at once; after a motion command the
outputs already queued are dropped. An output counts as taken at rest only if the DAQ took it after the
host saw the first STATE that reported IDLE. Its arrival time cannot tell: a serial line (a USB adapter's
latency timer, a pty's flip buffer on a busy host) can deliver an output from the end of a move after
the TCP reply that said IDLE. So on that first IDLE the runner sends the DAQ a SYNC, and only outputs
after its OK on the line count. When the loop falls behind the stream (a time-scaled cell can outrun
three round trips per output) it skips to the newest output, so an approach stops on what the wrist
reads now.

`on_event` is a plain, non-blocking callback; `progress` gets the procedure's fraction done. A set
`stop` event, a device failure or a cancellation ends the procedure (STOPPED or FAILED, with the
reason), and the robot is always told to stop on the way out.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any, TypeVar

from drivers.adept import AdeptClient
from drivers.errors import DeviceError
from drivers.wrist import WristClient, WristReading
from tracking.jaw_motion import JawProcedure, WristSample
from tracking.types import Halt, MoveTo, RunState, Step, Velocity

P = TypeVar("P", bound=JawProcedure)


async def _apply(robot: AdeptClient, command: object, z_mm: float) -> None:
    if isinstance(command, MoveTo):
        await robot.move(command.x_mm, command.y_mm, z_mm, command.yaw_deg, command.speed_mm_s)
    elif isinstance(command, Velocity):
        await robot.vel(command.vx_mm_s, command.vy_mm_s, command.wz_deg_s)
    elif isinstance(command, Halt):
        await robot.stop()


def _emit(step: Step, on_event: Callable[[Any], None] | None) -> None:
    if on_event is not None:
        for event in step.events:
            on_event(event)


async def run_jaw_procedure(
    procedure: P,
    wrist: WristClient,
    robot: AdeptClient,
    *,
    on_event: Callable[[Any], None] | None = None,
    progress: Callable[[float], None] | None = None,
    stop: asyncio.Event | None = None,
    time_scale: float = 1.0,
) -> P:
    """Run `procedure` to its end on the devices; returns it (its `state`, `reason`, `result`).

    With a simulated cell `time_scale` times faster than the wall clock, pass the same `time_scale`:
    the procedure's times (its events' `t_s`, the result's duration) are then robot (world) seconds."""
    if not time_scale > 0:
        raise ValueError(f"time_scale must be > 0, got {time_scale}")
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    z_mm = procedure.motion.z_mm
    last_progress = -1.0
    resting = False  # the robot has reported IDLE since the last motion command
    rest_mark: WristReading | None = None  # the last output before the SYNC sent on that IDLE
    try:
        wrist.discard_unread()
        while procedure.state is RunState.RUNNING:
            if stop is not None and stop.is_set():
                _emit(procedure.abort("stopped on request"), on_event)
                break
            reading = await wrist.read()
            newest = wrist.latest()
            if newest is not None and newest.seq != reading.seq:  # behind the stream: judge by the newest
                wrist.discard_unread()
                reading = newest
            where = await robot.where()
            status = await robot.status()
            if status.state != "IDLE":
                resting = False
            elif not resting:
                resting, rest_mark = True, await wrist.sync()
            at_rest = resting and reading.is_after(rest_mark)
            sample = WristSample((reading.t_host_s - t0) * time_scale, reading.v1_v, reading.v2_v, where.x_mm,
                                 where.y_mm, where.yaw_deg, at_rest)
            step = procedure.feed(sample)
            if step.command is not None:
                await _apply(robot, step.command, z_mm)
                resting = False
                if not isinstance(step.command, Velocity):
                    wrist.discard_unread()
            _emit(step, on_event)
            fraction = float(getattr(procedure, "progress", 0.0))
            if progress is not None and fraction != last_progress:
                last_progress = fraction
                progress(fraction)
    except DeviceError as exc:
        _emit(procedure.abort(f"device failure: {type(exc).__name__}: {exc}"), on_event)
    except asyncio.CancelledError:
        _emit(procedure.abort("cancelled"), on_event)
        raise
    finally:
        with contextlib.suppress(DeviceError):
            await robot.stop()
    return procedure
