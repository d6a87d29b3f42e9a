"""Localizing a known part from rolls of a flat jaw on it (seed 001 §4), and doing better. Pure numpy.

What a roll measures. A flat jaw touches the part's convex hull where the hull's counter-clockwise
tangent points along the jaw, so the contact is fixed by the jaw's yaw ψ and the part's unknown rotation
α: the hull's tangent angle there is Θ = ψ − α. Rolling from yaw ψs to ψe moves the contact along the
hull by σ(ψe − α) − σ(ψs − α) (σ = hull arc length as a function of the tangent angle); under rolling
the contact moves on the jaw by the same amount (seed §3: |A'B'| = s + O(s²)). The robot reads ψ
(θ = ψe − ψs, the total curvature, is very accurate); the wrist reads the contact's movement on the
jaw, with an error we model (`LengthErrorModel`).

The seed's method (`seed_estimate`): find every segment with the first roll's (L1, θ1), rank them by how
well the following segment of length L2 turns by θ2, take the best. Its weakness is that it trusts L1
exactly, and one noisy L picks a wrong segment or shifts the right one.

Ours (`LikelihoodLocalizer`): one hypothesis per rotation α on a fine grid (uniform prior), each scored by
the likelihood of every roll's measured movement under the measurement model (Student-t, so one bad roll
cannot veto the truth). Candidates are the posterior's modes. It rolls again, choosing the direction and
angle with the most expected information per degree, until the posterior puts ≥ 99 % of its mass within
1 mm of arc length of the best estimate of the current contact, or a budget runs out. A part with k-fold
rotational symmetry has k equally likely poses; they are reported as indistinguishable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular

from fitting.parts import Part, part_from_json
from fitting.segments import Boundary, find_segments, hull_boundary, rank_by_following

Array = NDArray[np.float64]
TWO_PI = 2 * math.pi


# -- the jaw ---------------------------------------------------------------------------------------
def jaw_axes(yaw_deg: float) -> tuple[float, float, float, float]:
    """(ux, uy, nx, ny): u along the jaw's face from the wrist's axis, n its normal toward the part.

    The one convention of the jaw, shared by the simulator and the procedures: the face is the line
    T + d·u through the robot's tool point T, and the part lies on the side n = u turned by +90°.
    """
    a = math.radians(yaw_deg)
    c, s = math.cos(a), math.sin(a)
    return c, s, -s, c


def contact_world_mm(x_mm: float, y_mm: float, yaw_rad: float, d_mm: float, depth_mm: float = 0.0) -> Array:
    """The contact in the world from the robot's pose, its place on the jaw and the wrist's deflection."""
    ux, uy, nx, ny = jaw_axes(math.degrees(yaw_rad))
    return np.array([x_mm + d_mm * ux + depth_mm * nx, y_mm + d_mm * uy + depth_mm * ny])


# -- the known part as the jaw sees it --------------------------------------------------------------
class RollingModel:
    """A known part's convex hull, counter-clockwise: arc length σ against tangent angle Θ."""

    def __init__(self, part: Part, spacing_mm: float = 0.05) -> None:
        self.part = part
        self.hull: Boundary = hull_boundary(part.curve, spacing_mm, ccw=True)
        self.perimeter_mm = self.hull.perimeter_mm
        self.symmetry = rotational_symmetry(self.hull)

    def sigma_at(self, theta_rad: Array | float) -> Array:
        return self.hull.s_at_theta(theta_rad)

    def theta_at(self, sigma_mm: Array | float) -> Array:
        return self.hull.theta_at(sigma_mm)

    def part_s(self, sigma_mm: Array | float) -> Array:
        return self.hull.part_s_at(sigma_mm)

    def point(self, sigma_mm: Array | float) -> Array:
        return self.hull.point_at(sigma_mm)

    @property
    def symmetric(self) -> bool:
        return self.symmetry != 1


def rotational_symmetry(hull: Boundary, tolerance_mm: float = 0.3, max_order: int = 12) -> int:
    """The order k of the hull's rotational symmetry (1: none; 0: every rotation, a circle).

    A turn by 2π/k maps the shape onto itself exactly when σ(Θ + 2π/k) − σ(Θ) is the same for every Θ.
    A straight edge is a jump of σ at one Θ; the few samples that land exactly on one are not counted.
    """
    theta = hull.theta_rad[0] + np.linspace(0.0, TWO_PI, 3600, endpoint=False)
    sigma = hull.s_at_theta(theta)
    found = []
    for k in range(2, max_order + 1):
        shift = hull.s_at_theta(theta + TWO_PI / k) - sigma
        off = np.abs(shift - np.median(shift)) > tolerance_mm
        if np.mean(off) < 0.01:
            found.append(k)
    if len(found) == max_order - 1:
        return 0
    return max(found) if found else 1


def symmetry_text(order: int) -> str:
    if order == 0:
        return "every rotation maps the part onto itself (a circle): its rotation cannot be found by touch"
    if order == 1:
        return "no rotational symmetry"
    return f"{order}-fold rotational symmetry: {order} poses, {360 // order} degrees apart, look the same to the jaw"


def circular_distance(a: Array | float, b: Array | float, period: float) -> Array:
    d = np.mod(np.asarray(a, dtype=float) - np.asarray(b, dtype=float), period)
    dist: Array = np.minimum(d, period - d)
    return dist


# -- measurements ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LengthErrorModel:
    """The errors of the rolls' measured contact movements on the jaw (mm).

    A roll's movement is the difference of two readings of the contact's place on the jaw (plus the
    jaw's own slides, which the robot knows exactly), so its error is built from the readings':
      * each reading's noise, its standard error from the spread of its ratios (independent);
      * the calibration spline's own error at the reading's place on the jaw: the same wherever the
        same place is used again, so it is modelled as a smooth random function of d (squared-
        exponential, σ from the verification, correlation length about the knot spacing);
      * per roll: the departure from pure rolling (seed §3: O(s²) per step) and, for a part traced from
        a contour, the model's own error.
    Consecutive rolls share a reading (one roll's end is the next one's start); `covariance` keeps that.
    """

    calibration_sigma_mm: float = 0.0
    calibration_length_mm: float = 10.0
    rolling_fraction: float = 0.003
    model_sigma_mm: float = 0.0
    floor_mm: float = 0.05

    def roll_sigma_mm(self, length_mm: float) -> float:
        """The per-roll part that no other roll shares."""
        return math.sqrt((self.rolling_fraction * length_mm) ** 2 + self.model_sigma_mm**2 + self.floor_mm**2)

    def sigma_mm(self, length_mm: float, sigma_start_mm: float, sigma_end_mm: float, d_start_mm: float = 0.0,
                 d_end_mm: float = 1e9) -> float:
        """One roll's marginal standard deviation."""
        k = self._kernel(d_start_mm, d_end_mm)
        cal2 = 2.0 * self.calibration_sigma_mm**2 * (1.0 - k)
        reads = sum(v * v for v in (sigma_start_mm, sigma_end_mm) if math.isfinite(v))
        return math.sqrt(reads + cal2 + self.roll_sigma_mm(abs(length_mm)) ** 2)

    def _kernel(self, a: float | Array, b: float | Array) -> Array:
        k: Array = np.exp(-0.5 * ((np.asarray(a) - np.asarray(b)) / self.calibration_length_mm) ** 2)
        return k

    def covariance(self, observations: list[RollObservation]) -> Array:
        """The rolls' joint error covariance (n x n)."""
        n = len(observations)
        d: list[float] = []
        se: list[float] = []
        ends: list[tuple[int, int]] = []
        for obs in observations:
            if obs.shares_start and d:
                i = len(d) - 1
            else:
                d.append(obs.d_start_mm)
                se.append(obs.sigma_start_mm)
                i = len(d) - 1
            d.append(obs.d_end_mm)
            se.append(obs.sigma_end_mm)
            ends.append((i, len(d) - 1))
        a = np.zeros((n, len(d)))
        for k, (i, j) in enumerate(ends):
            a[k, i] -= 1.0
            a[k, j] += 1.0
        dd = np.asarray(d)
        readings = np.diag(np.nan_to_num(np.square(se))) + self.calibration_sigma_mm**2 * self._kernel(
            dd[:, None], dd[None, :])
        per_roll = np.diag([self.roll_sigma_mm(o.length_mm) ** 2 for o in observations])
        cov: Array = a @ readings @ a.T + per_roll
        return cov


@dataclass(frozen=True)
class RollObservation:
    """One roll as measured: the jaw's yaw at both ends (robot) and the contact's movement along the
    part, from the contact's place on the jaw at both ends (wrist) and the jaw's slides (robot)."""

    yaw_start_rad: float
    yaw_end_rad: float
    movement_mm: float  # signed: > 0 when the jaw turned counter-clockwise
    sigma_mm: float  # its marginal standard deviation
    start_contact_mm: tuple[float, float]  # world, from the robot's pose and the wrist
    end_contact_mm: tuple[float, float]
    d_start_mm: float = 0.0  # the readings on the jaw, for the correlated error model
    d_end_mm: float = 0.0
    sigma_start_mm: float = 0.0
    sigma_end_mm: float = 0.0
    shares_start: bool = False  # its start reading is the previous roll's end reading

    @property
    def theta_rad(self) -> float:
        return self.yaw_end_rad - self.yaw_start_rad

    @property
    def direction(self) -> int:
        return 1 if self.theta_rad > 0 else -1

    @property
    def length_mm(self) -> float:
        return abs(self.movement_mm)

    def to_json(self) -> dict[str, Any]:
        return {
            "direction": self.direction,
            "theta_rad": round(self.theta_rad, 6),
            "length_mm": round(self.length_mm, 4),
            "movement_mm": round(self.movement_mm, 4),
            "sigma_mm": round(self.sigma_mm, 4),
            "yaw_start_rad": round(self.yaw_start_rad, 6),
            "yaw_end_rad": round(self.yaw_end_rad, 6),
            "d_start_mm": round(self.d_start_mm, 3),
            "d_end_mm": round(self.d_end_mm, 3),
            "start_contact_mm": [round(v, 3) for v in self.start_contact_mm],
            "end_contact_mm": [round(v, 3) for v in self.end_contact_mm],
        }


# -- results ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Pose2D:
    """The part's pose in the world: world = R(angle)·model + (tx, ty)."""

    angle_rad: float
    tx_mm: float
    ty_mm: float

    def apply(self, points_mm: Array) -> Array:
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        p = np.atleast_2d(points_mm)
        return np.column_stack([c * p[:, 0] - s * p[:, 1] + self.tx_mm, s * p[:, 0] + c * p[:, 1] + self.ty_mm])

    def to_json(self) -> dict[str, float]:
        return {"angle_deg": round(math.degrees(self.angle_rad) % 360.0, 4), "tx_mm": round(self.tx_mm, 3),
                "ty_mm": round(self.ty_mm, 3)}


@dataclass(frozen=True)
class Candidate:
    """One pose consistent with the rolls: where every roll started and ended on the part, and how well."""

    rotation_rad: float  # α: the part's rotation in the world
    probability: float  # posterior mass of its mode (the seed's method: 1 for the chosen, 0 for the others)
    log_likelihood: float
    residuals: tuple[float, ...]  # per roll: measured − predicted movement, in its own sigmas (or rad)
    contacts_part_s_mm: tuple[float, ...]  # the part's arc length at every roll end, first contact first
    final_part_s_mm: float
    pose: Pose2D

    def to_json(self) -> dict[str, Any]:
        return {
            "rotation_deg": round(math.degrees(self.rotation_rad) % 360.0, 4),
            "probability": round(self.probability, 6),
            "log_likelihood": round(self.log_likelihood, 4),
            "residuals": [round(r, 4) for r in self.residuals],
            "contacts_part_s_mm": [round(s, 3) for s in self.contacts_part_s_mm],
            "final_part_s_mm": round(self.final_part_s_mm, 3),
            "pose": self.pose.to_json(),
        }


@dataclass(frozen=True)
class LocalizationEstimate:
    method: str
    candidates: tuple[Candidate, ...]  # best first
    chosen: int | None  # index into candidates, None when nothing matched
    confidence: float  # posterior mass within `radius_mm` of the chosen final contact (modulo symmetry)
    symmetry: int
    indistinguishable: tuple[int, ...]  # candidates the part's symmetry makes equivalent to the chosen one
    message: str
    observations: tuple[RollObservation, ...] = field(default=())

    @property
    def best(self) -> Candidate | None:
        return None if self.chosen is None else self.candidates[self.chosen]

    def to_json(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "chosen": self.chosen,
            "confidence": round(self.confidence, 6),
            "symmetry": self.symmetry,
            "indistinguishable": list(self.indistinguishable),
            "message": self.message,
            "candidates": [c.to_json() for c in self.candidates],
            "rolls": [o.to_json() for o in self.observations],
        }


def pose_from_contacts(model: RollingModel, rotation_rad: float, sigmas_mm: Array, world_mm: Array) -> Pose2D:
    """The translation that puts the model's touched points onto the measured world contacts (least
    squares, for the given rotation)."""
    p = model.point(np.asarray(sigmas_mm))
    c, s = math.cos(rotation_rad), math.sin(rotation_rad)
    rotated = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]])
    t = np.mean(np.asarray(world_mm) - rotated, axis=0)
    return Pose2D(rotation_rad, float(t[0]), float(t[1]))


def _contacts(observations: list[RollObservation]) -> tuple[Array, Array]:
    """Yaws and world contact points at every roll end, the first roll's start first."""
    yaws = [observations[0].yaw_start_rad] + [o.yaw_end_rad for o in observations]
    pts = [observations[0].start_contact_mm] + [o.end_contact_mm for o in observations]
    return np.asarray(yaws), np.asarray(pts, dtype=float)


# -- the seed's method ----------------------------------------------------------------------------------
def seed_estimate(model: RollingModel, first: RollObservation, second: RollObservation) -> LocalizationEstimate:
    """Seed 001 §4: all segments with (L1, θ1), disambiguated by the following segment's (L2, θ2).

    Both rolls must turn the jaw counter-clockwise (the contact moves along the hull's order).
    """
    obs = (first, second)
    if first.direction < 0 or second.direction < 0:
        raise ValueError("the seed's method rolls counter-clockwise twice (segments a*-b* and b*-c*)")
    hull = model.hull
    try:
        segments = find_segments(hull, first.movement_mm, first.theta_rad)
        ranked = rank_by_following(hull, segments, second.movement_mm, second.theta_rad)
    except ValueError as exc:
        return LocalizationEstimate("seed", (), None, 0.0, model.symmetry, (), f"no match: {exc}", obs)
    if not ranked:
        msg = f"no boundary segment has length {first.length_mm:.2f} mm and total curvature {first.theta_rad:.4f} rad"
        return LocalizationEstimate("seed", (), None, 0.0, model.symmetry, (), msg, obs)
    yaws, world = _contacts(list(obs))
    candidates = []
    for rank, seg in enumerate(ranked):
        sig = np.array([seg.start_s_mm, seg.end_s_mm, seg.end_s_mm + second.movement_mm])
        rotation = float(yaws[-1] - model.theta_at(sig[-1]))
        pose = pose_from_contacts(model, rotation, sig, world)
        part_s = model.part_s(sig)
        candidates.append(Candidate(rotation, 1.0 if rank == 0 else 0.0, 0.0,
                                    (seg.residual_rad, float(seg.following_residual_rad or 0.0)),
                                    tuple(float(s) for s in part_s), float(part_s[-1]), pose))
    same = _symmetric_twins(model, candidates)
    msg = f"{len(ranked)} segment(s) match (L1, θ1); the one whose following segment best turns by θ2 is chosen"
    return LocalizationEstimate("seed", tuple(candidates), 0, 1.0 if len(ranked) == 1 else 0.0, model.symmetry,
                                same, msg, obs)


def _symmetric_twins(model: RollingModel, candidates: list[Candidate]) -> tuple[int, ...]:
    """Candidates whose rotation differs from the first's by a symmetry of the part."""
    if not candidates or model.symmetry == 1:
        return ()
    if model.symmetry == 0:
        return tuple(range(1, len(candidates)))
    step = TWO_PI / model.symmetry
    base = candidates[0].rotation_rad
    out = []
    for i, c in enumerate(candidates[1:], start=1):
        off = (c.rotation_rad - base) % step
        if min(off, step - off) < math.radians(3.0):
            out.append(i)
    return tuple(out)


# -- ours --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RollPlan:
    direction: int  # +1: turn the jaw counter-clockwise
    angle_deg: float
    information_bits: float = math.nan


@dataclass(frozen=True)
class LocalizerParams:
    resolution_deg: float = 0.05  # the hypothesis grid over the part's rotation
    dof: float = 4.0  # Student-t degrees of freedom of the movement's error
    radius_mm: float = 1.0  # the confidence is the posterior mass within this of the best final contact
    confidence: float = 0.99
    first_roll_deg: float = 50.0
    roll_options_deg: tuple[float, ...] = (2.0, 5.0, 10.0, 20.0, 30.0, 50.0, 80.0)
    both_directions: bool = True
    max_rolls: int = 10
    per_roll_overhead_deg: float = 15.0  # the time an end measurement costs, in degrees of rolling
    typical_end_sigma_mm: float = 0.2  # for planning, until a roll shows it: one end reading's error

    def validate(self) -> None:
        if not 0.001 <= self.resolution_deg <= 1.0:
            raise ValueError(f"resolution_deg must be in [0.001, 1], got {self.resolution_deg}")
        if not 0.5 < self.confidence < 1.0:
            raise ValueError(f"confidence must be in (0.5, 1), got {self.confidence}")
        if not (self.radius_mm > 0 and self.dof > 0 and self.max_rolls >= 1):
            raise ValueError("radius_mm and dof must be > 0, max_rolls >= 1")
        if not self.roll_options_deg or any(not 0 < a <= 360 for a in (*self.roll_options_deg, self.first_roll_deg)):
            raise ValueError("roll angles must be in (0, 360] degrees")


class LikelihoodLocalizer:
    """The posterior over the part's rotation from any number of rolls, and where to roll next."""

    def __init__(self, model: RollingModel, errors: LengthErrorModel, params: LocalizerParams | None = None) -> None:
        self.model = model
        self.errors = errors
        self.params = params or LocalizerParams()
        self.params.validate()
        n = int(round(360.0 / self.params.resolution_deg))
        # hypothesis j: the hull's tangent angle at the first contact is phi[j]
        self.phi = model.hull.theta_rad[0] + np.arange(n) * (TWO_PI / n)
        self.log_lik = np.zeros(n)
        self.observations: list[RollObservation] = []
        self._predicted: list[Array] = []
        self.yaw0: float | None = None

    # -- evidence ----------------------------------------------------------------------------------
    def add(self, obs: RollObservation) -> None:
        """Score every hypothesis by all rolls so far, with their errors' correlations: the residuals
        are whitened by the Cholesky factor of the rolls' covariance, and each whitened component
        counts with a Student-t (so one bad roll cannot veto the truth)."""
        if self.yaw0 is None:
            self.yaw0 = obs.yaw_start_rad
        self.observations.append(obs)
        self._predicted.append(self.predicted_movement(obs.yaw_start_rad, obs.yaw_end_rad))
        cov = self.errors.covariance(self.observations)
        chol = np.linalg.cholesky(cov + 1e-9 * np.eye(len(cov)))
        resid = np.array([o.movement_mm for o in self.observations])[:, None] - np.vstack(self._predicted)
        white = solve_triangular(chol, resid, lower=True)
        nu = self.params.dof
        self.log_lik = np.sum(-0.5 * (nu + 1.0) * np.log1p(white * white / nu), axis=0)

    def predicted_movement(self, yaw_start_rad: float, yaw_end_rad: float, phi: Array | None = None) -> Array:
        """For every hypothesis, the contact's movement along the hull (= along the jaw) during a roll."""
        phi = self.phi if phi is None else phi
        base = phi - (self.yaw0 if self.yaw0 is not None else yaw_start_rad)
        return self.model.sigma_at(base + yaw_end_rad) - self.model.sigma_at(base + yaw_start_rad)

    def posterior(self) -> Array:
        w = np.exp(self.log_lik - self.log_lik.max())
        posterior: Array = w / w.sum()
        return posterior

    def current_sigma(self, yaw_rad: float, phi: Array | None = None) -> Array:
        phi = self.phi if phi is None else phi
        return self.model.sigma_at(phi + (yaw_rad - (self.yaw0 if self.yaw0 is not None else yaw_rad)))

    # -- how sure ---------------------------------------------------------------------------------------
    def confidence(self, yaw_rad: float) -> float:
        """Posterior mass within `radius_mm` of the best estimate of the current contact, modulo the symmetry."""
        w = self.posterior()
        best = self._modes(w)[0]
        return self._mass_near(w, yaw_rad, best.phi)

    def _mass_near(self, w: Array, yaw_rad: float, phi: float) -> float:
        sig = self._folded(self.current_sigma(yaw_rad))
        centre = self._folded(self.current_sigma(yaw_rad, np.array([phi])))[0]
        return float(w[circular_distance(sig, centre, self._fold_period()) <= self.params.radius_mm].sum())

    def _fold_period(self) -> float:
        k = self.model.symmetry
        return self.model.perimeter_mm / k if k >= 2 else self.model.perimeter_mm

    def _folded(self, sigma: Array) -> Array:
        return np.mod(sigma, self._fold_period())

    def done(self, yaw_rad: float) -> bool:
        if self.model.symmetry == 0:
            return len(self.observations) >= 1  # a circle: nothing more to learn
        return self.confidence(yaw_rad) >= self.params.confidence or len(self.observations) >= self.params.max_rolls

    # -- what next ------------------------------------------------------------------------------------
    def next_roll(self, yaw_rad: float) -> RollPlan | None:
        """None when done; else the roll with the most expected information per degree of rolling."""
        p = self.params
        if not self.observations:
            return RollPlan(1, p.first_roll_deg)
        if self.done(yaw_rad):
            return None
        phi, weight = self._representative(300)
        end_sigma = self._end_sigma_mm()
        best: RollPlan | None = None
        best_value = -math.inf
        directions = (1, -1) if p.both_directions else (1,)
        for direction in directions:
            for angle in p.roll_options_deg:
                end = yaw_rad + direction * math.radians(angle)
                if self._repeats(yaw_rad, end):
                    continue  # the same stretch again: its calibration error would repeat too
                pred = self.predicted_movement(yaw_rad, end, phi)
                sigma = self.errors.sigma_mm(float(np.median(np.abs(pred))), end_sigma, end_sigma)
                bits = _mixture_information_bits(pred, weight, sigma)
                value = bits / (angle + p.per_roll_overhead_deg)
                if value > best_value:
                    best_value, best = value, RollPlan(direction, angle, bits)
        return best

    def _repeats(self, yaw_a: float, yaw_b: float, tolerance_rad: float = math.radians(2.0)) -> bool:
        lo, hi = min(yaw_a, yaw_b), max(yaw_a, yaw_b)
        for o in self.observations:
            o_lo, o_hi = min(o.yaw_start_rad, o.yaw_end_rad), max(o.yaw_start_rad, o.yaw_end_rad)
            if abs(o_lo - lo) < tolerance_rad and abs(o_hi - hi) < tolerance_rad:
                return True
        return False

    def _end_sigma_mm(self) -> float:
        """One end reading's error as the rolls so far showed it (what is left of σ_L after the model's
        other terms), for planning; the typical value before any roll."""
        if not self.observations:
            return self.params.typical_end_sigma_mm
        readings = [v for o in self.observations for v in (o.sigma_start_mm, o.sigma_end_mm) if math.isfinite(v)]
        if not readings:
            return self.params.typical_end_sigma_mm
        return float(np.median(readings))

    def _representative(self, m: int) -> tuple[Array, Array]:
        """At most m hypotheses standing for the posterior (its most probable, with their weights)."""
        w = self.posterior()
        order = np.argsort(w)[::-1]
        keep = order[: min(m, int(np.searchsorted(np.cumsum(w[order]), 0.9999)) + 1)]
        return self.phi[keep], w[keep] / w[keep].sum()

    # -- answers ---------------------------------------------------------------------------------------
    def estimate(self, yaw_rad: float, max_candidates: int = 8) -> LocalizationEstimate:
        if not self.observations:
            raise ValueError("no roll has been observed yet")
        yaw0 = self.yaw0
        assert yaw0 is not None  # the first observation set it
        w = self.posterior()
        modes = self._modes(w)[:max_candidates]
        yaws, world = _contacts(self.observations)
        candidates = []
        for mode in modes:
            phi, j, mass = mode.phi, mode.peak, mode.mass
            rotation = float(yaw0 - phi)
            sig = self.model.sigma_at(phi + (yaws - yaw0))
            residuals = tuple(
                float((o.movement_mm - self.predicted_movement(o.yaw_start_rad, o.yaw_end_rad, np.array([phi]))[0])
                      / o.sigma_mm)
                for o in self.observations
            )  # each roll's residual in its own marginal sigmas
            part_s = self.model.part_s(sig)
            pose = pose_from_contacts(self.model, rotation, sig, world)
            candidates.append(Candidate(rotation, float(mass), float(self.log_lik[j]), residuals,
                                        tuple(float(s) for s in part_s), float(part_s[-1]), pose))
        twins = _symmetric_twins(self.model, candidates)
        conf = self._mass_near(w, yaw_rad, modes[0].phi)
        if self.model.symmetry == 0:
            msg = symmetry_text(0)
        elif twins:
            msg = (f"{symmetry_text(self.model.symmetry)}; candidates {list(twins)} are indistinguishable "
                   "from the chosen one")
        elif conf >= self.params.confidence:
            msg = f"localized: {conf:.1%} of the posterior lies within {self.params.radius_mm:g} mm of the estimate"
        else:
            n = len(self.observations)
            msg = (f"not sure after {n} roll{'' if n == 1 else 's'}: {conf:.1%} of the posterior lies within "
                   f"{self.params.radius_mm:g} mm of the best estimate")
        return LocalizationEstimate("ours", tuple(candidates), 0 if candidates else None, conf, self.model.symmetry,
                                    twins, msg, tuple(self.observations))

    def _modes(self, w: Array) -> list[Mode]:
        """The circular posterior's modes (a peak and its basin between the neighbouring valleys), most
        probable first. A mode's estimate is its basin's weighted median: on a plateau of equally
        likely hypotheses (a rounded corner, where rolls only tell whether an edge was crossed) that is
        its middle, not an arbitrary end."""
        n = len(w)
        rises = np.diff(np.append(w, w[0])) > 0  # rises[i]: w[i+1] > w[i]
        peaks = np.flatnonzero(~rises & np.roll(rises, 1))  # stops rising at i
        valleys = np.flatnonzero(rises & ~np.roll(rises, 1))  # starts rising at i
        if len(peaks) == 0 or len(valleys) == 0:  # flat: one basin, the whole circle
            j = int(np.argmax(w))
            return [Mode(self._median_phi(w, j - n // 2, j + n - n // 2), j, 1.0)]
        cum = np.concatenate([[0.0], np.cumsum(w)])
        out = []
        floor = 1e-9 * float(w.max())
        for peak in peaks:
            if w[peak] < floor:
                continue
            k = int(np.searchsorted(valleys, peak))
            lo = int(valleys[k - 1]) if k > 0 else int(valleys[-1]) - n
            hi = int(valleys[k]) if k < len(valleys) else int(valleys[0]) + n
            out.append(Mode(self._median_phi(w, lo, hi), int(peak), float(_circular_sum(cum, lo, hi, n))))
        out.sort(key=lambda m: -m.mass)
        return out

    def _median_phi(self, w: Array, lo: int, hi: int) -> float:
        """The weighted median of φ over the circular index range (lo, hi]."""
        n = len(w)
        idx = np.arange(lo + 1, hi + 1)
        weights = w[idx % n]
        cum = np.cumsum(weights)
        k = int(np.searchsorted(cum, 0.5 * cum[-1]))
        return float(self.phi[0] + idx[min(k, len(idx) - 1)] * TWO_PI / n)


@dataclass(frozen=True)
class Mode:
    phi: float  # the mode's estimate of the tangent angle at the first contact
    peak: int  # index of its most probable hypothesis
    mass: float


def _circular_sum(cum: Array, lo: int, hi: int, n: int) -> float:
    """Sum of w over (lo, hi] on a circle, from its cumulative sum (lo may be < 0, hi may be >= n)."""
    total = cum[-1]

    def upto(i: int) -> float:
        q, r = divmod(i + 1, n)
        s: float = q * total + cum[r]
        return s

    return upto(hi) - upto(lo)


def _mixture_information_bits(pred: Array, weight: Array, sigma: float) -> float:
    """Mutual information between the hypothesis and a measurement pred + N(0, σ²), in bits."""
    lo, hi = float(pred.min()) - 5 * sigma, float(pred.max()) + 5 * sigma
    steps = int(min(max((hi - lo) / (sigma / 4.0), 64), 4000))
    y = np.linspace(lo, hi, steps)
    dy = y[1] - y[0]
    z = (y[:, None] - pred[None, :]) / sigma
    density = (np.exp(-0.5 * z * z) @ weight) / (sigma * math.sqrt(TWO_PI))
    nz = density > 0
    h_y = -float(np.sum(density[nz] * np.log(density[nz])) * dy)
    h_noise = 0.5 * math.log(TWO_PI * math.e * sigma * sigma)
    return max(h_y - h_noise, 0.0) / math.log(2)


# -- placing a part ----------------------------------------------------------------------------------
def transformed_part(part: Part, angle_rad: float, shift_mm: tuple[float, float], name: str | None = None) -> Part:
    """The part turned by `angle_rad` about its centroid and moved by `shift_mm`, with the same arc-length
    origin and point order (a trial's unknown placement)."""
    spec = dict(part.spec)
    poly = part.curve.polyline()
    centre = poly.mean(axis=0)
    c, s = math.cos(angle_rad), math.sin(angle_rad)

    def move(p: Any) -> list[float]:
        x, y = float(p[0]) - centre[0], float(p[1]) - centre[1]
        return [c * x - s * y + centre[0] + shift_mm[0], s * x + c * y + centre[1] + shift_mm[1]]

    if "points_mm" in spec:
        spec["points_mm"] = [move(p) for p in spec["points_mm"]]
    if "center_mm" in spec:
        spec["center_mm"] = move(spec["center_mm"])
    if spec.get("kind") == "ellipse":
        spec["angle_deg"] = float(spec.get("angle_deg", 0.0)) + math.degrees(angle_rad)
    spec["name"] = name or f"{part.name}-placed"
    return part_from_json(spec)


def true_pose(model_part: Part, angle_rad: float, shift_mm: tuple[float, float]) -> Pose2D:
    """The pose (world = R·model + t) of `transformed_part(model_part, angle_rad, shift_mm)`."""
    centre = model_part.curve.polyline().mean(axis=0)
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    rc = np.array([c * centre[0] - s * centre[1], s * centre[0] + c * centre[1]])
    t = centre + np.asarray(shift_mm) - rc
    return Pose2D(angle_rad, float(t[0]), float(t[1]))
