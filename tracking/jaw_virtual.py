"""Jaw procedures in virtual time over a `World`: fast, deterministic, no I/O.

Each loop advances the world by one wrist output period, samples the wrist and the robot (as WHERE and
STATE would report them), feeds the procedure, and applies its command to the robot model. A command
the controller refuses, or running past the time limit, stops the procedure and halts the robot.

`HostTiming` models a host that reads the line late (a loaded PC, or a time-scaled cell, where a few
wall milliseconds are many world ones): each sample reaches the procedure `lag_s` after it was taken,
and the host may stall now and then, doing nothing at all (no command, so no watchdog feed either);
after a stall it goes on from the newest sample, as the real-time runner skips ahead. The robot's own
command latency is the world's.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drivers.sim.config import CellConfig
from drivers.sim.robot import RobotFault, RobotState
from drivers.sim.world import World
from drivers.sim.wrist import WristConfig, mount_wrist
from fitting.localization import jaw_axes
from fitting.parts import Part, part_from_json
from tracking.jaw_motion import JawProcedure, WristSample
from tracking.types import Halt, MoveTo, RunState, Step, Velocity
from tracking.wrist_calibration import CalibrationParams, CalibrationProcedure, CalibrationSetup, WristCalibration

# The calibration's immobilised part (Figure 4): a 40 mm disc; the jaw at yaw 0 touches its lowest point.
FIXTURE_SPEC: dict[str, Any] = {"name": "wrist-fixture", "kind": "circle", "center_mm": [400.0, 40.0],
                                "radius_mm": 20.0}


@dataclass(frozen=True)
class HostTiming:
    """When the host sees each sample: `lag_s` after it was taken, and not at all while stalled; a stall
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


def wrist_world(part: Part | None, config: CellConfig | None = None, wrist: WristConfig | None = None) -> World:
    world = World(config, part)
    mount_wrist(world, wrist)
    return world


def sample_of(world: World) -> WristSample:
    frame = world.sample_wrist()
    x, y, _, yaw = world.robot.measured()
    return WristSample(frame.t_s, frame.v1_v, frame.v2_v, x, y, yaw, world.robot.state is RobotState.IDLE)


def apply_command(world: World, command: object) -> None:
    robot = world.robot
    if isinstance(command, MoveTo):
        robot.command_move(command.x_mm, command.y_mm, robot.cfg.z_mm, command.yaw_deg, command.speed_mm_s)
    elif isinstance(command, Velocity):
        robot.command_vel(command.vx_mm_s, command.vy_mm_s, command.wz_deg_s)
    elif isinstance(command, Halt):
        robot.command_stop()


def run_procedure_virtual(
    world: World,
    procedure: JawProcedure,
    *,
    max_time_s: float = 7200.0,
    on_event: Callable[[Any], None] | None = None,
    host: HostTiming | None = None,
) -> JawProcedure:
    """Run a procedure to its end in world time; the robot is halted whatever happens."""
    if world.wrist is None:
        raise ValueError("the world has no wrist: mount one (drivers.sim.wrist.mount_wrist) first")
    host = host or HostTiming()
    period = 1.0 / world.wrist.cfg.rate_hz
    deadline = world.t_s + max_time_s
    robot = world.robot
    t = world.t_s
    in_flight: deque[WristSample] = deque()  # taken, not yet seen by the host
    try:
        while procedure.state is RunState.RUNNING:
            in_flight.append(sample_of(world))
            step = Step()
            if not host.stalled(world.t_s):
                robot.touch()  # the runner's WHERE of every loop feeds the controller's watchdog
                newest = None
                while in_flight and world.t_s - in_flight[0].t_s >= host.lag_s - 1e-9:
                    newest = in_flight.popleft()  # behind the stream: the runner skips to the newest
                if newest is not None:
                    step = procedure.feed(newest)
            if step.command is not None:
                if not isinstance(step.command, Velocity):
                    in_flight.clear()  # the real runner drops the outputs queued before a motion command
                try:
                    apply_command(world, step.command)
                except RobotFault as exc:
                    step = procedure.abort(f"the controller refused a command: {exc} (code {exc.code})")
                    robot.command_stop()
            if on_event is not None:
                for event in step.events:
                    on_event(event)
            if procedure.state is not RunState.RUNNING:
                break
            t += period
            world.advance(t)
            if world.t_s >= deadline:
                step = procedure.abort(f"time limit: {max_time_s:.0f} s of world time")
                if on_event is not None:
                    for event in step.events:
                        on_event(event)
    finally:
        robot.command_stop()
        world.advance(world.t_s + 0.1)
    return procedure


def calibration_fixture() -> tuple[Part, CalibrationSetup]:
    """The fixture part and where the jaw, at yaw 0, touches it."""
    part = part_from_json(FIXTURE_SPEC)
    cx, cy = FIXTURE_SPEC["center_mm"]
    _, _, nx, ny = jaw_axes(0.0)
    r = FIXTURE_SPEC["radius_mm"]
    return part, CalibrationSetup((cx - r * nx, cy - r * ny), 0.0)


def run_virtual_calibration(
    config: CellConfig | None = None,
    wrist: WristConfig | None = None,
    params: CalibrationParams | None = None,
    *,
    world: World | None = None,
    on_event: Callable[[Any], None] | None = None,
) -> WristCalibration:
    """Calibrate the simulated wrist against the fixture (§2.2); raises RuntimeError if it fails."""
    fixture, setup = calibration_fixture()
    if world is None:
        world = wrist_world(fixture, config, wrist)
    else:
        world.set_part(fixture)
    procedure = run_procedure_virtual(world, CalibrationProcedure(setup, params), on_event=on_event)
    if procedure.state is not RunState.COMPLETED:
        raise RuntimeError(f"wrist calibration failed: {procedure.reason}")
    return procedure.result
