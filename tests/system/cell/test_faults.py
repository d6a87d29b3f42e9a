"""Fault injection: every fault ends, within a bounded time, in a clear exception or a recovered
state, never in a hang. The bounds here are generous limits on waiting, not speed targets."""

from __future__ import annotations

import asyncio
import os
import tty
from collections.abc import AsyncIterator, Callable

import pytest
import pytest_asyncio

from drivers.adept import AdeptClient
from drivers.errors import (
    AdeptEstopError,
    DeviceDisconnected,
    DeviceTimeout,
)
from drivers.joystick import JoystickClient
from drivers.joystick_codec import CommandSplitter, checksum, encode_frame
from drivers.sim.cell import SimCell
from fitting.library import get_builtin


@pytest_asyncio.fixture
async def cell() -> AsyncIterator[SimCell]:
    async with SimCell(part=get_builtin("circle"), time_scale=5.0, adept_port=0) as c:
        yield c


async def eventually(predicate: Callable[[], bool], timeout_s: float = 2.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.005)


class Elapsed:
    """Wall time of a block, to bound how long a failure took to surface."""

    def __enter__(self) -> Elapsed:
        self._t0 = asyncio.get_running_loop().time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.s = asyncio.get_running_loop().time() - self._t0


# -- the joystick ------------------------------------------------------------------------------------


@pytest.mark.asyncio
async def test_sensor_stops_mid_stream_then_recovers(cell: SimCell) -> None:
    async with JoystickClient(cell.serial_url, frame_timeout_s=0.2) as js:
        before = await js.read()
        cell.pause_sensor()
        await asyncio.sleep(0.05)
        js.discard_unread()
        with Elapsed() as waited, pytest.raises(DeviceTimeout, match=r"no frame from the joystick .* within 0.2 s"):
            while True:
                await js.read()
        assert 0.15 <= waited.s <= 1.0
        assert js.connected  # a stall is not a disconnection
        cell.resume_sensor()
        after = await js.read()
        # the sensor kept its clock: the frames it took meanwhile are one gap in seq, 15 or more of them
        assert (after.seq - before.seq) % 65536 >= 15
        assert js.stats.seq_gaps == 1 and js.stats.bad_checksum == 0


@pytest.mark.asyncio
async def test_commands_still_work_while_the_stream_is_paused(cell: SimCell) -> None:
    async with JoystickClient(cell.serial_url) as js:
        cell.pause_sensor()
        await js.set_rate(50)
        assert cell.sensor.rate_hz == 50


@pytest.mark.asyncio
async def test_garbage_on_the_serial_line_is_skipped_and_counted(cell: SimCell) -> None:
    async with JoystickClient(cell.serial_url) as js:
        await js.read()
        noise = b"\x00\xff\x13 line noise JJ,,12,\r\n\x07\x08-3,4,"
        cell.inject_serial_garbage(noise)
        body = b",9999,1,1"
        cell.inject_serial_garbage(b"J" + body + b"*%02X\r\n" % (checksum(body) ^ 0x5A))  # wrong checksum
        readings = [await js.read() for _ in range(20)]
        seqs = [r.seq for r in readings]
        assert seqs == list(range(seqs[0], seqs[0] + 20))  # the stream goes on, nothing lost
        assert 9999 not in seqs
        stats = js.stats
        assert stats.garbage_bytes == len(noise)
        assert stats.bad_checksum == 1
        assert stats.seq_gaps == 0
        assert stats.frames >= 21


@pytest.mark.asyncio
async def test_a_foreign_frame_shows_as_seq_gaps(cell: SimCell) -> None:
    async with JoystickClient(cell.serial_url) as js:
        await js.read()
        cell.inject_serial_garbage(encode_frame(12345, 0.0, 0.0))  # valid, but out of sequence
        seen = [(await js.read()).seq for _ in range(10)]
        assert 12345 in seen
        assert js.stats.seq_gaps == 2  # into the stray frame and back out


@pytest.mark.asyncio
async def test_the_port_vanishing_wakes_a_waiting_read(cell: SimCell) -> None:
    async with JoystickClient(cell.serial_url, frame_timeout_s=5.0) as js:
        await js.read()
        cell.pause_sensor()
        await asyncio.sleep(0.02)
        js.discard_unread()
        waiting = asyncio.ensure_future(js.read())
        await asyncio.sleep(0.02)
        with Elapsed() as waited:
            await cell.close_serial_port()
            with pytest.raises(DeviceDisconnected, match="vanished|closed"):
                await waiting
        assert waited.s < 1.0  # well before the 5 s frame timeout
        assert not js.connected
        with pytest.raises(DeviceDisconnected):
            await js.tare()
        with pytest.raises(DeviceDisconnected):
            await js.read()


@pytest.mark.asyncio
async def test_the_port_vanishing_fails_a_pending_command() -> None:
    master, slave = os.openpty()  # a device that never answers, then is unplugged
    tty.setraw(slave)
    try:
        async with JoystickClient(os.ttyname(slave), reply_timeout_s=5.0) as js:
            pending = asyncio.ensure_future(js.set_rate(200))
            await asyncio.sleep(0.05)
            with Elapsed() as waited:
                os.close(master)
                master = -1
                with pytest.raises(DeviceDisconnected, match="vanished|failed"):
                    await pending
            assert waited.s < 1.0  # well before the 5 s reply timeout
    finally:
        for fd in (master, slave):
            if fd >= 0:
                os.close(fd)


@pytest.mark.asyncio
async def test_closing_the_client_fails_its_waiters_at_once() -> None:
    master, slave = os.openpty()  # silent: no frames, no replies
    tty.setraw(slave)
    try:
        js = JoystickClient(os.ttyname(slave), reply_timeout_s=5.0, frame_timeout_s=5.0)
        await js.open()
        command = asyncio.ensure_future(js.tare())
        reading = asyncio.ensure_future(js.read())
        await asyncio.sleep(0.05)
        with Elapsed() as waited:
            await js.close()
            for waiter in (command, reading):
                with pytest.raises(DeviceDisconnected, match="closed"):
                    await waiter
        assert waited.s < 1.0
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.asyncio
async def test_a_sensor_that_never_answers_times_out() -> None:
    master, slave = os.openpty()  # a silent device: nothing reads or writes the other end
    tty.setraw(slave)
    try:
        async with JoystickClient(os.ttyname(slave), reply_timeout_s=0.2, frame_timeout_s=0.2) as js:
            with Elapsed() as waited, pytest.raises(DeviceTimeout, match="no reply to TARE .* within 0.2 s"):
                await js.tare()
            assert waited.s < 1.0
            with pytest.raises(DeviceTimeout, match="no frame"):
                await js.read()
            assert os.read(master, 100) == b"TARE\r\n"  # it did go out, byte for byte
    finally:
        os.close(master)
        os.close(slave)


class SlowTareSensor:
    """A sensor double on a pty that answers its commands in order, TARE late (or never): OK to
    RATE, `ERR under load` to TARE after `tare_delay_s`. The commands it got are in `lines`."""

    def __init__(self, tare_delay_s: float | None) -> None:
        self.tare_delay_s = tare_delay_s
        self.lines: list[bytes] = []
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.device_path = os.ttyname(self.slave)
        self._queue: asyncio.Queue[bytes] = asyncio.Queue()
        self._splitter = CommandSplitter()
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> SlowTareSensor:
        asyncio.get_running_loop().add_reader(self.master, self._on_readable)
        self._task = asyncio.ensure_future(self._answer())
        return self

    async def __aexit__(self, *exc: object) -> None:
        asyncio.get_running_loop().remove_reader(self.master)
        assert self._task is not None
        self._task.cancel()
        await asyncio.wait([self._task])
        os.close(self.master)
        os.close(self.slave)

    def _on_readable(self) -> None:
        try:
            data = os.read(self.master, 1024)
        except OSError:
            return
        for line in self._splitter.feed(data):
            self._queue.put_nowait(line or b"")

    async def _answer(self) -> None:
        while True:
            line = await self._queue.get()
            self.lines.append(line)
            if line != b"TARE":
                os.write(self.master, b"OK\r\n")
            elif self.tare_delay_s is not None:  # busy: the commands behind it wait their turn
                await asyncio.sleep(self.tare_delay_s)
                os.write(self.master, b"ERR under load\r\n")


@pytest.mark.asyncio
async def test_a_late_reply_does_not_answer_the_next_command() -> None:
    async with (
        SlowTareSensor(tare_delay_s=0.8) as sensor,
        JoystickClient(sensor.device_path, reply_timeout_s=0.6) as js,
    ):
        # TARE times out at 0.6 s; its ERR comes at 0.8 s, inside the grace window (one more timeout, to
        # 1.2 s), with 0.4 s to spare for a loaded host's pty
        with pytest.raises(DeviceTimeout, match="no reply to TARE"):
            await js.tare()
        await js.set_rate(50)  # its own OK, not the ERR that TARE got at 0.8 s
        await js.set_rate(60)
        assert sensor.lines == [b"TARE", b"RATE 50", b"RATE 60"]


@pytest.mark.asyncio
async def test_a_reply_that_never_comes_holds_the_next_command_only_for_the_grace_window() -> None:
    async with (
        SlowTareSensor(tare_delay_s=None) as sensor,
        JoystickClient(sensor.device_path, reply_timeout_s=0.2) as js,
    ):
        with pytest.raises(DeviceTimeout, match="no reply to TARE"):
            await js.tare()
        with Elapsed() as waited:
            await js.set_rate(50)  # TARE's reply is given up after the window; RATE gets its OK
        assert waited.s < 1.0
        await js.set_rate(60)
        assert sensor.lines == [b"TARE", b"RATE 50", b"RATE 60"]


# -- the robot ---------------------------------------------------------------------------------------


@pytest.mark.asyncio
async def test_server_drops_the_connection_and_the_client_reconnects(cell: SimCell) -> None:
    async with AdeptClient(*cell.adept_address, timeout_s=1.0) as robot:
        await robot.velocity(10.0, 0.0)
        await eventually(lambda: cell.world.robot.vx_mm_s == 10.0)
        await cell.drop_robot_connection()
        await eventually(lambda: cell.world.robot.state.value == "IDLE")  # stopped, as the watchdog would
        assert not robot.connected
        loc = await robot.where()  # recovered: a new connection, the command sent once more
        assert loc.z_mm == 100.0
        assert robot.reconnects == 1 and robot.connected
        assert cell.controller.connections_accepted == 2


@pytest.mark.asyncio
async def test_without_reconnects_a_dropped_connection_is_a_clear_error(cell: SimCell) -> None:
    async with AdeptClient(*cell.adept_address, reconnect_attempts=0) as robot:
        await cell.drop_robot_connection()
        with pytest.raises(DeviceDisconnected, match="lost"):
            await robot.where()


@pytest.mark.asyncio
async def test_controller_gone_for_good_ends_in_disconnected(cell: SimCell) -> None:
    robot = AdeptClient(*cell.adept_address, timeout_s=0.5, reconnect_attempts=3)
    await robot.connect()
    await cell.controller.stop()  # the controller program is gone: connection closed, port refused
    with Elapsed() as waited, pytest.raises(DeviceDisconnected, match="cannot connect"):
        await robot.where()
    assert waited.s < 2.0
    await robot.close()


@pytest.mark.asyncio
async def test_a_reply_that_never_comes_times_out_then_recovers(cell: SimCell) -> None:
    async with AdeptClient(*cell.adept_address, timeout_s=0.2) as robot:
        cell.mute_robot(True)
        with Elapsed() as waited, pytest.raises(DeviceTimeout, match=r"no reply to WHERE from .* within 0.2 s"):
            await robot.where()
        assert 0.15 <= waited.s <= 1.0
        assert not robot.connected  # dropped, so a late reply cannot answer the next request
        cell.mute_robot(False)
        assert (await robot.status()).state == "IDLE"
        assert robot.reconnects == 1


@pytest.mark.asyncio
async def test_a_muted_controller_does_not_act_and_the_watchdog_stops_the_robot(cell: SimCell) -> None:
    async with AdeptClient(*cell.adept_address, timeout_s=0.1) as robot:
        await robot.velocity(30.0, 0.0)
        await eventually(lambda: cell.world.robot.vx_mm_s == 30.0)
        cell.mute_robot(True)
        with pytest.raises(DeviceTimeout):
            await robot.velocity(30.0, 0.0)  # never answered, never fed to the watchdog
        await eventually(lambda: cell.world.robot.vx_mm_s == 0.0)
        assert "watchdog" in cell.world.robot.fault


@pytest.mark.asyncio
async def test_a_late_reply_never_answers_the_next_request() -> None:
    """A timed-out or cancelled exchange drops the connection: the next request gets its own reply."""
    handlers: list[asyncio.Event] = []

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        conn = len(handlers)
        handlers.append(done := asyncio.Event())
        asked = 0
        try:
            while line := await reader.readline():
                if line == b"HELLO\n":
                    writer.write(b"OK fake 1.0\n")
                else:
                    if conn == 0 or (conn == 1 and asked > 0):
                        await asyncio.sleep(0.3)  # answer late
                    asked += 1
                    writer.write(b"OK %d 0 0 0\n" % (conn + 1))
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()
            done.set()

    server = await asyncio.start_server(handle, "127.0.0.1", 0)
    try:
        host, port = server.sockets[0].getsockname()[:2]
        async with AdeptClient(host, port, timeout_s=0.1) as robot:
            with pytest.raises(DeviceTimeout):
                await robot.where()
            assert (await robot.where()).x_mm == 2.0  # from connection 1, not connection 0's late line
            # a request cancelled while it waits (its caller gave up) must not leave its reply behind
            task = asyncio.ensure_future(robot.where())
            await asyncio.sleep(0.03)
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
            assert not robot.connected
            assert (await robot.where()).x_mm == 3.0  # from connection 2, not connection 1's late line
    finally:
        server.close()
        async with asyncio.timeout(2.0):
            for done in handlers:
                await done.wait()
        await server.wait_closed()


@pytest.mark.asyncio
async def test_estop_mid_motion_halts_at_once_and_blocks_motion_until_reset(cell: SimCell) -> None:
    async with AdeptClient(*cell.adept_address) as robot:
        await robot.move(500.0, -110.0, 0.0, 200.0)
        await eventually(lambda: cell.world.robot.x_mm > 320.0)
        await robot.estop()
        robot_model = cell.world.robot
        x_at_estop = robot_model.x_mm
        assert (robot_model.vx_mm_s, robot_model.vy_mm_s) == (0.0, 0.0)  # no deceleration, no latency
        status = await robot.status()
        assert (status.state, status.detail) == ("ESTOP", "emergency stop: send RESET")
        await asyncio.sleep(0.05)
        assert cell.world.robot.x_mm == x_at_estop  # it stays put
        with pytest.raises(AdeptEstopError, match="send RESET first") as info:
            await robot.move(380.0, -80.0, 0.0, 50.0)
        assert info.value.code == 30
        with pytest.raises(AdeptEstopError):
            await robot.velocity(5.0, 0.0)
        await robot.stop()  # STOP is always allowed
        await robot.reset()
        assert (await robot.status()).state == "IDLE"
        await robot.move(x_at_estop, -100.0, 0.0, 100.0)
        await eventually(lambda: cell.world.robot.state.value == "IDLE")
        assert cell.world.robot.y_mm == pytest.approx(-100.0, abs=1e-6)


@pytest.mark.asyncio
async def test_cell_stop_stops_the_robot_and_closes_everything() -> None:
    cell = SimCell(time_scale=5.0, adept_port=0)
    await cell.start()
    robot = AdeptClient(*cell.adept_address, timeout_s=0.3, reconnect_attempts=1)
    await robot.connect()
    async with JoystickClient(cell.serial_url) as js:
        await robot.velocity(20.0, 0.0)
        await eventually(lambda: cell.world.robot.vx_mm_s == 20.0)
        await cell.stop()
        await eventually(lambda: cell.world.robot.vx_mm_s == 0.0)  # stopping, not left running
        with pytest.raises(DeviceDisconnected):
            await robot.where()
        with pytest.raises(DeviceDisconnected):
            while True:
                await js.read()
    await robot.close()
    await cell.stop()  # twice is fine
