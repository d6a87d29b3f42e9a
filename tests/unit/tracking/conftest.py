"""Fixtures of the tracking tests: a quiet wrist's calibration, the simulated stick's true bend curve and
jaw poses facing a part. (`calibration`, shared with the cell tests, is in tests/conftest.py.)"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from drivers.sim.config import CellConfig
from drivers.sim.joystick import JoystickPhysics
from drivers.sim.wrist import WristConfig
from fitting.localization import jaw_axes
from fitting.parts import Part
from fitting.segments import hull_boundary
from tracking.adjustment import BendCalibration
from tracking.wrist_calibration import WristCalibration
from virtual.jaw import run_virtual_calibration

QUIET = WristConfig(noise_v=0.0, drift_v_per_s=(0.0, 0.0))  # pure data: importable as well as used here

FacingPose = Callable[..., tuple[float, float, float]]
HullArc = Callable[[Part, float, float], float]


@pytest.fixture(scope="session")
def quiet_calibration() -> WristCalibration:
    """A noise- and drift-free wrist's calibration, for tests of the geometry alone."""
    return run_virtual_calibration(wrist=QUIET)


@pytest.fixture(scope="session")
def true_bend() -> BendCalibration:
    """The simulated stick's own bend curve: what a perfect bend calibration would measure."""
    js = JoystickPhysics(CellConfig().joystick, np.random.default_rng(0))
    f = np.linspace(20.0, 170.0, 31)
    return BendCalibration(f, np.array([js.bend_of_force(v) for v in f]))


def _facing_pose(part: Part, yaw_deg: float, d_mm: float = -30.0, gap_mm: float = 5.0) -> tuple[float, float, float]:
    """A jaw pose at `yaw_deg`, `gap_mm` off the part, whose point d on the jaw faces the contact."""
    hull = hull_boundary(part.curve, ccw=True)
    p = hull.point_at(float(hull.s_at_theta(math.radians(yaw_deg))))
    ux, uy, nx, ny = jaw_axes(yaw_deg)
    return float(p[0] - d_mm * ux - gap_mm * nx), float(p[1] - d_mm * uy - gap_mm * ny), float(yaw_deg)


def _hull_arc_mm(part: Part, yaw_start_deg: float, yaw_end_deg: float) -> float:
    """The true contact movement along the hull between two jaw yaws."""
    hull = hull_boundary(part.curve, ccw=True)
    a, b = hull.s_at_theta(np.radians([yaw_start_deg, yaw_end_deg]))
    return float(b - a)


@pytest.fixture
def facing_pose() -> FacingPose:
    """`facing_pose(part, yaw_deg, d_mm=-30, gap_mm=5)`: a jaw pose facing the part at that yaw."""
    return _facing_pose


@pytest.fixture
def hull_arc_mm() -> HullArc:
    """`hull_arc_mm(part, yaw_start_deg, yaw_end_deg)`: the true contact movement along the hull."""
    return _hull_arc_mm
