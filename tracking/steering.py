"""The motion of a steering (continuous) estimator inside the tracker: speed, coasting, walls ahead.

A mixin of `tracking.tracker.Tracker`, apart only to keep that module readable: these methods read and
write the tracker's own state. `lookahead` follows the local fit every sample; at speed that needs its
own §3.2 law (the straight-step time is only the latency), a held curvature peak and a speed ramp,
coasting along the curve while it seeks or backs off (the arm needs v / 2000 mm/s^2 to stop), and the
force's tangent when that shows a wall ahead (docs/tracking.md, issue 14). BACKOFF goes along the
reading for every estimator.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from tracking.estimators import theta_from_force, wrap_near
from tracking.speed import speed_for_curvature
from tracking.types import Command, Mode, Sample, Velocity

if TYPE_CHECKING:
    from tracking.estimators import LocalFit, TangentEstimator
    from tracking.params import TrackingParams

_BACKOFF_GAIN_PER_G = 0.02  # BACKOFF speed: the seek speed, 1.8x at 170 g (40 g above the band)
STARTUP_SPEED_MM_S = 2.0  # until the local fit of the contour exists, the force is all there is
# ...but a steering estimator at a high set speed crawls at this fraction of it: the first fit needs
# 1 mm of chord, and at 2 mm/s that was 0.6 s of a 7-9 s run at --speed 100 (8 mm/s there; at 25 mm/s
# and below nothing changes, so the hard parts' 20 mm/s start is the same)
_STARTUP_FRACTION = 0.08
_WALL_RAD = math.radians(40.0)  # force tangent this far right of the fit's: a wall ahead (friction tilts 17)
_KAPPA_HOLD_S = 0.1  # the curvature that sets a steering estimator's speed is held this long
_COAST_DECAY = 0.7  # per sample: the tangential speed kept while seeking or backing off
_GUESS_SPEED_MM_S = 20.0  # a steering estimator's top speed on a stale or straight-line fit
# SEEK with no force at all: the stick is clear of the part, by up to v^2 / 4000 mm + the latency's run
# after a loss at speed (4-5 mm at 100 mm/s), so it goes back faster than the seek speed that makes the
# first touch gentle: a tenth of the set speed, at most 10 mm/s (at 3 mm/s the crawl back took 0.3-0.8 s
# per corner of the rounded rectangle at --speed 100); at 30 mm/s and below nothing changes
_DARK_SEEK_MM_S = 10.0
_DARK_FRACTION = 0.1
_FORCE_GAIN_REF_MM_S = 40.0  # above this speed the normal force loop's gain grows with it (issue 14)
_FORCE_SMOOTHING = 0.5  # the force's tangent is smoothed over a few readings (+-11 deg of noise each)
# SEEK with some force while coasting: the stick is still touching, a fraction of a millimetre out (the
# band is 0.15-0.34 mm of bend), not clear of the part. It comes in at twice the TRACK loop's rate for
# its force error, not at a quarter of the coasting speed: at 70 mm/s that was 18 mm/s inward, 0.5 mm a
# latency, and every light touch on the bean's gentle curves at --speed 100 bounced to 170 g and back.
# Only above _FORCE_GAIN_REF_MM_S: at 20 mm/s the slower pull-in let a point land inside the dovetail
_SEEK_FORCE_LOOP = 2.0
# a concave curvature sets the speed as this many times itself: the local fit reaches into the stretch
# before the bend, so it under-reads one (the bean's 5.9 mm tip path read 0.05-0.064 /mm for 0.17), and
# an under-read concave bend drives the stick into the wall ahead, saturated, with no way to know how deep
_CONCAVE_FACTOR = 3.0


class SteeringMixin:
    params: TrackingParams
    estimator: TangentEstimator
    local: LocalFit
    mode: Mode
    theta_rad: float
    kappa_per_mm: float
    speed_mm_s: float
    s_mm: float
    _dt_s: float
    _fit_fresh: bool
    _coast_mm_s: float
    _kappa_peak: float
    _force_theta: float | None

    def _seek_direction(self, s: Sample) -> tuple[float, float]:
        raise NotImplementedError

    def _seek_speed(self) -> float:
        raise NotImplementedError

    def _smooth_force_theta(self, s: Sample, f: float, theta: float) -> None:
        if f == 0.0:
            self._force_theta = None
            return
        tb = wrap_near(theta_from_force(s.fx_g, s.fy_g), theta)
        ft = self._force_theta
        self._force_theta = tb if ft is None else ft + _FORCE_SMOOTHING * (wrap_near(tb, ft) - ft)

    def _steered_motion(self, s: Sample, f: float) -> Command:
        """A continuous estimator's motion: along the curve, extrapolated over the latency, with a
        normal force loop. Off the band it keeps coasting along the curve (decaying) while it seeks or
        backs off: the arm needs v / 2000 mm/s^2 to stop, so a dead stop at speed overshoots the
        curve by millimetres, and then the crawl back at seek speed costs more than the whole pass."""
        p = self.params
        est = self.estimator
        v = self._steered_speed()
        lead = p.latency_s + 0.5 * self._dt_s
        if self.mode is Mode.TRACK:
            theta, _ = est.heading(s.x_mm, s.y_mm, self.s_mm, v * lead)
            wall = self._wall_ahead(theta)
            if wall is not None:
                if self.local.fitted is not None:
                    self.local.restart()  # fit the new wall alone
                est.steer(wall)
                theta = self.theta_rad = wall
                self.kappa_per_mm = 0.0
                v = self.speed_mm_s = min(v, self._seek_speed())
            tx, ty = math.cos(theta), math.sin(theta)
            nx, ny = ty, -tx  # outward normal: the part is on the left of counter-clockwise travel
            vn_max = 0.25 * v + 1.0
            # the force error a given heading lag makes grows with the speed, and so must the loop that
            # cancels it: at 100 mm/s, 0.02 mm/s/g moved the stick by 1 mm/s for a 50 g error; 2.5x that
            # closes at ~26 /s against the stick's ~0.002 mm/g, well inside 30 ms of latency and sampling
            gain = p.force_gain_mm_s_per_g * max(1.0, v / _FORCE_GAIN_REF_MM_S)
            vn = max(-vn_max, min(vn_max, gain * (f - p.force_target_g)))
            return Velocity(v * tx + vn * nx, v * ty + vn * ny)
        vs = self._seek_speed()
        if f == 0.0 and self.mode is Mode.SEEK:
            vs = max(vs, min(_DARK_SEEK_MM_S, _DARK_FRACTION * p.speed_mm_s))
        coast = self._coast_mm_s = self._coast_mm_s * _COAST_DECAY
        if coast < vs or not self._fit_fresh:
            if self.mode is Mode.BACKOFF:
                return self._backoff(s, f, vs)
            ux, uy = self._seek_direction(s)
            return Velocity(vs * ux, vs * uy)
        theta, _ = est.heading(s.x_mm, s.y_mm, self.s_mm, coast * lead)
        tx, ty = math.cos(theta), math.sin(theta)
        if self.mode is Mode.BACKOFF:
            back = self._backoff(s, f, vs)
            return Velocity(back.vx_mm_s + coast * tx, back.vy_mm_s + coast * ty)
        vn = 0.25 * coast + 1.0  # as far in as the force loop would go
        if f > 0.0 and p.speed_mm_s > _FORCE_GAIN_REF_MM_S:
            gain = p.force_gain_mm_s_per_g * max(1.0, coast / _FORCE_GAIN_REF_MM_S)
            vn = min(vn, max(1.0, _SEEK_FORCE_LOOP * gain * (p.force_target_g - f)))
        return Velocity(coast * tx - vn * ty, coast * ty + vn * tx)

    def _steered_speed(self) -> float:
        """The §3.2 law for an estimator that steers along the curve: its straight-step time is the
        latency and a sample or two (`steer_time_s`), the curvature is the peak of the last ~0.1 s
        (a fit's curvature is noisy at speed, and a single low one must not send the stick off the
        curve at full speed), and the speed rises at most at `speed_ramp_mm_s2`; it drops at once.
        The local fit's window follows the speed, so that it always spans `fit_window_s` of travel."""
        p = self.params
        dt = self._dt_s
        k = self.kappa_per_mm
        k = -_CONCAVE_FACTOR * k if k < 0.0 else k
        self._kappa_peak = max(k, self._kappa_peak * math.exp(-dt / _KAPPA_HOLD_S))
        v = speed_for_curvature(
            self._kappa_peak,
            set_speed_mm_s=p.speed_mm_s,
            deviation_mm=p.corner_deviation_mm,
            time_s=p.steer_time_s,
            min_speed_mm_s=p.min_speed_mm_s,
        )
        if self.mode is not Mode.TRACK:  # the speed to come back to TRACK at: never rising meanwhile
            v = self.speed_mm_s = min(v, self.speed_mm_s)
            return v
        v = min(v, self.speed_mm_s + p.speed_ramp_mm_s2 * dt)
        if self.local.fitted is None:
            v = min(v, max(STARTUP_SPEED_MM_S, _STARTUP_FRACTION * p.speed_mm_s))  # until the contour is known
        elif not (self._fit_fresh and self.local.quadratic):  # a stale fit or a mere line: a guess
            v = min(v, _GUESS_SPEED_MM_S)
        self.local.window_mm = max(p.fit_window_mm, v * p.fit_window_s)
        self.speed_mm_s = v
        return v

    def _wall_ahead(self, theta: float) -> float | None:
        """The force's tangent when it says the outline turns away to the right, into the part, far
        more than friction and noise explain: a concave corner or a notch's bottom just reached.

        The positions cannot say so: a stick pressed into the wall ahead stops moving along the
        outline, its local fit stops refitting, and its stale heading keeps pushing into the wall
        (seen stuck for hours of virtual time in a 30-degree notch). The force's own tangent runs
        along the new wall, tilted outward by friction: away from the part, the safe side."""
        ft = self._force_theta
        if ft is None or ft - theta > -_WALL_RAD:
            return None
        return ft

    def _backoff(self, s: Sample, f: float, vs: float) -> Velocity:
        """Away from whatever pushes: along the reading itself, not the estimated normal. In a concave
        corner the wall that pushes is the one ahead, and backing off the last wall's normal keeps the
        stick pressed on it (saturated, until the overforce limit fails the run). Faster the harder it
        pushes: the reading is clipped at 170 g, so a saturated stick may be deep."""
        p = self.params
        u = vs * (1.0 + _BACKOFF_GAIN_PER_G * max(0.0, f - p.force_high_g))
        if f > 0.0:
            return Velocity(u * s.fx_g / f, u * s.fy_g / f)
        # no reading this sample (the mode follows the median of three): out along the force's last tangent
        ft = self.theta_rad if self._force_theta is None else self._force_theta
        return Velocity(u * math.sin(ft), -u * math.cos(ft))
