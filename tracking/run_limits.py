"""What ends a tracking run, and what it refuses, as the tracker's checks: a bad sample (ValueError), the
safety limits (overforce for too long, contact lost for good), the path length they measure, and the
ends of a run (closed on its start, too many turns, length and time limits).

A mixin of `tracking.tracker.Tracker`, apart only to keep that module readable: these methods read and
write the tracker's own state. Imports tracking.params and tracking.types only.
"""

from __future__ import annotations

import math

from tracking.params import TrackingParams
from tracking.types import Mode, RunState, Sample

_TWO_PI = 2.0 * math.pi
_PATH_CHORD_MM = 0.2  # path length is summed over chords at least this long (robot noise ±0.02 mm)
_STOP_TIME_S = 0.1  # latency and deceleration: the arm runs on about v * this after contact is lost
# No sample for this long: the host was away (a stall; the controller's lease stopped the arm). The
# overforce clock restarts then, so that the back-off gets its full overforce_s once the host is back:
# at x10, a 0.4 s stall with the stick pressed at 170 g was 4 s of world time, and failed the run at once.
_HOST_AWAY_S = 0.1
_CLOSE_TURNING_RAD = _TWO_PI - math.pi / 3  # the contour may close only after most of a turn


def _finite(v: object) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


class LimitsMixin:
    params: TrackingParams
    mode: Mode
    speed_mm_s: float
    s_mm: float
    _t_prev: float | None
    _t_first: float | None
    _over_since: float | None
    _dark_mm: float
    _dark_speed: float
    _xy_prev: tuple[float, float] | None
    _anchor: tuple[float, float] | None
    _s_anchor: float
    _p0: tuple[float, float]
    _t0_dir: tuple[float, float]

    @property
    def turning_rad(self) -> float:
        raise NotImplementedError

    def _check(self, s: Sample) -> None:
        isfinite = math.isfinite
        try:
            ok = isfinite(s.t_s) and isfinite(s.fx_g) and isfinite(s.fy_g) and isfinite(s.x_mm) and isfinite(s.y_mm)
        except TypeError:
            ok = False
        if not ok:
            bad = next(n for n in ("t_s", "fx_g", "fy_g", "x_mm", "y_mm") if not _finite(getattr(s, n)))
            raise ValueError(f"sample {bad}={getattr(s, bad)!r} is not a finite number")
        if self._t_prev is not None and s.t_s < self._t_prev:
            raise ValueError(f"sample time went backwards: {s.t_s} s after {self._t_prev} s")

    def _safety(self, t: float, f: float, gap_s: float) -> str:
        p = self.params
        if f >= p.overforce_g:
            if self._over_since is None or gap_s > _HOST_AWAY_S:
                self._over_since = t
            elif t - self._over_since > p.overforce_s:
                return f"force above {p.overforce_g:.0f} g for longer than {p.overforce_s:g} s"
        else:
            self._over_since = None
        # the arm's own stopping run at the speed contact was lost at does not count as seeking
        limit = p.lost_contact_mm + _STOP_TIME_S * self._dark_speed
        if self.mode is not Mode.APPROACH and self._dark_mm > limit:
            return (
                f"contact lost: no force over {self._dark_mm:.1f} mm of seeking "
                f"(limit {limit:g} mm); was the part removed?"
            )
        return ""

    def _move(self, s: Sample, f: float) -> None:
        """Path length (over chords >= 0.2 mm) and the distance travelled without any force."""
        x, y = s.x_mm, s.y_mm
        if self._xy_prev is not None and f == 0.0 and self.mode is not Mode.APPROACH:
            if self._dark_mm == 0.0:
                self._dark_speed = self.speed_mm_s if self.mode is Mode.TRACK else 0.0
            self._dark_mm += math.hypot(x - self._xy_prev[0], y - self._xy_prev[1])
        elif f > 0.0:
            self._dark_mm = 0.0
        self._xy_prev = (x, y)
        if self._anchor is None:
            return
        d = math.hypot(x - self._anchor[0], y - self._anchor[1])
        if d >= _PATH_CHORD_MM:
            self._s_anchor += d
            self._anchor = (x, y)
            d = 0.0
        self.s_mm = self._s_anchor + d

    def _ending(self, s: Sample) -> tuple[RunState, str] | None:
        p = self.params
        turning = self.turning_rad
        dx, dy = s.x_mm - self._p0[0], s.y_mm - self._p0[1]
        if (
            turning >= _CLOSE_TURNING_RAD
            and math.hypot(dx, dy) <= p.close_radius_mm
            and dx * self._t0_dir[0] + dy * self._t0_dir[1] >= p.close_overlap_mm
        ):
            return RunState.COMPLETED, f"closed on its start after one full turn ({self.s_mm:.1f} mm of path)"
        if abs(turning) > _TWO_PI * p.max_turns:
            return RunState.FAILED, f"the contour did not close after {p.max_turns:g} turns"
        if p.max_length_mm is not None and self.s_mm >= p.max_length_mm:
            return RunState.COMPLETED, f"length limit of {p.max_length_mm:g} mm reached"
        assert self._t_first is not None
        if p.max_time_s is not None and s.t_s - self._t_first >= p.max_time_s:
            return RunState.COMPLETED, f"time limit of {p.max_time_s:g} s reached"
        return None
