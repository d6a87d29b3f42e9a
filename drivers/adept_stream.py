"""The client of the controller's state stream (protocol 1.1, docs/protocols.md "The state stream").

One reader task reads the stream's lines as they come and keeps the newest `history` samples, each
with the host time it arrived; a slow consumer never holds it up (it only ever appends to a bounded
deque). No line within `line_timeout_s`, an end of stream or a reset counts as a loss: the reader
re-opens the stream, up to `reconnect_attempts` times in a row, then fails, and every waiter gets the
typed error. With a `ClockMapping` (drivers.adept_clock, fed by the command connection's `TIME`)
`position_at(t_host_s)` interpolates the location at a sensor frame's host time; a time the history
cannot answer raises `PositionUnavailable` with its reason, never a stale position.

    async with AdeptStream(host, port + 1, clock=robot.clock) as stream:
        sample = await stream.wait_sample()
        where = stream.position_at(frame.t_host_s)
        record = stream.stop_record          # (stop_n, reason): did the arm stop on its own?
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType

from drivers.adept_clock import ClockMapping
from drivers.adept_codec import MAX_LINE_BYTES, Location
from drivers.adept_codec11 import (
    StopRecord,
    StreamHeader,
    StreamSample,
    parse_stream_header,
    parse_stream_line,
)
from drivers.deadlines import device_timeout
from drivers.errors import (
    AdeptBusy,
    DeviceDisconnected,
    DeviceError,
    DeviceTimeout,
    PositionUnavailable,
    ProtocolError,
)

__all__ = ["AdeptStream", "StreamPosition", "StreamStats"]

_BACKOFF_S = 0.05  # first pause between re-open attempts; doubles each time
_GAP_PERIODS = 2.5  # two samples further apart than this many periods are not interpolated across


@dataclass(frozen=True)
class StreamPosition:
    """Where the arm was at controller time `t_s` (interpolated), with the state and stop record of
    the sample at or before it; `extrapolated` when `t_s` lies (a little) past the newest sample."""

    t_s: float
    x_mm: float
    y_mm: float
    z_mm: float
    yaw_deg: float
    state: str
    stop: StopRecord
    extrapolated: bool = False


@dataclass
class StreamStats:
    lines: int = 0
    seq_gaps: int = 0  # discontinuities of seq (lines the stream lost or we missed)
    bad_lines: int = 0  # lines that did not parse (skipped)
    reconnects: int = 0
    late_lines: int = 0  # lines the clock map placed after their arrival (the map was off)


class AdeptStream:
    def __init__(
        self,
        host: str,
        port: int,
        *,
        clock: ClockMapping | None = None,
        history: int = 512,
        line_timeout_s: float = 0.5,
        connect_timeout_s: float = 2.0,
        reconnect_attempts: int = 3,
        max_extrapolation_s: float = 0.004,
    ) -> None:
        if history < 2:
            raise ValueError("history must keep at least 2 samples")
        if line_timeout_s <= 0 or connect_timeout_s <= 0 or max_extrapolation_s < 0 or reconnect_attempts < 0:
            raise ValueError("timeouts must be positive, max_extrapolation_s and reconnect_attempts not negative")
        self.host = host
        self.port = port
        self.clock = clock
        self.line_timeout_s = line_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.reconnect_attempts = reconnect_attempts
        self.max_extrapolation_s = max_extrapolation_s
        self.header: StreamHeader | None = None
        self.stats = StreamStats()
        self.failure: DeviceError | None = None  # why the reader gave up (then every wait raises it)
        self.latest_rx_s: float | None = None  # host time the newest sample arrived
        self._samples: deque[StreamSample] = deque(maxlen=history)
        self._times: deque[float] = deque(maxlen=history)  # their t_s, for bisect
        self._new = asyncio.Event()  # set on each sample (then replaced) or on failure
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    # -- lifecycle ------------------------------------------------------------------------------
    async def open(self) -> StreamHeader:
        """Connect, read the header, start the reader. `AdeptStreamBusy` when 2 clients are on."""
        if self._task is not None:
            raise RuntimeError("stream already open")
        self.failure = None
        header = await self._open_once()
        self._task = asyncio.create_task(self._read_loop(), name=f"adept-stream-{self.address}")
        return header

    async def close(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        await self._drop()

    async def __aenter__(self) -> AdeptStream:
        await self.open()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    @property
    def period_s(self) -> float:
        """The stream's period in controller seconds (16 ms unless the header says otherwise)."""
        return (self.header.period_ms if self.header else 16) / 1000.0

    # -- what it knows --------------------------------------------------------------------------
    @property
    def latest(self) -> StreamSample | None:
        return self._samples[-1] if self._samples else None

    @property
    def stop_record(self) -> StopRecord | None:
        """The newest stop record: a change of `stop_n` the host did not cause is a stop of the arm's own."""
        return self._samples[-1].stop if self._samples else None

    def samples(self) -> list[StreamSample]:
        return list(self._samples)

    async def wait_sample(self, timeout_s: float = 1.0) -> StreamSample:
        """The next sample to arrive."""
        return await self.wait_for(None, timeout_s)

    async def wait_for(self, predicate: Callable[[StreamSample], bool] | None, timeout_s: float = 1.0) -> StreamSample:
        """The first sample from now on (the newest one included, when there is a predicate) for
        which `predicate` holds; DeviceTimeout after `timeout_s`, the reader's failure if it failed."""
        latest = self.latest
        if predicate is not None and latest is not None and predicate(latest):
            return latest
        try:
            async with device_timeout(timeout_s):
                while True:
                    self._raise_failure()
                    await self._new.wait()
                    self._raise_failure()
                    latest = self.latest
                    if latest is not None and (predicate is None or predicate(latest)):
                        return latest
        except TimeoutError:
            raise DeviceTimeout(f"no such stream line from {self.address} within {timeout_s:g} s") from None

    async def wait_stop(self, after_stop_n: int, timeout_s: float = 1.0) -> StopRecord:
        """The stop record once `stop_n` differs from `after_stop_n`."""
        return (await self.wait_for(lambda s: s.stop_n != after_stop_n, timeout_s)).stop

    # -- where the arm was ------------------------------------------------------------------------
    def position_at(self, t_host_s: float, *, latency_sensor_s: float = 0.0) -> StreamPosition:
        """The location at host time `t_host_s − latency_sensor_s` (a frame's `t_host_s` minus the
        sensor line's latency), interpolated between the two samples around it."""
        if self.clock is None or not self.clock.ready:
            raise PositionUnavailable("no controller-clock mapping yet (no TIME round trip)", "no-clock")
        return self.position_at_controller(self.clock.to_controller(t_host_s - latency_sensor_s))

    def position_at_controller(self, c_s: float) -> StreamPosition:
        samples, times = self._samples, self._times
        if not samples:
            raise PositionUnavailable("no stream sample yet", "no-samples")
        if c_s < times[0]:
            raise PositionUnavailable(f"t = {c_s:.3f} s is older than the history ({times[0]:.3f} s on)", "too-old")
        gap_s = _GAP_PERIODS * self.period_s
        if c_s > times[-1]:
            ahead = c_s - times[-1]
            if ahead > self.max_extrapolation_s or len(samples) < 2 or times[-1] - times[-2] > gap_s:
                raise PositionUnavailable(f"t = {c_s:.3f} s is {ahead * 1000:.1f} ms past the newest sample", "too-new")
            return _between(samples[-2], samples[-1], c_s, extrapolated=True)
        i = bisect.bisect_left(times, c_s)
        if times[i] == c_s or i == 0:
            return _between(samples[i], samples[i], c_s)
        if times[i] - times[i - 1] > gap_s:
            raise PositionUnavailable(f"lines missing around t = {c_s:.3f} s", "gap")
        return _between(samples[i - 1], samples[i], c_s)

    async def position_at_wait(
        self, t_host_s: float, *, latency_sensor_s: float = 0.0, wait_s: float | None = None
    ) -> StreamPosition:
        """As position_at, but a time just past the newest sample waits for the next lines, at most
        `wait_s` (default 2 periods, in host seconds)."""
        rate = self.clock.rate if self.clock is not None else 1.0
        wait_s = 2 * self.period_s / rate if wait_s is None else wait_s
        loop = asyncio.get_running_loop()
        deadline = loop.time() + wait_s
        while True:
            try:
                return self.position_at(t_host_s, latency_sensor_s=latency_sensor_s)
            except PositionUnavailable as exc:
                left = deadline - loop.time()
                if exc.reason != "too-new" or left <= 0:
                    raise
            try:
                await self.wait_sample(left)
            except DeviceTimeout:
                pass  # the loop's position_at says too-new once more

    async def location_at(self, t_host_s: float) -> Location:
        """`drivers.interfaces.PositionStream`: position_at_wait as a Location."""
        p = await self.position_at_wait(t_host_s)
        return Location(p.x_mm, p.y_mm, p.z_mm, p.yaw_deg)

    # -- the reader -------------------------------------------------------------------------------
    async def _open_once(self) -> StreamHeader:
        await self._drop()
        try:
            async with asyncio.timeout(self.connect_timeout_s):
                self._reader, self._writer = await asyncio.open_connection(self.host, self.port, limit=MAX_LINE_BYTES)
                line = await self._reader.readline()
        except TimeoutError:
            await self._drop()
            raise DeviceTimeout(f"no stream header from {self.address} within {self.connect_timeout_s:g} s") from None
        except (OSError, ValueError) as exc:
            await self._drop()
            raise DeviceDisconnected(f"cannot open the state stream {self.address}: {exc}") from None
        try:
            self.header = parse_stream_header(line)
        except DeviceError:
            await self._drop()
            raise
        return self.header

    async def _read_loop(self) -> None:
        while True:
            try:
                await self._read_lines()
            except (DeviceTimeout, DeviceDisconnected) as exc:
                if not await self._reopen(exc):
                    return

    async def _read_lines(self) -> None:
        assert self._reader is not None
        loop = asyncio.get_running_loop()
        while True:
            try:
                async with device_timeout(self.line_timeout_s):
                    line = await self._reader.readline()
            except TimeoutError:
                raise DeviceTimeout(f"no stream line from {self.address} within {self.line_timeout_s:g} s") from None
            except (OSError, ValueError) as exc:  # a reset, or a line over the protocol's limit
                raise DeviceDisconnected(f"state stream {self.address} lost: {exc}") from None
            if not line.endswith(b"\n"):
                raise DeviceDisconnected(f"state stream {self.address} ended")
            h_rx = loop.time()
            try:
                sample = parse_stream_line(line)
            except ProtocolError:
                self.stats.bad_lines += 1
                continue
            self._add(sample, h_rx)

    def _add(self, sample: StreamSample, h_rx_s: float) -> None:
        latest = self.latest
        if latest is not None and sample.seq != (latest.seq + 1) & 0xFFFF:
            self.stats.seq_gaps += 1
        if latest is not None and sample.t_s <= latest.t_s:
            self._samples.clear()  # the controller's clock went back: it restarted; start afresh
            self._times.clear()
        if self.clock is not None and not self.clock.check_arrival(sample.t_s, h_rx_s):
            self.stats.late_lines += 1
        self._samples.append(sample)
        self._times.append(sample.t_s)
        self.latest_rx_s = h_rx_s
        self.stats.lines += 1
        self._notify()

    async def _reopen(self, lost: DeviceError) -> bool:
        last: DeviceError = lost
        for attempt in range(self.reconnect_attempts):
            await asyncio.sleep(_BACKOFF_S * 2**attempt)
            try:
                await self._open_once()
            except (DeviceDisconnected, DeviceTimeout, AdeptBusy) as exc:  # busy: our old slot still held
                last = exc
                continue
            self.stats.reconnects += 1
            return True
        self.failure = DeviceDisconnected(f"state stream {self.address} lost and not re-opened: {last}")
        self._notify()
        return False

    def _notify(self) -> None:
        self._new.set()
        self._new = asyncio.Event()

    def _raise_failure(self) -> None:
        if self.failure is not None:
            raise self.failure
        if self._task is None:
            raise DeviceDisconnected(f"state stream {self.address} is not open")

    async def _drop(self) -> None:
        writer, self._writer = self._writer, None
        self._reader = None
        if writer is not None:
            writer.close()
            with contextlib.suppress(OSError, TimeoutError):
                async with asyncio.timeout(self.connect_timeout_s):
                    await writer.wait_closed()


def _between(a: StreamSample, b: StreamSample, c_s: float, *, extrapolated: bool = False) -> StreamPosition:
    """Linear interpolation (or extrapolation) between samples a and b at controller time c_s."""
    span = b.t_s - a.t_s
    f = (c_s - a.t_s) / span if span > 0 else 0.0
    ref = b if extrapolated or f >= 1 else a  # the sample at or before c_s
    return StreamPosition(
        c_s,
        a.x_mm + f * (b.x_mm - a.x_mm),
        a.y_mm + f * (b.y_mm - a.y_mm),
        a.z_mm + f * (b.z_mm - a.z_mm),
        a.yaw_deg + f * (b.yaw_deg - a.yaw_deg),
        ref.state,
        ref.stop,
        extrapolated,
    )
