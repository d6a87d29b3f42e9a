"""Kill -9 mid-run: a real `touchtrace serve` process is killed with SIGKILL while a run streams its
points; after a restart the run is `interrupted` and every point written before the kill is there."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from app.store.schema import POINT_COLUMNS

ROOT = Path(__file__).resolve().parents[3]
FLUSH_INTERVAL_S = 0.2  # the service's default; a point is committed at most this long after it arrives


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(db: Path, port: int, log: Path) -> subprocess.Popen[bytes]:
    """`touchtrace serve` in real time: a 5x cell's run failed early on a loaded host, with nothing to kill."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TOUCHTRACE_FLUSH_INTERVAL_S": str(FLUSH_INTERVAL_S)}
    env.pop("TOUCHTRACE_CONFIG", None)
    with log.open("ab") as out:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--db", str(db), "--time-scale", "1",
             "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT,
        )


async def _wait_healthy(base: str, proc: subprocess.Popen[bytes], log: Path) -> None:
    deadline = time.monotonic() + 30
    async with httpx.AsyncClient(base_url=base, timeout=2) as client:
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"touchtrace serve exited with {proc.returncode}:\n{log.read_text()}")
            try:
                if (await client.get("/api/health")).json()["status"] == "ok":
                    return
            except (httpx.HTTPError, ValueError):
                pass
            if time.monotonic() > deadline:
                raise AssertionError(f"touchtrace serve not healthy after 30 s:\n{log.read_text()}")
            await asyncio.sleep(0.1)


@pytest.mark.asyncio
async def test_sigkill_mid_run_keeps_every_point_written_before_it(tmp_path: Path) -> None:
    db, log, port = tmp_path / "touchtrace.sqlite3", tmp_path / "serve.log", _free_port()
    base = f"http://127.0.0.1:{port}"
    proc = _serve(db, port, log)
    received: list[tuple[float, dict[str, Any]]] = []  # (monotonic time of receipt, point)
    try:
        await _wait_healthy(base, proc, log)
        async with httpx.AsyncClient(base_url=base, timeout=10) as client:
            run = (await client.post("/api/runs", json={"shape": "wooden-a", "speed_mm_s": 3.0})).json()
            assert run["state"] == "running"
            async with connect(f"ws://127.0.0.1:{port}/api/runs/{run['id']}/stream", max_size=None) as ws:
                # 400 points, then 1.5 s more: by count alone a stalled reader could get them all within the
                # last 0.5 s before the kill, leaving no point old enough to check
                t_enough = math.inf
                while time.monotonic() < t_enough + 1.5:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 20))
                    now = time.monotonic()
                    if msg["type"] == "snapshot":
                        received += [(now, p) for p in msg["points"]]
                    elif msg["type"] == "point":
                        received.append((now, msg))
                    if len(received) >= 400 and t_enough == math.inf:
                        t_enough = now
                status = (await client.get(f"/api/runs/{run['id']}")).json()
                committed_before = (await client.get(f"/api/runs/{run['id']}/points")).json()
                assert status["state"] == "running"
                t_kill = time.monotonic()
                proc.send_signal(signal.SIGKILL)
                proc.wait(10)
                with pytest.raises(ConnectionClosed):  # the stream just stops: no end message
                    while True:
                        msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                        assert msg["type"] != "end"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)

    proc = _serve(db, port, log)
    try:
        await _wait_healthy(base, proc, log)
        async with httpx.AsyncClient(base_url=base, timeout=10) as client:
            after = (await client.get(f"/api/runs/{run['id']}")).json()
            points = (await client.get(f"/api/runs/{run['id']}/points")).json()
            csv_text = (await client.get(f"/api/runs/{run['id']}/points", params={"format": "csv"})).text
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0, log.read_text()

    assert after["state"] == "interrupted" and "still running" in after["reason"]
    assert after["ended_at"] is not None
    stored = [tuple(p[c] for c in POINT_COLUMNS) for p in points]
    # everything a client could read from the database before the kill is still there
    assert stored[: len(committed_before)] == [tuple(p[c] for c in POINT_COLUMNS) for p in committed_before]
    assert len(stored) >= status["counters"]["points_stored"] > 0
    # every point the stream delivered more than one flush interval (plus a commit) before the kill is there
    old_enough = [p for t, p in received if t < t_kill - FLUSH_INTERVAL_S - 0.3]
    assert len(old_enough) > 100
    assert stored[: len(old_enough)] == [tuple(p[c] for c in POINT_COLUMNS) for p in old_enough]
    assert len(csv_text.splitlines()) == len(points) + 1
