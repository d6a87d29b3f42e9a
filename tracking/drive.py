"""The one run loop: `drive(core, source, robot, clock)` runs any procedure core on any devices.

Each cycle: the next sensor reading (the newest, if the loop fell behind), the robot's pose with it
(WHERE, and for the jaw STATE and SYNC), feed the core, send its command. The same loop drives the
lab's cell through the TCP/serial clients and the in-process virtual cell (the simulator's backend)
in stepped time: the backends differ, the loop does not.

Every procedure core has one interface (`Core`): `feed(sample) -> Step`, `abort(reason, state)`,
`done`. How a failure ends a run is decided here, once, for every core:
- a set `stop` event: STOPPED, "stopped on request";
- a refused command (CommandRefused): FAILED, "robot refused a command (code N): ...";
- an arm that stopped itself (RobotFaulted): FAILED, "robot fault: ...";
- any other DeviceError: FAILED, "device failure: <type>: ...";
- running past `time_limit_s` of core time: FAILED;
- no progress for `stall_s` (host seconds; core seconds / the clock's time scale): FAILED, "stalled:
  ...". Progress is an event from the core, a new command, or the robot's pose moving; a run whose
  arm stopped and never restarts, or whose frames cannot be paired with positions, ends here;
- the arm stopped on its own, as the robot's position stream says (a stop record the host did not
  cause): `lease`, `watchdog`, `disconnect` are soft (the loop renews the velocity and carries on),
  `workspace`, `fault`, `estop`, `hw-estop` end the run FAILED with the reason;
- cancellation: INTERRUPTED, and the cancellation propagates.
The robot is sent STOP on the way out, whatever happened. Never raises for device trouble.

A `StreamedRobot` (drivers.interfaces) holds a velocity only so long (`velocity_hold_s`: a 1.1 lease, a
1.0 watchdog): the loop re-sends the core's last velocity when a quarter of that has passed without
one (every cycle, for a lease of about 3 periods), and at once after a soft stop. A robot with a
position stream pairs each frame with the position at the frame's time (`ForceSamples`); a frame
that cannot be paired is counted (`DriveStats.unpaired`) and not fed.

May import tracking.types, tracking.guards, tracking.jaw_motion's sample type,
drivers.interfaces, drivers.errors and drivers.deadlines (device timeouts that forgive a host stall).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable
from typing import Protocol, TypeVar

from drivers.deadlines import device_timeout
from drivers.errors import (
    CommandRefused,
    DeviceError,
    DeviceTimeout,
    PositionUnavailable,
    RobotFaulted,
)
from drivers.interfaces import (
    ForceReading,
    ForceSensor,
    Location,
    PositionStream,
    Robot,
    StreamedRobot,
    WristDaq,
    WristOutput,
    positions_of,
)
from tracking.guards import STALL_S, DriveStats, Progress, StopWatch, stall_reason
from tracking.jaw_motion import WristSample
from tracking.types import (
    Command,
    Event,
    Halt,
    MoveTo,
    RunState,
    Sample,
    Step,
    Velocity,
)

__all__ = ["Core", "DriveStats", "ForceSamples", "HostClock", "SampleSource", "Unpaired", "WristSamples", "drive",
           "send_command"]

IO_TIMEOUT_S = 1.0  # any single request to a device
STOP_TIMEOUT_S = 2.0
STOP_REASON = "stopped on request"


class Unpaired(Exception):
    """A sensor frame the source could not pair with a position: counted and skipped, never fed."""

S = TypeVar("S")
S_contra = TypeVar("S_contra", contravariant=True)
S_co = TypeVar("S_co", covariant=True)
T = TypeVar("T")


class Core(Protocol[S_contra]):
    """A sans-I/O procedure: samples in, a `Step` (a command and events) out."""

    @property
    def done(self) -> bool: ...
    def feed(self, sample: S_contra) -> Step: ...
    def abort(self, reason: str, state: RunState = RunState.STOPPED) -> Step:
        """End it from outside, timed at the last sample it was fed; a no-op once it is done."""
        ...


class Clock(Protocol):
    """Turns a reading's host time into the core's time (world seconds)."""

    def core_time_s(self, t_host_s: float) -> float: ...


class HostClock:
    """Real time: core time counts from the first reading, `time_scale` world s per host s (a
    simulated cell run faster than the wall clock)."""

    def __init__(self, time_scale: float = 1.0) -> None:
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        self.time_scale = time_scale
        self._t0: float | None = None

    def core_time_s(self, t_host_s: float) -> float:
        if self._t0 is None:
            self._t0 = t_host_s
        return (t_host_s - self._t0) * self.time_scale


class SampleSource(Protocol[S_co]):
    """Turns one sensor's readings and the robot's replies into a core's samples."""

    def begin(self) -> None: ...
    async def read(self, timeout_s: float | None) -> float:
        """Wait for the next reading (the newest, if behind); returns its host time."""
        ...
    async def sample(self, robot: Robot, t_s: float, timeout_s: float | None) -> S_co:
        """That reading with the robot's pose (and state) at core time `t_s`."""
        ...
    def commanded(self, command: Command) -> None:
        """The loop has just sent `command`."""
        ...


def bounded(awaitable: Awaitable[T], timeout_s: float | None, what: str) -> Awaitable[T]:
    """`awaitable` with a bound: DeviceTimeout("<what> within <timeout_s> s"). With None, `awaitable`
    itself: the device bounds itself (the virtual backend never waits), and no wrapper is allocated on
    the hot path (each one costs the virtual loop a few per cent, mostly in garbage collection)."""
    if timeout_s is None:
        return awaitable
    return _bounded(awaitable, timeout_s, what)


async def _bounded(awaitable: Awaitable[T], timeout_s: float, what: str) -> T:
    try:
        async with device_timeout(timeout_s):  # a host stall past it is not the device's silence
            return await awaitable
    except TimeoutError:
        raise DeviceTimeout(f"{what} within {timeout_s:g} s") from None


async def send_command(robot: Robot, command: Command, timeout_s: float | None = IO_TIMEOUT_S) -> None:
    """The one place a core's command becomes a robot call."""
    if isinstance(command, Velocity):
        await bounded(robot.velocity(command.vx_mm_s, command.vy_mm_s, command.wz_deg_s), timeout_s,
                      "no reply to Velocity")
    elif isinstance(command, MoveTo):
        await bounded(robot.move(command.x_mm, command.y_mm, command.yaw_deg, command.speed_mm_s), timeout_s,
                      "no reply to MoveTo")
    elif isinstance(command, Halt):
        await bounded(robot.stop(), timeout_s, "no reply to Halt")
    else:
        raise TypeError(f"not a command: {command!r}")


async def drive(
    core: Core[S],
    source: SampleSource[S],
    robot: Robot,
    clock: Clock,
    *,
    on_events: Callable[[list[Event]], None],
    stop: asyncio.Event | None = None,
    progress: Callable[[], None] | None = None,
    io_timeout_s: float | None = IO_TIMEOUT_S,
    time_limit_s: float | None = None,
    stall_s: float | None = STALL_S,
) -> DriveStats:
    """Run `core` until it is done (see the module doc for how each failure ends it)."""
    stats = DriveStats()
    wall0 = time.perf_counter()
    t_first: float | None = None
    streamed = robot if isinstance(robot, StreamedRobot) else None
    watch = StopWatch(streamed.positions if streamed is not None else None)
    moving = Progress(stall_s, getattr(clock, "time_scale", 1.0))
    held: Velocity | None = None  # the velocity the robot should be holding now
    held_at = -math.inf  # core time it was last sent
    time_scale = getattr(clock, "time_scale", 1.0)  # core seconds per host second

    def abort(reason: str, state: RunState) -> None:
        on_events(core.abort(reason, state).events)

    try:
        source.begin()  # readings from before the run are stale
        while not core.done:
            if stop is not None and stop.is_set():
                abort(STOP_REASON, RunState.STOPPED)
                break
            t = clock.core_time_s(await source.read(io_timeout_s))
            t_first = t if t_first is None else t_first
            stats.t_s = max(stats.t_s, t)
            if watch.check(stats):
                held_at = -math.inf  # stopped by its lease (or watchdog): renew at once
            if moving.stalled(stats.t_s):
                assert stall_s is not None
                abort(stall_reason(stall_s, stats), RunState.FAILED)
                break
            try:
                sample = await source.sample(robot, stats.t_s, io_timeout_s)
            except Unpaired:
                stats.unpaired += 1
                continue
            if time_limit_s is not None and stats.t_s - t_first > time_limit_s:
                abort(f"no end after {time_limit_s:g} s", RunState.FAILED)
                break
            c0 = time.thread_time()  # the core's CPU time: other processes on the machine do not count
            step = core.feed(sample)
            stats.compute_s.append(time.thread_time() - c0)
            stats.samples += 1
            on_events(step.events)
            moving.note(stats.t_s, sample, step)
            command = step.command
            if command is not None:
                held = command if isinstance(command, Velocity) else None
            elif held is not None and streamed is not None and _due(streamed, (stats.t_s - held_at) / time_scale):
                command = held  # a renewal: the same velocity again, before its lease runs out
                stats.renewals += 1
            if command is not None:
                await send_command(robot, command, io_timeout_s)
                if held is not None:
                    held_at = stats.t_s
                if step.command is not None:
                    source.commanded(command)
            if progress is not None:
                progress()
    except CommandRefused as exc:
        abort(f"robot refused a command (code {exc.code}): {exc.message}", RunState.FAILED)
    except RobotFaulted as exc:
        abort(f"robot fault: {exc}", RunState.FAILED)
    except DeviceError as exc:
        abort(f"device failure: {type(exc).__name__}: {exc}", RunState.FAILED)
    except asyncio.CancelledError:
        abort("interrupted", RunState.INTERRUPTED)
        raise
    finally:
        stats.wall_s = time.perf_counter() - wall0
        await stop_robot(robot)
    return stats


def _due(robot: StreamedRobot, since_s: float) -> bool:
    """Whether a velocity sent `since_s` host seconds ago needs renewing: a quarter of its hold has passed."""
    hold_s = robot.velocity_hold_s
    return hold_s is not None and since_s >= hold_s / 4


async def stop_robot(robot: Robot) -> None:
    """STOP, shielded from a cancellation of the caller, bounded in time; a dead link is no error here."""
    async def halt() -> None:
        with contextlib.suppress(DeviceError, OSError, TimeoutError):
            async with asyncio.timeout(STOP_TIMEOUT_S):
                await robot.stop()

    await asyncio.shield(asyncio.ensure_future(halt()))


def each_event(on_event: Callable[[Event], None] | None) -> Callable[[list[Event]], None]:
    """A per-event callback (or none) as drive()'s `on_events`."""
    def events(evs: list[Event]) -> None:
        if on_event is not None:
            for event in evs:
                on_event(event)

    return events


def every(n: int, report: Callable[[], None]) -> Callable[[], None]:
    """A drive() `progress` hook that calls `report` once every `n` samples."""
    count = 0

    def tick() -> None:
        nonlocal count
        count += 1
        if count % n == 0:
            report()

    return tick


# -- the two kinds of sample ------------------------------------------------------------------------
class ForceSamples:
    """Joystick frames with the robot's location: the tracker's and the bend calibration's `Sample`s.

    The location is the robot's position stream's at the time the sensor took the frame when it has
    one (no request per frame; the reading's `t_taken_s`, which the driver recovers from the frame's seq
    since its arrival lags by the line's latency; a frame the stream cannot place raises Unpaired),
    else a WHERE."""

    def __init__(self, sensor: ForceSensor) -> None:
        self.sensor = sensor
        self._reading: ForceReading | None = None
        self._positions: PositionStream | None = None
        self._robot: Robot | None = None

    def begin(self) -> None:
        self.sensor.discard_unread()
        self._robot = None

    async def read(self, timeout_s: float | None) -> float:
        reading = await bounded(self.sensor.read(), timeout_s, "no joystick frame")
        if self.sensor.discard_unread():  # more were queued: the loop fell behind, take the newest
            newest = self.sensor.latest()
            if newest is not None:
                reading = newest
        self._reading = reading
        return reading.t_host_s

    async def sample(self, robot: Robot, t_s: float, timeout_s: float | None) -> Sample:
        reading = self._reading
        assert reading is not None
        if robot is not self._robot:  # the first sample of the run: where do its positions come from
            self._robot, self._positions = robot, positions_of(robot)
        if self._positions is None:
            loc = await bounded(robot.where(), timeout_s, "no reply to WHERE")
        else:
            loc = await self._paired(self._positions, reading.t_taken_s, timeout_s)
        return Sample(t_s, reading.fx_g, reading.fy_g, loc.x_mm, loc.y_mm)

    @staticmethod
    async def _paired(positions: PositionStream, taken_s: float, timeout_s: float | None) -> Location:
        try:
            return await bounded(positions.location_at(taken_s), timeout_s, "no stream position")
        except PositionUnavailable:
            raise Unpaired from None

    def commanded(self, command: Command) -> None:
        return None


class WristSamples:
    """Wrist outputs with WHERE and STATE: the jaw procedures' `WristSample`s.

    An output counts as taken at rest only if the DAQ took it after the host saw the first STATE that
    reported IDLE. Its arrival time cannot tell: a serial line (a USB adapter's latency timer, a pty's
    flip buffer on a busy host) can deliver an output from the end of a move after the TCP reply that
    said IDLE. So on that first IDLE a SYNC goes to the DAQ, and only outputs after its mark count.
    After a motion command the outputs already queued are dropped."""

    def __init__(self, daq: WristDaq) -> None:
        self.daq = daq
        self._reading: WristOutput | None = None
        self._resting = False  # the robot has reported IDLE since the last command
        self._rest_mark: WristOutput | None = None  # the last output before the SYNC sent on that IDLE

    def begin(self) -> None:
        self.daq.discard_unread()
        self._resting = False

    async def read(self, timeout_s: float | None) -> float:
        reading = await bounded(self.daq.read(), timeout_s, "no wrist output")
        newest = self.daq.latest()
        if newest is not None and newest.seq != reading.seq:  # behind the stream: judge by the newest
            self.daq.discard_unread()
            reading = newest
        self._reading = reading
        return reading.t_host_s

    async def sample(self, robot: Robot, t_s: float, timeout_s: float | None) -> WristSample:
        reading = self._reading
        assert reading is not None
        where = await bounded(robot.where(), timeout_s, "no reply to WHERE")
        status = await bounded(robot.status(), timeout_s, "no reply to STATE")
        if status.state != "IDLE":
            self._resting = False
        elif not self._resting:
            self._resting, self._rest_mark = True, await bounded(self.daq.sync(), timeout_s, "no reply to SYNC")
        at_rest = self._resting and reading.is_after(self._rest_mark)
        return WristSample(t_s, reading.v1_v, reading.v2_v, where.x_mm, where.y_mm, where.yaw_deg, at_rest)

    def commanded(self, command: Command) -> None:
        self._resting = False
        if not isinstance(command, Velocity):
            self.daq.discard_unread()
