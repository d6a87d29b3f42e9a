"""Implicit-polynomial fits of finished runs, computed in worker processes so the event loop never waits.

The points travel to a `ProcessPoolExecutor` worker (spawned, so no locks or threads of this process are
inherited; niced below every normal process and far below the control loop's real-time thread),
`fitting.implicit.fit_implicit` runs there, and the fit's JSON text comes back to be stored. The loop only awaits a future: a
20,000-point fit does not move the control loop's timing.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np

from app.errors import Conflict, NotFound
from app.fitworker import API_FIELDS, fit_in_worker, lower_priority
from app.store.storage import Storage

log = logging.getLogger("touchtrace.fits")

FIT_METHODS = ("3l", "rr3l")
SUMMARY_FIELDS = ("id", "run_id", "method", "degree", "state", "error", "created_at", "ended_at")
NO_RESULT = dict.fromkeys(API_FIELDS)


class FitRejected(Conflict):
    """The fit cannot be started (the run is still going, has no points...) (HTTP 409); says why."""


class FitNotFound(NotFound):
    pass


class FitManager:
    def __init__(self, storage: Storage, *, workers: int = 1, publish: Callable[[dict[str, Any]], None]) -> None:
        self.storage = storage
        self.workers = workers
        self.publish = publish
        self._pool: ProcessPoolExecutor | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    def _executor(self) -> ProcessPoolExecutor:
        """The worker pool, started at the first fit (a service that never fits never pays for it)."""
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=lower_priority
            )
        return self._pool

    async def close(self) -> None:
        for t in tuple(self._tasks):
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        pool, self._pool = self._pool, None
        if pool is not None:
            await asyncio.to_thread(pool.shutdown, wait=True, cancel_futures=True)

    def _replace_pool(self) -> None:
        """A worker died (killed, out of memory): later fits get a fresh pool."""
        old, self._pool = self._pool, None
        if old is not None:
            self._spawn(asyncio.to_thread(old.shutdown, wait=True, cancel_futures=True), "touchtrace-fit-pool-reap")

    def _spawn(self, coro: Any, name: str) -> asyncio.Task[None]:
        task = asyncio.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def submit(self, run: dict[str, Any], method: str, degree: int) -> int:
        """Queue a fit of a finished run's points; returns the fit id at once."""
        if method not in FIT_METHODS:
            raise FitRejected(f"method must be one of {list(FIT_METHODS)}, not {method!r}")
        if run["state"] == "running":
            raise FitRejected(f"run {run['id']} is still running: fit it when it has finished")
        count = await self.storage.count_rows("points", run["id"])
        if count == 0:
            raise FitRejected(f"run {run['id']} has no contact points to fit")
        fit_id = await self.storage.create_fit(run["id"], method, degree)
        truth = run["part"] if run["simulated"] else None
        self._spawn(self._run(fit_id, run["id"], method, degree, truth), f"touchtrace-fit-{fit_id}")
        return fit_id

    async def list(self, run_id: int | None = None) -> list[dict[str, Any]]:
        """One run's fits in order, or (None) the newest 200 of all runs."""
        return [{k: row[k] for k in SUMMARY_FIELDS} for row in await self.storage.list_fits(run_id)]

    async def summary(self, fit_id: int) -> dict[str, Any]:
        """A fit as stored, without its result fields (queued, running, failed, or done)."""
        row = await self.storage.fit_summary(fit_id)
        if row is None:
            raise FitNotFound(f"no fit {fit_id}")
        return {k: row[k] for k in SUMMARY_FIELDS}

    async def response_json(self, fit_id: int) -> bytes:
        """GET /api/fits/{id} as JSON text: the summary and, once done, the result fields."""
        text = await self.storage.fit_response(fit_id, NO_RESULT)
        if text is None:
            raise FitNotFound(f"no fit {fit_id}")
        return text

    async def file_json(self, fit_id: int) -> bytes:
        """The fit file itself (docs/fit-format.md); FitRejected until the fit is done."""
        row = await self.summary(fit_id)
        if row["state"] != "done":
            raise FitRejected(f"fit {fit_id} is {row['state']}, not done")
        text = await self.storage.fit_result_json(fit_id)
        if text is None:
            raise FitNotFound(f"no fit {fit_id}")
        return text

    async def _run(self, fit_id: int, run_id: int, method: str, degree: int, truth: dict[str, Any] | None) -> None:
        try:
            points = await self.storage.points_array(run_id)
            await self.storage.update_fit(fit_id, state="running")
            self.publish({"id": fit_id, "run_id": run_id, "state": "running"})
            loop = asyncio.get_running_loop()
            result = await loop.run_in_executor(self._executor(), fit_in_worker, points, method, degree, truth)
        except asyncio.CancelledError:
            await asyncio.shield(self.storage.update_fit(fit_id, state="failed", error="the service shut down"))
            raise
        except (ValueError, np.linalg.LinAlgError, ArithmeticError) as exc:  # the fit's own clear errors
            await self._fail(fit_id, run_id, str(exc))
            return
        except (BrokenProcessPool, OSError, RuntimeError) as exc:
            if isinstance(exc, BrokenProcessPool):
                self._replace_pool()
            await self._fail(fit_id, run_id, f"the fit worker failed: {exc or type(exc).__name__}")
            return
        whole, parts = result
        await self.storage.update_fit(fit_id, state="done", result_json=whole, parts_json=parts)
        self.publish({"id": fit_id, "run_id": run_id, "state": "done"})

    async def _fail(self, fit_id: int, run_id: int, error: str) -> None:
        await self.storage.update_fit(fit_id, state="failed", error=error)
        self.publish({"id": fit_id, "run_id": run_id, "state": "failed", "error": error})
