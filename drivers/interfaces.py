"""The device interfaces every procedure is written against: a planar `Robot`, a `ForceSensor` (the
joystick) and a `WristDaq` (the jaw's two-channel wrist), plus the readings they return.

Backends implement them: the TCP/serial clients (drivers.adept, drivers.joystick, drivers.wrist) and
the in-process virtual cell (drivers.sim.virtual). `tracking/` and `app/` name only these protocols,
never a concrete client or the simulator. Every coroutine here may raise a `DeviceError`
(drivers.errors); none waits without a bound (the clients time out, the virtual backend never waits).
May import drivers.spec, drivers.errors and the codecs' plain reading types only.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from drivers.adept_codec import Location, RobotStatus
from drivers.adept_codec11 import StopRecord
from drivers.spec import RobotSpec
from fitting.parts import Part

__all__ = ["ForceReading", "ForceSensor", "Location", "PositionStream", "Robot", "RobotStatus", "SeqMark",
           "SimulatedCell", "StopRecord", "StreamedRobot", "WristDaq", "WristOutput", "positions_of"]


@runtime_checkable
class Robot(Protocol):
    """A planar arm: straight moves and held velocities at the spec's working height."""

    @property
    def spec(self) -> RobotSpec: ...
    @property
    def connected(self) -> bool: ...
    async def connect(self) -> str:
        """Open the link; returns the controller's identity."""
        ...
    async def close(self) -> None: ...
    async def where(self) -> Location:
        """The tool's location now; feeds the controller's watchdog. May raise RobotFaulted when the
        backend knows the arm stopped itself (a limit), if it was made to report that."""
        ...
    async def move(self, x_mm: float, y_mm: float, yaw_deg: float, speed_mm_s: float) -> None:
        """Start a straight move to (x, y, yaw) at `spec.z_mm`; returns once the controller accepts it."""
        ...
    async def velocity(self, vx_mm_s: float, vy_mm_s: float, wz_deg_s: float = 0.0) -> None:
        """Hold a Cartesian velocity until the next command (or the controller's watchdog)."""
        ...
    async def stop(self) -> None: ...
    async def estop(self) -> None: ...
    async def reset(self) -> None: ...
    async def status(self) -> RobotStatus: ...


@runtime_checkable
class PositionStream(Protocol):
    """Timestamped positions the controller pushes (protocol 1.1's state stream), so a sensor frame is
    paired with where the arm was when the frame was taken, without a request per frame."""

    async def location_at(self, t_host_s: float) -> Location:
        """The location at host time `t_host_s`, interpolated; waits (bounded, a couple of the stream's
        periods) for a time just past the newest sample. Raises PositionUnavailable (a DeviceError,
        with its `reason`) when the stream cannot say: never a stale position."""
        ...
    @property
    def stop_record(self) -> StopRecord | None:
        """The newest stop record (stop count and reason): a change the host did not cause is a stop
        of the arm's own (lease, watchdog, fault, ESTOP...). None before the first sample."""
        ...


@runtime_checkable
class StreamedRobot(Robot, Protocol):
    """A Robot that says how long a held velocity lasts and, if it can, streams its positions.

    `velocity_hold_s`: host seconds a velocity is held without a renewal (a 1.1 lease, a 1.0
    watchdog after a host stall); the run loop renews the last velocity well within it. None: held
    until the next command (the virtual backend). `positions`: the open state stream, or None (then
    positions come from `where()`). `clock_rate`: the controller's seconds per host second (1 for a
    real controller, the time scale of a simulator run faster than the wall clock)."""

    @property
    def velocity_hold_s(self) -> float | None: ...
    @property
    def positions(self) -> PositionStream | None: ...
    @property
    def clock_rate(self) -> float: ...


def positions_of(robot: Robot) -> PositionStream | None:
    """The robot's position stream, if it has one open."""
    return robot.positions if isinstance(robot, StreamedRobot) else None


class ForceReading(Protocol):
    """One joystick frame: its sequence number, the force (g), when the host got it and when the sensor
    took it (s, host clock; a serial line delivers frames late by its latency, and in bursts)."""

    @property
    def seq(self) -> int: ...
    @property
    def fx_g(self) -> float: ...
    @property
    def fy_g(self) -> float: ...
    @property
    def t_host_s(self) -> float: ...
    @property
    def t_taken_s(self) -> float: ...


class SeqMark(Protocol):
    """A place in a stream: anything with its 16-bit sequence number."""

    @property
    def seq(self) -> int: ...


class WristOutput(Protocol):
    """One wrist DAQ output: both channels (V) and when the host got it (s)."""

    @property
    def seq(self) -> int: ...
    @property
    def v1_v(self) -> float: ...
    @property
    def v2_v(self) -> float: ...
    @property
    def t_host_s(self) -> float: ...
    def is_after(self, mark: SeqMark | None) -> bool:
        """Whether this output was taken after `mark` (any output is after no mark)."""
        ...


class _Stream(Protocol):
    @property
    def connected(self) -> bool: ...
    async def open(self) -> None: ...
    async def close(self) -> None: ...
    def discard_unread(self) -> int:
        """Drop what arrived and was not read yet; returns how many."""
        ...
    async def set_rate(self, hz: int) -> None: ...


@runtime_checkable
class ForceSensor(_Stream, Protocol):
    """The joystick: a stream of 2-axis force frames."""

    async def read(self) -> ForceReading:
        """The oldest unread frame (bounded wait; DeviceTimeout)."""
        ...
    def latest(self) -> ForceReading | None:
        """The newest frame seen, without waiting."""
        ...
    async def tare(self) -> None: ...


@runtime_checkable
class WristDaq(_Stream, Protocol):
    """The wrist's DAQ: a stream of 2-channel outputs, and SYNC marks in it."""

    async def read(self) -> WristOutput: ...
    def latest(self) -> WristOutput | None: ...
    async def sync(self) -> WristOutput | None:
        """A mark: every output `is_after` it was taken after the DAQ read the command."""
        ...


@runtime_checkable
class SimulatedCell(Protocol):
    """What only a simulated cell can do: place a part in its world, and tell the ground truth. A cell
    host exposes it as `sim: SimulatedCell | None`; on real hardware it is None (parts are placed by
    hand, and there is no truth to compare with)."""

    def set_part(self, part: Part | None) -> None: ...
    @property
    def part(self) -> Part | None:
        """The part in the world now (None: an empty table)."""
        ...
    def true_jaw_contact_s_mm(self, x_mm: float, y_mm: float, yaw_deg: float) -> float | None:
        """The true arc length on the placed part where the jaw at this pose touches it (None: no jaw,
        no part)."""
        ...
    def true_pose(self) -> tuple[float, float, float, str]:
        """The robot's true x, y (mm), yaw (deg) and state, as the world has it."""
        ...
