"""The contour tracker of seed 000 as a sans-I/O state machine: `feed(Sample) -> Step`.

Modes (§3): APPROACH from outside until the first contact; TRACK while the force is in the band
(move along the tangent); SEEK below it (move mostly along the estimated normal toward the part,
pivoting about the last contact so corners are wrapped); BACKOFF above it (move away along the
reading). A tangent update (§3.1) happens whenever the force comes back into the band. The speed
follows the estimated curvature (§3.2). Every trustworthy sample (reading in the sensor's range,
well below saturation) gives one adjusted contact point (§4), its normal from the tip-centre path on
both sides of it (tracking/contact_normal.py), so points are emitted a little after their sample.
A steering estimator (lookahead) also coasts along the curve off the band, and follows the force's
tangent when that shows a wall ahead (docs/tracking.md).

The run ends COMPLETED when the contour closes on its start after one full turn (or at a length or
time limit) and FAILED, with a Halt, when contact is lost for good, the force stays above the
safety level too long, the approach finds nothing, or the contour does not close. Time comes only
from the samples; the core holds no clock, socket or sleep.
"""

from __future__ import annotations

import math
from typing import Any

from tracking.adjustment import BendCalibration, adjust_contact, tip_centre
from tracking.contact_normal import CentredNormals, agrees_with_force
from tracking.estimators import (
    LocalFit,
    TangentEstimator,
    make_estimator,
    theta_from_force,
    wrap_near,
)
from tracking.loop_delay import LoopDelay
from tracking.params import ROBOT_MAX_SPEED_MM_S, TrackingParams
from tracking.run_limits import LimitsMixin
from tracking.speed import speed_for_curvature
from tracking.steering import STARTUP_SPEED_MM_S, SteeringMixin
from tracking.types import (
    Command,
    ContactPoint,
    Event,
    Finished,
    Halt,
    Mode,
    ModeChange,
    MoveTo,
    RunState,
    Sample,
    Step,
    TangentUpdate,
    Velocity,
)

_ARRIVED_MM = 0.05
_SEEK_TANGENT_FRACTION = 0.0  # SEEK/BACKOFF move along the normal only: no slip, so no friction tilt
# in the reading that the next tangent update takes theta_bar from
_LOST_SPEED_FACTOR = 0.5  # a lost contact halves the speed the steering ramps up from again
# SEEK and BACKOFF at 3 mm/s cross 0.06 mm of the force band (about 0.1 mm of bend deep) within the
# robot's 20 ms. Where the cell's measured delay is over 30 ms (tracking/loop_delay.py) they go no faster
# than crosses 0.06 mm within it: 1.5 mm/s at 40 ms, 1 mm/s at 60 ms. At 3 mm/s and 60 ms the tracker
# cycled TRACK -> BACKOFF -> TRACK -> SEEK every few samples (300 corrections per 160 mm, points 0.25 mm off)
_DESIGN_DELAY_S = 0.03
_BAND_TRAVEL_MM = 0.06
_MIN_SEEK_MM_S = 0.3


class Tracker(LimitsMixin, SteeringMixin):
    """Feed it samples in time order; it answers each with at most one command and some events."""

    def __init__(
        self,
        params: TrackingParams,
        calibration: BendCalibration | None = None,
        tip_radius_mm: float = 2.5,
        *,
        robot_max_speed_mm_s: float | None = ROBOT_MAX_SPEED_MM_S,
    ) -> None:
        self.params = params.validate(robot_max_speed_mm_s)
        if not (math.isfinite(tip_radius_mm) and tip_radius_mm > 0):
            raise ValueError(f"tip_radius_mm={tip_radius_mm} must be a finite number > 0")
        self.calibration = calibration
        self.tip_radius_mm = float(tip_radius_mm)
        self.local = LocalFit(params.fit_window_mm)  # tip-centre geometry: contact normals, position estimators
        self.estimator: TangentEstimator = make_estimator(params, self.local)
        centred = params.contact_normal == "centred"
        self.normals = CentredNormals(params.normal_half_window_mm, tip_radius_mm=tip_radius_mm) if centred else None
        self.normals_rejected = 0  # samples whose every normal disagreed with their force: no point
        self.normals_unknown = 0  # samples with no centre path along the outline about them: no point
        self.delay = LoopDelay()  # the cell's command-to-motion delay, measured (tracking/loop_delay.py)
        self._centre = (0.0, 0.0)
        self.mode = Mode.APPROACH
        self.state = RunState.RUNNING
        self.reason = ""
        self.samples = 0
        self.corrections = 0  # TRACK -> SEEK/BACKOFF switches: the normal-direction corrections
        self.s_mm = 0.0  # robot path length since the first contact
        self.theta_rad = 0.0
        self.kappa_per_mm = 0.0
        self.speed_mm_s = params.speed_mm_s
        self._s_anchor = 0.0
        self._anchor: tuple[float, float] | None = None
        self._t_first: float | None = None
        self._t_prev: float | None = None
        self._xy_prev: tuple[float, float] | None = None
        self._dt_s = 0.01
        self._last_cmd: Command | None = None
        self._transit = params.start_mm is not None
        self._approach_origin: tuple[float, float] | None = None
        self._approach_dir: tuple[float, float] | None = None
        self._p0 = (0.0, 0.0)
        self._t0_dir = (1.0, 0.0)
        self._theta0 = 0.0
        self._geometry_theta = 0.0
        self._over_since: float | None = None
        self._dark_mm = 0.0
        self._dark_speed = 0.0  # the tracking speed when the force went
        self._pivot: tuple[float, float] | None = None
        self._fits_seen = 0
        self._delta = 0.0  # delta(|f|) of the current sample, once it is trusted
        self._f_hist = (0.0, 0.0)
        self._force_theta: float | None = None  # the force's tangent angle, smoothed
        self._kappa_peak = 0.0
        self._fit_fresh = False
        self._coast_mm_s = 0.0

    # -- public ------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.mode is Mode.DONE

    @property
    def turning_rad(self) -> float:
        """How far the contour's tangent has turned since the first contact (the local fit's, once
        there is one: the estimators' own headings change only at their updates)."""
        return self._geometry_theta - self._theta0

    def feed(self, sample: Sample) -> Step:
        self._check(sample)
        if self.mode is Mode.DONE:
            return Step()
        self.samples += 1
        t = sample.t_s
        if self._t_first is None:
            self._t_first = t
        gap = 0.0 if self._t_prev is None else t - self._t_prev
        if gap > 0.0:
            self._dt_s += 0.1 * (min(gap, 0.1) - self._dt_s)
        self._t_prev = t
        f = math.hypot(sample.fx_g, sample.fy_g)
        self._move(sample, f)
        events: list[Event] = []
        failure = self._safety(t, f, gap)
        if failure:
            return self._finish(t, RunState.FAILED, failure, events)
        if self.mode is Mode.APPROACH:
            if self._approach_origin is not None and self.delay.delay_s is None:
                self.delay.estimate(t)  # once: the start from rest is in the window (tries twice a second)
            command = self._approach(sample, f, events)
        else:
            command = self._contact(sample, f, events)
        if self.done:  # the mode step above may have ended the run
            return Step(Halt(), events)
        command = self._dedup(command)
        self._delay_sees(sample, command)
        return Step(command, events)

    def _delay_sees(self, s: Sample, command: Command | None) -> None:
        self.delay.position(s.t_s, s.x_mm, s.y_mm)
        if isinstance(command, Velocity):
            self.delay.command(s.t_s, command.vx_mm_s, command.vy_mm_s)
        elif command is not None:  # a MoveTo: its motion is no velocity to compare with
            self.delay.forget()

    def _seek_speed(self) -> float:
        """SEEK and BACKOFF's normal speed: the params' (3 mm/s at most, sized for the robot's 20 ms),
        and, once the cell's measured delay is longer than that design allows (a slow or loaded host,
        a time-scaled simulator), no faster than crosses `_BAND_TRAVEL_MM` of the band within it."""
        vs = self.params.seek_speed
        d = self.delay.delay_s
        if d is None or d <= _DESIGN_DELAY_S:
            return vs
        return min(vs, max(_MIN_SEEK_MM_S, _BAND_TRAVEL_MM / d))

    def abort(self, t_s: float, reason: str, state: RunState = RunState.STOPPED) -> Step:
        """End the run from outside (a user's stop, a device fault): Halt, and no more commands."""
        if self.mode is Mode.DONE:
            return Step()
        return self._finish(t_s, state, reason, [])

    # -- modes -------------------------------------------------------------------------------
    def _approach(self, s: Sample, f: float, events: list[Event]) -> Command | None:
        p = self.params
        x, y = s.x_mm, s.y_mm
        if self._transit:
            assert p.start_mm is not None
            if f > 0.0:
                self._fail_now(s.t_s, "touched something on the way to start_mm", events)
                return None
            if math.hypot(x - p.start_mm[0], y - p.start_mm[1]) > _ARRIVED_MM:
                return MoveTo(p.start_mm[0], p.start_mm[1], 0.0, p.transit_speed_mm_s)
            self._transit = False
        if self._approach_origin is None:
            self._approach_origin = (x, y)
            if p.approach_deg is not None:
                a = math.radians(p.approach_deg)
                self._approach_dir = (math.cos(a), math.sin(a))
            else:
                dx, dy = p.aim_mm[0] - x, p.aim_mm[1] - y
                d = math.hypot(dx, dy)
                if d < 1e-6:
                    self._fail_now(s.t_s, "no approach direction: the robot is at aim_mm", events)
                    return None
                self._approach_dir = (dx / d, dy / d)
        if f >= p.force_low_g:
            return self._first_contact(s, f, events)
        ox, oy = self._approach_origin
        if math.hypot(x - ox, y - oy) > p.max_approach_mm:
            self._fail_now(s.t_s, f"no contact within {p.max_approach_mm:g} mm of approach", events)
            return None
        assert self._approach_dir is not None
        v = p.approach_speed_mm_s
        return Velocity(v * self._approach_dir[0], v * self._approach_dir[1])

    def _first_contact(self, s: Sample, f: float, events: list[Event]) -> Command | None:
        theta_bar = theta_from_force(s.fx_g, s.fy_g)
        self._f_hist = (f, f)
        self._anchor = (s.x_mm, s.y_mm)
        self._s_anchor = self.s_mm = 0.0
        self._p0 = (s.x_mm, s.y_mm)
        self._t0_dir = (math.cos(theta_bar), math.sin(theta_bar))
        self._theta0 = self._geometry_theta = theta_bar
        self.theta_rad, self.kappa_per_mm = self.estimator.start(s.x_mm, s.y_mm, 0.0, theta_bar)
        self._observe(s, f)
        self._emit_fit(s.t_s, events)
        new = Mode.BACKOFF if f > self.params.force_high_g else Mode.TRACK
        self._set_mode(s.t_s, new, events)
        return self._motion(s, f)

    def _contact(self, s: Sample, f: float, events: list[Event]) -> Command | None:
        est = self.estimator
        t, x, y = s.t_s, s.x_mm, s.y_mm
        trusted = self._observe(s, f)
        theta, kappa = est.heading(x, y, self.s_mm)
        self.theta_rad, self.kappa_per_mm = theta, kappa
        self._smooth_force_theta(s, f, theta)
        local = self.local.heading(0.0, theta)
        self._fit_fresh = local is not None
        self._geometry_theta = theta if local is None else local[0]
        if trusted:
            self._place(s, local, events)
        elif f == 0.0 and self.normals is not None:
            self.normals.break_path()  # no chord spans the gap (tracking/contact_normal.py)
        ended = self._ending(s)
        if ended:
            self._finish(t, ended[0], ended[1], events)
            return None
        new = self._mode_for(self._median_force(f))
        if new is not self.mode:
            if new is Mode.TRACK:
                # back in the band by the median of three, but this reading may be weak or none: its
                # direction is then noise (a zero reading's is arbitrary; at x10 it turned the heading
                # by 140 degrees, and the seek that followed went off the part for good)
                if f >= self.params.force_low_g:
                    theta_bar = wrap_near(theta_from_force(s.fx_g, s.fy_g), theta)
                    self.theta_rad, self.kappa_per_mm = est.update(x, y, self.s_mm, theta_bar)
            elif self.mode is Mode.TRACK:
                self.corrections += 1
                self.delay.estimate(t)  # an overshoot of the band: is the cell slower than designed for?
                # off the band: too fast for here; coast on along the curve, and ramp up again lower
                self._coast_mm_s = self.speed_mm_s
                self.speed_mm_s *= _LOST_SPEED_FACTOR
            self._set_mode(t, new, events)
        self._emit_fit(t, events)
        return self._motion(s, f)

    def _median_force(self, f: float) -> float:
        """Median of the last three |f|: one noisy reading (±20 % per axis) does not switch modes."""
        a, b = self._f_hist
        self._f_hist = (b, f)
        return max(min(a, b), min(max(a, b), f))

    def _mode_for(self, f: float) -> Mode:
        """The band of §3, with hysteresis so that one noisy reading does not end a SEEK or BACKOFF."""
        p = self.params
        if f > p.force_high_g:
            return Mode.BACKOFF
        if f < p.force_low_g:
            return Mode.SEEK
        if self.mode is Mode.SEEK and f < p.force_low_g + p.hysteresis_g:
            return Mode.SEEK
        if self.mode is Mode.BACKOFF and f > p.force_high_g - p.hysteresis_g:
            return Mode.BACKOFF
        return Mode.TRACK

    def _observe(self, s: Sample, f: float) -> bool:
        """Feed a trustworthy reading's tip centre to the estimator; remember it as the pivot."""
        if not (0.0 < f < self.params.trusted_max_g):
            return False
        delta = self._delta = self.calibration.delta_mm_of(f) if self.calibration is not None else 0.0
        cx, cy = self._centre = tip_centre(s.x_mm, s.y_mm, s.fx_g, s.fy_g, delta)
        self.local.add(cx, cy, s.fx_g, s.fy_g)
        self.estimator.observe(cx, cy, self.s_mm)
        r = self.tip_radius_mm
        self._pivot = (cx - r * math.sin(self.theta_rad), cy + r * math.cos(self.theta_rad))
        return True

    def _normal_theta(self, local: tuple[float, float] | None) -> float | None:
        """The causal tangent angle for the contact normal, or None while it is not trustworthy."""
        if self.params.contact_normal == "estimator":
            return self.theta_rad if self.estimator.ready else None
        return None if local is None else local[0]

    def _place(self, s: Sample, local: tuple[float, float] | None, events: list[Event]) -> None:
        """Output this sample's contact point now, or (centred normals) once the path is known past it."""
        if self.normals is None:
            theta = self._normal_theta(local)
            if theta is not None:
                events.append(self._contact_point(s, theta, self._delta, self.mode))
            return
        self.normals.add(s.t_s, *self._centre, (s, self._delta, self.mode))
        self._emit_ready(self.normals.ready(s.t_s, self._geometry_theta), events)

    def _emit_ready(self, ready: list[tuple[Any, float | None]], events: list[Event]) -> None:
        for (s, delta, mode), theta in ready:
            if theta is None:
                # no path along the outline around it yet: a first contact that has only pressed in and
                # backed off. The causal fit's heading there is the first force's direction, noise and
                # friction (17 degrees off at x10 put a first point 0.11 mm out): no point rather than that
                self.normals_unknown += 1
                continue
            if not agrees_with_force(theta, s.fx_g, s.fy_g):
                self.normals_rejected += 1  # no point rather than one up to 2 tip radii off
                continue
            events.append(self._contact_point(s, theta, delta, mode))

    def _contact_point(self, s: Sample, theta: float, delta: float, mode: Mode) -> ContactPoint:
        normal = (math.sin(theta), -math.cos(theta))
        x, y, rx, ry = adjust_contact(s.x_mm, s.y_mm, s.fx_g, s.fy_g, normal, self.tip_radius_mm, delta)
        return ContactPoint(s.t_s, x, y, rx, ry, s.fx_g, s.fy_g, mode)

    # -- motion ------------------------------------------------------------------------------
    def _motion(self, s: Sample, f: float) -> Command:
        if self.estimator.continuous:
            return self._steered_motion(s, f)
        p = self.params
        theta = self.theta_rad
        v = speed_for_curvature(
            self.kappa_per_mm,
            set_speed_mm_s=p.speed_mm_s,
            deviation_mm=p.corner_deviation_mm,
            time_s=p.corner_time_s,
            min_speed_mm_s=p.min_speed_mm_s,
        )
        if self.local.fitted is None:
            v = min(v, STARTUP_SPEED_MM_S)  # until the contour's own geometry is known
        self.speed_mm_s = v
        tx, ty = math.cos(theta), math.sin(theta)
        if self.mode is Mode.TRACK:
            return Velocity(v * tx, v * ty)
        vs = self._seek_speed()
        if self.mode is Mode.BACKOFF:
            return self._backoff(s, f, vs)
        ux, uy = self._seek_direction(s)
        vt = _SEEK_TANGENT_FRACTION * min(vs, v)
        return Velocity(vs * ux + vt * tx, vs * uy + vt * ty)

    def _seek_direction(self, s: Sample) -> tuple[float, float]:
        """Inward: along -n at first, toward the last contact (around the corner) if the robot overshoots."""
        theta = self.theta_rad
        nx, ny = math.sin(theta), -math.cos(theta)
        ux, uy = -nx, -ny
        if self._pivot is not None:
            dx, dy = self._pivot[0] - s.x_mm, self._pivot[1] - s.y_mm
            d = math.hypot(dx, dy)
            if d > 0.3:
                ux, uy = (ux + dx / d) / 2.0, (uy + dy / d) / 2.0
                u = math.hypot(ux, uy)
                ux, uy = (ux / u, uy / u) if u > 1e-9 else (-nx, -ny)
        return ux, uy

    def _dedup(self, command: Command | None) -> Command | None:
        last = self._last_cmd
        if isinstance(command, Velocity) and isinstance(last, Velocity):
            dv = math.hypot(command.vx_mm_s - last.vx_mm_s, command.vy_mm_s - last.vy_mm_s)
            if dv < 1e-3 + 1e-3 * math.hypot(command.vx_mm_s, command.vy_mm_s):
                return None
        if command is not None and command == last:
            return None
        if command is not None:
            self._last_cmd = command
        return command

    # -- events ------------------------------------------------------------------------------
    def _emit_fit(self, t: float, events: list[Event]) -> None:
        est = self.estimator
        if est.fits != self._fits_seen:
            self._fits_seen = est.fits
            events.append(TangentUpdate(t, self.s_mm, est.theta, est.kappa, self.speed_mm_s))

    def _set_mode(self, t: float, mode: Mode, events: list[Event]) -> None:
        if mode is not self.mode:
            events.append(ModeChange(t, mode, self.mode))
            self.mode = mode

    def _fail_now(self, t: float, reason: str, events: list[Event]) -> None:
        self._finish(t, RunState.FAILED, reason, events)

    def _finish(self, t: float, state: RunState, reason: str, events: list[Event]) -> Step:
        if self.normals is not None:  # the points still waiting for the path past them
            self._emit_ready(self.normals.flush(self._geometry_theta), events)
        self._set_mode(t, Mode.DONE, events)
        self.state = state
        self.reason = reason
        events.append(Finished(t, state, reason))
        self._last_cmd = Halt()
        return Step(Halt(), events)
