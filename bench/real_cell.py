"""Benchmark: the real cell's control path (protocol 1.1) against the simulator, before and after.

    PYTHONPATH=. python bench/real_cell.py            # a few minutes on a quiet 2-core machine
    PYTHONPATH=. python bench/real_cell.py --quick    # fewer, shorter runs

A. Pairing, before/after (in-process simulated cell, the real drivers, the truth of every frame:
   bench/cell_probe.py). The same run with the 1.0 client (WHERE per frame: "before") and the 1.1
   client (the state stream interpolated at each frame's time: "after"), at time scale 1 and 10,
   on a quiet machine and with two CPU-bound processes beside it: control-loop period, frame pairing
   error against the world's truth, frames skipped and unpaired, and the contour's error.
B. The service, as a lab runs it: `touchtrace sim --shape circle` as one process and
   `touchtrace serve --hardware real` pointed at it as another, runs one after the other (each starts
   where the last ended, touching the part): quiet; the service frozen 3 x 0.4 s (SIGSTOP/SIGCONT of
   its process) during each run, and once for 1.5 s (over the sensor line's 1 s silence limit); two CPU-bound processes beside it; the simulator at --time-scale 10
   (the service learns the rate from the controller clock); and a controller that goes silent
   (SIGSTOP of the simulator) mid-run, which must end the run failed within a few seconds. Each run's
   points are scored against the true part. The bend calibration is the simulated stick's own curve,
   stored through POST /api/calibrations as a lab stores a table measured by `touchtrace calibrate`.
Writes bench/results/real_cell.{md,json} with the machine and its load.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx
import numpy as np

from bench.cell_probe import ideal_calibration, probe_run
from fitting.library import get_builtin
from tracking.metrics import contour_errors

sys.path.append(str(Path(__file__).resolve().parent))  # last: bench/*.py must not shadow the packages
from machine_info import machine

RESULTS = ROOT / "bench" / "results"
PART = "circle"
SPEED_MM_S = 10.0
RUN_TIMEOUT_S = 120.0
SILENT_LIMIT_S = 5.0  # a run whose controller went silent must have ended failed within this


# -- load -------------------------------------------------------------------------------------------
@contextlib.contextmanager
def cpu_hogs(n: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """`n` CPU-bound processes beside the benchmark while the block runs."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait()


# -- A: pairing before/after ------------------------------------------------------------------------
async def pairing(quick: bool) -> list[dict[str, Any]]:
    part = get_builtin(PART)
    rows = []
    for load in (0, 2):
        for time_scale in (1.0, 10.0):
            for backend, label in (("adept-cobra-600-1.0", "before (1.0, WHERE per frame)"),
                                   ("adept-cobra-600", "after (1.1, state stream)")):
                length = (30.0 if quick else 60.0) * (1 if time_scale == 1 else 2)
                with cpu_hogs(load):
                    probe = await probe_run(part, backend=backend, time_scale=time_scale, speed_mm_s=SPEED_MM_S,
                                            max_length_mm=length, calibration=ideal_calibration())
                row = {"path": label, "cpu_hogs": load, **probe.figures()}
                rows.append(row)
                print(json.dumps(row), flush=True)
    return rows


# -- B: the service and the simulator as processes ---------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _adept_port_pair() -> int:
    """A port whose successor (the state stream's) is free too."""
    for _ in range(50):
        port = _free_port()
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
        return port
    raise RuntimeError("no two adjacent free ports")


class Processes:
    """The simulator and the service, each its own process (the CLI's `sim` and `serve`)."""

    def __init__(self, workdir: Path, time_scale: float, backend: str) -> None:
        self.workdir = workdir
        self.time_scale = time_scale
        self.backend = backend
        self.sim: subprocess.Popen[str] | None = None
        self.service: subprocess.Popen[str] | None = None
        self.api_port = _free_port()
        self._log: Any = None

    def start(self) -> None:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        adept_port = _adept_port_pair()
        self.sim = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "sim", "--shape", PART, "--adept-port", str(adept_port),
             "--time-scale", str(self.time_scale)],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert self.sim.stdout is not None
        serial = self.sim.stdout.readline().split(": ", 1)[1].strip()
        adept = self.sim.stdout.readline().split(": ", 1)[1].strip()
        host, port = adept.rsplit(":", 1)
        env.update(TOUCHTRACE_SERIAL_URL=serial, TOUCHTRACE_ADEPT_HOST=host, TOUCHTRACE_ADEPT_PORT=port,
                   TOUCHTRACE_ROBOT_BACKEND=self.backend)
        self._log = (self.workdir / "serve.log").open("w")
        self.service = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--hardware", "real", "--port", str(self.api_port),
             "--db", str(self.workdir / "touchtrace.sqlite3"), "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=self._log, text=True)

    def stop(self) -> None:
        for p in (self.service, self.sim):
            if p is None:
                continue
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGCONT)
                p.terminate()
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if self._log is not None:
            self._log.close()


class Api:
    def __init__(self, port: int) -> None:
        self.client = httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=30.0,
                                        headers={"Content-Type": "application/json"})

    async def wait_ready(self, timeout_s: float = 60.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            with contextlib.suppress(httpx.HTTPError):
                health = (await self.client.get("/api/health")).json()
                if health.get("status") == "ok":
                    return dict(health)
            if time.monotonic() > deadline:
                raise TimeoutError("the service did not become healthy")
            await asyncio.sleep(0.2)

    async def calibrate(self) -> None:
        cal = ideal_calibration()
        table = {"force_g": [float(v) for v in cal.force_g], "delta_mm": [float(v) for v in cal.delta_mm]}
        r = await self.client.post("/api/calibrations", json={"table": table})
        r.raise_for_status()

    async def start_run(self, length_mm: float) -> int:
        r = await self.client.post("/api/runs", json={"shape": PART, "speed_mm_s": SPEED_MM_S,
                                                      "max_length_mm": length_mm})
        r.raise_for_status()
        return int(r.json()["id"])

    async def run(self, run_id: int) -> dict[str, Any]:
        return dict((await self.client.get(f"/api/runs/{run_id}")).json())

    async def wait_points(self, run_id: int, n: int, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            run = await self.run(run_id)
            if run["state"] != "running" or run["counters"]["points"] >= n:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"run {run_id} got no {n} points")
            await asyncio.sleep(0.05)

    async def wait_end(self, run_id: int, timeout_s: float = RUN_TIMEOUT_S) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            run = await self.run(run_id)
            if run["state"] != "running":
                return run
            if time.monotonic() > deadline:
                return {**run, "hung": True}
            await asyncio.sleep(0.1)

    async def points(self, run_id: int) -> np.ndarray:
        data = (await self.client.get(f"/api/runs/{run_id}/points")).json()
        rows = data["points"] if isinstance(data, dict) else data
        return np.array([[p["x_mm"], p["y_mm"]] for p in rows], dtype=float).reshape(-1, 2)


# The service stopped (SIGSTOP) for so long, after so many points: short stalls, and one over the sensor
# line's silence limit (1 s), whose backlog the frame-time model must bridge.
FREEZES = {"frozen 3 x 0.4 s": (0.4, (1, 60, 120)), "frozen 1 x 1.5 s": (1.5, (60,))}


def _freeze(pid: int, seconds: float) -> None:
    os.kill(pid, signal.SIGSTOP)
    time.sleep(seconds)  # the freeze itself
    os.kill(pid, signal.SIGCONT)


async def one_run(api: Api, procs: Processes, scenario: str, length_mm: float) -> dict[str, Any]:
    t0 = time.monotonic()
    run_id = await api.start_run(length_mm)
    silenced_at = None
    if scenario in FREEZES:
        assert procs.service is not None
        seconds, at_points = FREEZES[scenario]
        for n in at_points:
            await api.wait_points(run_id, n)
            await asyncio.to_thread(_freeze, procs.service.pid, seconds)
    if scenario == "controller silent":
        assert procs.sim is not None
        await api.wait_points(run_id, 30)
        os.kill(procs.sim.pid, signal.SIGSTOP)
        silenced_at = time.monotonic()
    final = await api.wait_end(run_id, RUN_TIMEOUT_S if silenced_at is None else 30.0)
    ended = time.monotonic()
    if silenced_at is not None:
        assert procs.sim is not None
        os.kill(procs.sim.pid, signal.SIGCONT)
    pts = await api.points(run_id)
    errors = contour_errors(pts, get_builtin(PART).curve) if len(pts) else {}
    fig = final.get("figures", {})
    row = {
        "scenario": scenario, "run": run_id, "state": final["state"], "reason": final.get("reason", ""),
        "hung": bool(final.get("hung")), "points": len(pts), "wall_s": round(ended - t0, 2),
        "max_error_mm": None if not errors else round(float(errors["max_error_mm"]), 4),
        "p99_error_mm": None if not errors else round(float(errors["p99_error_mm"]), 4),
        "control_period_ms_p50": fig.get("control_period_ms_median"),
        "control_period_ms_p99": fig.get("control_period_ms_p99"),
        "frames_skipped": fig.get("control_frames_skipped"),
        "frames_unpaired": fig.get("control_frames_unpaired"),
        "arm_stops": fig.get("arm_stops"),  # the arm's own stops: a lease lapsed when the host was late
    }
    if silenced_at is not None:
        row["ended_after_silence_s"] = round(ended - silenced_at, 2)
    print(json.dumps(row), flush=True)
    return row


async def service_runs(quick: bool) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    hellos: dict[str, Any] = {}
    length = 40.0 if quick else 80.0
    plans = [
        (1.0, [("quiet", 0), ("quiet (consecutive)", 0), ("frozen 3 x 0.4 s", 0), ("frozen 1 x 1.5 s", 0),
               ("2 CPU hogs", 2), ("controller silent", 0)]),
        # x10 runs vary from run to run (the host's jitter is a tenth of the world's time budget): each
        # is repeated, so that one lucky run cannot stand for the claim
        (10.0, [(f"time scale 10{kind} #{k}", 0)
                for kind in ("", ", frozen 3 x 0.4 s", ", frozen 1 x 1.5 s") for k in (1, 2, 3)]),
    ]
    for time_scale, scenarios in plans:
        with tempfile.TemporaryDirectory() as tmp:
            procs = Processes(Path(tmp), time_scale, "adept-cobra-600")
            procs.start()
            api = Api(procs.api_port)
            try:
                health = await api.wait_ready()
                hellos[f"x{time_scale:g}"] = {"hello": health["devices"]["robot"]["hello"],
                                              "time_scale": health["devices"].get("time_scale")}
                await api.calibrate()
                for scenario, hogs in scenarios:
                    kind = next((f for f in FREEZES if f in scenario), scenario)
                    with cpu_hogs(hogs):
                        row = await one_run(api, procs, kind, length * (2 if time_scale > 1 else 1))
                    row.update(scenario=scenario, time_scale=time_scale, cpu_hogs=hogs)
                    rows.append(row)
                    if kind == "controller silent":
                        await api.wait_ready()  # the controller is back: the supervisor reconnects
            finally:
                await api.client.aclose()
                procs.stop()
    return rows, hellos


# -- the tables --------------------------------------------------------------------------------------
def _md_table(rows: list[dict[str, Any]], cols: list[str]) -> list[str]:
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join("" if r.get(c) is None else str(r.get(c)) for c in cols) + " |")
    return out


def write(results: dict[str, Any]) -> None:
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "real_cell.json").write_text(json.dumps(results, indent=2) + "\n")
    m = results["machine"]
    lines = [
        "# Real cell: protocol 1.1 against the simulator", "",
        (f"Machine: {m['processor']}, {m['cpu_count']} CPUs, {m['platform']}, Python {m['python']}; "
         f"load average at start {m['load_average']} (other work shares this machine), {m['date']}."), "",
        "## A. Frame pairing, before (1.0: WHERE per frame) and after (1.1: state stream at the frame's time)", "",
        (f"Circle r = 45 mm at {SPEED_MM_S:g} mm/s, the real drivers against an in-process simulated cell "
         "(simulator and host share one process and event loop: load hits both); pairing error = distance "
         "from the location a frame was paired with to where the arm really was when the sensor took it."), "",
    ]
    lines += _md_table(results["pairing"], [
        "path", "time_scale", "cpu_hogs", "state", "control_period_ms_p50", "control_period_ms_p99",
        "pairing_error_mm_p50", "pairing_error_mm_p99", "pairing_error_mm_max", "frames_skipped",
        "frames_unpaired", "contour_max_error_mm"])
    if "machine_b" in results and results["machine_b"] is not m:
        mb = results["machine_b"]
        lines += ["", f"(Part B ran at {mb['date']}, load average then {mb['load_average']}.)"]
    lines += ["", "## B. The service (`serve --hardware real`) and the simulator (`sim`) as separate processes", "",
              (f"Controllers: {json.dumps(results['hello'])}. Runs follow each other on the same cell "
               "(each starts touching the part where the last ended)."), ""]
    lines += _md_table(results["service"], [
        "scenario", "time_scale", "state", "hung", "points", "max_error_mm", "p99_error_mm",
        "control_period_ms_p50", "control_period_ms_p99", "frames_skipped", "frames_unpaired", "arm_stops",
        "wall_s", "ended_after_silence_s", "reason"])
    (RESULTS / "real_cell.md").write_text("\n".join(lines) + "\n")


async def main(quick: bool, parts: str) -> None:
    results: dict[str, Any] = {"machine": machine(cpu_hogs_note="cpu_hogs = busy-loop processes started beside")}
    previous = RESULTS / "real_cell.json"
    if parts != "ab" and previous.exists():  # one part re-run: keep the other's figures, and their machine
        old = json.loads(previous.read_text())
        results.update({k: old.get(k, []) for k in ("pairing", "service", "hello")})
        kept = "b" if "a" in parts else "a"
        results[f"machine_{kept}"] = old.get(f"machine_{kept}", old["machine"])
    results[f"machine_{parts}"] = results["machine"]
    if "a" in parts:
        results["pairing"] = await pairing(quick)
    if "b" in parts:
        results["service"], results["hello"] = await service_runs(quick)
    results.setdefault("pairing", [])
    results.setdefault("service", [])
    results.setdefault("hello", {})
    write(results)
    print(f"wrote {RESULTS / 'real_cell.md'}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    parser.add_argument("--parts", default="ab", help="which parts to run: a, b or ab (default)")
    args = parser.parse_args()
    asyncio.run(main(args.quick, args.parts))

