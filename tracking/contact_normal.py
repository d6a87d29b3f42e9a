"""The contact normal of each output point, from the tip-centre path on BOTH sides of it (issue 14).

The contact is one tip radius from the tip's centre along the inward normal of the path the centre
follows (the outline is the envelope of the tip's circles). A normal from the recent path only (a
causal local fit) lags wherever that path turns fast: by 20-28 degrees round a 0.5-1 mm convex corner
(the mouth of a notch), where the centre path has a 3 mm radius and a normal off by e puts the point
r + rho - sqrt(r^2 + (r + rho)^2 - 2 r (r + rho) cos e) outside (0.45 mm for e = 21 deg, rho = 1 mm).

Here the tangent at a sample is the chord of the centre path between the points h before and h after
it (path length along binned centres): exact on any circular arc whatever h, since the chord of a
symmetric arc is parallel to its middle tangent; at a jump of curvature (a line meeting a fillet) it
is off by at most half the turn within h. So an output point waits until the centre has gone h past
it: a delay of h / v (0.4 mm: 20 ms at 20 mm/s). A sample that has waited `max_wait_s` (the stick
stuck in a corner) or is still waiting at the end of the run is placed with the chord from h before
it to the newest centre.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any


@dataclass(slots=True)
class _Pending:
    t_s: float
    path_mm: float  # where its centre lies along the binned path
    payload: Any  # the caller's data, handed back with the normal


class CentredNormals:
    """Feed centres (`add`) in time order; `ready()` hands back (payload, theta) per sample, theta the
    tangent angle (tracking direction; the outward normal is (sin, -cos)), in the order added."""

    def __init__(self, half_window_mm: float = 0.4, bin_mm: float = 0.1, max_wait_s: float = 1.0) -> None:
        self.h = half_window_mm
        self.bin_mm = bin_mm
        self.max_wait_s = max_wait_s
        self._bins: deque[tuple[float, float, float]] = deque()  # (path, x, y) of closed bins
        self._path = 0.0
        self._open: list[float] = [0.0, 0.0, 0.0, 0.0, 0.0]  # sum x, sum y, n, first x, first y
        self._pending: deque[_Pending] = deque()

    @property
    def waiting(self) -> int:
        return len(self._pending)

    def add(self, t_s: float, cx: float, cy: float, payload: Any) -> None:
        o = self._open
        if o[2] == 0:
            o[3], o[4] = cx, cy
        o[0] += cx
        o[1] += cy
        o[2] += 1
        here = self._path
        if self._bins:
            _, bx, by = self._bins[-1]
            here = self._path + math.hypot(cx - bx, cy - by)
        self._pending.append(_Pending(t_s, here, payload))
        if (cx - o[3]) ** 2 + (cy - o[4]) ** 2 >= self.bin_mm**2:
            self._close()

    def _close(self) -> None:
        o = self._open
        x, y = o[0] / o[2], o[1] / o[2]
        if self._bins:
            _, bx, by = self._bins[-1]
            self._path += math.hypot(x - bx, y - by)
        self._bins.append((self._path, x, y))
        self._open = [0.0, 0.0, 0.0, 0.0, 0.0]
        # keep enough path behind the oldest waiting sample for its window
        keep_from = (self._pending[0].path_mm if self._pending else self._path) - 2 * self.h - self.bin_mm
        while len(self._bins) > 2 and self._bins[1][0] < keep_from:
            self._bins.popleft()

    def ready(self, t_s: float, theta_hint: float) -> list[tuple[Any, float | None]]:
        """Samples whose window is complete (or which waited too long), with their tangent angle,
        unwrapped near `theta_hint`; None for a sample with no usable chord (no path yet)."""
        out = []
        while self._pending:
            p = self._pending[0]
            complete = self._path >= p.path_mm + self.h
            if not complete and t_s - p.t_s < self.max_wait_s:
                break
            self._pending.popleft()
            out.append((p.payload, self._theta(p.path_mm, theta_hint)))
        return out

    def flush(self, theta_hint: float) -> list[tuple[Any, float | None]]:
        """Every waiting sample, one-sided where the path ends (the run is over)."""
        if self._open[2]:
            self._close()
        out = [(p.payload, self._theta(p.path_mm, theta_hint)) for p in self._pending]
        self._pending.clear()
        return out

    def _theta(self, at_mm: float, hint: float) -> float | None:
        if len(self._bins) < 2:
            return None
        ax, ay = self._at(at_mm - self.h)
        bx, by = self._at(at_mm + self.h)
        dx, dy = bx - ax, by - ay
        if dx * dx + dy * dy < (0.25 * self.h) ** 2:
            return None  # the path barely moved: no direction
        theta = math.atan2(dy, dx)
        return hint + math.remainder(theta - hint, 2.0 * math.pi)

    def _at(self, path_mm: float) -> tuple[float, float]:
        """The binned path at a path length (clamped to its ends)."""
        bins = self._bins
        if path_mm <= bins[0][0]:
            return bins[0][1], bins[0][2]
        if path_mm >= bins[-1][0]:
            return bins[-1][1], bins[-1][2]
        lo, hi = 0, len(bins) - 1  # binary search: bins are in increasing path length
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if bins[mid][0] <= path_mm:
                lo = mid
            else:
                hi = mid
        p0, x0, y0 = bins[lo]
        p1, x1, y1 = bins[hi]
        w = (path_mm - p0) / (p1 - p0) if p1 > p0 else 0.0
        return x0 + w * (x1 - x0), y0 + w * (y1 - y0)


# The force on the stick pushes it off the part: along the contact's outward normal, tilted by friction
# (mu 0.3: 17 deg) and the sensor's error; two contacts at once (a groove, a bridged mouth) tilt it
# further, up to half the angle between the two walls' normals. Beyond this bound the chord is no
# tangent of the outline where the tip touched it.
MAX_NORMAL_FORCE_ANGLE_RAD = math.radians(90.0)
MIN_CHECK_FORCE_G = 20.0  # below it a reading's direction is mostly noise: no evidence either way


def agrees_with_force(theta: float, fx_g: float, fy_g: float,
                      max_angle_rad: float = MAX_NORMAL_FORCE_ANGLE_RAD) -> bool:
    """Whether the outward normal (sin, -cos) of tangent angle `theta` lies within `max_angle_rad` of
    the reading's force. A normal pointing into the force comes from a centre path that ran backwards
    along the outline (a seek or a back-off retracing it, a restart after the arm stopped), or across
    it: its point would land up to two tip radii outside the part."""
    f = math.hypot(fx_g, fy_g)
    if f < MIN_CHECK_FORCE_G:
        return True
    return (math.sin(theta) * fx_g - math.cos(theta) * fy_g) / f >= math.cos(max_angle_rad) + 1e-12
