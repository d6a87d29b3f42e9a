"""Benchmark of localization through the service (issue 6 §7): run with `python bench/service_localization.py`.

A real `touchtrace serve` process on the simulated cell (time-scaled), reached over HTTP as a lab PC
would: the wrist is calibrated through the drivers (Figure 6's verification reported), then each
asymmetric built-in part is localized N times per method, each with a random placement hidden from
the procedure and a random approach yaw, in real time through the wrist DAQ's pty and the Adept TCP
link. Success: the final contact estimate within 2 mm of arc length of the truth (the service scores
it in simulation). Beside it, the HTTP round trip of the matching alone (`POST /api/shapes/{name}/segments`).

Results go to bench/results/service_localization.{md,json} with the machine they ran on.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.append(str(ROOT / "bench"))  # after ROOT: bench/fitting.py must not shadow the fitting package

from fitting.library import get_builtin  # noqa: E402
from fitting.segments import total_curvature_between  # noqa: E402
from machine_info import machine  # noqa: E402

RESULTS = ROOT / "bench" / "results"
PARTS = ("bean", "wooden-a", "wooden-b", "cam")
METHODS = ("ours", "seed")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def serve(db: Path, port: int, time_scale: float, log: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("TOUCHTRACE_CONFIG", None)
    with log.open("ab") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--db", str(db),
             "--time-scale", str(time_scale), "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT,
        )


async def wait_healthy(client: httpx.AsyncClient, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"touchtrace serve exited with {proc.returncode}")
        try:
            if (await client.get("/api/health")).json()["status"] == "ok":
                return
        except (httpx.HTTPError, ValueError, KeyError):
            pass
        await asyncio.sleep(0.2)
    raise RuntimeError("touchtrace serve not healthy after 60 s")


async def wait_done(client: httpx.AsyncClient, url: str, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        body = (await client.get(url)).json()
        if body["state"] != "running":
            return body
        if time.monotonic() > deadline:
            raise TimeoutError(f"{url} still running after {timeout_s} s")
        await asyncio.sleep(0.2)


async def calibrate(client: httpx.AsyncClient, time_scale: float) -> dict[str, Any]:
    t0 = time.monotonic()
    cal = (await client.post("/api/calibrations/wrist", json={})).json()
    done = await wait_done(client, f"/api/calibrations/wrist/{cal['id']}", 600 / time_scale + 120)
    if done["state"] != "completed":
        raise RuntimeError(f"wrist calibration {done['state']}: {done['reason']}")
    return {"id": done["id"], "wall_s": round(time.monotonic() - t0, 2), "verification": done["verification"]}


async def devices_up(client: httpx.AsyncClient, timeout_s: float = 30.0) -> float:
    """Wait until the service says every device is connected (its supervisor reconnects a dropped one
    within its reconnect interval); returns how long that took."""
    t0 = time.monotonic()
    while (await client.get("/api/health")).json()["status"] != "ok":
        if time.monotonic() - t0 > timeout_s:
            raise RuntimeError(f"a device is still down after {timeout_s} s")
        await asyncio.sleep(0.2)
    return time.monotonic() - t0


async def localize(client: httpx.AsyncClient, shape: str, method: str, seed: int, time_scale: float) -> dict[str, Any]:
    waited = await devices_up(client)
    rng = np.random.default_rng([seed, len(shape)])
    body = {"shape": shape, "method": method, "placement_seed": seed, "approach_yaw_deg": float(rng.uniform(0, 360))}
    t0 = time.monotonic()
    r = await client.post("/api/localizations", json=body)
    if r.status_code != 201:
        raise RuntimeError(f"POST /api/localizations {body}: HTTP {r.status_code} {r.text}")
    done = await wait_done(client, f"/api/localizations/{r.json()['id']}", 900 / time_scale + 120)
    truth = done.get("truth") or {}
    return {
        "id": done["id"], "shape": shape, "method": method, "seed": seed, "state": done["state"],
        "reason": done["reason"], "success": bool(truth.get("success")), "error_mm": truth.get("error_mm"),
        "rolls": done["counters"]["rolls"], "world_s": done["figures"].get("duration_s"),
        "wall_s": round(time.monotonic() - t0, 2), "confidence": (done.get("estimate") or {}).get("confidence"),
        "waited_for_devices_s": round(waited, 2),
    }


async def matching_latency(client: httpx.AsyncClient, calls: int) -> dict[str, Any]:
    part = get_builtin("cam")
    rng = np.random.default_rng(1)
    ms, compute = [], []
    for _ in range(calls):
        a, length = float(rng.uniform(0, part.perimeter_mm)), float(rng.uniform(10, 80))
        theta = float(total_curvature_between(part.curve, a, length))
        t0 = time.perf_counter()
        r = await client.post("/api/shapes/cam/segments", json={"length_mm": length, "total_curvature_rad": theta})
        ms.append((time.perf_counter() - t0) * 1000.0)
        r.raise_for_status()
        compute.append(r.json()["compute_ms"])
    arr, cpu = np.asarray(ms[1:]), np.asarray(compute[1:])  # the first call builds the boundary table
    return {"calls": calls, "perimeter_mm": round(part.perimeter_mm, 1), "first_call_ms": round(ms[0], 2),
            "p50_ms": round(float(np.percentile(arr, 50)), 2), "p99_ms": round(float(np.percentile(arr, 99)), 2),
            "compute_p50_ms": round(float(np.percentile(cpu, 50)), 3),
            "compute_p99_ms": round(float(np.percentile(cpu, 99)), 3)}


def summarize(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for shape in PARTS:
        for method in METHODS:
            sel = [t for t in trials if t["shape"] == shape and t["method"] == method]
            if not sel:
                continue
            errors = [t["error_mm"] for t in sel if t["error_mm"] is not None]
            rows.append({
                "shape": shape, "method": method, "trials": len(sel),
                "success_rate": sum(t["success"] for t in sel) / len(sel),
                "failed_runs": sum(t["state"] != "completed" for t in sel),
                "device_failures": sum("device failure" in t["reason"] for t in sel),
                "median_rolls": float(np.median([t["rolls"] for t in sel])),
                "median_world_s": float(np.median([t["world_s"] or 0 for t in sel])),
                "median_wall_s": float(np.median([t["wall_s"] for t in sel])),
                "median_error_mm": float(np.median(errors)) if errors else None,
            })
    return rows


def markdown(doc: dict[str, Any]) -> str:
    m, cal, match = doc["machine"], doc["calibration"], doc["matching"]
    v = cal["verification"]["summary"]
    lines = [
        "# Localization through the service (issue 6 §7)",
        "",
        f"Machine: {m['platform']}, {m['processor']}, {m['cpu_count']} CPUs, Python {m['python']}, numpy "
        f"{m['numpy']}; load average {m['load_average']} at the start. Written by `bench/service_localization.py` "
        f"on {m['date']}.",
        "",
        f"A `touchtrace serve` process on the simulated cell at time scale {doc['time_scale']:g}; every call over "
        "HTTP. The procedures run in real time through the drivers (the wrist DAQ's pty, the Adept TCP link). "
        "Each trial: a random placement hidden from the procedure (any rotation, up to 10 mm off), a random "
        "approach yaw. **Success: the final contact within 2 mm of arc length of the truth.**",
        "",
        "## Wrist calibration through the service (Figure 6)",
        "",
        f"{int(v['positions'])} verification positions: max error {v['max_abs_error_mm']:.2f} mm, RMS "
        f"{v['rms_error_mm']:.2f} mm (movement from the first position: max {v['max_abs_movement_error_mm']:.2f} mm); "
        f"{cal['wall_s']:.1f} s wall.",
        "",
        "## Localizations",
        "",
        "| part | method | trials | success | failed runs (device failures) | rolls (median) | robot time (median s) | wall (median s) | median error (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["summary"]:
        err = "–" if r["median_error_mm"] is None else f"{r['median_error_mm']:.2f}"
        lines.append(f"| {r['shape']} | {r['method']} | {r['trials']} | **{r['success_rate']:.0%}** | "
                     f"{r['failed_runs']} ({r['device_failures']}) | "
                     f"{r['median_rolls']:g} | {r['median_world_s']:.0f} | {r['median_wall_s']:.1f} | {err} |")
    failed = [t for t in doc["trials"] if t["state"] != "completed"]
    if failed:
        lines += ["", "Runs that did not complete: " + "; ".join(
            f"{t['shape']} {t['method']} #{t['seed']}: {t['state']}, {t['reason']}" for t in failed) + "."]
    lines += [
        "",
        "## The matching alone over HTTP",
        "",
        f"`POST /api/shapes/cam/segments` ({match['perimeter_mm']} mm boundary), {match['calls']} calls with random "
        f"L and θ: the matching itself (`compute_ms` in each answer) p50 {match.get('compute_p50_ms', '–')} ms, "
        f"p99 {match.get('compute_p99_ms', '–')} ms; the whole HTTP round trip p50 {match['p50_ms']} ms, p99 "
        f"{match['p99_ms']} ms (the first call, which builds the boundary table: {match['first_call_ms']} ms). "
        "Target: matching ≤ 10 ms.",
        "",
    ]
    return "\n".join(lines)


async def main(args: argparse.Namespace) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="touchtrace-bench-loc-"))
    port = _free_port()
    doc: dict[str, Any] = {"machine": machine(), "time_scale": args.time_scale, "trials_per_part": args.trials}
    if args.matching_only:  # keep the stored localizations, measure the matching again
        doc = {**json.loads(args.out.with_suffix(".json").read_text()), "matching_machine": doc["machine"]}
    proc = serve(tmp / "bench.sqlite3", port, args.time_scale, tmp / "serve.log")
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            await wait_healthy(client, proc)
            doc["matching"] = await matching_latency(client, args.matching_calls)
            print("matching:", doc["matching"], flush=True)
            if args.matching_only:
                return doc
            doc["calibration"] = await calibrate(client, args.time_scale)
            print("calibration:", doc["calibration"]["verification"]["summary"], flush=True)
            trials = []
            for shape in args.parts:
                for method in args.methods:
                    for i in range(args.trials):
                        trials.append(await localize(client, shape, method, args.seed + i, args.time_scale))
                        t = trials[-1]
                        print(f"{shape} {method} {i}: {t['state']} success={t['success']} error={t['error_mm']} "
                              f"rolls={t['rolls']} wall={t['wall_s']} s", flush=True)
            doc["trials"] = trials
            doc["summary"] = summarize(trials)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return doc


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=10, help="localizations per part and method (default 10)")
    p.add_argument("--time-scale", type=float, default=10.0, help="the simulated cell's speed-up (default 10)")
    p.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--matching-calls", type=int, default=200)
    p.add_argument("--out", type=Path, default=RESULTS / "service_localization")
    p.add_argument("--matching-only", action="store_true", help="re-measure the matching, keep the stored rest")
    args = p.parse_args()
    result = asyncio.run(main(args))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(markdown(result))
    print(f"wrote {args.out.with_suffix('.md')} and .json")
