"""Benchmark: many short runs at --time-scale 10 against `touchtrace sim` as its own process, with the
truth of every sensor frame, to catch what one bench run in twenty does (issue 11, the first contact).

    PYTHONPATH=. python bench/first_contact.py                # 60 quiet runs and 40 beside two CPU hogs
    PYTHONPATH=. python bench/first_contact.py --runs 20 --hog-runs 0
    PYTHONPATH=. python bench/first_contact.py --before b3eae38^ OLD.json   # older code's results beside

The simulator runs as its own process (as `touchtrace sim --shape circle --time-scale 10`, through this
file's `--sim-with-truth`, which also writes every frame's seq, time, arm position and true force); the
host side is the real drivers (joystick on the pty, the Adept 1.1 client) and `run_tracking`, in this
process: 60 mm of the circle at 10 mm/s from a clear start, one run after another. Each run's points are
scored against the true part; each frame's pairing error is the distance from the position it was paired
with to where the arm was when the sensor took it. A run with a point over 0.1 mm keeps the tracker's
inputs (`--keep DIR`: the format of tests/sessions/x10_*.json), to replay offline.
Writes bench/results/first_contact.{md,json} with the machine and its load.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import signal
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np

RESULTS = ROOT / "bench" / "results"
PART = "circle"
LENGTH_MM = 60.0
SPEED_MM_S = 10.0
TIME_SCALE = 10.0


def sim_with_truth(log_path: str, argv: list[str]) -> int:
    """`touchtrace sim ARGV`, writing one line per joystick frame: seq t x y true_fx true_fy."""
    from app.cli import main as cli
    from drivers.sim import world

    sample = world.World.sample_joystick
    with open(log_path, "w", buffering=1 << 20) as log:  # the sim returns on SIGTERM: every line is written

        def logged(self: world.World) -> Any:
            fx, fy = self.true_force()
            frame = sample(self)
            log.write(f"{frame.seq} {frame.t_s:.6f} {self.robot.x_mm:.5f} {self.robot.y_mm:.5f} {fx:.3f} {fy:.3f}\n")
            return frame

        world.World.sample_joystick = logged  # type: ignore[method-assign]
        return cli(["sim", *argv])


def start_sim(log: Path) -> tuple[subprocess.Popen[str], str, str, int]:
    """The simulator process with its truth log; its serial URL and Adept address."""
    from bench.real_cell import _adept_port_pair

    sim = subprocess.Popen(
        [sys.executable, __file__, "--sim-with-truth", str(log), "--shape", PART,
         "--adept-port", str(_adept_port_pair()), "--time-scale", str(TIME_SCALE)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert sim.stdout is not None
    serial = sim.stdout.readline().split(": ", 1)[1].strip()
    host, port = sim.stdout.readline().split(": ", 1)[1].strip().rsplit(":", 1)
    return sim, serial, host, int(port)


async def batch(runs: int, hogs: int, keep: Path | None, label: str) -> dict[str, Any]:
    from app.cell.positioning import centroid, move_and_wait, outward_point
    from app.cell.recording import ControlTiming, RecordingRobot
    from bench.cell_probe import ideal_calibration
    from bench.real_cell import cpu_hogs
    from drivers.joystick import JoystickClient
    from drivers.registry import RobotConnection, robot_backend
    from fitting.library import get_builtin
    from tracking.params import TrackingParams
    from tracking.runner import run_tracking
    from tracking.tracker import Tracker

    part = get_builtin(PART)
    fed: list[list[list[float]]] = []
    feed = Tracker.feed

    def recording_feed(self: Tracker, sample: Any) -> Any:  # the tracker's inputs, for --keep
        fed[-1].append([sample.t_s, sample.fx_g, sample.fy_g, sample.x_mm, sample.y_mm])
        return feed(self, sample)

    Tracker.feed = recording_feed  # type: ignore[method-assign]
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp, cpu_hogs(hogs):
        log = Path(tmp) / "truth.log"
        sim, serial, host, port = start_sim(log)
        joystick = JoystickClient(serial)
        robot = robot_backend("adept-cobra-600").make(RobotConnection(host, port))
        done: list[tuple[Any, list[tuple[int, float, float, float, float]], TrackingParams]] = []
        try:
            await joystick.open()
            await robot.connect()
            for _ in range(runs):
                loc = await robot.where()
                start = outward_point(part, (loc.x_mm, loc.y_mm), robot.spec.workspace)
                await move_and_wait(robot, start, speed_mm_s=100.0, time_scale=TIME_SCALE)
                paired: list[tuple[int, float, float, float, float]] = []
                recorder = RecordingRobot(robot, joystick, lambda r, w, _t, p=paired: p.append(
                    (r.seq, r.fx_g, r.fy_g, w.x_mm, w.y_mm)), ControlTiming())
                params = TrackingParams(speed_mm_s=SPEED_MM_S, aim_mm=centroid(part), start_mm=start,
                                        max_length_mm=LENGTH_MM).validate()
                fed.append([])
                result = await run_tracking(joystick, recorder, params, time_scale=TIME_SCALE,
                                            calibration=ideal_calibration(), tip_radius_mm=2.5)
                done.append((result, paired, params))
        finally:
            Tracker.feed = feed  # type: ignore[method-assign]
            await robot.stop()
            await robot.close()
            await joystick.close()
            sim.send_signal(signal.SIGTERM)
            sim.wait(15)
        truth: dict[int, list[tuple[float, float]]] = defaultdict(list)  # seq -> arm positions (seq wraps)
        for line in log.read_text().splitlines():
            seq, _t, x, y, _fx, _fy = line.split()
            truth[int(seq)].append((float(x), float(y)))
    for k, (result, paired, params) in enumerate(done):
        rows.append(_score(k, result, paired, truth, part, fed[k], params, keep, label))
    return _summary(label, hogs, rows)


def _score(k: int, result: Any, paired: list[tuple[int, float, float, float, float]],
           truth: dict[int, list[tuple[float, float]]], part: Any, fed: list[list[float]], params: Any,
           keep: Path | None, label: str) -> dict[str, Any]:
    xy = np.array([[p.x_mm, p.y_mm] for p in result.points]).reshape(-1, 2)
    err = np.abs(part.curve.project(xy).signed_distance_mm) if len(xy) else np.zeros(0)
    pairing = [min(math.hypot(x - tx, y - ty) for tx, ty in truth[seq]) for seq, _fx, _fy, x, y in paired
               if seq in truth]
    row = {"run": k, "state": result.state.value, "points": len(xy),
           "max_error_mm": float(err.max()) if len(err) else None,
           "worst_point": int(err.argmax()) if len(err) else None,
           "first10_max_error_mm": float(err[:10].max()) if len(err) else None,
           "pairing_p99_mm": float(np.percentile(pairing, 99)) if pairing else None}
    if keep is not None and len(err) and err.max() > 0.1:
        keep.mkdir(parents=True, exist_ok=True)
        session = {"source": f"bench/first_contact.py, {label}, run {k}: worst point {err.max():.3f} mm, "
                             f"point {int(err.argmax())}", "part": PART, "tip_radius_mm": 2.5,
                   "calibration": "ideal (bench.cell_probe.ideal_calibration)",
                   "params": dataclasses.asdict(params), "samples": fed}
        (keep / f"{label.replace(' ', '_')}_run{k}.json").write_text(json.dumps(session))
    return row


def _summary(label: str, hogs: int, rows: list[dict[str, Any]]) -> dict[str, Any]:
    errs = [r["max_error_mm"] for r in rows if r["max_error_mm"] is not None]
    firsts = [r["first10_max_error_mm"] for r in rows if r["first10_max_error_mm"] is not None]
    pair = [r["pairing_p99_mm"] for r in rows if r["pairing_p99_mm"] is not None]
    out = {"batch": label, "cpu_hogs": hogs, "runs": len(rows),
           "completed": sum(r["state"] == "completed" for r in rows),
           "runs_over_0.1_mm": sum(e > 0.1 for e in errs),
           "worst_error_mm": round(max(errs), 4) if errs else None,
           "median_run_max_error_mm": round(float(np.median(errs)), 4) if errs else None,
           "worst_first_10_points_mm": round(max(firsts), 4) if firsts else None,
           "worst_pairing_p99_mm": round(max(pair), 4) if pair else None, "rows": rows}
    print(json.dumps({k: v for k, v in out.items() if k != "rows"}), flush=True)
    return out


def write(results: dict[str, Any]) -> None:
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "first_contact.json").write_text(json.dumps(results, indent=1) + "\n")
    m = results["machine"]
    cols = ["batch", "cpu_hogs", "runs", "completed", "runs_over_0.1_mm", "worst_error_mm",
            "median_run_max_error_mm", "worst_first_10_points_mm", "worst_pairing_p99_mm"]
    lines = ["# First contacts at --time-scale 10 (the real drivers against `touchtrace sim`)", "",
             (f"Machine: {m['processor']}, {m['cpu_count']} CPUs, {m['platform']}, Python {m['python']}; "
              f"load average at start {m['load_average']}, {m['date']}. cpu_hogs: busy-loop processes beside."), "",
             (f"Circle r = 45 mm, {LENGTH_MM:g} mm of contour at {SPEED_MM_S:g} mm/s from a clear start, one "
              "run after another; errors from the true part, pairing from every frame's truth."), "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(b[c]) for c in cols) + " |" for b in results["batches"]]
    before = results.get("before")
    if before:
        lines += ["", f"Before ({before['code']}, {before['machine']['date']}):", "",
                  "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(str(b[c]) for c in cols) + " |" for b in before["batches"]]
    (RESULTS / "first_contact.md").write_text("\n".join(lines) + "\n")


async def main(runs: int, hog_runs: int, keep: Path | None, before: tuple[str, Path] | None) -> None:
    sys.path.append(str(Path(__file__).resolve().parent))  # last: bench/*.py must not shadow the packages
    from machine_info import machine

    results: dict[str, Any] = {"machine": machine(), "batches": []}
    if before is not None:  # this benchmark's results from older code, shown beside
        old = json.loads(before[1].read_text())
        results["before"] = {"code": before[0], "machine": old["machine"], "batches": old["batches"]}
    if runs:
        results["batches"].append(await batch(runs, 0, keep, "quiet"))
    if hog_runs:
        results["batches"].append(await batch(hog_runs, 2, keep, "two CPU hogs"))
    write(results)
    print(f"wrote {RESULTS / 'first_contact.md'}")


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--sim-with-truth":
        sys.exit(sim_with_truth(sys.argv[2], sys.argv[3:]))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=60, help="quiet runs")
    parser.add_argument("--hog-runs", type=int, default=40, help="runs beside two CPU-bound processes")
    parser.add_argument("--keep", type=Path, default=None, help="keep the inputs of runs over 0.1 mm here")
    parser.add_argument("--before", nargs=2, metavar=("CODE", "JSON"), default=None,
                        help="show this file's results of older code (named CODE) beside")
    args = parser.parse_args()
    before = None if args.before is None else (args.before[0], Path(args.before[1]))
    asyncio.run(main(args.runs, args.hog_runs, args.keep, before))
