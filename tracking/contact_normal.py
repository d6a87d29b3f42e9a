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
stuck in a corner) is placed with the chord from h before it to the newest centre; one still waiting
at the end of the run, or with no path about it (a first contact that only pressed in), is not placed.

Where contact was lost (`break_path`, a sharp convex corner overrun) the centre path has a gap: the
stick left the offset curve and met it again further round. A chord interpolated into the gap runs
inside the arc (at a 0.5 mm corner it turned the last point's normal 6 degrees ahead: 0.105 mm out),
and a bin spanning it averages two distant centres. So the open bin is closed at a break, and a
window that reaches into a gap takes instead the tangent at the sample of the circle through the
real centres on each side (the last at least h before, the first at least h after, across the gap
if need be): a stick pivoting round a corner keeps its centre on one circle, so that is exact there
however far round the stick came back, and it is the chord's answer on a symmetric arc.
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
    x: float  # its centre
    y: float
    payload: Any  # the caller's data, handed back with the normal


# a real centre across a gap this far (in half-windows: 3.2 mm) is no pivot's: the stick was overrun
# round a fillet at speed (6 mm on the rounded rectangle's at 100 mm/s). At 4 half-windows the random
# parts' sharp corners at 20 mm/s came back that far too, and lost the circle they need (0.17 mm out)
_FAR_RETURN_H = 8.0
_ONE_SIDED_AGREE_RAD = math.radians(90.0)  # ...and it runs the way the stick was going, not back
# A window's chord against the path it spans: on the outline about 1 (0.99 round a 3 mm centre circle),
# but a first contact that pressed in and backed off in place (x10) binned 0.5 mm of path within
# 0.16 mm, its noise, and the chord's normal was 17 degrees off: the first point 0.11 mm out
_MIN_CHORD_OF_PATH = 0.6
# A sample's centre lies within 0.19 mm of the binned path at its own path length on every part at
# 20-100 mm/s. Pressed in and backed off at x10 before the stick moved on, the path there had folded
# (noise binned as length): a sample 0.33 mm from its place took a circle's normal 18 degrees off
_OFF_PATH_H = 0.625
_PIVOT_RADII = 1.6  # ...unless the circle through it is about one point: radius under this many tip radii


class CentredNormals:
    """Feed centres (`add`) in time order; `ready()` hands back (payload, theta) per sample, theta the
    tangent angle (tracking direction; the outward normal is (sin, -cos)), in the order added."""

    def __init__(
        self, half_window_mm: float = 0.4, bin_mm: float = 0.1, max_wait_s: float = 1.0, tip_radius_mm: float = 2.5
    ) -> None:
        self.h = half_window_mm
        self.tip_radius_mm = tip_radius_mm
        self.bin_mm = bin_mm
        self.max_wait_s = max_wait_s
        self._bins: deque[tuple[float, float, float]] = deque()  # (path, x, y) of closed bins
        self._path = 0.0
        self._open: list[float] = [0.0, 0.0, 0.0, 0.0, 0.0]  # sum x, sum y, n, first x, first y
        self._pending: deque[_Pending] = deque()
        self._gaps: deque[float] = deque()  # path length of the last bin before each loss of contact
        self._broken = False  # contact was lost since the last centre

    @property
    def waiting(self) -> int:
        return len(self._pending)

    def add(self, t_s: float, cx: float, cy: float, payload: Any) -> None:
        if self._broken:
            self._broken = False
            if self._bins:
                self._gaps.append(self._path)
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
        self._pending.append(_Pending(t_s, here, cx, cy, payload))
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
        while self._gaps and self._gaps[0] < self._bins[0][0]:
            self._gaps.popleft()

    def break_path(self) -> None:
        """Contact was lost: the centre path resumes, wherever it is, at the next `add`."""
        if self._broken or (not self._bins and not self._open[2]):
            return
        if self._open[2]:
            self._close()
        self._broken = True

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
            out.append((p.payload, self._theta_of(p, theta_hint, complete)))
        return out

    def flush(self, theta_hint: float) -> list[tuple[Any, float | None]]:
        """Every waiting sample (the run is over): None for those the path never went h past. A chord
        ending at the path's end ends at a sample's own centre, and a noisy last centre (0.06 mm off)
        tilted the last point's normal 12 degrees: 0.10 mm out. The last h of path gives no points."""
        if self._open[2]:
            self._close()
        out = [(p.payload, self._theta_of(p, theta_hint, True) if self._path >= p.path_mm + self.h else None)
               for p in self._pending]
        self._pending.clear()
        return out

    def _theta_of(self, p: _Pending, hint: float, complete: bool) -> float | None:
        if len(self._bins) < 2:
            return None  # no path yet (a stick held where it first touched for `max_wait_s`)
        mx, my = self._at(p.path_mm)
        if (p.x - mx) ** 2 + (p.y - my) ** 2 > (_OFF_PATH_H * self.h) ** 2:
            return None  # the sample is not where the path says: the path went back and forth through it
        if complete and self._gap_near(p.path_mm):
            theta = self._circle_theta(p, hint)
            if theta is not None:
                return hint + math.remainder(theta - hint, 2.0 * math.pi)
        return self._theta(p.path_mm, hint)

    def _gap_near(self, at_mm: float) -> bool:
        """Whether the window [at - h, at + h] reaches into a gap of the path (a loss of contact)."""
        lo, hi = at_mm - self.h, at_mm + self.h
        for g in self._gaps:
            if g >= hi:
                return False
            if self._after(g + 1e-9)[0] > lo:  # the gap ends at the first bin after it
                return True
        return False

    def _after(self, path_mm: float) -> tuple[float, float, float]:
        """The first bin at or beyond a path length (the newest one if none is)."""
        bins = self._bins
        lo, hi = 0, len(bins) - 1
        if bins[hi][0] < path_mm:
            return bins[hi]
        while hi > lo:
            mid = (lo + hi) // 2
            if bins[mid][0] >= path_mm:
                hi = mid
            else:
                lo = mid + 1
        return bins[lo]

    def _before(self, path_mm: float) -> tuple[float, float, float]:
        """The last bin at or before a path length (the oldest one if none is)."""
        bins = self._bins
        lo, hi = 0, len(bins) - 1
        if bins[0][0] > path_mm:
            return bins[0]
        while hi > lo:
            mid = (lo + hi + 1) // 2
            if bins[mid][0] <= path_mm:
                lo = mid
            else:
                hi = mid - 1
        return bins[lo]

    def _circle_theta(self, p: _Pending, hint: float) -> float | None:
        """The tangent at the sample's centre of the circle through the binned path at it (M) and real
        centres A and B at least h before and after it: perpendicular to the sample's centre seen from
        the circle's centre. Exact on a circle; noise along the radius at the sample moves nothing."""
        _, ax, ay = self._before(p.path_mm - self.h)
        _, bx, by = self._after(p.path_mm + self.h)
        far = (_FAR_RETURN_H * self.h) ** 2
        far_a = (p.x - ax) ** 2 + (p.y - ay) ** 2 > far
        far_b = (bx - p.x) ** 2 + (by - p.y) ** 2 > far
        theta = self._circle(p, ax, ay, bx, by, pivot_only=far_a != far_b)
        if theta is None and far_a != far_b:
            one = self._one_sided(p, forward=far_a)
            # only the way the stick was going: a stick pushed back in a corner has no such chord
            if one is not None and abs(math.remainder(one - hint, 2.0 * math.pi)) < _ONE_SIDED_AGREE_RAD:
                return one
        return theta

    def _circle(self, p: _Pending, ax: float, ay: float, bx: float, by: float, pivot_only: bool) -> float | None:
        mx, my = self._at(p.path_mm)
        ux, uy, vx, vy = mx - ax, my - ay, bx - mx, by - my
        if math.hypot(ux, uy) < 0.5 * self.h or math.hypot(vx, vy) < 0.5 * self.h:
            return None
        # a pivot round a convex corner turns left, by less than a right angle between the chords;
        # anything else (two contacts across a narrow mouth, a step back) is no circle to trust
        dot, cross = ux * vx + uy * vy, ux * vy - uy * vx
        if dot <= 0.0 or cross < 0.0:
            return None
        if cross < 1e-6 * (ux * ux + uy * uy + vx * vx + vy * vy):
            return None if pivot_only else math.atan2(by - ay, bx - ax)  # a straight line
        # circumcentre of A, M, B (relative to A)
        wx, wy = bx - ax, by - ay
        d = 2.0 * (ux * wy - uy * wx)
        u2, w2 = ux * ux + uy * uy, wx * wx + wy * wy
        cx = ax + (wy * u2 - uy * w2) / d
        cy = ay + (ux * w2 - wx * u2) / d
        nx, ny = p.x - cx, p.y - cy  # outward: the circle's centre is inside the part
        if pivot_only and nx * nx + ny * ny > (_PIVOT_RADII * self.tip_radius_mm) ** 2:
            return None  # a circle far wider than the tip: no pivot about one point
        return math.atan2(nx, -ny)  # the outward normal is (sin theta, -cos theta)

    def _one_sided(self, p: _Pending, forward: bool) -> float | None:
        """The chord from the sample's own centre to the first real centre at least h away on the side
        away from a long gap: the stick came back far round (a fillet overrun at speed), no pivot about
        one point, and a circle through so distant a centre, or a chord into the gap, turned the normal
        ahead (0.11-0.15 mm out at the start of the rounded rectangle's fillets at 100 mm/s)."""
        h2 = self.h * self.h
        bins = reversed(self._bins) if not forward else iter(self._bins)
        for path, x, y in bins:
            if (path > p.path_mm) != forward:
                continue
            dx, dy = x - p.x, y - p.y
            if dx * dx + dy * dy >= h2:
                return math.atan2(dy, dx) if forward else math.atan2(-dy, -dx)
        return None

    def _theta(self, at_mm: float, hint: float) -> float | None:
        lo, hi = max(at_mm - self.h, self._bins[0][0]), min(at_mm + self.h, self._bins[-1][0])
        ax, ay = self._at(lo)
        bx, by = self._at(hi)
        dx, dy = bx - ax, by - ay
        chord2 = dx * dx + dy * dy
        if chord2 < (0.25 * self.h) ** 2 or hi - lo < self.h:
            return None  # the path barely moved, or has not h of it about the sample yet: no direction
        if chord2 < (_MIN_CHORD_OF_PATH * (hi - lo)) ** 2:
            return None  # the path wandered where it was (presses and back-offs): its noise, no tangent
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
