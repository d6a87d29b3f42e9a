"""One simulated world: a motionless part, the robot, and the sensor on the robot.

The robot and the joystick are two views of it: the stick's top is wherever the robot is. The world
never reads a clock: it is advanced to a time by whoever runs it, either a virtual-time loop (fast,
no I/O) or the real-time cell behind the pty and TCP servers. Every random draw comes from one seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from drivers.sim.config import CellConfig
from drivers.sim.joystick import Contact, JoystickPhysics
from drivers.sim.robot import RobotModel
from fitting.parts import Part

if TYPE_CHECKING:
    from drivers.sim.wrist import WristFrame, WristPhysics


@dataclass(frozen=True)
class JoystickFrame:
    """One sensor sample as it goes on the wire: sequence number and force (g)."""

    seq: int
    t_s: float
    fx_g: float
    fy_g: float


class World:
    def __init__(self, config: CellConfig | None = None, part: Part | None = None) -> None:
        self.config = config or CellConfig()
        seeds = np.random.SeedSequence(self.config.seed).spawn(3)
        self.robot = RobotModel(self.config.robot, np.random.default_rng(seeds[0]))
        self.joystick = JoystickPhysics(self.config.joystick, np.random.default_rng(seeds[1]))
        self.rng_extra = np.random.default_rng(seeds[2])  # for other tools (the wrist)
        self.part = part
        self._seq = 0
        self.wrist: WristPhysics | None = None  # the jaw on its 2-axis wrist: drivers.sim.wrist.mount_wrist
        # Called with the target time before each advance (the state stream samples its ticks on the
        # way: it may step the robot itself, never through advance()).
        self.before_advance: Callable[[float], None] | None = None

    @property
    def t_s(self) -> float:
        """World time, the robot model's clock."""
        return self.robot.t_s

    def set_part(self, part: Part | None) -> None:
        self.part = part

    def advance(self, t_s: float) -> None:
        if self.before_advance is not None:
            self.before_advance(t_s)
        self.robot.advance(t_s)

    def contacts(self) -> list[Contact]:
        r = self.robot
        curve = self.part.curve if self.part else None
        return self.joystick.contacts(curve, r.x_mm, r.y_mm, r.vx_mm_s, r.vy_mm_s)

    def true_force(self) -> tuple[float, float]:
        return self.joystick.true_force(self.contacts())

    def sample_joystick(self) -> JoystickFrame:
        """Read the sensor now; the sequence number is 16 bits and wraps."""
        fx, fy = self.joystick.reading(*self.true_force())
        frame = JoystickFrame(self._seq, self.t_s, fx, fy)
        self._seq = (self._seq + 1) & 0xFFFF
        return frame

    def lose_joystick_frames(self, n: int) -> None:
        """`n` frames the sensor took that never reach the line: a gap in seq, as on a real sensor."""
        self._seq = (self._seq + n) & 0xFFFF

    def tare(self) -> None:
        """Zero the sensor: the drift offset goes; a tare under load is refused by the caller."""
        self.joystick.offset_g = (0.0, 0.0)

    def sample_wrist(self) -> WristFrame:
        """Read the wrist's two channels now, for the robot's pose (the jaw must be mounted)."""
        if self.wrist is None:
            raise RuntimeError("no wrist on this world: mount one with drivers.sim.wrist.mount_wrist(world)")
        r = self.robot
        return self.wrist.sample(self.part, r.t_s, r.x_mm, r.y_mm, r.yaw_deg)
