"""The base of the serial line devices' drivers (the joystick sensor, the wrist DAQ), over
pyserial-asyncio on any serial URL: the real port (`/dev/ttyUSB0`), the simulator's pseudo-terminal,
or a `socket://host:port` bridge.

One reader task parses the line: data frames go to a small queue that `read()` drains (a slow consumer
loses the oldest, never the newest), replies go to the command waiting for them. One asyncio.Lock spans
each command and its reply. Every wait has a timeout and every failure is a typed `DeviceError`. A reply
that comes after its command timed out is let pass before the next command, so it cannot answer it.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Generic, Protocol, Self, TypeVar

import serial
import serial_asyncio

from drivers.capture import SessionRecorder
from drivers.deadlines import device_timeout, device_timeout_at
from drivers.errors import DeviceDisconnected, DeviceError, DeviceTimeout
from drivers.line_codec import StreamCounters

_READ_CHUNK = 4096
_CLOSE_TIMEOUT_S = 1.0
_STREAM_LIMIT_BYTES = 1 << 16  # the StreamReader limit serial_asyncio.open_serial_connection uses

ReadingT = TypeVar("ReadingT")


@dataclass(frozen=True)
class LineStats:
    frames: int  # good frames received
    bad_checksum: int  # frames dropped for a wrong checksum
    seq_gaps: int  # discontinuities in seq (a lost or dropped frame makes one)
    garbage_bytes: int  # bytes that were neither a frame nor a reply


class _Reply(Protocol):
    ok: bool
    text: str


class _Parser(Protocol):
    counters: StreamCounters

    def feed(self, data: bytes) -> list[Any]: ...

    def reset_sequence(self) -> None: ...


class SerialLineClient(Generic[ReadingT]):
    """Subclasses name the device and turn a parsed frame into their reading (`_reading`)."""

    device = "the device"  # in messages: "no frame from the joystick on /dev/pts/3 within 0.5 s"
    frame_noun = "frame"
    refuser = "the device"  # "the sensor refused TARE: under load"
    capture_name = "serial"  # the device's name in a captured session
    refused_error: type[DeviceError] = DeviceError
    parser_factory: Callable[[], _Parser]  # the device's codec

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 115200,
        frame_timeout_s: float = 0.5,
        reply_timeout_s: float = 1.0,
        open_timeout_s: float = 2.0,
        queue_frames: int = 32,
        capture: SessionRecorder | None = None,
    ) -> None:
        if frame_timeout_s <= 0 or reply_timeout_s <= 0 or open_timeout_s <= 0:
            raise ValueError("frame_timeout_s, reply_timeout_s and open_timeout_s must be positive")
        if queue_frames < 1:
            raise ValueError("queue_frames must be at least 1")
        self.url = url
        self.baudrate = baudrate
        self.frame_timeout_s = frame_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.open_timeout_s = open_timeout_s
        self.capture = capture  # records every byte on the line (drivers.capture)
        self._parser = type(self).parser_factory()
        self._frames: collections.deque[ReadingT] = collections.deque(maxlen=queue_frames)
        self._latest: ReadingT | None = None
        self._frame_event = asyncio.Event()
        self._lock = asyncio.Lock()
        # the waiting command's reply, with the last frame that came before it on the line
        self._reply: asyncio.Future[tuple[_Reply, ReadingT | None]] | None = None
        # After a command timed out its reply may still come: until this loop time (None: no reply
        # is owed) the next command waits for it, so it cannot answer the next command.
        self._stale_deadline: float | None = None
        self._stale_arrived = asyncio.Event()
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self._error: DeviceError | None = None

    @property
    def port_label(self) -> str:
        return f"serial port {self.url}"

    def _reading(self, item: Any, t_host_s: float) -> ReadingT | None:
        """The reading for a parsed data frame; None when `item` is a reply."""
        raise NotImplementedError

    # -- lifecycle ------------------------------------------------------------------------------
    async def open(self) -> None:
        """Open the port and start reading; old bytes waiting in the port are discarded."""
        await self._teardown()
        loop = asyncio.get_running_loop()
        port = await self._open_port()
        try:
            if self.capture is None:
                self._reader, self._writer = await _attach(loop, port)
            else:
                self._reader, self._writer = await self.capture.attach_serial(self.capture_name, port)
        except BaseException:
            port.close()
            raise
        with contextlib.suppress(serial.SerialException, OSError):
            port.reset_input_buffer()
        self._parser.reset_sequence()
        self._frames.clear()
        self._error = None
        self._task = loop.create_task(self._read_loop(), name=f"{self.capture_name}-reader {self.url}")

    async def _open_port(self) -> serial.SerialBase:
        """pyserial opens synchronously (a socket:// URL connects, for up to 5 s): in a worker thread."""
        loop = asyncio.get_running_loop()
        opening = loop.run_in_executor(None, functools.partial(serial.serial_for_url, self.url, baudrate=self.baudrate))
        try:
            async with asyncio.timeout(self.open_timeout_s):
                return await asyncio.shield(opening)  # shielded: a port opened too late is still ours to close
        except TimeoutError:
            opening.add_done_callback(_close_when_opened)
            raise DeviceTimeout(f"cannot open {self.port_label}: not open within {self.open_timeout_s:g} s") from None
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceDisconnected(f"cannot open {self.port_label}: {exc}") from exc
        except BaseException:  # cancelled while the thread opens
            opening.add_done_callback(_close_when_opened)
            raise

    async def close(self) -> None:
        await self._teardown()
        self._fail(DeviceDisconnected(f"{self.port_label} is closed"))

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    async def _teardown(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            await asyncio.wait([task])  # unlike `await task`, never swallows our own cancellation
        writer, self._writer = self._writer, None
        self._reader = None
        if writer is not None:
            writer.close()
            with contextlib.suppress(serial.SerialException, OSError, TimeoutError):
                async with asyncio.timeout(_CLOSE_TIMEOUT_S):
                    await writer.wait_closed()

    @property
    def connected(self) -> bool:
        return self._task is not None and not self._task.done() and self._error is None

    @property
    def stats(self) -> LineStats:
        c = self._parser.counters
        return LineStats(c.frames, c.bad_checksum, c.seq_gaps, c.garbage_bytes)

    # -- frames ---------------------------------------------------------------------------------
    async def read(self) -> ReadingT:
        """The oldest unread frame, waiting up to `frame_timeout_s` for one."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.frame_timeout_s
        while not self._frames:
            self._raise_if_down()
            self._frame_event.clear()
            try:
                async with device_timeout_at(deadline):
                    await self._frame_event.wait()
            except TimeoutError:
                raise DeviceTimeout(
                    f"no {self.frame_noun} from {self.device} on {self.url} within {self.frame_timeout_s:g} s"
                ) from None
        self._raise_if_down()
        return self._frames.popleft()

    def discard_unread(self) -> int:
        """Drop the frames received but not read yet (e.g. after a move): the next read() is a new one."""
        n = len(self._frames)
        self._frames.clear()
        return n

    def latest(self) -> ReadingT | None:
        """The newest frame seen so far, without waiting (None before the first)."""
        return self._latest

    # -- commands -------------------------------------------------------------------------------
    async def _command(self, line: bytes, what: str) -> ReadingT | None:
        """Send one command and wait for its reply; returns the last frame that came before the reply
        on the line (None if none had come), so that a caller can tell the frames sent after it."""
        async with self._lock:
            self._raise_if_down()
            await self._let_stale_reply_pass()
            self._raise_if_down()
            assert self._writer is not None
            reply_future: asyncio.Future[tuple[_Reply, ReadingT | None]] = asyncio.get_running_loop().create_future()
            self._reply = reply_future
            try:
                async with device_timeout(self.reply_timeout_s):
                    self._writer.write(line)
                    await self._writer.drain()
                    reply, before = await reply_future
            except TimeoutError:
                self._owe_stale_reply()
                raise DeviceTimeout(
                    f"no reply to {what} from {self.device} on {self.url} within {self.reply_timeout_s:g} s"
                ) from None
            except (serial.SerialException, OSError) as exc:
                raise DeviceDisconnected(f"{self.port_label} failed during {what}: {exc}") from exc
            except asyncio.CancelledError:
                self._owe_stale_reply()
                raise
            finally:
                self._reply = None
        if not reply.ok:
            raise self.refused_error(f"{self.refuser} refused {what}: {reply.text or 'no reason given'}")
        return before

    def _owe_stale_reply(self) -> None:
        """The command went out but its reply did not come (yet): the line is out of step."""
        self._stale_deadline = asyncio.get_running_loop().time() + self.reply_timeout_s
        self._stale_arrived.clear()

    async def _let_stale_reply_pass(self) -> None:
        """Wait, up to the grace window after the timeout, for the late reply and drop it."""
        deadline, self._stale_deadline = self._stale_deadline, None
        if deadline is None:
            return
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout_at(deadline):
                await self._stale_arrived.wait()

    # -- the reader -----------------------------------------------------------------------------
    async def _read_loop(self) -> None:
        assert self._reader is not None
        loop = asyncio.get_running_loop()
        try:
            while True:
                data = await self._reader.read(_READ_CHUNK)
                if not data:
                    raise DeviceDisconnected(f"{self.port_label} closed (end of stream)")
                self._dispatch(self._parser.feed(data), loop.time())
        except DeviceDisconnected as exc:
            self._fail(exc)
        except (serial.SerialException, OSError) as exc:
            self._fail(DeviceDisconnected(f"{self.port_label} vanished: {exc}"))

    def _dispatch(self, items: list[Any], t_host_s: float) -> None:
        got_frame = False
        for item in items:
            reading = self._reading(item, t_host_s)
            if reading is not None:
                self._frames.append(reading)
                self._latest = reading
                got_frame = True
            elif self._reply is not None and not self._reply.done():
                self._reply.set_result((item, self._latest))
            else:  # a reply nobody waits for (a late one after a timeout) is dropped
                self._stale_arrived.set()
        if got_frame:
            self._frame_event.set()

    def _fail(self, error: DeviceError) -> None:
        self._error = error
        self._frame_event.set()
        self._stale_arrived.set()  # a command waiting for a late reply fails at once
        if self._reply is not None and not self._reply.done():
            self._reply.set_exception(error)

    def _raise_if_down(self) -> None:
        if self._error is not None:
            raise type(self._error)(str(self._error))
        if self._task is None:
            raise DeviceDisconnected(f"{self.port_label} is not open: call open() first")


def check_int_rate(hz: int) -> int:
    if isinstance(hz, bool) or not isinstance(hz, int):
        raise ValueError(f"rate must be an integer number of Hz, not {hz!r}")
    return hz


async def _attach(
    loop: asyncio.AbstractEventLoop, port: serial.SerialBase
) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    """What serial_asyncio.open_serial_connection does, on a port that is open already."""
    reader = asyncio.StreamReader(limit=_STREAM_LIMIT_BYTES)
    protocol = asyncio.StreamReaderProtocol(reader)
    transport, _ = await serial_asyncio.connection_for_serial(loop, lambda: protocol, port)
    return reader, asyncio.StreamWriter(transport, protocol, reader, loop)


def _close_when_opened(opening: asyncio.Future[serial.SerialBase]) -> None:
    """Done callback of an open we gave up on: close the port if the thread did open it."""
    if not opening.cancelled() and opening.exception() is None:
        opening.result().close()
