"""The simulated joystick sensor on a pseudo-terminal, speaking the protocol of drivers/joystick_codec.

The server holds both ends of an `os.openpty()` pair in raw mode: it writes frames to the master
and reads host commands from it; clients open the slave's device path (or a symlink to it) like any
serial port. Holding the slave open keeps the line settings and lets clients come and go.

Frames are sampled at `rate_hz` in WORLD time. The wall frame rate is capped at
MAX_WALL_FRAMES_PER_S: when rate_hz * time_scale is above it, the sensor streams at
MAX_WALL_FRAMES_PER_S / time_scale world-Hz instead (seq stays gapless). Frames nobody reads pile up
in the pty; past BACKLOG_LIMIT_BYTES the stale backlog is discarded, as a real sensor's frames are
lost while no one listens. A reply (or injected bytes) the host may not have read yet is never
discarded: while one may be in the backlog, new frames are dropped instead. So are they while the
host is reading but behind (it read within READER_IDLE_S): flushing under a reader makes its read
find nothing, which pyserial reports as a vanished device.

Frames go out on time, as a sensor's own clock sends them: an event loop's timers are only as fine
as its poll timeout (whole milliseconds, rounded up), which at 1 kHz would send frames up to 1 ms late
and in pairs. So a pacing thread sleeps to each frame's instant and wakes the loop then (`_Pacer`).
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import math
import os
import queue
import struct
import termios
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

from drivers.joystick_codec import (
    RATE_MAX_HZ,
    RATE_MIN_HZ,
    CommandSplitter,
    HostCommandError,
    encode_err,
    encode_frame,
    encode_ok,
    parse_host_command,
)
from drivers.sim.clock import SimClock
from drivers.sim.world import World

MAX_WALL_FRAMES_PER_S = 1000.0
BACKLOG_LIMIT_BYTES = 2048  # a Linux pty reports at most 4095 unread bytes: stay below it
READER_IDLE_S = 0.1  # a backlog is flushed only when the host has read nothing for this long
_MAX_OUT_BYTES = 65536  # our own queue when the pty itself is full
_MAX_CATCH_UP_FRAMES = 100  # after a stall longer than this, skip ahead instead of bursting
# The pty's count of unread bytes (FIONREAD) shows a write only once the kernel has moved it out of
# its flip buffer into the line discipline's buffer (4095 bytes on Linux): the count is exact only
# when nothing was written for a moment and that buffer is not full.
_SETTLE_S = 0.02
_PTY_SHOWN_MAX_BYTES = 4095
_PACER_JOIN_TIMEOUT_S = 1.0


class _Pacer:
    """Wakes the loop's coroutine at a wall-clock instant to within the OS's timer slack (~0.1 ms), where
    asyncio.sleep would wake it up to a millisecond late: a thread does the timed wait."""

    def __init__(self, name: str) -> None:
        self._name = name
        self._requests: queue.SimpleQueue[tuple[float, asyncio.Future[None]] | None] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            self._requests.put(None)
            thread.join(_PACER_JOIN_TIMEOUT_S)

    def sleep(self, delay_s: float) -> asyncio.Future[None]:
        """A future done `delay_s` wall seconds from now (on the loop given to start())."""
        assert self._loop is not None and self._thread is not None, "the pacer is not started"
        done = self._loop.create_future()
        self._requests.put((time.monotonic() + delay_s, done))
        return done

    def _run(self) -> None:
        while True:
            request = self._requests.get()
            if request is None or self._stop.is_set():
                return
            deadline, done = request
            while (left := deadline - time.monotonic()) > 0:
                if self._stop.wait(left):
                    return
            assert self._loop is not None
            try:
                self._loop.call_soon_threadsafe(_set_done, done)
            except RuntimeError:  # the loop is closed: no one waits any more
                return


def _set_done(done: asyncio.Future[None]) -> None:
    if not done.done():
        done.set_result(None)


class SerialSensorServer:
    def __init__(
        self, world: World, clock: SimClock, *, rate_hz: float | None = None, link_path: str | Path | None = None
    ) -> None:
        self._world = world
        self._clock = clock
        rate = world.config.joystick.rate_hz if rate_hz is None else rate_hz
        if not RATE_MIN_HZ <= rate <= RATE_MAX_HZ:
            raise ValueError(f"rate_hz {rate} not in {RATE_MIN_HZ}..{RATE_MAX_HZ}")
        self.rate_hz = float(rate)
        self.link_path = Path(link_path) if link_path is not None else None
        self.device_path = ""
        self.frames_sent = 0
        self.backlog_flushes = 0  # times the unread backlog was thrown away (no one was reading)
        self._last_backlog = 0
        self._last_drain_t = -math.inf  # loop time the host last read from the pty
        self.frames_dropped = 0  # frames not sent because even our own queue was full
        self.frames_lost = 0  # frames skipped (seq jumps over them) after a pause or a stopped process
        self.commands = 0
        self._master = -1
        self._slave = -1
        self._splitter = CommandSplitter()
        self._out = bytearray()
        self._queued_total = 0  # bytes ever put in _out: positions in the stream sent to the host
        self._written_total = 0  # bytes ever written into the pty
        self._last_write_t = -math.inf
        self._keep_end = 0  # the stream position just past the last reply (or injected bytes); 0: none unread
        self._writer_registered = False
        self._streaming = asyncio.Event()
        self._streaming.set()
        self._pacer = _Pacer(f"sim-{type(self).__name__}-pacer")
        self._next_t: float | None = None  # world time of the next frame; None until streaming starts
        # Called with each frame's time before it is sampled (SimCell: the state stream's sampler).
        self.then_sample_through: Callable[[float], None] | None = None
        self._task: asyncio.Task[None] | None = None

    @property
    def effective_rate_hz(self) -> float:
        """The world-time frame rate actually streamed (rate_hz unless the wall cap applies)."""
        return min(self.rate_hz, MAX_WALL_FRAMES_PER_S / self._clock.time_scale)

    @property
    def running(self) -> bool:
        return self._master >= 0

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._master, self._slave = os.openpty()
        try:
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.device_path = os.ttyname(self._slave)
            if self.link_path is not None:
                self._place_link(self.link_path)
        except BaseException:
            self._close_fds()
            raise
        loop.add_reader(self._master, self._on_readable)
        self._pacer.start(loop)
        self._task = loop.create_task(self._stream(), name="sim-joystick-stream")

    async def stop(self) -> None:
        """Stop streaming and close the pty: clients see the port vanish."""
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            await asyncio.wait([task])
        self._pacer.stop()
        if self.running:
            loop = asyncio.get_running_loop()
            loop.remove_reader(self._master)
            if self._writer_registered:
                loop.remove_writer(self._master)
                self._writer_registered = False
        self._remove_link()
        self._close_fds()

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1

    def _place_link(self, link: Path) -> None:
        if link.exists() or link.is_symlink():
            if not link.is_symlink():
                raise FileExistsError(f"serial link {link} exists and is not a symlink: not replacing it")
        tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(self.device_path, tmp)
        os.replace(tmp, link)

    def _remove_link(self) -> None:
        link = self.link_path
        if link is not None and link.is_symlink() and os.readlink(link) == self.device_path:
            with contextlib.suppress(OSError):
                link.unlink()

    # -- faults ---------------------------------------------------------------------------------
    def pause(self) -> None:
        """The sensor stops streaming (it still answers commands)."""
        self._streaming.clear()

    def resume(self) -> None:
        self._streaming.set()

    @property
    def paused(self) -> bool:
        return not self._streaming.is_set()

    def inject(self, data: bytes) -> None:
        """Raw bytes onto the line, as electrical noise would put them."""
        self._send(bytes(data), droppable=False)

    # -- streaming ------------------------------------------------------------------------------
    async def _stream(self) -> None:
        """Wake at each frame's instant and sample every frame due (`sample_through`)."""
        world = self._world
        self._next_t = next_t = world.t_s
        while True:
            if self.paused:
                await self._streaming.wait()
                due = self._next_t if self._next_t is not None else next_t
                self._next_t = next_t = self._lose(due, self._clock.now())  # taken while paused: never sent
            delay = self._clock.wall_delay(next_t)
            if delay > 0:
                await self._pacer.sleep(delay)
                continue
            self.sample_through(max(self._clock.now(), world.t_s))
            next_t = self._next_t if self._next_t is not None else next_t

    def sample_through(self, t_s: float) -> None:
        """Sample every frame due up to world time `t_s` at its own instant, and send it.

        SimCell makes this the world's `before_advance`, so it runs whoever moves the world: a periodic
        sensor samples on its own clock, so a frame's force is the world's at the frame's time even
        when this loop woke late (the process was starved) and a request had already brought the
        world further. Frames sampled late would pair, on the host, with the position at their
        nominal time and not with the one they were taken at. `then` (the state stream's sampler)
        is stepped to each frame's time first, so the two see one history."""
        then = self.then_sample_through
        next_t = self._next_t
        if next_t is not None and self.running and not self.paused:
            rate = self.effective_rate_hz
            if t_s - next_t > _MAX_CATCH_UP_FRAMES / rate:  # the world jumped (a stopped process)
                next_t = self._lose(next_t, t_s - 1.0 / rate)
            while next_t <= t_s + 1e-12:
                if then is not None:
                    then(next_t)
                self._emit_frame(next_t)
                next_t += 1.0 / rate
            self._next_t = next_t
        if then is not None:
            then(t_s)

    def _lose(self, next_t: float, t_s: float) -> float:
        """Lose the frames due from `next_t` up to `t_s` rather than burst them out late; the next
        frame's time. Seq skips them and the sensor keeps its phase, as a real one does: a host models
        a periodic sensor, and a jump of phase within contiguous seqs would mislead it by the jump."""
        if t_s < next_t:
            return next_t
        lost = math.floor((t_s - next_t) * self.effective_rate_hz + 1e-9) + 1
        self._lose_frames(lost)
        self.frames_lost += lost
        return next_t + lost / self.effective_rate_hz

    def _lose_frames(self, n: int) -> None:
        self._world.lose_joystick_frames(n)

    def _emit_frame(self, t_s: float) -> None:
        world = self._world
        world.robot.advance(max(t_s, world.t_s))  # not world.advance: it calls sample_through
        frame = world.sample_joystick()
        self._send(encode_frame(frame.seq, frame.fx_g, frame.fy_g), droppable=True)
        self.frames_sent += 1

    # -- the line -------------------------------------------------------------------------------
    def _backlog_bytes(self) -> int:
        buf = fcntl.ioctl(self._slave, termios.FIONREAD, b"\0\0\0\0")
        return int(struct.unpack("i", buf)[0])

    def _send(self, data: bytes, *, droppable: bool) -> None:
        if not self.running:
            return
        if droppable:
            backlog = self._backlog_bytes()
            now = asyncio.get_running_loop().time()
            if backlog < self._last_backlog:
                self._last_drain_t = now  # the host read some
            self._last_backlog = backlog
            if backlog > BACKLOG_LIMIT_BYTES:
                if self._reply_may_be_unread(backlog) or now - self._last_drain_t < READER_IDLE_S:
                    # a flush would lose the reply, or race a host that is reading (between its poll and
                    # its read the bytes would vanish: a read of nothing, which pyserial takes for a
                    # disconnect): lose this frame instead, as a UART's receiver loses what overruns it
                    self.frames_dropped += 1
                    return
                termios.tcflush(self._slave, termios.TCIFLUSH)
                self._last_backlog = 0
                self.backlog_flushes += 1
            if len(self._out) > _MAX_OUT_BYTES:
                self.frames_dropped += 1
                return
        self._out += data
        self._queued_total += len(data)
        if not droppable:
            self._keep_end = self._queued_total
        self._flush()

    def _reply_may_be_unread(self, backlog: int) -> bool:
        """Whether the last reply may still wait, unread, in our queue or in the pty."""
        if not self._keep_end:
            return False
        settled = asyncio.get_running_loop().time() - self._last_write_t >= _SETTLE_S
        exact = settled and backlog < _PTY_SHOWN_MAX_BYTES
        if exact and self._keep_end <= self._written_total - backlog:  # the host has read (or flushed) it
            self._keep_end = 0
            return False
        return True

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self._master, self._out)
            except BlockingIOError:
                break
            except OSError:
                self._out.clear()  # the pty is gone
                self._queued_total = self._written_total
                self._keep_end = 0
                return
            del self._out[:n]
            self._written_total += n
            self._last_write_t = asyncio.get_running_loop().time()
        loop = asyncio.get_running_loop()
        if self._out and not self._writer_registered:
            loop.add_writer(self._master, self._flush)
            self._writer_registered = True
        elif not self._out and self._writer_registered:
            loop.remove_writer(self._master)
            self._writer_registered = False

    def _on_readable(self) -> None:
        try:
            data = os.read(self._master, 1024)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # EIO while no one holds the slave: nothing to read
        for line in self._splitter.feed(data):
            self._answer(line)

    def _answer(self, line: bytes | None) -> None:
        if line is not None and not line.strip():
            return  # blank lines are ignored
        self.commands += 1
        try:
            if line is None:
                raise HostCommandError("line too long")
            command = parse_host_command(line)
            if command.name == "RATE":
                assert command.rate_hz is not None
                self.rate_hz = float(command.rate_hz)
            else:
                self._tare()
        except HostCommandError as exc:
            self._send(encode_err(str(exc)), droppable=False)
            return
        self._send(encode_ok(), droppable=False)

    def _tare(self) -> None:
        world = self._world
        world.advance(max(self._clock.now(), world.t_s))
        if world.contacts():
            raise HostCommandError("under load: TARE refused while the stick touches the part")
        world.tare()
