"""Device timeouts that tell the device's silence from the host's own stall.

`async with device_timeout(1.0):` is `asyncio.timeout(1.0)`, except when the host itself was stopped
past the deadline (a SIGSTOP, a swapped-out or starved process, a VM paused): then the timer fires
late, and what the device sent meanwhile is waiting in the socket or the pty, unread. asyncio would
cancel the wait in the same loop iteration that reads it, and the run would fail "no reply within
1 s" from a device that had answered on time. Here a deadline whose timer fires more than
`HOST_STALL_S` late moves to `grace_s` after the host came back, at most `MAX_GRACES` times: long
enough for a few loop iterations to read the backlog, short enough that a device that really fell
silent (it ran on through the host's stall, so it had the whole timeout) still fails within the bound.

Only the event loop and the task are touched: usable from drivers/ and from tracking/drive.py.
"""

from __future__ import annotations

import asyncio
from types import TracebackType

HOST_STALL_S = 0.1  # a timer this late means the loop was not running: the host stalled, not the device
GRACE_S = 0.5  # after a stall, for reading what came in meanwhile (a device's backlog: ms of work)
MAX_GRACES = 3  # a host stalling again and again still ends the wait


class DeviceDeadline:
    """`asyncio.timeout_at`, with a grace after a host stall; raises TimeoutError like asyncio's."""

    def __init__(self, when: float | None, *, grace_s: float = GRACE_S) -> None:
        self._when = when
        self._grace_s = grace_s
        self.graces = 0  # deadlines moved because the host stalled past them
        self._expired = False
        self._handle: asyncio.TimerHandle | None = None
        self._task: asyncio.Task[object] | None = None
        self._cancelling = 0
        self._due = 0.0  # the loop time the armed timer should fire at

    async def __aenter__(self) -> DeviceDeadline:
        task = asyncio.current_task()
        if task is None:
            raise RuntimeError("device_timeout() must be used inside a task")
        self._task = task
        self._cancelling = task.cancelling()
        if self._when is not None:
            self._arm(self._when)
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None
        assert self._task is not None
        # as asyncio.timeout: our cancel is taken back; a cancel from outside as well stays a cancel
        if self._expired and self._task.uncancel() <= self._cancelling and exc_type is asyncio.CancelledError:
            raise TimeoutError from exc

    def _arm(self, when: float) -> None:
        loop = asyncio.get_running_loop()
        self._due = max(when, loop.time())  # a deadline already past is due now, not "late"
        self._handle = loop.call_at(when, self._on_deadline)

    def _on_deadline(self) -> None:
        now = asyncio.get_running_loop().time()
        assert self._task is not None
        if now - self._due > HOST_STALL_S and self.graces < MAX_GRACES:
            self.graces += 1
            self._arm(now + self._grace_s)
            return
        self._expired = True
        self._handle = None
        self._task.cancel()


def device_timeout(delay_s: float | None, *, grace_s: float = GRACE_S) -> DeviceDeadline:
    """A DeviceDeadline `delay_s` from now (None: no deadline)."""
    when = None if delay_s is None else asyncio.get_running_loop().time() + delay_s
    return DeviceDeadline(when, grace_s=grace_s)


def device_timeout_at(when: float | None, *, grace_s: float = GRACE_S) -> DeviceDeadline:
    """A DeviceDeadline at loop time `when` (None: no deadline)."""
    return DeviceDeadline(when, grace_s=grace_s)
