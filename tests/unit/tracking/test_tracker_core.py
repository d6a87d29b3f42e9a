"""The sans-I/O tracker core fed by hand: modes, commands, closing, limits, safety and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tracking.params import ESTIMATORS, TrackingParams
from tracking.tracker import Tracker
from tracking.types import (
    ContactPoint,
    Finished,
    Halt,
    Mode,
    ModeChange,
    MoveTo,
    RunState,
    Sample,
    TangentUpdate,
    Velocity,
)

R_TIP = 2.5


def feed_all(tracker: Tracker, samples: list[Sample]) -> list:
    steps = [tracker.feed(s) for s in samples]
    return steps


def events_of(steps: list, kind: type) -> list:
    return [e for st in steps for e in st.events if isinstance(e, kind)]


def touch(tracker: Tracker, t: float = 0.0, f: tuple[float, float] = (-80.0, 0.0), xy=(300.0, 0.0)):
    """Approach one sample, then the first contact: the part lies toward +x (force points -x)."""
    tracker.feed(Sample(t, 0.0, 0.0, xy[0] - 0.1, xy[1]))
    return tracker.feed(Sample(t + 0.01, f[0], f[1], xy[0], xy[1]))


# -- bad input: a clear error naming the problem, and nothing starts ---------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"speed_mm_s": 0.0}, "speed_mm_s"),
        ({"speed_mm_s": -5.0}, "speed_mm_s"),
        ({"speed_mm_s": float("nan")}, "speed_mm_s"),
        ({"speed_mm_s": 501.0}, "above the robot's limit"),
        ({"speed_mm_s": 5.0, "k": 2}, "k=2"),
        ({"speed_mm_s": 5.0, "k": 3.5}, "k=3.5"),
        ({"speed_mm_s": 5.0, "estimator": "magic"}, "unknown estimator 'magic'"),
        ({"speed_mm_s": 5.0, "force_low_g": 90.0}, "force_low_g"),
        ({"speed_mm_s": 5.0, "contact_normal": "guess"}, "contact_normal"),
        ({"speed_mm_s": 5.0, "start_mm": (float("inf"), 0.0)}, "start_mm"),
        ({"speed_mm_s": 5.0, "max_length_mm": 0.0}, "max_length_mm"),
    ],
)
def test_bad_parameters_are_refused_before_anything_starts(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Tracker(TrackingParams(**kwargs))


def test_robot_limit_comes_from_the_cell() -> None:
    Tracker(TrackingParams(speed_mm_s=400.0), robot_max_speed_mm_s=500.0)
    with pytest.raises(ValueError, match="above the robot's limit of 300"):
        Tracker(TrackingParams(speed_mm_s=400.0), robot_max_speed_mm_s=300.0)


def test_params_json_round_trip_and_unknown_field() -> None:
    p = TrackingParams(speed_mm_s=7.0, estimator="paper", start_mm=(300.0, 5.0))
    assert TrackingParams.from_json(p.to_json()) == p
    with pytest.raises(ValueError, match="unknown tracking parameter"):
        TrackingParams.from_json({"speed_mm_s": 1.0, "sped": 2})


def test_bad_samples_raise() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0))
    with pytest.raises(ValueError, match="fx_g"):
        tr.feed(Sample(0.0, float("nan"), 0.0, 300.0, 0.0))
    tr.feed(Sample(1.0, 0.0, 0.0, 300.0, 0.0))
    with pytest.raises(ValueError, match="backwards"):
        tr.feed(Sample(0.5, 0.0, 0.0, 300.0, 0.0))


# -- approach and the three modes ------------------------------------------------------------------
def test_approach_heads_for_the_aim_point_then_tracks_along_the_tangent() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0, estimator="paper", aim_mm=(400.0, 0.0)))
    step = tr.feed(Sample(0.0, 0.0, 0.0, 300.0, 0.0))
    assert isinstance(step.command, Velocity)
    assert (step.command.vx_mm_s, step.command.vy_mm_s) == pytest.approx((5.0, 0.0))
    assert tr.mode is Mode.APPROACH
    step = tr.feed(Sample(0.01, -80.0, 0.0, 300.05, 0.0))
    assert tr.mode is Mode.TRACK
    assert any(isinstance(e, ModeChange) and e.mode is Mode.TRACK for e in step.events)
    assert any(isinstance(e, TangentUpdate) for e in step.events)
    # footnote 2: f x T > 0, so with the part on +x the tracker goes -y (counter-clockwise round it)
    v = step.command
    assert isinstance(v, Velocity)
    assert v.vy_mm_s < 0 and abs(v.vx_mm_s) < 1e-9


def test_start_point_comes_first_by_a_move() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0, start_mm=(310.0, 20.0), approach_deg=0.0))
    step = tr.feed(Sample(0.0, 0.0, 0.0, 300.0, 0.0))
    assert step.command == MoveTo(310.0, 20.0, 0.0, 50.0)
    assert tr.feed(Sample(0.01, 0.0, 0.0, 305.0, 10.0)).command is None  # on its way: nothing new
    step = tr.feed(Sample(0.02, 0.0, 0.0, 310.0, 20.0))
    assert isinstance(step.command, Velocity) and step.command.vx_mm_s == pytest.approx(5.0)


def test_touching_on_the_way_to_the_start_fails() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0, start_mm=(310.0, 20.0)))
    tr.feed(Sample(0.0, 0.0, 0.0, 300.0, 0.0))
    step = tr.feed(Sample(0.01, 30.0, 0.0, 301.0, 1.0))
    assert isinstance(step.command, Halt) and tr.state is RunState.FAILED
    assert "on the way to start_mm" in tr.reason


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_seek_moves_toward_the_part_and_backoff_away(estimator: str) -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0, estimator=estimator))
    touch(tr)
    t = 0.02
    steps = []
    for _ in range(3):  # the band decision takes the median of three readings
        steps.append(tr.feed(Sample(t, 0.0, 0.0, 300.0, -0.01)))
        t += 0.01
    assert tr.mode is Mode.SEEK
    seek = [s.command for s in steps if isinstance(s.command, Velocity)][-1]
    assert seek.vx_mm_s > 0  # toward +x, where the part is
    for _ in range(3):
        steps.append(tr.feed(Sample(t, -160.0, 0.0, 300.0, -0.02)))
        t += 0.01
    assert tr.mode is Mode.BACKOFF
    back = [s.command for s in steps if isinstance(s.command, Velocity)][-1]
    assert back.vx_mm_s < 0  # away from the part
    for _ in range(3):
        steps.append(tr.feed(Sample(t, -80.0, 0.0, 300.0, -0.03)))
        t += 0.01
    assert tr.mode is Mode.TRACK
    kinds = [(e.previous, e.mode) for e in events_of(steps, ModeChange)]
    assert kinds == [(Mode.TRACK, Mode.SEEK), (Mode.SEEK, Mode.BACKOFF), (Mode.BACKOFF, Mode.TRACK)]
    assert events_of(steps[-3:], TangentUpdate), "a tangent update when the force is back in the band"
    assert tr.corrections == 1


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_a_zero_reading_that_ends_a_backoff_does_not_turn_the_heading(estimator: str) -> None:
    """The median of three ends a BACKOFF on a reading of no force at all (seen at x10 just after a
    hard first touch): that reading has no direction, and the SEEK after it must still head in."""
    tr = Tracker(TrackingParams(speed_mm_s=5.0, estimator=estimator))
    touch(tr)  # the part lies toward +x: the heading is -90 degrees
    t, steps = 0.02, []
    for fx in (-160.0, -160.0, -60.0, 0.0, 0.0):
        steps.append(tr.feed(Sample(t, fx, 0.0, 300.0, -0.01)))
        t += 0.01
    modes = [(e.previous, e.mode) for e in events_of(steps, ModeChange)]
    assert modes == [(Mode.TRACK, Mode.BACKOFF), (Mode.BACKOFF, Mode.TRACK), (Mode.TRACK, Mode.SEEK)]
    assert math.degrees(tr.theta_rad) == pytest.approx(-90.0, abs=5.0)
    seek = steps[-1].command
    assert isinstance(seek, Velocity)
    assert math.degrees(math.atan2(seek.vy_mm_s, seek.vx_mm_s)) == pytest.approx(0.0, abs=20.0)  # into the part


def test_one_noisy_reading_does_not_switch_modes() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0))
    touch(tr)
    tr.feed(Sample(0.02, -80.0, 0.0, 300.0, 0.0))
    tr.feed(Sample(0.03, -30.0, 0.0, 300.0, -0.01))
    tr.feed(Sample(0.04, -80.0, 0.0, 300.0, -0.02))
    assert tr.mode is Mode.TRACK


# -- safety ------------------------------------------------------------------------------------------
def test_force_above_the_safety_level_for_too_long_fails_with_a_halt() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0, overforce_s=0.3))
    touch(tr)
    t, step = 0.02, None
    while tr.state is RunState.RUNNING and t < 2.0:
        step = tr.feed(Sample(t, -170.0, 0.0, 300.0, 0.0))
        t += 0.01
    assert tr.state is RunState.FAILED and "force above 168 g" in tr.reason
    assert isinstance(step.command, Halt)
    assert next(e for e in step.events if isinstance(e, Finished)).state is RunState.FAILED
    assert 0.3 < t - 0.02 < 0.4
    assert tr.feed(Sample(t, -170.0, 0.0, 300.0, 0.0)).command is None  # done: nothing more


def test_a_host_stall_while_pressed_gives_the_backoff_its_full_overforce_time() -> None:
    """A stalled host (the controller's lease stopped the arm) sees the stick still pressed 4 s later:
    the clock restarts, and only a back-off that fails for overforce_s from then fails the run."""
    tr = Tracker(TrackingParams(speed_mm_s=5.0, overforce_s=0.5))
    touch(tr)
    tr.feed(Sample(0.02, -170.0, 0.0, 300.0, 0.0))
    step = tr.feed(Sample(4.02, -170.0, 0.0, 300.0, 0.0))  # the next frame the host saw
    assert tr.state is RunState.RUNNING and tr.mode is Mode.BACKOFF
    assert isinstance(step.command, Velocity) and step.command.vx_mm_s < 0  # away from the part
    t = 4.03
    while tr.state is RunState.RUNNING and t < 6.0:
        tr.feed(Sample(t, -170.0, 0.0, 300.0, 0.0))  # the back-off relieves nothing
        t += 0.01
    assert tr.state is RunState.FAILED and "force above 168 g" in tr.reason
    assert 0.5 < t - 4.02 < 0.6


def test_losing_contact_for_good_fails() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0, lost_contact_mm=4.0))
    touch(tr)
    t, x = 0.02, 300.0
    while tr.state is RunState.RUNNING and x < 320.0:
        step = tr.feed(Sample(t, 0.0, 0.0, x, 0.0))
        t, x = t + 0.01, x + 0.05
    assert tr.state is RunState.FAILED and "contact lost" in tr.reason
    assert isinstance(step.command, Halt)
    # 4 mm of seeking plus the arm's stopping run, 0.1 s at the 2 mm/s it tracked at (no fit yet)
    assert 304.2 < x < 304.4


def test_approach_that_finds_nothing_fails() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0, max_approach_mm=10.0, approach_deg=0.0))
    x, t = 300.0, 0.0
    while tr.state is RunState.RUNNING:
        tr.feed(Sample(t, 0.0, 0.0, x, 0.0))
        x, t = x + 0.5, t + 0.01
    assert "no contact within 10 mm" in tr.reason


def test_abort_stops_with_a_halt() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0))
    touch(tr)
    step = tr.abort(0.5, "stopped by request")
    assert isinstance(step.command, Halt) and tr.state is RunState.STOPPED
    assert tr.abort(0.6, "again").command is None


# -- a synthetic circle fed open loop: closing, limits, adjusted points --------------------------------
def circle_samples(radius_mm: float, force_g: float = 80.0, turns: float = 1.3, ds_mm: float = 0.05):
    """Robot on the circle r_part + r_tip, force along the outward normal; starts at the leftmost point."""
    c = np.array([380.0, 0.0])
    rho = radius_mm + R_TIP
    n = int(turns * 2 * math.pi * rho / ds_mm)
    out = [Sample(0.0, 0.0, 0.0, c[0] - rho - 1.0, 0.0)]
    for i in range(n):
        a = math.pi + i * ds_mm / rho
        nx, ny = math.cos(a), math.sin(a)
        out.append(Sample(0.01 * (i + 1), force_g * nx, force_g * ny, c[0] + rho * nx, c[1] + rho * ny))
    return out


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_the_contour_closes_after_one_full_turn(estimator: str) -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0, estimator=estimator))
    samples = circle_samples(30.0)
    steps = []
    for s in samples:
        steps.append(tr.feed(s))
        if tr.done:
            break
    assert tr.state is RunState.COMPLETED and "closed" in tr.reason
    assert isinstance(steps[-1].command, Halt)
    assert 2 * math.pi * 32.5 < tr.s_mm < 2 * math.pi * 32.5 + 3.0
    pts = np.array([(e.x_mm, e.y_mm) for e in events_of(steps, ContactPoint)])
    d = np.hypot(pts[:, 0] - 380.0, pts[:, 1]) - 30.0  # uncalibrated, delta = 0: raw = robot - r n
    assert np.max(np.abs(d)) < 0.01
    assert tr.turning_rad == pytest.approx(2 * math.pi, abs=0.3)


def test_length_and_time_limits_end_the_run() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0, max_length_mm=20.0))
    for s in circle_samples(30.0):
        tr.feed(s)
        if tr.done:
            break
    assert tr.state is RunState.COMPLETED and "length limit of 20 mm" in tr.reason
    assert 20.0 <= tr.s_mm < 20.3
    tr = Tracker(TrackingParams(speed_mm_s=5.0, max_time_s=3.0))
    last = None
    for s in circle_samples(30.0):
        last = s
        tr.feed(s)
        if tr.done:
            break
    assert "time limit of 3 s" in tr.reason and last.t_s == pytest.approx(3.0, abs=0.011)


def test_saturated_readings_give_no_points() -> None:
    tr = Tracker(TrackingParams(speed_mm_s=5.0))
    steps = [tr.feed(s) for s in circle_samples(30.0, force_g=169.0, turns=0.05)]
    assert not events_of(steps, ContactPoint)


def test_the_direct_lapack_calls_match_numpy_to_the_bit_and_refuse_singular_systems() -> None:
    from tracking.estimators import _lstsq, _solve

    rng = np.random.default_rng(7)
    for _ in range(200):
        m, n = int(rng.integers(3, 12)), int(rng.integers(2, 4))
        u = np.sort(rng.uniform(-0.5, 0.5, m))
        a = np.column_stack([u * u, u, np.ones_like(u)][3 - n:])
        b = rng.normal(size=m)
        assert np.array_equal(_lstsq(a, b), np.linalg.lstsq(a, b, rcond=None)[0])
        assert np.array_equal(_solve(a.T @ a, a.T @ b), np.linalg.solve(a.T @ a, a.T @ b))
    with pytest.raises(np.linalg.LinAlgError):
        _solve(np.zeros((3, 3)), np.ones(3))


@pytest.mark.parametrize("lookback", [1, 32])
def test_the_fit_window_found_from_the_newest_bins_is_the_full_scans(lookback: int,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """LocalFit looks for its window's start among the newest bins first (widening the look-back
    fourfold until it finds one); on a path that doubles back it must pick what a scan of every bin
    picks. A look-back of one bin makes it widen on nearly every fit."""
    from tracking import estimators
    from tracking.estimators import LocalFit

    monkeypatch.setattr(estimators, "_WINDOW_LOOKBACK", lookback)
    fit = LocalFit(5.0, bins=24)
    rng = np.random.default_rng(3)
    t = 0.0
    for i in range(3000):
        t += rng.uniform(0.0, 0.2) * (1 if (i // 300) % 3 else -0.5)  # forward, and now and then back
        fit.add(20.0 * math.cos(t / 20.0), 20.0 * math.sin(t / 20.0) + rng.normal(0.0, 0.02))
        if i % 7 == 0 and fit._len:
            n = fit._len
            d2 = ((fit._xy[:n] - fit._xy[n - 1]) ** 2).sum(axis=1)
            far = np.flatnonzero(d2 > fit.window_mm ** 2)
            first = int(far[-1]) + 1 if far.size else 0
            expected = fit._xy[first:n].copy()
            got = fit._window()
            assert np.array_equal(got[: n - first], expected)
