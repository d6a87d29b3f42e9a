"""A contact point's normal must agree with the force that says the tip touches: a centre path that
ran backwards along the outline gives a chord whose normal points into the part, and a point two tip
radii outside it. Checked on a recorded run that did exactly that (tests/sessions/), and on the rule."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fitting.library import get_builtin
from tracking.adjustment import BendCalibration
from tracking.contact_normal import MIN_CHECK_FORCE_G, agrees_with_force
from tracking.params import TrackingParams
from tracking.tracker import Tracker
from tracking.types import ContactPoint, Sample

SESSION = Path(__file__).resolve().parents[2] / "sessions" / "x10_run_start_backwards_chord.json"


def replay(session: dict, bend: BendCalibration) -> tuple[Tracker, list[ContactPoint]]:
    fields = TrackingParams.__dataclass_fields__
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in session["params"].items() if k in fields}
    tracker = Tracker(TrackingParams(**kw), bend, session["tip_radius_mm"])
    points: list[ContactPoint] = []
    for t, fx, fy, x, y in session["samples"]:
        points += [e for e in tracker.feed(Sample(t, fx, fy, x, y)).events if isinstance(e, ContactPoint)]
    return tracker, points


def test_a_recorded_run_whose_path_ran_backwards_places_no_point_off_the_part(true_bend: BendCalibration) -> None:
    session = json.loads(SESSION.read_text())
    tracker, points = replay(session, true_bend)
    assert len(points) >= 10  # the run touched and traced: not a vacuous pass
    xy = np.array([(p.x_mm, p.y_mm) for p in points])
    errors = np.abs(get_builtin(session["part"]).curve.project(xy).signed_distance_mm)
    assert errors.max() <= 0.1, f"worst point {errors.max():.3f} mm off the part"
    # the backwards chords were seen and left out: by the force (before the first-contact rules), now by
    # the rules that no path along the outline is there yet (a path that ran back folds on itself)
    assert tracker.normals_rejected + tracker.normals_unknown >= 1


SESSIONS = Path(__file__).resolve().parents[2] / "sessions"
FIRST_CONTACTS = ["x10_first_contact_pressed_in_place.json", "x10_first_contact_bounce.json",
                  "x10_first_contact_folded_path.json", "x10_first_contact_loaded_long_bounce.json"]


@pytest.mark.parametrize("name", FIRST_CONTACTS)
def test_a_first_contact_that_only_pressed_in_places_no_point_off_the_part(name: str,
                                                                          true_bend: BendCalibration) -> None:
    """Recorded x10 runs whose first contact pressed in, backed off and pressed again before the stick
    moved on: points 0.10-0.32 mm off from normals taken from a centre path of binned noise."""
    session = json.loads((SESSIONS / name).read_text())
    tracker, points = replay(session, true_bend)
    assert len(points) >= 200  # the run traced its 60 mm: not a vacuous pass
    xy = np.array([(p.x_mm, p.y_mm) for p in points])
    errors = np.abs(get_builtin(session["part"]).curve.project(xy).signed_distance_mm)
    assert errors.max() <= 0.1, f"worst point {errors.max():.3f} mm off the part, at point {errors.argmax()}"
    assert tracker.normals_unknown >= 1  # the samples with no path along the outline were seen, not placed


@pytest.mark.parametrize(("normal_deg", "force_deg", "agrees"), [
    (90.0, 90.0, True),     # normal along the force
    (90.0, 130.0, True),    # friction and a second contact tilt it
    (90.0, 179.0, True),    # just inside the bound of 90 degrees
    (90.0, 181.5, False),   # just outside it
    (90.0, 270.0, False),   # the chord reversed: the normal points into the force
])
def test_the_rule_takes_a_normal_within_90_degrees_of_the_force(normal_deg: float, force_deg: float,
                                                                 agrees: bool) -> None:
    # tangent angle theta has the outward normal (sin theta, -cos theta): theta = normal angle + 90 deg
    theta = math.radians(normal_deg + 90.0)
    f = 100.0
    fx, fy = f * math.cos(math.radians(force_deg)), f * math.sin(math.radians(force_deg))
    assert agrees_with_force(theta, fx, fy) is agrees


def test_a_force_too_small_to_have_a_direction_is_no_evidence() -> None:
    theta = math.radians(90.0 + 90.0)  # normal +y
    assert agrees_with_force(theta, 0.0, -(MIN_CHECK_FORCE_G - 1.0))  # pointing the other way, but tiny
    assert not agrees_with_force(theta, 0.0, -(MIN_CHECK_FORCE_G + 1.0))
