"""World time for the real-time cell: world_s = (time.monotonic() - t0) * time_scale.

The world never reads a clock; the cell's servers do, through this, and advance the world to now
before every look at it, so the robot's latency and watchdog run in world time.
"""

from __future__ import annotations

import asyncio
import math
import time

MAX_TIME_SCALE = 100.0


def check_time_scale(time_scale: float) -> float:
    if not (isinstance(time_scale, (int, float)) and math.isfinite(time_scale)) or not 0 < time_scale <= MAX_TIME_SCALE:
        raise ValueError(f"time_scale {time_scale!r} must be a number in (0, {MAX_TIME_SCALE:g}]")
    return float(time_scale)


class SimClock:
    def __init__(self, time_scale: float = 1.0) -> None:
        self.time_scale = check_time_scale(time_scale)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._t0 = 0.0

    def start(self, world_t0_s: float = 0.0) -> None:
        """Start counting from world time `world_t0_s` now (call inside the running loop)."""
        self._loop = asyncio.get_running_loop()
        # time.monotonic(), the clock of asyncio's loop.time(), read afresh: uvloop's loop.time() is
        # the start of the loop's iteration in whole ms, too coarse for a 1 kHz sensor's frame times.
        self._t0 = time.monotonic() - world_t0_s / self.time_scale

    @property
    def running(self) -> bool:
        return self._loop is not None

    def now(self) -> float:
        """World time now (s); 0 before start()."""
        if self._loop is None:
            return 0.0
        return (time.monotonic() - self._t0) * self.time_scale

    def wall_delay(self, world_t_s: float) -> float:
        """Wall seconds from now until world time `world_t_s` (0 if it has passed)."""
        return max(0.0, (world_t_s - self.now()) / self.time_scale)
