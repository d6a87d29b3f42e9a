"""What runs inside a fit worker process. Kept apart from app.fits so that a new worker imports almost
nothing before it lowers its priority; numpy, scipy and the fitting code load at its first fit, niced."""

from __future__ import annotations

import contextlib
import json
import os
import signal
from typing import Any

# Below the control loop (SCHED_FIFO, or nice 0 without real-time rights) yet never starved: SCHED_IDLE,
# tried first, got no CPU at all beside two CPU-bound processes (fits waited past 120 s on a loaded
# 2-core host). At nice 10 a fit gets about a tenth of a core a nice-0 process also wants.
FIT_WORKER_NICE = 10
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> None:
    """Have the kernel kill this worker the moment the service dies, even by SIGKILL (Linux).

    A worker outlives a service killed with -9 otherwise: it waits on its call queue forever, and holds
    the pipe that keeps multiprocessing's resource tracker alive too. If the service is already gone
    (it died between spawning us and this call), exit now."""
    parent = os.getppid()
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if parent == 1 or not _alive(parent):
        os._exit(1)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lower_priority() -> None:
    """Worker initializer: a fit may take a core for a second; the control loop must not wait for one.
    It also ties the worker's life to the service's (`die_with_parent`).

    The worker runs at normal (time-sharing) policy, niced to FIT_WORKER_NICE: below every normal
    process, far below the control loop's SCHED_FIFO thread, but still scheduled on a busy machine. It
    drops a real-time policy it may have inherited from the thread that spawned it, and never raises a
    niceness the service already had above FIT_WORKER_NICE."""
    die_with_parent()
    with contextlib.suppress(AttributeError, OSError):  # Linux: elsewhere no sched_setscheduler
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(AttributeError, OSError):  # no getpriority on Windows
        current = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, max(current, FIT_WORKER_NICE))


# The fields of GET /api/fits/{id} taken from the fit file, and the file's key for each.
API_FIELDS = {"coefficients_mm": "coefficients_mm", "transform": "normalised", "zero_set_mm": "zero_set_mm",
              "quality": "quality"}


def fit_in_worker(
    points_mm: Any, method: str, degree: int, truth_spec: dict[str, Any] | None
) -> tuple[bytes, bytes]:
    """Runs in the worker process: the fit file (docs/fit-format.md) and an object of the API's fields
    (API_FIELDS), both as UTF-8 JSON bytes.

    Bytes, not dicts: the service stores and serves them as they are. Decoding a megabyte of JSON in
    the service would hold its interpreter, and so its control loop, for tens of milliseconds."""
    from fitting.implicit import fit_implicit
    from fitting.parts import part_from_json

    truth = part_from_json(truth_spec).curve if truth_spec else None
    data = fit_implicit(points_mm, method=method, degree=degree, truth=truth).to_json()
    whole = json.dumps(data, separators=(",", ":"), allow_nan=False).encode()
    parts = json.dumps({api: data[key] for api, key in API_FIELDS.items()}, separators=(",", ":"), allow_nan=False)
    return whole, parts.encode()
