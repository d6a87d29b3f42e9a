"""When a periodic sensor took each frame, from its sequence number and when the host got it; sans I/O.

A frame's host time (`t_host_s`) is when the serial reader saw it: its sampling time plus the line's
latency, which on a loaded host (or a time-scaled simulator, whose world runs faster than the wall
clock) is a few ms with a tail of tens. The sensor itself is periodic, so sampling time is linear in
the frame's (unwrapped) sequence number: t = offset + k * period. The period is the least-squares
slope of arrival time over the frames kept that arrived no later than the median (latency noise averages
out, a stall's backlog is left out); the offset is the lower
envelope, the smallest `t_host - k * period` of the last `envelope` frames (a frame cannot arrive
before it was taken, and the least delayed frame is the best witness of the sampling instant).

The driver (drivers/joystick.py) feeds it every frame it parses, for as long as the line is open, so
the model is warm when a run starts and a host stall (every frame of it arriving late) is bridged by
the frames before it: the envelope spans 200 frames (2 s at 100 Hz; 0.2 s at 1 kHz, a simulator at
--time-scale 10). A period error costs only the envelope's length in frames. Until enough frames
(over `min_span_s`) have been seen the arrival time itself is the estimate; the estimate is never
later than the arrival. A frame more than `max_lag_s` late is believed (the backlog after a stall is
just that) unless a whole envelope of frames in a row is: then the model is failing (a sensor that is
not periodic, a fit through a burst) and starts afresh. A silence of
more than `max_silence_s` (a reopened line, a sensor that restarted without resetting its seq) starts
the model afresh, as does a repeated or backwards seq.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from drivers.line_codec import SEQ_MODULO


class FrameTimes:
    def __init__(self, *, keep: int = 2000, envelope: int = 200, min_frames: int = 30, refit_every: int = 25,
                 min_span_s: float = 0.25, max_lag_s: float = 0.25, max_silence_s: float = 1.0) -> None:
        if not 2 <= min_frames <= keep or envelope < 1 or refit_every < 1:
            raise ValueError("need 2 <= min_frames <= keep, envelope >= 1, refit_every >= 1")
        self._frames: deque[tuple[int, float]] = deque(maxlen=keep)  # (unwrapped k, t_host_s)
        self.envelope = envelope
        self.min_frames = min_frames
        self.refit_every = refit_every
        self._last_seq: int | None = None
        self._k = 0
        self._period_s: float | None = None
        self._since_fit = 0
        self.min_span_s = min_span_s
        self.max_lag_s = max_lag_s
        self.max_silence_s = max_silence_s
        self.misses = 0  # frames estimated as taken more than max_lag_s before they arrived
        self._offset = math.inf  # the lower envelope of t_host - k * period
        self._late = 0  # consecutive frames more than max_lag_s late

    @property
    def period_s(self) -> float | None:
        """The sensor's period in host seconds, once fitted."""
        return self._period_s

    def reset(self) -> None:
        self._frames.clear()
        self._last_seq, self._k, self._period_s, self._since_fit = None, 0, None, 0
        self._offset = math.inf
        self._late = 0

    def taken_at(self, seq: int, t_host_s: float) -> float:
        """The host time frame `seq`, seen at `t_host_s`, was taken (fed in arrival order)."""
        if self._frames and t_host_s - self._frames[-1][1] > self.max_silence_s:
            self.reset()  # a long silence: the seq may have wrapped or restarted unseen
        if self._last_seq is not None:
            step = (seq - self._last_seq) % SEQ_MODULO
            if step == 0 or step > SEQ_MODULO // 2:  # the same frame again, or the sensor restarted
                self.reset()
            else:
                self._k += step
        self._last_seq = seq
        self._frames.append((self._k, t_host_s))
        self._since_fit += 1
        if len(self._frames) < self.min_frames or t_host_s - self._frames[0][1] < self.min_span_s:
            return t_host_s
        if self._period_s is None or self._since_fit >= self.refit_every:
            self._fit()  # and the envelope over the last `envelope` frames, afresh
        period = self._period_s
        assert period is not None
        # between fits the window only grows by the frames since (at most refit_every): O(1) per frame
        self._offset = min(self._offset, t_host_s - self._k * period)
        estimate = self._offset + self._k * period
        if t_host_s - estimate > self.max_lag_s:  # late by more than a line's latency: a stall, or no model
            self.misses += 1
            self._late += 1
            if self._late > self.envelope:  # every frame of a whole envelope: the sensor is not periodic
                self.reset()
                return t_host_s
        else:
            self._late = 0
        return min(t_host_s, estimate)

    def _fit(self) -> None:
        k = np.fromiter((f[0] for f in self._frames), float, len(self._frames))
        t = np.fromiter((f[1] for f in self._frames), float, len(self._frames))
        x, y = k - k[0], t - t[0]
        slope, icept = np.polyfit(x, y, 1)
        # Refit through the frames that came no later than the median: the late ones (a stall's backlog,
        # all read at once) would tilt the line, and a tilted period moves every estimate.
        residual = y - (icept + slope * x)
        prompt = residual <= np.median(residual)
        if int(prompt.sum()) >= 2 and np.ptp(x[prompt]) > 0:
            slope = np.polyfit(x[prompt], y[prompt], 1)[0]
        slope = float(slope)
        self._period_s = slope if slope > 0 else self._period_s
        self._since_fit = 0
        if self._period_s is None:  # arrivals that do not advance: no periodic sensor to model
            self._period_s = 0.0
        n = min(self.envelope, len(k))
        self._offset = float(np.min(t[-n:] - k[-n:] * self._period_s))
