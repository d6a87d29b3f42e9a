"""The cell's command-to-motion delay, measured from the run's own commands and positions, and the tracker
that slows its SEEK and BACKOFF to it: a cell three times slower than designed for (a loaded host, a
time-scaled simulator) is traced as cleanly as the designed one."""

from __future__ import annotations

import pytest

from drivers.sim.config import CellConfig, RobotConfig
from fitting.library import get_builtin
from tracking.adjustment import BendCalibration
from tracking.loop_delay import LoopDelay
from tracking.metrics import contour_errors
from tracking.params import TrackingParams
from tracking.types import RunState
from virtual.tracking import run_calibration_virtual, run_virtual


def _arm(delay_s: float, commands: list[tuple[float, float, float]], t_end_s: float) -> LoopDelay:
    """A LoopDelay fed an ideal arm that carries out each (t, vx, vy) `delay_s` later, sampled at 100 Hz."""
    d = LoopDelay()
    x = y = 0.0
    k = 0
    for i in range(int(t_end_s / 0.01)):
        t = i * 0.01
        while k < len(commands) and commands[k][0] <= t + 1e-9:
            d.command(*commands[k])
            k += 1
        # the arm's velocity over (t - 0.01, t] is the command in effect delay_s earlier
        active = [c for c in commands if c[0] <= t - 0.005 - delay_s]
        vx, vy = (active[-1][1], active[-1][2]) if active else (0.0, 0.0)
        x, y = x + 0.01 * vx, y + 0.01 * vy
        d.position(t, x, y)
    return d


@pytest.mark.parametrize("delay_s", [0.02, 0.06, 0.1])
def test_the_delay_of_an_arm_that_reverses_is_measured(delay_s: float) -> None:
    zigzag = [(0.1 * i, 3.0 if i % 2 else -3.0, 10.0) for i in range(10)]  # the normal speed reverses every 0.1 s
    d = _arm(delay_s, zigzag, 1.0)
    assert d.estimate(1.0) == pytest.approx(delay_s, abs=0.011)


def test_the_start_from_rest_is_measured_a_constant_velocity_says_nothing_and_a_move_forgets() -> None:
    assert _arm(0.06, [(0.3, 10.0, 0.0)], 0.9).estimate(0.9) == pytest.approx(0.06, abs=0.011)  # an approach
    d = _arm(0.06, [(0.0, 10.0, 0.0)], 2.0)
    assert d.estimate(2.0) is None  # the start has left the window: every delay fits as well
    d = _arm(0.06, [(0.1 * i, 3.0 if i % 2 else -3.0, 10.0) for i in range(10)], 1.0)
    d.forget()
    assert d.estimate(1.0) is None  # nothing left to measure with


def test_a_move_to_start_is_not_taken_for_a_velocity() -> None:
    """A run that first moves to its start_mm: the MoveTo's 50 mm/s says nothing of the delay, and the
    approach that follows it from rest is measured (its positions had hidden the start, once)."""
    d = LoopDelay()
    d.forget()  # the MoveTo, at t = 0
    for i in range(12):
        d.position(0.01 * i, 5.0 * i * 0.01 * 10, 0.0)  # 50 mm/s toward the start point
    x = 6.0
    d.command(0.12, 0.0, 5.0)  # arrived: the approach, 60 ms to take effect
    for i in range(13, 60):
        t = 0.01 * i
        y = max(0.0, t - 0.12 - 0.06) * 5.0
        d.position(t, x, y)
    assert d.estimate(0.6) == pytest.approx(0.06, abs=0.011)


@pytest.fixture(scope="module")
def calibration() -> BendCalibration:
    outcome = run_calibration_virtual(config=CellConfig(seed=1))
    assert outcome.calibration is not None, outcome.reason
    return outcome.calibration


@pytest.mark.parametrize("latency_s", [0.06, 0.1])
def test_a_slow_cell_is_traced_without_cycling_through_the_band(latency_s: float, calibration: BendCalibration) -> None:
    """With a 60 ms robot the fixed 3 mm/s SEEK and BACKOFF crossed the whole force band within one delay:
    302 corrections over 160 mm of the circle, and points 0.25 mm off. Measured and slowed: a handful."""
    part = get_builtin("circle")
    config = CellConfig(seed=0, robot=RobotConfig(latency_s=latency_s))
    params = TrackingParams(speed_mm_s=10.0, max_length_mm=160.0)
    result = run_virtual(part, params, config=config, calibration=calibration)
    assert result.state is RunState.COMPLETED, result.reason
    assert result.corrections <= 20
    assert contour_errors(result.points_xy, part.curve)["max_error_mm"] <= 0.1
