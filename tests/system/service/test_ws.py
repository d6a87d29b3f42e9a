"""The live stream over a real uvicorn server and real WebSocket clients: snapshot + points == the run's
points exactly; a slow client neither loses the run's points for good nor slows anyone; a client that
joins after the end gets the snapshot and the end; /api/events."""

from __future__ import annotations

import asyncio
import json
import socket
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from app.store.schema import POINT_COLUMNS
from app.settings import Settings
from tests.system.conftest import LiveServerFactory, SettingsFactory, WaitForPoints, WaitForState

RUN = {"shape": "circle", "speed_mm_s": 10.0, "max_length_mm": 120.0}  # about 13 s in real time


async def _collect(
    url: str, *, delay_s: float = 0.0, small_buffers: bool = False
) -> tuple[list[dict[str, Any]], int | None]:
    """Every message of a stream until the server closes it; returns them and the close code.

    `delay_s` makes a slow reader; `small_buffers` shrinks what the kernel and the client library
    hold for it, so the server feels its slowness within a few messages rather than megabytes."""
    msgs: list[dict[str, Any]] = []
    kw: dict[str, Any] = {}
    if small_buffers:
        host, port = url.split("/")[2].split(":")
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.setblocking(False)
        await asyncio.get_running_loop().sock_connect(sock, (host, int(port)))
        kw = {"sock": sock, "max_queue": 1}
    async with connect(url, max_size=None, compression=None, **kw) as ws:
        try:
            async for raw in ws:
                msgs.append(json.loads(raw))
                if delay_s:
                    await asyncio.sleep(delay_s)
        except ConnectionClosed:
            pass
        code = ws.close_code
    return msgs, code


def _replay(msgs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """What a client holds at the end: the latest snapshot's points plus the point messages after it."""
    points: list[dict[str, Any]] = []
    for m in msgs:
        if m["type"] == "snapshot":
            points = list(m["points"])
        elif m["type"] == "point":
            points.append(m)
    return points


def _core(points: list[dict[str, Any]]) -> list[tuple]:
    return [tuple(p[c] for c in POINT_COLUMNS) for p in points]


@pytest.mark.asyncio
async def test_snapshot_plus_points_are_exactly_the_runs_points(live_server: LiveServerFactory,
                                                                settings: Settings, wait_for_points: WaitForPoints,
                                                                wait_for_state: WaitForState) -> None:
    async with live_server(settings) as host:
        async with httpx.AsyncClient(base_url=f"http://{host}", timeout=30) as client:
            run = (await client.post("/api/runs", json=RUN)).json()
            early = asyncio.create_task(_collect(f"ws://{host}/api/runs/{run['id']}/stream"))
            await wait_for_points(client, run["id"], 200)  # join mid-run: the snapshot is not empty
            msgs, code = await _collect(f"ws://{host}/api/runs/{run['id']}/stream")
            early_msgs, _ = await early
            final = await wait_for_state(client, run["id"])
            stored = (await client.get(f"/api/runs/{run['id']}/points")).json()

    assert code == 1000
    assert msgs[0]["type"] == "snapshot" and len(msgs[0]["points"]) >= 200
    assert msgs[-1]["type"] == "end" and msgs[-1]["state"] == final["state"] == "completed"
    kinds = {m["type"] for m in msgs}
    assert {"point", "tangent"} <= kinds
    assert not any(m["type"] == "snapshot" for m in msgs[1:])  # no skip-ahead needed
    got = _replay(msgs)
    assert len(got) == final["counters"]["points"] == len(stored)
    assert [p["seq"] for p in got] == list(range(len(got)))  # no gap, no duplicate
    assert _core(got) == _core(stored)  # the same numbers, bit for bit
    assert _core(_replay(early_msgs)) == _core(stored)


@pytest.mark.asyncio
async def test_a_client_after_the_end_gets_the_snapshot_then_the_end(settings: Settings,
                                                                     live_server: LiveServerFactory,
                                                                     wait_for_state: WaitForState) -> None:
    async with live_server(settings) as host:
        async with httpx.AsyncClient(base_url=f"http://{host}", timeout=30) as client:
            run = (await client.post("/api/runs", json={**RUN, "max_length_mm": 40.0})).json()
            final = await wait_for_state(client, run["id"])
            msgs, code = await _collect(f"ws://{host}/api/runs/{run['id']}/stream")
            stored = (await client.get(f"/api/runs/{run['id']}/points")).json()
    assert [m["type"] for m in msgs] == ["snapshot", "end"] and code == 1000
    assert msgs[1]["state"] == final["state"] and msgs[1]["run"]["counters"]["points"] == len(stored)
    assert _core(msgs[0]["points"]) == _core(stored) and len(stored) > 0
    # after a restart the history comes from the database, the same
    async with live_server(settings) as host:
        msgs2, _ = await _collect(f"ws://{host}/api/runs/{run['id']}/stream")
    assert [m["type"] for m in msgs2] == ["snapshot", "end"]
    assert _core(msgs2[0]["points"]) == _core(stored)


@pytest.mark.asyncio
async def test_a_slow_client_skips_ahead_and_a_stalled_one_is_dropped_without_slowing_the_run(
    make_settings: SettingsFactory, live_server: LiveServerFactory, wait_for_state: WaitForState,
) -> None:
    settings = make_settings(stream_queue_size=32, stream_send_timeout_s=3.0)
    async with live_server(settings, send_buffer_bytes=8192) as host:
        async with httpx.AsyncClient(base_url=f"http://{host}", timeout=30) as client:
            run = (await client.post("/api/runs", json=RUN)).json()
            url = f"ws://{host}/api/runs/{run['id']}/stream"
            fast = asyncio.create_task(_collect(url))
            # the run makes ~90 messages/s in real time; this client reads at most 20/s through small buffers
            slow = asyncio.create_task(_collect(url, delay_s=0.05, small_buffers=True))
            stalled = await _stalled_client(host, f"/api/runs/{run['id']}/stream")
            try:
                final = await wait_for_state(client, run["id"])
                fast_msgs, fast_code = await fast
                slow_msgs, slow_code = await slow
                stored = (await client.get(f"/api/runs/{run['id']}/points")).json()
                channel = await host.services.runs.channel(run["id"])
                for _ in range(200):  # the stalled client's send times out (3 s) and it is dropped
                    if channel.clients == 0:
                        break
                    await asyncio.sleep(0.05)
                assert channel.clients == 0
            finally:
                stalled.close()

    assert final["state"] == "completed", final["reason"]
    # the fast client got everything, in order, with no skip-ahead: the others did not slow it
    assert fast_code == 1000 and not any(m.get("resync") for m in fast_msgs)
    assert _core(_replay(fast_msgs)) == _core(stored)
    # the slow client fell behind: it skipped ahead (fresh snapshots) to the end, or it was dropped
    resyncs = [m for m in slow_msgs if m["type"] == "snapshot" and m["resync"]]
    assert slow_code in (1000, 1013, 1006)  # 1006: its buffers were too full even for the close frame
    assert resyncs or slow_code != 1000, "a client reading at a quarter of the rate was neither skipped nor dropped"
    if slow_msgs[-1]["type"] == "end":  # it got to the end: then with every point
        assert _core(_replay(slow_msgs)) == _core(stored)
    else:
        assert slow_code != 1000  # dropped before the end
    expected = 0
    for m in slow_msgs:  # across every skip-ahead: no gap, no duplicate
        if m["type"] == "snapshot":
            seqs = [p["seq"] for p in m["points"]]
            assert seqs == list(range(len(seqs))) and len(seqs) >= expected
            expected = len(seqs)
        elif m["type"] == "point":
            assert m["seq"] == expected
            expected += 1
    # nor did they hold up the robot's control loop: a client that blocked it would stretch its period to
    # the 3 s send timeout. The bound is 3x the nominal 2 ms because the in-process simulator shares the
    # service's event loop, so on a saturated 2-core host each frame waits for a few loop wake-ups.
    assert final["figures"]["control_period_ms_median"] < 3 * 1000 / (100 * settings.time_scale)


async def _stalled_client(host: str, path: str) -> socket.socket:
    """A WebSocket client that completes the handshake and then never reads (a tiny receive buffer)."""
    h, p = host.split(":")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    sock.setblocking(False)
    loop = asyncio.get_running_loop()
    await loop.sock_connect(sock, (h, int(p)))
    await loop.sock_sendall(sock, (
        f"GET {path} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    ).encode())
    head = await loop.sock_recv(sock, 1024)
    assert head.startswith(b"HTTP/1.1 101"), head[:100]
    return sock


@pytest.mark.asyncio
async def test_unknown_run_stream_is_refused(live_server: LiveServerFactory, settings: Settings) -> None:
    async with live_server(settings) as host:
        with pytest.raises(InvalidStatus):
            async with connect(f"ws://{host}/api/runs/42/stream"):
                pass


@pytest.mark.asyncio
async def test_events_stream_status_and_run_changes(live_server: LiveServerFactory, settings: Settings) -> None:
    async with live_server(settings) as host:
        async with connect(f"ws://{host}/api/events", max_size=None) as ws:
            first = json.loads(await ws.recv())
            assert first["type"] == "status"
            assert first["devices"]["joystick"]["connected"] and first["devices"]["robot"]["connected"]
            assert first["holder"] is None and first["active_run"] is None
            assert first["stick"]["x_mm"] is not None  # the simulated robot's true location
            async with httpx.AsyncClient(base_url=f"http://{host}", timeout=30) as client:
                run = (await client.post("/api/runs", json={**RUN, "max_length_mm": 10.0})).json()
                seen: list[dict[str, Any]] = []
                while not any(m["type"] == "run" and m["run"]["state"] != "running" for m in seen):
                    seen.append(json.loads(await asyncio.wait_for(ws.recv(), 20)))
    runs = [m for m in seen if m["type"] == "run"]
    assert runs[0]["run"]["id"] == run["id"] and runs[0]["run"]["state"] == "running"
    assert runs[-1]["run"]["state"] in ("completed", "failed")
    statuses = [m for m in seen if m["type"] == "status"]
    with_run = [m for m in statuses if m["active_run"] is not None]
    assert with_run and all(m["active_run"]["id"] == run["id"] and m["holder"] == "run" for m in with_run)
    # The lease is taken before the run is stored, so a status from that window (still queued when the POST
    # returns) may hold the robot with no run yet; once the run is there, every status shows it until it ends.
    first_with_run = statuses.index(with_run[0])
    assert statuses[first_with_run:] == with_run
    assert all(m["holder"] in (None, "run") for m in statuses[:first_with_run])
