"""drivers/deadlines: a device timeout that a host stall past its deadline does not turn into a failure,
while a silent device still fails within the bound, and an outside cancel is still a cancel."""

from __future__ import annotations

import asyncio
import time
from contextlib import AbstractAsyncContextManager
from typing import Any

import pytest

from drivers.deadlines import MAX_GRACES, device_timeout, device_timeout_at


def stall_host(seconds: float) -> None:
    """Stop the event loop (as SIGSTOP of the process would): nothing runs, timers fall due."""
    time.sleep(seconds)


async def answer_during_a_stall(timeout: AbstractAsyncContextManager[Any]) -> str:
    """A device that answers 0.1 s into a 1.5 s host stall that spans the 1 s deadline."""
    loop = asyncio.get_running_loop()
    reply: asyncio.Future[str] = loop.create_future()
    loop.call_later(0.05, stall_host, 1.5)
    loop.call_later(0.1, reply.set_result, "OK")  # due during the stall: it runs when the host resumes
    async with timeout:
        return await reply


@pytest.mark.asyncio
async def test_a_reply_that_came_during_a_host_stall_is_read() -> None:
    assert await answer_during_a_stall(device_timeout(1.0)) == "OK"


@pytest.mark.asyncio
async def test_asyncio_timeout_fails_it_which_is_why_this_exists() -> None:
    with pytest.raises(TimeoutError):
        await answer_during_a_stall(asyncio.timeout(1.0))


@pytest.mark.asyncio
async def test_a_silent_device_times_out_on_time() -> None:
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    with pytest.raises(TimeoutError):
        async with device_timeout(0.2):
            await loop.create_future()  # never answers
    assert loop.time() - t0 >= 0.2  # not before its time (how late a busy host makes it: bench/, not here)


@pytest.mark.asyncio
async def test_a_silent_device_behind_a_stalling_host_still_times_out() -> None:
    loop = asyncio.get_running_loop()
    deadline = device_timeout(0.2, grace_s=0.05)
    stalls: list[asyncio.TimerHandle] = []

    def stall_again() -> None:
        stall_host(0.35)  # past the deadline (or the grace) each time
        stalls.append(loop.call_later(0.01, stall_again))

    stalls.append(loop.call_later(0.01, stall_again))
    try:
        with pytest.raises(TimeoutError):
            async with deadline:
                await loop.create_future()
    finally:
        stalls[-1].cancel()
    assert deadline.graces == MAX_GRACES  # then no more: the bound holds


@pytest.mark.asyncio
async def test_a_deadline_already_past_is_no_stall() -> None:
    loop = asyncio.get_running_loop()
    with pytest.raises(TimeoutError):
        async with device_timeout_at(loop.time() - 5.0) as deadline:
            await loop.create_future()
    assert deadline.graces == 0


@pytest.mark.asyncio
async def test_no_deadline_waits_and_an_outside_cancel_stays_a_cancel() -> None:
    loop = asyncio.get_running_loop()
    started = asyncio.Event()

    async def wait_forever() -> None:
        async with device_timeout(None):
            started.set()
            await loop.create_future()

    task = asyncio.create_task(wait_forever())
    await started.wait()
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task

    async def cancelled_inside_a_deadline() -> None:
        async with device_timeout(10.0):
            started.set()
            await loop.create_future()

    started.clear()
    task = asyncio.create_task(cancelled_inside_a_deadline())
    await started.wait()
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
