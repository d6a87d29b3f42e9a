"""When a periodic sensor took each frame, from its sequence number and when the host got it; sans I/O.

A frame's host time (`t_host_s`) is when the serial reader saw it: its sampling time plus the line's
latency, which on a loaded host (or a time-scaled simulator, whose world runs faster than the wall
clock) is a few ms with a tail of tens. The sensor itself is periodic, so sampling time is linear in
the frame's (unwrapped) sequence number: t = offset + k * period. The period is the slope of the lower
envelope of the frames kept (`lower_envelope_slope`: no frame can arrive before it was taken, so the
least delayed frames are the witnesses, and a stall's backlog, lying above, does not tilt it); the
offset is that envelope over the last `envelope` frames, the smallest `t_host - k * period`. It falls
at once when a frame comes earlier, and rises only slowly (a period error accumulating), so that the
frames after a stall, still catching up, do not lift it.

The driver (drivers/joystick.py) feeds it every frame it parses, for as long as the line is open, so
the model is warm when a run starts and a host stall (every frame of it arriving late) is bridged by
the frames before it. Until enough frames (over `min_span_s`) have been seen the arrival time itself
is the estimate; the estimate is never later than the arrival.

A frame more than `max_lag_s` late is believed while the late frames catch up (a stall's backlog, read
at once, is less late by about a period per frame) and left out of the fits. Late frames that do not
catch up (a sensor that is not periodic, a model gone wrong) start the model afresh after `envelope`
of them, or `min_frames` after a silence. A silence of more than `max_silence_s` is bridged when the
frame after it fits the model: its seq cannot have wrapped unseen (the silence is under half the seq's
period) and the model does not place it in the future. That is a host stall of a second or more, whose
backlog then keeps its own instants. A seq that ran ahead of the clock, went backwards or repeated is a
restarted sensor, and starts the model afresh.
"""

from __future__ import annotations

import math
from collections import deque
from itertools import pairwise

import numpy as np

from drivers.line_codec import SEQ_MODULO

PERIOD_CHANGE = 0.01  # a sensor's period is its crystal's: a refit that moves it more is a fit gone wrong


class FrameTimes:
    def __init__(self, *, keep: int = 2000, envelope: int = 200, min_frames: int = 30, refit_every: int = 25,
                 min_span_s: float = 0.25, max_lag_s: float = 0.25, max_silence_s: float = 1.0) -> None:
        if not 2 <= min_frames <= keep or envelope < 1 or refit_every < 1:
            raise ValueError("need 2 <= min_frames <= keep, envelope >= 1, refit_every >= 1")
        self._frames: deque[tuple[int, float, bool]] = deque(maxlen=keep)  # (unwrapped k, t_host_s, late)
        self.envelope = envelope
        self.min_frames = min_frames
        self.refit_every = refit_every
        self.min_span_s = min_span_s
        self.max_lag_s = max_lag_s
        self.max_silence_s = max_silence_s
        self.misses = 0  # frames estimated as taken more than max_lag_s before they arrived
        self.bridged = 0  # silences bridged by the model (host stalls of max_silence_s or more)
        self.reset()

    @property
    def period_s(self) -> float | None:
        """The sensor's period in host seconds, once fitted."""
        return self._period_s

    def reset(self) -> None:
        self._frames.clear()
        self._last_seq: int | None = None
        self._k = 0
        self._period_s: float | None = None
        self._since_fit = 0
        self._offset = math.inf  # the lower envelope of t_host - k * period
        self._late = 0  # consecutive frames more than max_lag_s late
        self._late_from = (0, 0.0)  # the first of them: (k, lag_s)
        self._patience = self.envelope  # late frames allowed before they must have caught up

    def taken_at(self, seq: int, t_host_s: float) -> float:
        """The host time frame `seq`, seen at `t_host_s`, was taken (fed in arrival order)."""
        if self._last_seq is not None:
            step = (seq - self._last_seq) % SEQ_MODULO
            if step == 0 or step > SEQ_MODULO // 2:  # the same frame again, or the sensor restarted
                self.reset()
            elif t_host_s - self._frames[-1][1] > self.max_silence_s and not self._bridges(step, t_host_s):
                self.reset()  # a silence the model cannot span: the seq wrapped or restarted unseen
            else:
                self._k += step
        self._last_seq = seq
        if len(self._frames) + 1 < self.min_frames or t_host_s - self._frames[0][1] < self.min_span_s:
            self._frames.append((self._k, t_host_s, False))
            return t_host_s
        if self._period_s is None or self._since_fit >= self.refit_every:
            self._fit()  # and the envelope over the last `envelope` frames, afresh
        period = self._period_s
        assert period is not None
        estimate = min(self._offset + self._k * period, t_host_s)
        lag = t_host_s - estimate
        late = lag > self.max_lag_s  # late by more than a line's latency: a stall's backlog, or no model
        self._frames.append((self._k, t_host_s, late))
        self._since_fit += 1
        if not late:
            # between fits the window only grows by the frames since (at most refit_every): O(1) per frame
            self._offset = min(self._offset, t_host_s - self._k * period)
            self._late, self._patience = 0, self.envelope
            return estimate
        self.misses += 1
        if self._late == 0:
            self._late_from = (self._k, lag)
        self._late += 1
        if self._late > self._patience and not self._catching_up(lag, period):
            self.reset()  # late frames that do not catch up: the sensor is not periodic, or the model is wrong
            return t_host_s
        return estimate

    def _bridges(self, step: int, t_host_s: float) -> bool:
        """Whether the model spans a silence: no unseen wrap, and the frame not placed in the future."""
        period = self._period_s
        if not period or len(self._frames) < self.min_frames:
            return False
        silence_s = t_host_s - self._frames[-1][1]
        if silence_s >= SEQ_MODULO // 2 * period:
            return False
        if self._offset + (self._k + step) * period > t_host_s + self.max_lag_s:
            return False  # the seq ran ahead of the clock: a sensor that restarted elsewhere in its count
        self.bridged += 1
        self._patience = self.min_frames  # its backlog must catch up promptly, or the bridge was wrong
        return True

    def _catching_up(self, lag_s: float, period_s: float) -> bool:
        """A backlog read at once is less late by about a period per frame; allow half that."""
        k0, lag0 = self._late_from
        return lag_s <= lag0 - 0.5 * (self._k - k0) * period_s

    def _fit(self) -> None:
        kept = [f for f in self._frames if not f[2]]  # late frames (a backlog being read) are no witnesses
        k = np.fromiter((f[0] for f in kept), float, len(kept))
        t = np.fromiter((f[1] for f in kept), float, len(kept))
        self._since_fit = 0
        slope = lower_envelope_slope(k, t)
        old = self._period_s
        if slope is not None and slope > 0 and (not old or abs(slope - old) <= PERIOD_CHANGE * old):
            self._period_s = slope
        elif old is None:  # arrivals that do not advance: no periodic sensor to model
            self._period_s = 0.0
        period = self._period_s
        assert period is not None  # set above whenever there was no model yet
        n = min(self.envelope, len(k))
        if not n:  # every frame kept is late: the offset stays as it was
            return
        offset = float(np.min(t[-n:] - k[-n:] * period))
        if old and math.isfinite(self._offset):
            # The envelope may rise only slowly: a period error accumulates over many frames; a sudden
            # rise is the frames after a stall, still catching up, filling the envelope's window.
            k_last = self._frames[-1][0]
            was = self._offset + k_last * old
            offset = min(offset, was + PERIOD_CHANGE * period - k_last * period)
        self._offset = offset


def lower_envelope_slope(k: np.ndarray, t: np.ndarray, blocks: int = 64) -> float | None:
    """The slope of the line under every (k, t) that touches them where they are thickest.

    That is the edge of their lower convex hull above their median k: the line that fits the least
    delayed frames, which no frame can lie below (latency only adds). Frames late after a stall lie
    above it and do not tilt it, as they tilt a least-squares line. The hull is taken over block
    minima (`blocks` of them, found in numpy), so that its Python loop runs over `blocks` points, not
    over every frame.
    """
    n = len(k)
    if n < 2 or k[-1] <= k[0]:
        return None
    x, y = k - k[0], t - t[0]
    r = y - x * (y[-1] / x[-1])  # detrended by a rough slope, to find each block's least delayed frame
    size = -(-n // blocks)
    padded = np.full(size * -(-n // size), np.inf)
    padded[:n] = r
    idx = padded.reshape(-1, size).argmin(axis=1) + size * np.arange(len(padded) // size)
    hull: list[tuple[float, float]] = []
    for px, py in zip(x[idx].tolist(), y[idx].tolist()):
        while len(hull) >= 2 and _turns_clockwise(hull[-2], hull[-1], (px, py)):
            hull.pop()
        hull.append((px, py))
    mid = float(np.median(x))
    for (x0, y0), (x1, y1) in pairwise(hull):
        if x1 >= mid:
            return (y1 - y0) / (x1 - x0)
    return None


def _turns_clockwise(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Whether o -> a -> b does not turn counter-clockwise (a is not on the lower hull)."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]) <= 0
