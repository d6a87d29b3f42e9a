"""Access to the service's parts from a request (they live on `app.state.services`)."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any

from fastapi import HTTPException, status
from starlette.requests import HTTPConnection

if TYPE_CHECKING:
    from app.main import Services


def services(conn: HTTPConnection) -> Services:
    return conn.app.state.services


async def stop_and_report(
    stopped: bool, task: asyncio.Task[None] | None, status_of: Callable[[], Awaitable[dict[str, Any]]],
    not_found: type[Exception], what: str, wait_s: float,
) -> dict[str, Any]:
    """The answer to POST .../stop. `stopped`: the manager took the request; then wait (up to `wait_s`) for
    the procedure to halt the robot and store its end, and answer its status. Otherwise 404 if there is no
    such procedure, 409 if it is not the one running."""
    if stopped:
        if task is not None:
            await asyncio.wait({task}, timeout=wait_s)
        return await status_of()
    try:
        st = await status_of()
    except not_found as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, exc.args[0]) from None
    raise HTTPException(status.HTTP_409_CONFLICT, f"{what} is not running (it is {st['state']})")
