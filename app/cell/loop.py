"""The cell loop: a thread with its own event loop for the devices and the procedures that drive them.

The service's event loop serves HTTP, WebSockets, the database batcher and the status ticker; none of
that may delay a control-loop iteration. So the drivers (their reader tasks, locks and sockets) and the
procedures (tracking, calibration, jaw runs) live on this second loop, optionally at a real-time
priority (app.cell.realtime), and the two loops meet in three places only:

- `await cell_loop.run(lambda: coro(...))` from the service loop runs a device coroutine on the cell
  loop and awaits its result (or its exception). Cancelling the awaiting task cancels the coroutine on
  the cell loop and waits, bounded, for its cleanup (the robot's STOP) before re-raising.
- `cell_loop.bind(driver)` gives a driver that lives on the cell loop to code on any loop: its
  coroutine methods called from elsewhere are run through `run`; on the cell loop itself they are the
  driver's own; everything else (`connected`, `stats`, `latest()`) is read directly.
- `ServiceChannel` carries plain callbacks (a procedure's events) the other way: the control loop
  appends and never waits; the service loop runs them in order, many per wake-up.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import functools
import inspect
import logging
import threading
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar, cast

from app.cell.realtime import SchedulingOutcome, make_current_thread_realtime
from drivers.interfaces import (
    Location,
    PositionStream,
    Robot,
    RobotStatus,
    StreamedRobot,
)
from drivers.spec import RobotSpec

log = logging.getLogger("touchtrace.cellloop")

T = TypeVar("T")

START_TIMEOUT_S = 5.0
CANCEL_CLEANUP_TIMEOUT_S = 5.0  # a cancelled procedure gets this long to stop the robot
CLOSE_TIMEOUT_S = 5.0


class CellLoopError(RuntimeError):
    """The cell loop is not running (not started, closed, or its thread died)."""


class CellLoop:
    def __init__(self, *, name: str = "touchtrace-cell", realtime_priority: int | None = None,
                 use_uvloop: bool = True) -> None:
        self.name = name
        self.realtime_priority = realtime_priority
        self.use_uvloop = use_uvloop
        self.scheduling = SchedulingOutcome(realtime_priority, "normal", 0, "not started")
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stopped: asyncio.Event | None = None  # on the cell loop: set to end the thread's main
        self._jobs: set[_Job] = set()  # coroutines run() has handed over and not had back yet

    # -- lifecycle ------------------------------------------------------------------------------
    async def start(self) -> None:
        """Start the thread and its loop; returns when the loop runs (with its scheduling applied)."""
        if self._thread is not None:
            raise CellLoopError(f"{self.name} already started")
        ready: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._thread = threading.Thread(target=self._main, args=(ready,), name=self.name, daemon=True)
        self._thread.start()
        try:
            async with asyncio.timeout(START_TIMEOUT_S):
                await asyncio.wrap_future(ready)
        except BaseException:
            await self.close()
            raise
        if self.realtime_priority is not None and not self.scheduling.realtime:
            log.warning("control loop: real-time priority %d not applied, it runs at normal priority: %s",
                        self.realtime_priority, self.scheduling.error)

    def _main(self, ready: concurrent.futures.Future[None]) -> None:
        loop = _new_loop(self.use_uvloop)
        asyncio.set_event_loop(loop)
        try:
            self.scheduling = make_current_thread_realtime(self.realtime_priority)
            self._stopped = asyncio.Event()
            self._loop = loop
            loop.call_soon(ready.set_result, None)
            loop.run_until_complete(self._stopped.wait())
            _cancel_all(loop)
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.run_until_complete(loop.shutdown_default_executor())
        except BaseException as exc:  # the thread must not die silently: whoever waits learns of it
            if not ready.done():
                ready.set_exception(exc)
            log.exception("%s: the cell loop's thread failed", self.name)
        finally:
            self._loop = None
            asyncio.set_event_loop(None)
            loop.close()

    async def close(self) -> None:
        """Cancel whatever still runs on the cell loop, stop it and join its thread. Safe to call twice."""
        thread, loop, stopped = self._thread, self._loop, self._stopped
        if thread is None:
            return
        if loop is not None and stopped is not None and thread.is_alive():
            with contextlib.suppress(RuntimeError):  # the loop closed in between
                loop.call_soon_threadsafe(stopped.set)
        await asyncio.to_thread(thread.join, CLOSE_TIMEOUT_S)
        if thread.is_alive():
            log.error("%s: the cell loop's thread did not end within %g s", self.name, CLOSE_TIMEOUT_S)
        self._thread = None
        for job in tuple(self._jobs):  # handed over but never started: their callers must not wait forever
            job.abandon()

    @property
    def running(self) -> bool:
        return self._loop is not None and self._thread is not None and self._thread.is_alive()

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            raise CellLoopError(f"{self.name} is not running")
        return self._loop

    def is_current(self) -> bool:
        """Whether the caller runs on the cell loop's thread."""
        thread = self._thread
        return thread is not None and threading.get_ident() == thread.ident

    def status(self) -> dict[str, Any]:
        return {"running": self.running, "thread": self.name, **self.scheduling.to_json()}

    # -- crossing over ----------------------------------------------------------------------------
    async def run(self, factory: Callable[[], Awaitable[T]]) -> T:
        """`await factory()` on the cell loop, from any loop; on the cell loop itself, just that.

        The result or exception comes back as it is. Cancelling the caller cancels the coroutine on the
        cell loop and waits (up to CANCEL_CLEANUP_TIMEOUT_S) until it has really ended, cleanup included."""
        if self.is_current():
            return await factory()
        loop = self._loop
        if loop is None or not self.running:
            raise CellLoopError(f"{self.name} is not running: the devices are closed")
        job = _Job(factory, asyncio.get_running_loop())
        self._jobs.add(job)
        try:
            loop.call_soon_threadsafe(job.start)
        except RuntimeError:
            self._jobs.discard(job)
            raise CellLoopError(f"{self.name} is closed") from None
        try:
            result: T = await asyncio.shield(job.outcome)
            return result
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if job.outcome.cancelled() and task is not None and not task.cancelling():
                raise CellLoopError(f"{self.name} closed while a procedure ran on it") from None
            if not job.outcome.done():
                with contextlib.suppress(RuntimeError):  # a closed cell loop has cancelled it already
                    loop.call_soon_threadsafe(job.cancel)
                with contextlib.suppress(BaseException):
                    async with asyncio.timeout(CANCEL_CLEANUP_TIMEOUT_S):
                        await asyncio.wait({job.outcome})
            raise
        finally:
            self._jobs.discard(job)

    def bind(self, target: T) -> T:
        """`target` (a driver created for the cell loop) usable from any loop; see the module doc."""
        return cast(T, LoopBound(target, self))

    def bind_robot(self, robot: Robot) -> Robot:
        """`robot` (created for the cell loop) as a Robot usable from any loop, without a cast."""
        return LoopBoundRobot(robot, self)

    def call_soon(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run a plain callback on the cell loop (fire and forget), from any thread."""
        self.loop.call_soon_threadsafe(fn, *args)


class _Job:
    """One coroutine handed from a caller's loop to the cell loop; `outcome` (on the caller's loop) is
    done only when the coroutine's task on the cell loop has ended."""

    def __init__(self, factory: Callable[[], Awaitable[Any]], caller: asyncio.AbstractEventLoop) -> None:
        self.factory = factory
        self.caller = caller
        self.outcome: asyncio.Future[Any] = caller.create_future()
        self.task: asyncio.Future[Any] | None = None
        self.cancelled = False

    def start(self) -> None:  # on the cell loop
        if self.cancelled:
            self._report(None)
            return
        self.task = asyncio.ensure_future(_awaited(self.factory))
        self.task.add_done_callback(self._report)

    def cancel(self) -> None:  # on the cell loop
        self.cancelled = True
        if self.task is not None:
            self.task.cancel()

    def abandon(self) -> None:  # any thread, once the cell loop is gone
        with contextlib.suppress(RuntimeError):
            self.caller.call_soon_threadsafe(self._copy, None)

    def _report(self, task: asyncio.Future[Any] | None) -> None:
        with contextlib.suppress(RuntimeError):  # the caller's loop is closed: no one waits
            self.caller.call_soon_threadsafe(self._copy, task)

    def _copy(self, task: asyncio.Future[Any] | None) -> None:  # on the caller's loop
        if self.outcome.done():
            return
        if task is None or task.cancelled():
            self.outcome.cancel()
        elif task.exception() is not None:
            self.outcome.set_exception(task.exception())  # type: ignore[arg-type]
        else:
            self.outcome.set_result(task.result())


async def _awaited(factory: Callable[[], Awaitable[T]]) -> T:
    return await factory()


class LoopBound:
    """A driver that lives on one CellLoop, usable from any loop (see CellLoop.bind)."""

    def __init__(self, target: Any, owner: CellLoop) -> None:
        object.__setattr__(self, "_target", target)
        object.__setattr__(self, "_owner", owner)

    @property
    def unwrapped(self) -> Any:
        return self._target

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._target, name)
        if not inspect.iscoroutinefunction(attr) or self._owner.is_current():
            return attr
        owner = self._owner

        @functools.wraps(attr)
        async def on_cell_loop(*args: Any, **kwargs: Any) -> Any:
            return await owner.run(lambda: attr(*args, **kwargs))

        return on_cell_loop

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._target, name, value)

    def __repr__(self) -> str:
        return f"<{self._target!r} on {self._owner.name}>"


class LoopBoundRobot:
    """A `Robot` that lives on one CellLoop, usable from any loop: each of its coroutines runs on the
    cell loop (CellLoop.bind_robot). A Robot itself, not a proxy cast to one."""

    def __init__(self, robot: Robot, owner: CellLoop) -> None:
        self._robot = robot
        self._owner = owner

    @property
    def unwrapped(self) -> Robot:
        return self._robot

    @property
    def spec(self) -> RobotSpec:
        return self._robot.spec

    @property
    def connected(self) -> bool:
        return self._robot.connected

    # StreamedRobot, read directly: the stream itself is for code on the cell loop (procedures unwrap)
    @property
    def velocity_hold_s(self) -> float | None:
        return self._robot.velocity_hold_s if isinstance(self._robot, StreamedRobot) else None

    @property
    def positions(self) -> PositionStream | None:
        return self._robot.positions if isinstance(self._robot, StreamedRobot) else None

    @property
    def clock_rate(self) -> float:
        return self._robot.clock_rate if isinstance(self._robot, StreamedRobot) else 1.0

    async def connect(self) -> str:
        return await self._owner.run(self._robot.connect)

    async def close(self) -> None:
        await self._owner.run(self._robot.close)

    async def where(self) -> Location:
        return await self._owner.run(self._robot.where)

    async def move(self, x_mm: float, y_mm: float, yaw_deg: float, speed_mm_s: float) -> None:
        await self._owner.run(lambda: self._robot.move(x_mm, y_mm, yaw_deg, speed_mm_s))

    async def velocity(self, vx_mm_s: float, vy_mm_s: float, wz_deg_s: float = 0.0) -> None:
        await self._owner.run(lambda: self._robot.velocity(vx_mm_s, vy_mm_s, wz_deg_s))

    async def stop(self) -> None:
        await self._owner.run(self._robot.stop)

    async def estop(self) -> None:
        await self._owner.run(self._robot.estop)

    async def reset(self) -> None:
        await self._owner.run(self._robot.reset)

    async def status(self) -> RobotStatus:
        return await self._owner.run(self._robot.status)

    def __repr__(self) -> str:
        return f"<{self._robot!r} on {self._owner.name}>"


def unwrap(obj: T) -> T:
    """The driver itself behind a LoopBound or LoopBoundRobot (for code on the cell loop's hot path)."""
    if isinstance(obj, LoopBound | LoopBoundRobot):
        return cast(T, obj.unwrapped)
    return obj


# -- events from the cell loop to the service loop ----------------------------------------------------
class ServiceBehind(RuntimeError):
    """The service loop has not taken a procedure's events for so long that the channel is full."""


class ServiceChannel:
    """Plain callbacks from any thread to one loop, run there in the order they were put.

    `put` never blocks and never awaits: it appends, and wakes the target loop only when no drain is
    pending, so a burst of events costs one wake-up. Bounded: past `limit` waiting callbacks `put`
    raises ServiceBehind (the procedure then ends; what was put is still delivered)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, *, limit: int = 200_000) -> None:
        if limit < 1:
            raise ValueError("limit must be at least 1")
        self._loop = loop
        self.limit = limit
        self._items: collections.deque[tuple[Callable[..., Any], tuple[Any, ...]]] = collections.deque()
        self._scheduled = False
        self.delivered = 0
        self.failures = 0

    def put(self, fn: Callable[..., Any], *args: Any) -> None:
        if len(self._items) >= self.limit:
            raise ServiceBehind(f"the service has fallen {len(self._items)} events behind the control loop")
        self._items.append((fn, args))
        if not self._scheduled:
            self._scheduled = True
            with contextlib.suppress(RuntimeError):  # the service loop is closed: nothing will take them
                self._loop.call_soon_threadsafe(self.drain)

    def drain(self) -> int:
        """Run every waiting callback now (on the target loop); returns how many ran."""
        self._scheduled = False  # before taking: a put from now on schedules another drain
        n = 0
        while True:
            try:
                fn, args = self._items.popleft()
            except IndexError:
                break
            n += 1
            try:
                fn(*args)
            except Exception:  # one bad callback must not lose the others
                self.failures += 1
                log.exception("an event callback failed")
        self.delivered += n
        return n

    @property
    def pending(self) -> int:
        return len(self._items)


# -- helpers -----------------------------------------------------------------------------------------
def _new_loop(use_uvloop: bool) -> asyncio.AbstractEventLoop:
    if use_uvloop:
        try:
            import uvloop
        except ImportError:
            pass
        else:
            return uvloop.new_event_loop()
    return asyncio.new_event_loop()


def _cancel_all(loop: asyncio.AbstractEventLoop) -> None:
    tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
    for t in tasks:
        t.cancel()
    if tasks:
        loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
