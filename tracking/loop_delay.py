"""How long the cell takes to carry out a velocity command, measured from the run's own data; sans I/O.

The delay from the sample a command is computed from to the arm moving by it is the robot's latency
plus the host's own reaction time, which on a slow or loaded host (or a time-scaled simulator, whose
world runs ten times faster than the host) is several times the robot's 20 ms. SEEK and BACKOFF must
not overshoot the force band within that delay: the band is about 0.1 mm of stick bend deep, so at
3 mm/s a 60 ms delay carries the stick clean across it, and the tracker then cycles TRACK -> BACKOFF ->
TRACK -> SEEK every few samples (seen at `--time-scale 10`: 100-300 corrections per 160 mm, points
0.2-5 mm off; the virtual cell with a 60 ms robot latency does the same).

The estimate: the arm's displacement between consecutive samples against the commanded velocities
integrated over the same interval shifted back by a candidate delay; the delay of least squared
misfit wins. Only a change of command tells delays apart, so a window with too little of it (a
constant velocity) keeps the last estimate; a MoveTo (not a velocity) empties the window, and the
first velocity after it (or a run's first) starts from rest: the approach's start is such a change,
so the tracker measures once early in the approach and touches the part already knowing. Imports
numpy only.
"""

from __future__ import annotations

from collections import deque

import numpy as np

CANDIDATES_S = np.arange(0.0, 0.2001, 0.01)  # delays tried: 0..200 ms, by 10 ms
WINDOW_S = 1.0  # samples and commands kept (robot time)
EVERY_S = 0.5  # at most one estimate per this much robot time (0.1-0.2 ms of numpy each)
MIN_SAMPLES = 20
_DISTINCT = 0.6  # the best misfit must be this far below the median candidate's, or the window says nothing
_SMOOTHING = 0.5
# commands reach back this far: the oldest sample in the window, shifted back by the longest candidate
_COMMANDS_S = WINDOW_S + float(CANDIDATES_S[-1])


class LoopDelay:
    """Feed every sample's stage position (`position`) and every velocity command in effect from a
    sample's time on (`command`); `estimate(t_s)` when it matters (the tracker asks at a correction:
    a run that tracks smoothly never pays for it); `delay_s` is the measured delay, or None."""

    def __init__(self) -> None:
        self._positions: deque[tuple[float, float, float]] = deque()
        self._commands: deque[tuple[float, float, float]] = deque()  # (from t, vx, vy)
        self._last_s = -float("inf")
        self._moving_to = False  # a MoveTo is under way: its positions say nothing of any velocity
        self.delay_s: float | None = None

    def position(self, t_s: float, x_mm: float, y_mm: float) -> None:
        if self._moving_to:
            return
        self._positions.append((t_s, x_mm, y_mm))
        while self._positions and self._positions[0][0] < t_s - WINDOW_S:
            self._positions.popleft()

    def estimate(self, t_s: float) -> float | None:
        """Measure the delay over the window, at most once per EVERY_S; returns `delay_s`."""
        if t_s - self._last_s >= EVERY_S and len(self._positions) >= MIN_SAMPLES and len(self._commands) >= 2:
            self._last_s = t_s  # a window too short to measure costs nothing: the next correction asks again
            self._estimate()
        return self.delay_s

    def command(self, t_s: float, vx_mm_s: float, vy_mm_s: float) -> None:
        self._moving_to = False
        if not self._commands:  # a run's first velocity, or the first after a MoveTo's arrival: from rest
            self._commands.append((t_s - _COMMANDS_S, 0.0, 0.0))
        self._commands.append((t_s, vx_mm_s, vy_mm_s))
        # keep one command from before the window: it is the one in effect at the window's start
        while len(self._commands) > 1 and self._commands[1][0] < t_s - _COMMANDS_S:
            self._commands.popleft()

    def forget(self) -> None:
        """A motion that is not a velocity (a MoveTo): nothing before it, or during it until the next
        velocity, says what the delay is."""
        self._positions.clear()
        self._commands.clear()
        self._moving_to = True

    def _estimate(self) -> None:
        p = np.asarray(self._positions)
        c = np.asarray(self._commands)
        tc = c[:, 0]
        # cumulative commanded displacement at each command's start, then at any time by its segment
        cum = np.zeros((len(c), 2))
        cum[1:] = np.cumsum(c[:-1, 1:] * np.diff(tc)[:, None], axis=0)
        t = p[:, 0][None, :] - CANDIDATES_S[:, None]  # (candidates, samples)
        j = np.clip(np.searchsorted(tc, t, side="right") - 1, 0, len(c) - 1)
        before = t < tc[0]  # no command known yet: those samples are left out below
        dt = np.where(before, 0.0, t - tc[j])
        x = cum[j, 0] + c[j, 1] * dt
        y = cum[j, 1] + c[j, 2] * dt
        keep = (~before[:, 1:] & ~before[:, :-1]).all(axis=0)  # sample intervals every candidate can predict
        if not keep.any():
            return
        ex = np.diff(x, axis=1)[:, keep] - np.diff(p[:, 1])[keep]
        ey = np.diff(y, axis=1)[:, keep] - np.diff(p[:, 2])[keep]
        misfit = (ex * ex + ey * ey).sum(axis=1)
        best = int(np.argmin(misfit))
        if not misfit[best] < _DISTINCT * float(np.median(misfit)):
            return  # a constant velocity: every delay fits as well
        found = float(CANDIDATES_S[best])
        self.delay_s = found if self.delay_s is None else self.delay_s + _SMOOTHING * (found - self.delay_s)
