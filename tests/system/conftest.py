"""Fixtures the cell, service and browser tests share: settings for a fast simulated cell, the app under
its lifespan (httpx ASGITransport), a real in-process uvicorn server for WebSocket and browser clients,
stored runs, a wrist calibration to upload, and pollers that wait for a procedure to end.

Setup objects are fixtures (`settings`, `loc_settings`, and `make_settings` / `make_loc_settings` when a
test passes overrides); `api_client` and `live_server` are factory fixtures returning async context
managers, because tests open several services (restarts) with settings of their own. Helpers are fixtures
returning the callable. Pure data (FAST_RUN, JSON_HEADERS, BASE_URL, TIME_SCALE) stays importable from
here, since module-level tables and parametrize lists need it at collection time; so do `fast_settings`
and `open_api_client`, which bench/attack_limits.py reuses outside pytest."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import AbstractAsyncContextManager
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from asgi_lifespan import LifespanManager

from app.main import create_app
from app.settings import Settings
from app.store.storage import Storage
from fitting.library import get_builtin
from tracking.wrist_calibration import WristCalibration

# The simulated cell runs in the test's own process, and its physics cost CPU in proportion to the time
# scale: on a loaded 2-core host a cell 5 or 20 times faster than the clock fell seconds behind (no reply
# to STATE within 3 s, no joystick frame within 1 s) and its runs failed on time the host could not give.
# Runs are traced at the real cell's pace; a time-scaled run on a loaded host is a benchmark
# (bench/real_cell.py), not a correctness test.
TIME_SCALE = 1.0
LOC_TIME_SCALE = 2.0  # the jaw's procedures are slow (about a minute of robot time each); 5x or 20x let the lease lapse
FAST_RUN = {"shape": "circle", "speed_mm_s": 10.0}
# Actions take only application/json (app.security), bodiless stops included: every test client sends it
JSON_HEADERS = {"Content-Type": "application/json"}
BASE_URL = "http://127.0.0.1"  # a loopback Host: the service answers no other unless configured

SettingsFactory = Callable[..., Settings]
ApiClientFactory = Callable[[Settings], AbstractAsyncContextManager[httpx.AsyncClient]]
LiveServerFactory = Callable[..., AbstractAsyncContextManager["LiveServer"]]
WaitForState = Callable[..., Awaitable[dict[str, Any]]]
WaitForPoints = Callable[..., Awaitable[dict[str, Any]]]
StoredRun = Callable[[Path, str, Any], Awaitable[int]]
UploadCalibration = Callable[[httpx.AsyncClient], Awaitable[int]]
WaitDone = Callable[..., Awaitable[dict[str, Any]]]
WaitRolls = Callable[..., Awaitable[dict[str, Any]]]
RobotAtRest = Callable[[httpx.AsyncClient], Awaitable[Any]]


def fast_settings(tmp_path: Path, **overrides: Any) -> Settings:
    """Service settings for a fast simulated cell with its database under `tmp_path`."""
    values: dict[str, Any] = {
        "db_path": tmp_path / "touchtrace.sqlite3",
        "time_scale": TIME_SCALE,
        # patient: the simulated devices share the host's CPU, so a busy host starves its sensor's
        # frames too, which a lab's own sensor would not do; tests of a device falling silent set their own
        "device_timeout_s": 3.0,
        "flush_interval_s": 0.1,
        "status_interval_s": 0.05,
        "reconnect_interval_s": 0.5,
    }
    values.update(overrides)
    return Settings(**values)


def _loc_settings(tmp_path: Path, **kw: Any) -> Settings:
    """Service settings for jaw procedures: fast, and patient with the devices. A jaw procedure makes three
    round trips per wrist output; on a loaded CI machine one of them can take over the default 1 s."""
    kw.setdefault("device_timeout_s", 3.0)
    kw.setdefault("time_scale", LOC_TIME_SCALE)
    return fast_settings(tmp_path, **kw)


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    """Settings for a fast simulated cell, its database in the test's tmp_path."""
    return fast_settings(tmp_path)


@pytest.fixture
def make_settings(tmp_path: Path) -> SettingsFactory:
    """`make_settings(**overrides)`: the fast settings with some values changed."""
    def make(**overrides: Any) -> Settings:
        return fast_settings(tmp_path, **overrides)
    return make


@pytest.fixture
def loc_settings(tmp_path: Path) -> Settings:
    """Settings for jaw procedures (slower devices allowed, a faster clock)."""
    return _loc_settings(tmp_path)


@pytest.fixture
def make_loc_settings(tmp_path: Path) -> SettingsFactory:
    """`make_loc_settings(**overrides)`: the jaw procedures' settings with some values changed."""
    def make(**overrides: Any) -> Settings:
        return _loc_settings(tmp_path, **overrides)
    return make


@contextlib.asynccontextmanager
async def open_api_client(settings: Settings) -> AsyncIterator[httpx.AsyncClient]:
    """The app with its lifespan running (a real SimCell), reached through httpx's ASGI transport."""
    app = create_app(settings)
    async with LifespanManager(app, startup_timeout=30, shutdown_timeout=30) as manager:
        transport = httpx.ASGITransport(app=manager.app)
        async with httpx.AsyncClient(transport=transport, base_url=BASE_URL, timeout=30, headers=JSON_HEADERS) as client:
            client.services = app.state.services  # type: ignore[attr-defined]  # for fault injection
            yield client


@pytest.fixture
def api_client() -> ApiClientFactory:
    """`async with api_client(settings) as client`: the service in-process; `client.services` its parts."""
    return open_api_client


class LiveServer(str):
    """"host:port" of a running test server; `.services` are its parts (for fault injection), `.app` the app."""

    services: Any
    app: Any


@contextlib.asynccontextmanager
async def _live_server(settings: Settings, *, send_buffer_bytes: int | None = None) -> AsyncIterator[LiveServer]:
    """A real uvicorn server in this event loop on a free loopback port; yields "host:port".

    `send_buffer_bytes` fixes the kernel send buffer of every accepted connection (Linux copies it
    from the listening socket), so a client that does not read makes the server's sends wait at once
    instead of after megabytes of loopback buffering."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if send_buffer_bytes is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, send_buffer_bytes)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    app = create_app(settings)
    config = uvicorn.Config(
        app, log_level="warning", lifespan="on", ws_ping_interval=None, ws_per_message_deflate=False,
        timeout_graceful_shutdown=5,
    )
    server = uvicorn.Server(config)
    task = asyncio.create_task(server.serve(sockets=[sock]), name="test-uvicorn")
    try:
        deadline = time.monotonic() + 30
        while not server.started:
            if task.done():
                task.result()  # startup failed: raise its error
                raise RuntimeError("uvicorn exited during startup")
            if time.monotonic() > deadline:
                raise TimeoutError("uvicorn did not start within 30 s")
            await asyncio.sleep(0.02)
        live = LiveServer(f"127.0.0.1:{port}")
        live.services = app.state.services
        live.app = app
        yield live
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 30)
        sock.close()


@pytest.fixture
def live_server() -> LiveServerFactory:
    """`async with live_server(settings, send_buffer_bytes=None) as live`: uvicorn on a loopback port."""
    return _live_server


async def _poll(client: httpx.AsyncClient, url: str, done: Callable[[dict[str, Any]], bool], *, timeout_s: float,
                what: Callable[[dict[str, Any]], str], period_s: float = 0.05) -> dict[str, Any]:
    """Poll a status URL, as a lab PC's script would (the client has no event to wait on), until `done`
    says so; a TimeoutError after `timeout_s` says what the status was, in `what`'s words."""
    deadline = time.monotonic() + timeout_s
    while True:
        r = await client.get(url)
        r.raise_for_status()
        body: dict[str, Any] = r.json()
        if done(body):
            return body
        if time.monotonic() > deadline:
            raise TimeoutError(f"{url} after {timeout_s} s: {what(body)}")
        await asyncio.sleep(period_s)


def _ended(body: dict[str, Any]) -> bool:
    return bool(body["state"] != "running")


async def _wait_for_state(client: httpx.AsyncClient, run_id: int, *, timeout_s: float = 60.0) -> dict[str, Any]:
    """Poll a run until it is no longer running; returns its final status."""
    return await _poll(client, f"/api/runs/{run_id}", _ended, timeout_s=timeout_s,
                       what=lambda run: f"still running: {run['counters']}")


@pytest.fixture
def wait_for_state() -> WaitForState:
    """`await wait_for_state(client, run_id, timeout_s=60)`: a run's final status."""
    return _wait_for_state


async def _wait_for_points(client: httpx.AsyncClient, run_id: int, n: int, *, timeout_s: float = 30.0) -> dict[str, Any]:
    """Poll a run until it has `n` points or has ended; returns its status."""
    return await _poll(client, f"/api/runs/{run_id}", lambda run: run["counters"]["points"] >= n or _ended(run),
                       timeout_s=timeout_s, what=lambda run: f"{run['counters']['points']} points")


@pytest.fixture
def wait_for_points() -> WaitForPoints:
    """`await wait_for_points(client, run_id, n, timeout_s=30)`: the run once it has n points (or ended)."""
    return _wait_for_points


SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


async def run_lab_script(name: str, *args: str, cwd: Path, env: dict[str, str],
                         timeout_s: float = 60.0) -> tuple[int, str, str]:
    """One of scripts/ as a lab PC runs it: (exit code, stdout, stderr). The scripts that wait for a
    procedure end when the service ends it (no progress for a few seconds fails it), so `timeout_s` only
    guards the test; on it the script is killed and reaped, its pipes closed, and its stderr so far told."""
    proc = await asyncio.create_subprocess_exec(
        "bash", str(SCRIPTS / name), *args, cwd=cwd, env=env, start_new_session=True,  # its curls die with it
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )
    talk = asyncio.ensure_future(proc.communicate())
    try:
        out, err = await asyncio.wait_for(asyncio.shield(talk), timeout_s)
    except BaseException as exc:  # the timeout, or the test cancelled: nothing may outlive it
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = await talk  # reaped, both pipes at EOF and closed
        if isinstance(exc, TimeoutError):
            raise AssertionError(f"{name} {' '.join(args)} still running after {timeout_s} s:\n{err.decode()}") from None
        raise
    return proc.returncode or 0, out.decode(), err.decode()


async def _stored_run(db: Path, shape: str, points_mm: Any) -> int:
    """A finished simulated run written straight into the database, as a traced one would be stored."""
    store = await Storage.open(db)
    try:
        part = get_builtin(shape)
        run_id = await store.create_run(shape=shape, part=part.to_json(), params={"speed_mm_s": 5.0},
                                        simulated=True, calibration_id=None)
        rows = [(run_id, i, 0.01 * i, float(x), float(y), float(x), float(y), 80.0, 0.0, "track")
                for i, (x, y) in enumerate(points_mm)]
        await store.write_batch({"points": rows})
        await store.finish_run(run_id, state="completed", reason="closed", figures={"points": len(rows)})
        return run_id
    finally:
        await store.close()


@pytest.fixture
def stored_run() -> StoredRun:
    """`await stored_run(db, shape, points_mm)`: the id of a finished run written into the database."""
    return _stored_run


@pytest.fixture(scope="session")
def calibration_json(calibration: WristCalibration) -> dict[str, Any]:
    """A wrist calibration measured on the simulated wrist in virtual time (as a lab would upload one)."""
    return calibration.to_json()


@pytest.fixture
def upload_calibration(calibration_json: dict[str, Any]) -> UploadCalibration:
    """`await upload_calibration(client)`: the id of the wrist calibration uploaded to the service."""
    async def upload(client: httpx.AsyncClient) -> int:
        r = await client.post("/api/calibrations/wrist", json={"calibration": calibration_json})
        assert r.status_code == 201, r.text
        return int(r.json()["id"])
    return upload


async def _wait_done(client: httpx.AsyncClient, url: str, *, timeout_s: float = 90.0) -> dict[str, Any]:
    """Poll a procedure's status until it is no longer running."""
    return await _poll(client, url, _ended, timeout_s=timeout_s, period_s=0.1,
                       what=lambda body: f"still running, progress {body.get('progress')}")


@pytest.fixture
def wait_done() -> WaitDone:
    """`await wait_done(client, url, timeout_s=90)`: a procedure's final status."""
    return _wait_done


async def _wait_rolls(client: httpx.AsyncClient, loc_id: int, n: int, *, timeout_s: float = 60.0) -> dict[str, Any]:
    """Poll a localization until it has rolled `n` times or has ended."""
    return await _poll(client, f"/api/localizations/{loc_id}", lambda b: b["counters"]["rolls"] >= n or _ended(b),
                       timeout_s=timeout_s, what=lambda body: f"{body['counters']['rolls']} rolls")


@pytest.fixture
def wait_rolls() -> WaitRolls:
    """`await wait_rolls(client, loc_id, n, timeout_s=60)`: the localization once it has n rolls (or ended)."""
    return _wait_rolls


async def _robot_at_rest(client: httpx.AsyncClient) -> Any:
    """The simulated robot's true pose once it has stopped (the cell behind the drivers)."""
    cell = client.services.cell.cell  # type: ignore[attr-defined]
    for _ in range(100):
        robot = cell.world.robot
        if robot.state.value == "IDLE":
            return robot
        await asyncio.sleep(0.02)
    raise AssertionError(f"the robot is still {cell.world.robot.state.value}")


@pytest.fixture
def robot_at_rest() -> RobotAtRest:
    """`await robot_at_rest(client)`: the simulated robot once it has stopped."""
    return _robot_at_rest
