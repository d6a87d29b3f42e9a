"""The virtual backend: the simulator's World behind the device interfaces, in stepped (virtual) time.

`VirtualCell(world)` gives a `Robot`, a `ForceSensor` (the joystick) and, with a jaw mounted, a
`WristDaq`, all in-process: no socket, no pty, no wall clock. Time moves only when a procedure reads
its sensor: each read steps the world to that sensor's next output instant (`SteppedClock`), takes
the output, and measures the robot's pose at the same instant, as WHERE would report it. So a
procedure driven by tracking.drive.drive() on these devices runs as fast as it computes and is
deterministic per seed; it is the same loop that drives the lab's cell, not a second one.

Host timing (`HostTiming`) is this backend's model of a host that reads the line late (a loaded PC, or
a time-scaled cell): each output reaches the host `lag_s` after it was taken, and the host stalls now
and then, doing nothing (no WHERE, so no watchdog feed); after a stall it goes on from the newest
output. The host's view is consistently late: WHERE and STATE describe the instant the output it is
reading was taken, and a SYNC marks that output. Commands act on the world now, after the robot's
own latency.

The cell also carries the simulation-only capability (`SimulatedCell`): placing a part, the ground
truth of a jaw contact. Real hardware has none.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from drivers.adept_codec import Location, RobotStatus
from drivers.errors import CommandRefused, RobotFaulted
from drivers.interfaces import SeqMark
from drivers.line_codec import SEQ_MODULO
from drivers.sim.adept_server import status_detail
from drivers.sim.robot import RobotFault, RobotState
from drivers.sim.world import World
from drivers.spec import RobotSpec
from fitting.parts import Part

__all__ = ["HostTiming", "SteppedClock", "VirtualCell", "VirtualForceReading", "VirtualWristOutput"]


@dataclass(frozen=True)
class HostTiming:
    """When the host sees each output: `lag_s` after it was taken, and not at all while stalled; a stall
    of `stall_s` starts every `stall_every_s` (0: never), `stall_phase_s` into the run."""

    lag_s: float = 0.0
    stall_every_s: float = 0.0
    stall_s: float = 0.0
    stall_phase_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lag_s", "stall_every_s", "stall_s", "stall_phase_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.stall_every_s and self.stall_s >= self.stall_every_s:
            raise ValueError("stall_s must be shorter than stall_every_s: the host would never run")

    def stalled(self, t_s: float) -> bool:
        if not (self.stall_every_s and self.stall_s):
            return False
        return (t_s - self.stall_phase_s) % self.stall_every_s < self.stall_s


class SteppedClock:
    """World time, stepped by the cell's sensors; readings are stamped in it, so core time is it."""

    def __init__(self, world: World) -> None:
        self.world = world

    def now_s(self) -> float:
        return self.world.t_s

    def core_time_s(self, t_host_s: float) -> float:
        return t_host_s


@dataclass(frozen=True, slots=True)
class VirtualForceReading:
    seq: int
    fx_g: float
    fy_g: float
    t_host_s: float  # world time the frame was taken

    @property
    def t_taken_s(self) -> float:
        return self.t_host_s  # in stepped time a frame arrives the instant it is taken


@dataclass(frozen=True, slots=True)
class VirtualWristOutput:
    seq: int
    v1_v: float
    v2_v: float
    t_host_s: float  # world time the output was taken

    def is_after(self, mark: SeqMark | None) -> bool:
        return mark is None or 0 < (self.seq - mark.seq) % SEQ_MODULO < SEQ_MODULO // 2


@dataclass(frozen=True, slots=True)
class _View:
    """What the host sees of the robot with the output it is reading: the pose WHERE reports, and
    whether the controller reported no motion, at the instant that output was taken."""

    x_mm: float
    y_mm: float
    z_mm: float
    yaw_deg: float
    state: RobotState


class VirtualCell:
    """One World behind the interfaces. `before_sample(world)` runs before every joystick frame (tests
    change the world mid-run with it); `faults_end_runs` makes WHERE raise RobotFaulted while the arm
    has stopped itself (a limit, the watchdog), as the tracker's virtual runs always did."""

    def __init__(
        self,
        world: World,
        *,
        host: HostTiming | None = None,
        faults_end_runs: bool = False,
        before_sample: Callable[[World], None] | None = None,
    ) -> None:
        self.world = world
        self.clock = SteppedClock(world)
        self.host = host or HostTiming()
        self.faults_end_runs = faults_end_runs
        self.before_sample = before_sample
        self.view: _View | None = None
        self.robot = VirtualRobot(self)
        self.joystick = VirtualJoystick(self)
        self.wrist = VirtualWrist(self)

    def see(self, state: RobotState | None = None) -> _View:
        """Measure the robot now (one WHERE's worth of the robot's noise)."""
        x, y, z, yaw = self.world.robot.measured()
        return _View(x, y, z, yaw, self.world.robot.state if state is None else state)

    # -- the simulation-only capability (SimulatedCell) ----------------------------------------------
    def set_part(self, part: Part | None) -> None:
        self.world.set_part(part)

    @property
    def part(self) -> Part | None:
        return self.world.part

    def true_jaw_contact_s_mm(self, x_mm: float, y_mm: float, yaw_deg: float) -> float | None:
        world = self.world
        if world.wrist is None or world.part is None:
            return None
        return float(world.wrist.contact(world.part, x_mm, y_mm, yaw_deg).part_s_mm)

    def true_pose(self) -> tuple[float, float, float, str]:
        r = self.world.robot
        return r.x_mm, r.y_mm, r.yaw_deg, r.state.value

    def settle(self, duration_s: float) -> None:
        """Let world time run on with no host (the arm comes to rest after a final STOP)."""
        self.world.advance(self.world.t_s + duration_s)


class VirtualRobot:
    """The world's RobotModel as a `drivers.interfaces.Robot`. Commands are validated at once (a refusal
    is CommandRefused with the controller's code) and act after the model's latency."""

    def __init__(self, cell: VirtualCell) -> None:
        self._cell = cell
        self._model = cell.world.robot

    @property
    def spec(self) -> RobotSpec:
        return self._model.cfg.spec

    @property
    def connected(self) -> bool:
        return True

    # StreamedRobot: a virtual velocity is held until the next command (no lease to renew: renewals
    # would change the stepped world's results), and poses come with each frame, not from a stream.
    @property
    def velocity_hold_s(self) -> float | None:
        return None

    @property
    def positions(self) -> None:
        return None

    @property
    def clock_rate(self) -> float:
        return 1.0

    async def connect(self) -> str:
        return f"{self._cell.world.config.robot.name} virtual"

    async def close(self) -> None:
        return None

    async def where(self) -> Location:
        model = self._model
        view = self._cell.view or self._cell.see()
        model.touch()  # WHERE feeds the watchdog
        if self._cell.faults_end_runs and model.fault:
            raise RobotFaulted(model.fault)
        return Location(view.x_mm, view.y_mm, view.z_mm, view.yaw_deg)

    async def status(self) -> RobotStatus:
        view = self._cell.view
        state = view.state if view is not None else self._model.state
        return RobotStatus(state.value, status_detail(self._model))

    async def move(self, x_mm: float, y_mm: float, yaw_deg: float, speed_mm_s: float) -> None:
        try:
            self._model.command_move(x_mm, y_mm, self.spec.z_mm, yaw_deg, speed_mm_s)
        except RobotFault as exc:
            raise CommandRefused(str(exc), exc.code) from None

    async def velocity(self, vx_mm_s: float, vy_mm_s: float, wz_deg_s: float = 0.0) -> None:
        try:
            self._model.command_vel(vx_mm_s, vy_mm_s, wz_deg_s)
        except RobotFault as exc:
            raise CommandRefused(str(exc), exc.code) from None

    async def stop(self) -> None:
        self._model.command_stop()

    async def estop(self) -> None:
        self._model.command_estop()

    async def reset(self) -> None:
        self._model.command_reset()


class VirtualJoystick:
    """The joystick as a `ForceSensor`: each read steps the world to the next frame, at t0 + i / rate_hz."""

    def __init__(self, cell: VirtualCell) -> None:
        self._cell = cell
        self._dt = 1.0 / cell.world.config.joystick.rate_hz
        self._t0 = cell.world.t_s
        self._i = 0
        self._latest: VirtualForceReading | None = None

    @property
    def connected(self) -> bool:
        return True

    async def open(self) -> None:
        return None

    async def close(self) -> None:
        return None

    async def set_rate(self, hz: int) -> None:
        raise NotImplementedError("the virtual joystick's rate is its CellConfig's (joystick.rate_hz)")

    async def tare(self) -> None:
        self._cell.world.tare()

    def discard_unread(self) -> int:
        return 0  # the host never falls behind in virtual time

    def latest(self) -> VirtualForceReading | None:
        return self._latest

    async def read(self) -> VirtualForceReading:
        cell = self._cell
        t = self._t0 + self._i * self._dt
        self._i += 1
        cell.world.advance(t)
        if cell.before_sample is not None:
            cell.before_sample(cell.world)
        frame = cell.world.sample_joystick()
        cell.view = cell.see()
        self._latest = VirtualForceReading(frame.seq, frame.fx_g, frame.fy_g, t)
        return self._latest


class VirtualWrist:
    """The wrist DAQ as a `WristDaq`: one output per period of world time, seen by the host through
    the cell's HostTiming (late, or not at all while it stalls; then the newest)."""

    def __init__(self, cell: VirtualCell) -> None:
        self._cell = cell
        self._t = cell.world.t_s
        self._started = False
        self._seq = 0
        self._in_flight: deque[tuple[VirtualWristOutput, _View]] = deque()  # taken, not yet seen by the host
        self._latest: VirtualWristOutput | None = None

    @property
    def connected(self) -> bool:
        return self._cell.world.wrist is not None

    async def open(self) -> None:
        if self._cell.world.wrist is None:
            raise RuntimeError("the world has no wrist: mount one (drivers.sim.wrist.mount_wrist) first")

    async def close(self) -> None:
        return None

    async def set_rate(self, hz: int) -> None:
        raise NotImplementedError("the virtual DAQ's rate is its WristConfig's (rate_hz)")

    def discard_unread(self) -> int:
        n = len(self._in_flight)
        self._in_flight.clear()
        return n

    def latest(self) -> VirtualWristOutput | None:
        return self._latest

    async def sync(self) -> VirtualWristOutput | None:
        """The mark just before the output the host is reading: the host's view is of that instant."""
        if self._latest is None:
            return None
        return VirtualWristOutput((self._latest.seq - 1) % SEQ_MODULO, math.nan, math.nan, math.nan)

    async def read(self) -> VirtualWristOutput:
        cell, world = self._cell, self._cell.world
        if world.wrist is None:
            raise RuntimeError("the world has no wrist: mount one (drivers.sim.wrist.mount_wrist) first")
        period = 1.0 / world.wrist.cfg.rate_hz
        host = cell.host
        while True:
            if self._started:
                self._t += period
                world.advance(self._t)
            self._started = True
            self._take()
            if host.stalled(world.t_s):
                continue  # the host does nothing at all: no WHERE, no watchdog feed
            world.robot.touch()  # the host's WHERE of this loop feeds the watchdog, output or not
            newest = None
            while self._in_flight and world.t_s - self._in_flight[0][0].t_host_s >= host.lag_s - 1e-9:
                newest = self._in_flight.popleft()  # behind the stream: the host skips to the newest
            if newest is not None:
                self._latest, cell.view = newest
                return self._latest

    def _take(self) -> None:
        world = self._cell.world
        frame = world.sample_wrist()
        view = self._cell.see()
        self._in_flight.append((VirtualWristOutput(self._seq, frame.v1_v, frame.v2_v, frame.t_s), view))
        self._seq = (self._seq + 1) % SEQ_MODULO
