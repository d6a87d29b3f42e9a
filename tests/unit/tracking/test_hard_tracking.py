"""Issue 14: tracking the hard parts, the mouth of a narrow notch, and fast tracing, in virtual time.

Runs start 25 mm out and approach straight in (fitting.hard_parts.approach_for), calibrated, as in
bench/tracking.py; every figure is deterministic per seed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.config import CellConfig, RobotConfig
from fitting.hard_parts import approach_for
from fitting.library import get_builtin, hard_parts
from fitting.parts import Part
from fitting.reach import tip_reach
from tracking.adjustment import BendCalibration
from virtual.tracking import run_calibration_virtual
from tracking.contact_normal import CentredNormals
from tracking.estimators import LocalFit
from tracking.metrics import contour_errors
from tracking.params import TrackingParams
from tracking.result import TrackingResult
from tracking.types import RunState
from virtual.tracking import run_virtual


@pytest.fixture(scope="module")
def calibration() -> BendCalibration:
    outcome = run_calibration_virtual(config=CellConfig(seed=0))
    assert outcome.calibration is not None, outcome.reason
    return outcome.calibration


def trace(part: Part, speed: float, cal: BendCalibration, estimator: str = "lookahead") -> TrackingResult:
    start, deg = approach_for(part)
    params = TrackingParams(speed_mm_s=speed, estimator=estimator, start_mm=start, approach_deg=deg, max_time_s=200.0)
    return run_virtual(part, params, config=CellConfig(seed=0, robot=RobotConfig(home_mm=start)), calibration=cal)


@pytest.mark.parametrize("name", ["notch-v30", "notch-v45", "slot-6mm", "square-sharp", "cross-3mm"])
def test_hard_parts_close_within_a_tenth_at_20_mm_s(name: str, calibration: BendCalibration) -> None:
    part = hard_parts()[name]
    result = trace(part, 20.0, calibration)
    assert result.state is RunState.COMPLETED, result.reason
    m = contour_errors(result.points_xy, part.curve)
    assert m["max_error_mm"] <= 0.1
    assert m["coverage_gap_mm"] <= 2.0
    assert m["traced_mm"] >= 0.98 * part.perimeter_mm


def test_the_mouth_of_a_narrow_notch_is_within_a_tenth(calibration: BendCalibration) -> None:
    """The points on the flanks and round the 0.8 mm corners of a 30-degree notch's mouth, where the
    causal fit's normal lagged by 20-28 degrees and put points 0.3-0.85 mm outside."""
    part = hard_parts()["notch-v30"]
    curve = part.curve
    mouth = [i for i, r in enumerate(curve.fillets_mm) if r == 0.8]
    assert len(mouth) == 2
    result = trace(part, 20.0, calibration)
    pts = result.points_xy
    near = np.zeros(len(pts), dtype=bool)
    for i in mouth:
        near |= np.hypot(*(pts - curve.vertices[i]).T) < 4.0
    assert near.sum() > 40  # the mouth is covered, not skipped
    d = np.abs(curve.signed_distance(pts[near]))
    assert d.max() <= 0.1


@pytest.mark.parametrize("name", ["circle", "ellipse", "wooden-b"])
def test_fast_tracing_of_a_smooth_part(name: str, calibration: BendCalibration) -> None:
    """--speed 100, approached from the arm's home as the benchmark's built-ins are: a mean of 50 mm/s
    of perimeter or more, every point within 0.1 mm (before the normal force loop grew with the speed
    and the stick went back faster when clear of the part: 53.8, 53.0 and 54.9 mm/s)."""
    part = get_builtin(name)
    result = run_virtual(part, TrackingParams(speed_mm_s=100.0), config=CellConfig(seed=0), calibration=calibration)
    assert result.state is RunState.COMPLETED, result.reason
    t = [p.t_s for p in result.points]
    m = contour_errors(result.points_xy, part.curve, t_s=t)
    assert m["max_error_mm"] <= 0.1
    assert m["traced_mm"] / m["duration_s"] >= 50.0


def test_a_mouth_narrower_than_the_tip_is_bridged_and_reported(calibration: BendCalibration) -> None:
    """The dovetail: no point lands inside it (nothing can touch there), and what the stick could not
    reach is exactly the stretch the coverage figure shows missing."""
    part = hard_parts()["dovetail"]
    reach = tip_reach(part.curve, 2.5)
    (a, b), = reach.unreachable_stretches()
    result = trace(part, 20.0, calibration)
    assert result.state is RunState.COMPLETED, result.reason
    s = part.curve.project(result.points_xy).s_mm
    inside = (s > a + 0.5) & (s < b - 0.5)
    assert not inside.any()
    assert contour_errors(result.points_xy, part.curve)["coverage_gap_mm"] >= b - a


# -- the centred contact normal ------------------------------------------------------------------------
def _line_then_arc(radius: float, step: float) -> np.ndarray:
    """Tip centres along y = 0 toward +x, then turning left round an arc of `radius` (a convex corner)."""
    line = np.column_stack([np.arange(-10.0, 0.0, step), np.zeros(round(10.0 / step))])
    phi = np.arange(0.0, math.pi / 2, step / radius)
    arc = np.column_stack([radius * np.sin(phi), radius * (1 - np.cos(phi))])
    return np.vstack([line, arc])


def test_centred_normals_do_not_lag_round_a_corner_where_the_causal_fit_does() -> None:
    radius, step = 3.0, 0.05
    path = _line_then_arc(radius, step)
    truth = np.concatenate([np.zeros(round(10.0 / step)), np.arange(0.0, math.pi / 2, step / radius)])
    normals = CentredNormals(0.4)
    local = LocalFit(4.0)
    got: dict[int, float] = {}
    causal: dict[int, float] = {}
    for k, (x, y) in enumerate(path):
        normals.add(0.01 * k, x, y, k)
        local.add(x, y, 0.0, 0.0)
        fit = local.heading(0.0, 0.0)
        if fit is not None:
            causal[k] = fit[0]
        got.update(normals.ready(0.01 * k, 0.0))
    got.update(normals.flush(0.0))
    corner = [k for k in range(len(path)) if 0.0 < truth[k] < 1.0]  # the first 57 degrees of the arc
    centred_err = max(abs(got[k] - truth[k]) for k in corner)
    causal_err = max(abs(causal[k] - truth[k]) for k in corner if k in causal)
    assert centred_err < math.radians(2.5)
    assert causal_err > math.radians(10.0)
    assert sorted(got) == list(range(len(path)))  # every sample gets its normal, in order


def _corner_with_a_gap(normals: CentredNormals, radius: float, step: float) -> tuple[dict[int, float], list[float]]:
    """Tip centres round a sharp convex corner (a circle of `radius` about its fillet's centre) from 0
    to 80 degrees, with no contact from 30 to 55: the stick overran the corner and came back."""
    angles = [a for a in np.arange(0.0, math.radians(80.0), step / radius)
              if not math.radians(30.0) < a < math.radians(55.0)]
    got: dict[int, float] = {}
    for k, a in enumerate(angles):
        if k and angles[k] - angles[k - 1] > 2 * step / radius:
            normals.break_path()  # what the tracker does on a reading of no force
        normals.add(0.01 * k, radius * math.sin(a), radius * (1.0 - math.cos(a)), k)
        got.update(normals.ready(0.01 * k, 0.0))
    got.update(normals.flush(0.0))
    return got, angles


def test_centred_normals_do_not_span_a_loss_of_contact() -> None:
    """notch-v45 at 20 mm/s: the last point before the stick left a 0.5 mm corner had its chord run 0.4
    mm into the gap, inside the arc: its normal 6 degrees ahead, the point 0.105 mm out. Across a gap the
    normal comes from the circle through real centres on both sides, as a pivot's centre path is.
    (Its residue here, ~2 degrees, is the 0.2 mm bins' averaging of two samples, not the gap.)"""
    got, angles = _corner_with_a_gap(CentredNormals(0.4), 3.0, 0.2)
    assert sorted(got) == list(range(len(angles)))
    none = [k for k, v in got.items() if v is None]  # the path never went h (0.4 mm: 2-3 samples) past them
    assert 2 <= len(none) <= 3 and none == list(range(len(angles) - len(none), len(angles)))
    err = {k: abs(v - angles[k]) for k, v in got.items() if v is not None}
    edge = [k for k in range(1, len(angles)) if angles[k] - angles[k - 1] > 0.2]
    last, first = edge[0] - 1, edge[0]  # the last centre before the gap, the first after it
    assert err[last] < math.radians(3.0) and err[first] < math.radians(3.0)
    inner = [e for k, e in err.items() if 3 <= k]  # the path's start is one-sided
    assert max(inner) < math.radians(3.0)
    # without the break the chord runs into the gap: the error this fixes
    plain = CentredNormals(0.4)
    for k, a in enumerate(angles):
        plain.add(0.01 * k, 3.0 * math.sin(a), 3.0 * (1.0 - math.cos(a)), k)
    old = dict(plain.flush(0.0))
    assert abs(old[last] - angles[last]) > math.radians(6.0) and abs(old[first] - angles[first]) > math.radians(6.0)


def test_a_fillet_overrun_at_speed_takes_the_normal_from_the_path_behind() -> None:
    """The rounded rectangle at 100 mm/s: centres 1 mm apart along a straight edge, contact lost where its
    8 mm fillet begins, the stick back 6 mm round it. A circle through the last centre before the gap and
    the first after it is no pivot's: it turned the last point's normal ~4 degrees ahead (0.11-0.15 mm
    out). That sample takes the chord from the path behind it; the first after the gap, the path on."""
    radius = 10.5  # the tip-centre path round the fillet
    normals = CentredNormals(0.4)
    got: dict[str, float | None] = {}
    t = 0.0
    for x in np.arange(-10.0, 0.5, 1.0):  # the edge, up to the fillet's start at x = 0
        t += 0.01
        normals.add(t, float(x), 0.0, f"edge{x:g}")
        got.update(normals.ready(t, 0.0))
    normals.break_path()
    for s in np.arange(6.0, 12.5, 1.0):  # back on the fillet 6 mm round
        t += 0.01
        phi = s / radius
        normals.add(t, radius * math.sin(phi), radius * (1.0 - math.cos(phi)), f"arc{s:g}")
        got.update(normals.ready(t, phi))
    got.update(normals.flush(12.0 / radius))
    last, first = got["edge0"], got["arc6"]
    assert last is not None and abs(last) < math.radians(1.0)
    assert first is not None and abs(first - 6.0 / radius) < math.radians(4.0)


def test_a_stick_held_where_it_first_touched_gets_no_normal_and_no_failure() -> None:
    """A first contact held in place past `max_wait_s` (no bin of path closed yet): no normal for it. The
    check that a sample lies on its path once looked the path up before there was one (IndexError)."""
    normals = CentredNormals(0.4, max_wait_s=1.0)
    got: list[tuple[int, float | None]] = []
    for k in range(150):  # 1.5 s at 100 Hz, within 0.01 mm of one place
        normals.add(0.01 * k, 1.0 + 0.01 * (k % 2), 2.0, k)
        got += normals.ready(0.01 * k, 0.0)
    assert [k for k, _ in got] == list(range(len(got))) and len(got) >= 40  # the ones that waited 1 s
    assert all(theta is None for _, theta in got)
