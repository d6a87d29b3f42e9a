"""A fit worker runs below the service yet is still scheduled: time-sharing policy (never SCHED_IDLE,
which starves beside CPU-bound processes, nor a real-time policy inherited from its spawning thread),
niced to FIT_WORKER_NICE or the service's own niceness if that is higher."""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from app.fitworker import FIT_WORKER_NICE, lower_priority

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="scheduling policies are Linux's")


def _pool() -> ProcessPoolExecutor:
    return ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=lower_priority)


def test_a_fit_worker_is_time_shared_and_niced_below_the_service() -> None:
    with _pool() as pool:
        policy = pool.submit(os.sched_getscheduler, 0).result(timeout=120)
        nice = pool.submit(os.getpriority, os.PRIO_PROCESS, 0).result(timeout=120)
    assert policy == os.SCHED_OTHER
    assert nice == max(FIT_WORKER_NICE, os.getpriority(os.PRIO_PROCESS, 0))
    assert FIT_WORKER_NICE > 0


def test_a_worker_spawned_from_a_real_time_thread_drops_that_policy() -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        pytest.skip("no right to a real-time policy here (root, CAP_SYS_NICE or RLIMIT_RTPRIO)")
    try:
        with _pool() as pool:
            policy = pool.submit(os.sched_getscheduler, 0).result(timeout=120)
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    assert policy == os.SCHED_OTHER


def test_a_service_niced_above_the_worker_level_keeps_its_niceness_in_the_worker() -> None:
    """A worker never runs above the service that spawned it (a bench or CI run under nice 19)."""
    here = os.getpriority(os.PRIO_PROCESS, 0)
    if here >= 19:
        pytest.skip("already at the lowest niceness")
    script = ("import multiprocessing, os\n"
              "from concurrent.futures import ProcessPoolExecutor\n"
              "from app.fitworker import lower_priority\n"
              "if __name__ == '__main__':\n"
              "    os.setpriority(os.PRIO_PROCESS, 0, 19)\n"
              "    ctx = multiprocessing.get_context('spawn')\n"
              "    with ProcessPoolExecutor(1, mp_context=ctx, initializer=lower_priority) as pool:\n"
              "        print(pool.submit(os.getpriority, os.PRIO_PROCESS, 0).result(timeout=120))\n")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    out = subprocess.run([sys.executable, "-c", script], check=False, capture_output=True, text=True, env=env, timeout=180)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) == 19
