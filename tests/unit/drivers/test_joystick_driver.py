"""JoystickClient against the simulated sensor over a real pseudo-terminal."""

from __future__ import annotations

import asyncio
import contextlib
import os
import termios
import threading
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import pytest_asyncio
import serial

from drivers.errors import DeviceDisconnected, DeviceTimeout, JoystickError
from drivers.joystick import JoystickClient, JoystickStats
from drivers.sim import serial_server
from drivers.sim.cell import SimCell
from fitting.library import get_builtin

CIRCLE = get_builtin("circle")  # centre (380, 0), radius 45 mm


@pytest_asyncio.fixture
async def cell() -> AsyncIterator[SimCell]:
    async with SimCell(part=CIRCLE, time_scale=2.0, adept_port=0) as c:
        yield c


@pytest_asyncio.fixture
async def js(cell: SimCell) -> AsyncIterator[JoystickClient]:
    # a queue long enough that a stalled test process loses no frame to it, and timeouts long enough that
    # a loaded host's stall (the simulated sensor shares its CPU) is not taken for a silent sensor
    async with JoystickClient(cell.serial_url, frame_timeout_s=3.0, reply_timeout_s=3.0, queue_frames=1024) as client:
        yield client


def touch_circle(cell: SimCell, penetration_mm: float) -> None:
    """Put the stick's top `penetration_mm` inside the tip-radius offset of the circle's bottom."""
    robot = cell.world.robot
    robot.x_mm, robot.y_mm = 380.0, -45.0 - 2.5 + penetration_mm


async def read_n(js: JoystickClient, n: int) -> list:
    return [await js.read() for _ in range(n)]


async def world_rate_hz(cell: SimCell, js: JoystickClient, n: int) -> float:
    """Read `n` fresh frames in a row; they must be gapless. Returns frames per second of world time.

    World time is the sim clock's: a loaded machine delays the frames but does not change the
    count, so the bounds on the rate are only the slack of when each read returned."""
    js.discard_unread()
    first = await js.read()
    t0 = cell.clock.now()
    readings = await read_n(js, n)
    t1 = cell.clock.now()
    assert [r.seq for r in readings] == list(range(first.seq + 1, first.seq + n + 1))
    return n / (t1 - t0)


@pytest.mark.asyncio
async def test_frames_stream_in_order_without_loss(js: JoystickClient) -> None:
    readings = await read_n(js, 40)
    seqs = [r.seq for r in readings]
    assert seqs == list(range(seqs[0], seqs[0] + 40))
    assert all(b.t_host_s >= a.t_host_s for a, b in zip(readings, readings[1:]))
    assert all(r.fx_g == 0.0 and r.fy_g == 0.0 for r in readings)  # free air: no contact, no force
    stats = js.stats
    assert isinstance(stats, JoystickStats)
    assert stats.frames >= 40 and (stats.bad_checksum, stats.seq_gaps, stats.garbage_bytes) == (0, 0, 0)
    assert js.connected and js.latest() is not None and js.latest().seq >= seqs[-1]


@pytest.mark.asyncio
async def test_frames_come_at_the_rate_in_world_time(cell: SimCell, js: JoystickClient) -> None:
    rate = await world_rate_hz(cell, js, 60)  # 0.6 s of world time at 100 Hz (0.3 s of wall at 2x)
    assert 60 <= rate <= 150  # 100 Hz; the default is not 50 or 250
    assert js.stats.seq_gaps == 0


@pytest.mark.asyncio
async def test_set_rate_changes_the_stream_and_bad_rates_are_refused(cell: SimCell, js: JoystickClient) -> None:
    await js.set_rate(250)
    assert cell.sensor.rate_hz == 250
    await read_n(js, 5)  # the frame already scheduled at the old rate
    assert 160 <= await world_rate_hz(cell, js, 100) <= 400  # 250 Hz, not 100
    assert js.stats.seq_gaps == 0
    with pytest.raises(JoystickError, match=r"refused RATE 5: rate 5 Hz not in 10..1000"):
        await js.set_rate(5)
    with pytest.raises(JoystickError, match="RATE 1001"):
        await js.set_rate(1001)
    assert cell.sensor.rate_hz == 250
    with pytest.raises(ValueError, match="integer"):
        await js.set_rate(2.5)  # type: ignore[arg-type]


@pytest.mark.asyncio
async def test_contact_shows_as_force_along_the_outward_normal(cell: SimCell, js: JoystickClient) -> None:
    touch_circle(cell, 0.3)
    await asyncio.sleep(0.05)
    js.discard_unread()
    readings = await read_n(js, 20)
    # the part pushes the stick away from its centre: -y at the circle's bottom
    assert all(r.fy_g < -20.0 and abs(r.fx_g) < 0.6 * abs(r.fy_g) for r in readings)


@pytest.mark.asyncio
async def test_tare_zeroes_the_offset_and_is_refused_under_load(cell: SimCell, js: JoystickClient) -> None:
    cell.world.joystick.offset_g = (40.0, 0.0)  # drift the sensor
    await asyncio.sleep(0.05)
    js.discard_unread()
    assert (await js.read()).fx_g == 40.0
    await js.tare()
    assert cell.world.joystick.offset_g == (0.0, 0.0)
    js.discard_unread()
    assert (await js.read()).fx_g == 0.0
    touch_circle(cell, 0.2)
    with pytest.raises(JoystickError, match="refused TARE: under load"):
        await js.tare()


@pytest.mark.asyncio
async def test_concurrent_commands_are_serialised(cell: SimCell, js: JoystickClient) -> None:
    results = await asyncio.gather(js.set_rate(120), js.tare(), js.set_rate(150), js.set_rate(3), return_exceptions=True)
    assert results[:3] == [None, None, None]
    assert isinstance(results[3], JoystickError)
    assert cell.sensor.rate_hz == 150
    assert cell.sensor.commands == 4


@pytest.mark.asyncio
async def test_old_frames_waiting_in_the_port_are_discarded_on_open(cell: SimCell) -> None:
    await asyncio.sleep(0.3)  # ~60 frames pile up in the pty with no reader
    async with JoystickClient(cell.serial_url) as js:
        first = await js.read()
        assert cell.sensor.frames_sent - 1 - first.seq <= 3  # fresh, not the backlog


@pytest.mark.asyncio
async def test_a_slow_reader_loses_the_oldest_frames_not_the_newest(cell: SimCell) -> None:
    async with JoystickClient(cell.serial_url, queue_frames=8) as js:
        await js.read()
        await asyncio.sleep(0.25)  # ~50 frames arrive, 8 are kept
        kept = [await js.read() for _ in range(8)]
        assert [r.seq for r in kept] == list(range(kept[0].seq, kept[0].seq + 8))
        assert kept[-1].seq == js.latest().seq
        assert js.stats.seq_gaps == 0  # the line lost nothing; only our queue dropped


def read_waiting(fd: int) -> bytes:
    """Everything waiting in a non-blocking port now."""
    data = bytearray()
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            return bytes(data)
        if not chunk:
            return bytes(data)
        data += chunk


@contextlib.asynccontextmanager
async def backlogged_sensor(monkeypatch: pytest.MonkeyPatch) -> AsyncIterator[tuple[SimCell, int]]:
    """A cell streaming 1000 frames per wall second and its sensor's pty opened raw (non-blocking,
    emptied), with a backlog limit the test reaches: Linux's pty shows at most 4095 unread bytes
    (FIONREAD), under the 4 KB default."""
    monkeypatch.setattr(serial_server, "BACKLOG_LIMIT_BYTES", 1024)
    async with SimCell(part=CIRCLE, time_scale=10.0, adept_port=0) as cell:
        fd = os.open(cell.serial_url, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            termios.tcflush(fd, termios.TCIFLUSH)
            yield cell, fd
        finally:
            os.close(fd)


@pytest.mark.asyncio
async def test_a_reply_the_host_has_not_read_is_never_flushed_with_the_backlog(monkeypatch: pytest.MonkeyPatch) -> None:
    async with backlogged_sensor(monkeypatch) as (cell, fd):
        os.write(fd, b"TARE\r\n")  # free air: OK
        async with asyncio.timeout(2.0):
            while cell.sensor.commands < 1:
                await asyncio.sleep(0.002)
        await asyncio.sleep(0.3)  # ~300 frames come behind the reply, and nobody reads
        assert read_waiting(fd).count(b"OK\r\n") == 1  # the reply waited, the frames were dropped
        assert cell.sensor.frames_dropped > 0
        flushes = cell.sensor.backlog_flushes
        await asyncio.sleep(0.3)  # the reply is read: an unread backlog is flushed again
        assert cell.sensor.backlog_flushes > flushes


@pytest.mark.asyncio
async def test_a_backlog_is_not_flushed_under_a_host_that_is_reading(monkeypatch: pytest.MonkeyPatch) -> None:
    # A flush between the host's poll and its read would make the read find nothing, which pyserial
    # reports as a vanished device: while the host reads (slowly), new frames are dropped instead.
    async with backlogged_sensor(monkeypatch) as (cell, fd):
        flushes = cell.sensor.backlog_flushes
        for _ in range(25):  # a slow reader: 100 bytes every 20 ms, less than 20 ms of frames (~280)
            await asyncio.sleep(0.02)
            with contextlib.suppress(BlockingIOError):
                os.read(fd, 100)
        assert cell.sensor.backlog_flushes == flushes
        assert cell.sensor.frames_dropped > 0
        await asyncio.sleep(0.1 + 2 * serial_server.READER_IDLE_S)  # nobody reads: now it is flushed
        assert cell.sensor.backlog_flushes > flushes


@pytest.mark.asyncio
async def test_serial_link_points_at_the_pty_and_goes_away(tmp_path: Path) -> None:
    link = tmp_path / "joystick"
    async with SimCell(part=CIRCLE, adept_port=0, serial_link=link) as cell:
        assert link.is_symlink() and str(link.resolve()) == cell.serial_url
        async with JoystickClient(str(link)) as js:
            assert (await js.read()).seq >= 0
    assert not link.exists() and not link.is_symlink()


@pytest.mark.asyncio
async def test_a_regular_file_in_the_link_place_is_not_replaced(tmp_path: Path) -> None:
    path = tmp_path / "joystick"
    path.write_text("keep me")
    cell = SimCell(adept_port=0, serial_link=path)
    with pytest.raises(FileExistsError, match="not a symlink"):
        await cell.start()
    assert path.read_text() == "keep me"
    assert not cell.running and not cell.sensor.running


@pytest.mark.asyncio
async def test_opening_a_missing_port_names_it() -> None:
    js = JoystickClient("/dev/does-not-exist-touchtrace")
    with pytest.raises(DeviceDisconnected, match="cannot open serial port /dev/does-not-exist-touchtrace"):
        await js.open()
    assert not js.connected


@pytest.mark.asyncio
async def test_read_and_commands_after_close_fail_clearly(js: JoystickClient) -> None:
    await js.read()
    await js.close()
    assert not js.connected
    with pytest.raises(DeviceDisconnected, match="closed"):
        await js.read()
    with pytest.raises(DeviceDisconnected, match="closed"):
        await js.tare()


@pytest.mark.asyncio
async def test_use_before_open_fails_clearly() -> None:
    js = JoystickClient("/dev/null")
    with pytest.raises(DeviceDisconnected, match="not open"):
        await js.read()
    assert js.latest() is None


@pytest.mark.asyncio
async def test_a_slow_open_runs_off_the_event_loop_and_times_out(monkeypatch: pytest.MonkeyPatch) -> None:
    real_serial_for_url = serial.serial_for_url
    release = threading.Event()
    opened: list[serial.SerialBase] = []

    def slow_serial_for_url(url: str, **kwargs: object) -> serial.SerialBase:
        release.wait(2.0)  # a socket:// peer that does not answer: pyserial blocks in connect
        port = real_serial_for_url("loop://", **kwargs)
        opened.append(port)
        return port

    monkeypatch.setattr(serial, "serial_for_url", slow_serial_for_url)
    loop = asyncio.get_running_loop()
    ticks = 0

    async def tick() -> None:
        nonlocal ticks
        while True:
            await asyncio.sleep(0.01)
            ticks += 1

    ticker = asyncio.ensure_future(tick())
    try:
        js = JoystickClient("socket://192.0.2.1:7001", open_timeout_s=0.2)
        t0 = loop.time()
        with pytest.raises(DeviceTimeout, match=r"cannot open serial port socket://192\.0\.2\.1:7001: not open within 0.2 s"):
            await js.open()
        assert loop.time() - t0 < 1.5 and ticks >= 3  # the loop ran on while the thread waited
        assert not js.connected
        release.set()  # the connect completes after we gave up: the port is closed, not leaked
        async with asyncio.timeout(2.0):
            while not (opened and not opened[0].is_open):
                await asyncio.sleep(0.01)
    finally:
        release.set()
        ticker.cancel()
        await asyncio.wait([ticker])


def test_bad_client_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="frame_timeout_s"):
        JoystickClient("/dev/null", frame_timeout_s=0)
    with pytest.raises(ValueError, match="open_timeout_s"):
        JoystickClient("/dev/null", open_timeout_s=0)
    with pytest.raises(ValueError, match="queue_frames"):
        JoystickClient("/dev/null", queue_frames=0)


@pytest.mark.asyncio
@pytest.mark.parametrize(("time_scale", "world_hz"), [(10.0, 100.0), (20.0, 50.0)])
async def test_a_fast_cell_streams_gapless_up_to_the_wall_cap(time_scale: float, world_hz: float) -> None:
    async with SimCell(part=CIRCLE, time_scale=time_scale, adept_port=0) as cell:
        assert cell.sensor.effective_rate_hz == world_hz  # 1000 frames per wall second at most
        async with JoystickClient(cell.serial_url, queue_frames=256) as js:
            first = await js.read()
            t0 = cell.clock.now()
            readings = [await js.read() for _ in range(150)]
            rate = (readings[-1].seq - first.seq) / (cell.clock.now() - t0)
            assert [r.seq for r in readings] == list(range(first.seq + 1, first.seq + 151))
            assert js.stats.seq_gaps == 0
            assert 0.6 * world_hz <= rate <= 1.5 * world_hz  # generous: a stalled read shifts t, not seq


@pytest.mark.asyncio
async def test_set_part_changes_what_the_stick_feels(cell: SimCell, js: JoystickClient) -> None:
    touch_circle(cell, 0.3)
    cell.set_part(None)  # the part is taken away: free air
    await asyncio.sleep(0.03)
    js.discard_unread()
    assert all((r.fx_g, r.fy_g) == (0.0, 0.0) for r in await read_n(js, 5))
    cell.set_part(CIRCLE)
    await asyncio.sleep(0.03)
    js.discard_unread()
    assert all(r.fy_g < -20.0 for r in await read_n(js, 5))


@pytest.mark.asyncio
async def test_a_long_idle_backlog_is_flushed_and_the_first_frames_are_fresh() -> None:
    # 1.5 s at 5x and 100 Hz is ~750 frames (~13 KB), far more than a pty reports as unread
    async with SimCell(part=get_builtin("circle"), adept_port=0, time_scale=5.0) as cell:
        await asyncio.sleep(1.5)
        async with JoystickClient(cell.serial_url, queue_frames=1024) as js:
            frames = [await js.read() for _ in range(5)]
        newest = cell.sensor.frames_sent - 1
        assert all(newest - f.seq <= 40 for f in frames), (newest, [f.seq for f in frames])
