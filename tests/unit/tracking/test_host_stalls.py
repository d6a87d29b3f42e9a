"""The one loop (tracking.drive) against a host that stalls and an arm that stops on its own, in virtual
time: a robot with protocol 1.1's lease and stop record over the simulator's world (the world's own
lease: RobotModel.command_vel_leased), and a sensor the host stops reading for a while, as a frozen
service would. Outcomes asserted: a lease stop after a stall is renewed and the run completes on the
part; a fault or an ESTOP ends the run failed with its reason; a run that makes no progress ends
failed, robot stopped, whatever the core; a frame the stream cannot place is counted and never fed."""

from __future__ import annotations

import math
from typing import Any

import pytest

from drivers.adept_codec import Location, RobotStatus
from drivers.errors import PositionUnavailable
from drivers.interfaces import StopRecord, StreamedRobot
from drivers.sim.config import CellConfig
from drivers.sim.virtual import VirtualCell, VirtualForceReading
from drivers.sim.world import World
from drivers.spec import RobotSpec
from fitting.library import get_builtin
from tracking.calibration import CalibrationParams, CalibrationProcedure, fixture_part
from tracking.cores import TrackerCore
from tracking.drive import DriveStats, ForceSamples, WristSamples, drive
from tracking.metrics import contour_errors
from tracking.params import TrackingParams
from tracking.result import ResultCollector
from tracking.runner import tracking_result
from tracking.tracker import Tracker
from tracking.types import RunState
from tracking.wrist_calibration import CalibrationProcedure as WristCalibration
from tracking.wrist_calibration import calibration_fixture
from virtual.jaw import wrist_world
from virtual.loop import run_now

CIRCLE = get_builtin("circle")
START = (380.0 - 45.0 - 8.0, 0.0)  # 8 mm outside the circle's left edge


class WorldStream:
    """A PositionStream over the virtual world: the pose of the frame being read (what interpolating the
    stream at the frame's time gives, exactly), the model's stop record; every `unpaired_every`-th frame
    cannot be placed."""

    def __init__(self, cell: VirtualCell, unpaired_every: int = 0) -> None:
        self.cell = cell
        self.unpaired_every = unpaired_every
        self.asked = 0
        self.placed: list[tuple[float, float, float]] = []  # (t, x, y) of each frame placed

    async def location_at(self, t_host_s: float) -> Location:
        self.asked += 1
        if self.unpaired_every and self.asked % self.unpaired_every == 0:
            raise PositionUnavailable("lines missing", "gap")
        view = self.cell.view or self.cell.see()
        self.placed.append((t_host_s, view.x_mm, view.y_mm))
        return Location(view.x_mm, view.y_mm, view.z_mm, view.yaw_deg)

    @property
    def stop_record(self) -> StopRecord:
        model = self.cell.world.robot
        return StopRecord(model.stop_n, model.stop_reason)


class LeasedRobot:
    """The virtual robot as a 1.1 controller: each velocity is leased (the world's lease), positions
    come from a WorldStream. `frozen` makes it accept commands and never move (and, for a jaw
    procedure that waits for rest, say MOVING forever: a controller that hangs mid-motion)."""

    def __init__(self, cell: VirtualCell, *, lease_ms: int = 30, stream: WorldStream | None = None,
                 frozen: bool = False) -> None:
        self.cell = cell
        self.inner = cell.robot
        self.lease_ms = lease_ms
        self.stream = stream
        self.frozen = frozen
        self.grant_ms = lease_ms
        self.velocities: list[float] = []  # world time of each VEL
        self.stops = 0

    spec = property(lambda self: self.inner.spec)  # type: ignore[misc]
    connected = property(lambda self: True)  # type: ignore[misc]
    velocity_hold_s = property(lambda self: self.grant_ms / 1000.0)  # type: ignore[misc]
    positions = property(lambda self: self.stream)  # type: ignore[misc]
    clock_rate = property(lambda self: 1.0)  # type: ignore[misc]

    async def connect(self) -> str:
        return "leased virtual"

    async def close(self) -> None:
        return None

    async def where(self) -> Location:
        return await self.inner.where()

    async def status(self) -> RobotStatus:
        if self.frozen:
            return RobotStatus("MOVING", "moving to target")
        return await self.inner.status()

    async def move(self, x_mm: float, y_mm: float, yaw_deg: float, speed_mm_s: float) -> None:
        if not self.frozen:
            await self.inner.move(x_mm, y_mm, yaw_deg, speed_mm_s)

    async def velocity(self, vx_mm_s: float, vy_mm_s: float, wz_deg_s: float = 0.0) -> None:
        self.velocities.append(self.cell.world.t_s)
        if not self.frozen:
            self.grant_ms = self.cell.world.robot.command_vel_leased(vx_mm_s, vy_mm_s, wz_deg_s, self.lease_ms)

    async def stop(self) -> None:
        self.stops += 1
        await self.inner.stop()

    async def estop(self) -> None:
        await self.inner.estop()

    async def reset(self) -> None:
        await self.inner.reset()


class StallingJoystick:
    """The virtual joystick as a host that stops reading for `stall_s` at each time in `at_s`: the world
    runs on, no command goes out, and the host then goes on from the newest frame."""

    def __init__(self, cell: VirtualCell, at_s: tuple[float, ...], stall_s: float) -> None:
        self.inner = cell.joystick
        self.windows = [(t, t + stall_s) for t in at_s]
        self.stalled_frames = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    async def read(self) -> VirtualForceReading:
        reading = await self.inner.read()
        while any(a <= reading.t_host_s < b for a, b in self.windows):
            self.stalled_frames += 1
            reading = await self.inner.read()
        return reading


def _track(cell: VirtualCell, robot: Any, joystick: Any, *, max_length_mm: float = 60.0,
           stall_s: float | None = 5.0) -> tuple[Tracker, ResultCollector, DriveStats]:
    params = TrackingParams(speed_mm_s=10.0, aim_mm=(380.0, 0.0), start_mm=START, max_length_mm=max_length_mm)
    tracker = Tracker(params, None, cell.world.config.joystick.tip_radius_mm,
                      robot_max_speed_mm_s=robot.spec.max_speed_mm_s)
    collector = ResultCollector(None)
    stats = run_now(drive(TrackerCore(tracker), ForceSamples(joystick), robot, cell.clock, on_events=collector.add,
                          io_timeout_s=None, time_limit_s=600.0, stall_s=stall_s))
    return tracker, collector, stats


def _circle_cell(**kwargs: Any) -> VirtualCell:
    cell = VirtualCell(World(CellConfig(seed=3), CIRCLE), **kwargs)
    cell.world.robot.x_mm, cell.world.robot.y_mm = START
    return cell


def test_the_leased_robot_is_a_streamed_robot() -> None:
    cell = _circle_cell()
    assert isinstance(LeasedRobot(cell, stream=WorldStream(cell)), StreamedRobot)


def test_a_stall_is_a_lease_stop_the_loop_renews_and_the_run_completes_on_the_part() -> None:
    quiet = _circle_cell()
    q_tracker, q_points, _ = _track(quiet, LeasedRobot(quiet, stream=WorldStream(quiet)), quiet.joystick)
    assert q_tracker.state is RunState.COMPLETED, q_tracker.reason
    quiet_error = contour_errors([(p.x_mm, p.y_mm) for p in q_points.points], CIRCLE.curve)["max_error_mm"]

    cell = _circle_cell()
    robot = LeasedRobot(cell, stream=WorldStream(cell))
    joystick = StallingJoystick(cell, at_s=(1.0, 3.0, 5.0), stall_s=0.4)  # approach, then twice in contact
    tracker, points, stats = _track(cell, robot, joystick)

    assert joystick.stalled_frames >= 3 * 39
    assert stats.arm_stops == ["lease", "lease", "lease"]  # the arm stopped itself at each stall, for its lease
    assert stats.renewals > 0
    result = tracking_result(tracker, points, stats, calibrated=False)  # what the run's figures report
    assert result.arm_stop_counts() == {"lease": 3} and result.renewals == stats.renewals
    for t0 in (1.4, 3.4, 5.4):  # after each stall the velocity went out again at the first frame
        assert any(t0 - 1e-9 <= t <= t0 + 0.011 for t in robot.velocities)
    assert tracker.state is RunState.COMPLETED, tracker.reason
    errors = contour_errors([(p.x_mm, p.y_mm) for p in points.points], CIRCLE.curve)
    assert errors["max_error_mm"] <= quiet_error + 0.05  # a stall costs no accuracy


@pytest.mark.parametrize(("inject", "reason"), [
    (lambda robot: robot.inject_fault("joint 2 following error"), "fault"),
    (lambda robot: robot.command_estop(), "estop"),
])
def test_a_fault_or_an_estop_ends_the_run_failed_with_its_reason(inject: Any, reason: str) -> None:
    injected = []

    def hook(world: World) -> None:
        if world.t_s >= 2.0 and not injected:
            injected.append(world.t_s)
            inject(world.robot)

    cell = _circle_cell(before_sample=hook)
    robot = LeasedRobot(cell, stream=WorldStream(cell))
    tracker, _, stats = _track(cell, robot, cell.joystick)
    assert tracker.state is RunState.FAILED
    assert tracker.reason.startswith(f"robot fault: the arm stopped itself: {reason}")
    assert stats.arm_stops == [reason] and stats.t_s < 2.05  # within a frame or two of the stop
    assert robot.stops >= 1  # STOP on the way out


def test_a_frame_the_stream_cannot_place_is_counted_and_never_fed() -> None:
    cell = _circle_cell()
    stream = WorldStream(cell, unpaired_every=4)
    fed: list[tuple[float, float, float]] = []

    class Watching(TrackerCore):
        def feed(self, sample: Any) -> Any:
            fed.append((sample.t_s, sample.x_mm, sample.y_mm))
            return super().feed(sample)

    params = TrackingParams(speed_mm_s=10.0, aim_mm=(380.0, 0.0), start_mm=START, max_length_mm=20.0)
    tracker = Tracker(params, None, 2.5, robot_max_speed_mm_s=500.0)
    stats = run_now(drive(Watching(tracker), ForceSamples(cell.joystick), LeasedRobot(cell, stream=stream),
                          cell.clock, on_events=lambda evs: None, io_timeout_s=None, time_limit_s=600.0))
    assert tracker.state is RunState.COMPLETED, tracker.reason
    assert stats.unpaired == stream.asked // 4 and stats.unpaired >= 50
    assert stats.samples == len(fed) == stream.asked - stats.unpaired
    # each sample fed carries the pose of its own frame: the one placed for it, at its time
    assert [(x, y) for _, x, y in fed] == [(x, y) for _, x, y in stream.placed]
    assert [t for t, _, _ in fed] == pytest.approx([t for t, _, _ in stream.placed], abs=1e-9)


def _frozen_tracker() -> tuple[Any, Any, Any, Any]:
    cell = _circle_cell()
    params = TrackingParams(speed_mm_s=10.0, aim_mm=(380.0, 0.0), start_mm=START)
    core = TrackerCore(Tracker(params, None, 2.5, robot_max_speed_mm_s=500.0))
    return core, ForceSamples(cell.joystick), LeasedRobot(cell, stream=WorldStream(cell), frozen=True), cell


def _frozen_bend() -> tuple[Any, Any, Any, Any]:
    params = CalibrationParams(directions_deg=(180.0,)).validate()
    cell = VirtualCell(World(CellConfig(seed=2), fixture_part(params)))
    return CalibrationProcedure(params), ForceSamples(cell.joystick), LeasedRobot(cell, frozen=True), cell


def _frozen_wrist() -> tuple[Any, Any, Any, Any]:
    fixture, setup = calibration_fixture()
    cell = VirtualCell(wrist_world(fixture))
    return WristCalibration(setup), WristSamples(cell.wrist), LeasedRobot(cell, frozen=True), cell


@pytest.mark.parametrize("make", [_frozen_tracker, _frozen_bend, _frozen_wrist], ids=["tracker", "bend", "wrist"])
def test_a_procedure_that_makes_no_progress_ends_failed_with_the_robot_stopped(make: Any) -> None:
    """An arm that takes every command and never moves (the controller stopped it and nothing renews it):
    the core never gets anywhere, and the loop ends it after `stall_s` without progress."""
    core, source, robot, cell = make()
    events: list[Any] = []
    stats = run_now(drive(core, source, robot, cell.clock, on_events=events.extend, io_timeout_s=None,
                          time_limit_s=3600.0, stall_s=2.0))
    state = getattr(core, "state", None) or core.tracker.state
    reason = getattr(core, "reason", None) or core.tracker.reason
    assert state is RunState.FAILED
    assert reason.startswith("stalled: no progress for 2 s"), reason
    assert 2.0 <= stats.t_s <= 2.0 + 30.0  # ended soon after the stall began, not at the time limit
    assert robot.stops >= 1
    assert math.isfinite(stats.t_s)


def test_the_virtual_robot_holds_velocities_without_a_lease() -> None:
    """The virtual backend's lease is a no-op: nothing to renew, so virtual runs are unchanged."""
    cell = _circle_cell()
    assert isinstance(cell.robot, StreamedRobot)
    assert cell.robot.velocity_hold_s is None and cell.robot.positions is None
    assert isinstance(cell.robot.spec, RobotSpec)
