"""The one loop (tracking.drive) on the virtual cell gives, bit for bit, what the four virtual-time loops
it replaced gave: a tracking run, the bend calibration, the wrist calibration and a localization trial
on a late, stalling host. The expected digests were computed by the code before the change; the
tracking run's were taken again after the tracker's centred contact normals and force-led backoff
(the hard-parts change), which alone moved it, and again when the samples in the last 0.4 mm of the
run's path stopped giving points (its last 3: same motion, same times).

Bit for bit but for the tracking run's coordinates: those go through the local fits' linear algebra,
whose last bits depend on the BLAS kernel the CPU picks (an AVX2 machine's points differ by 1-2e-10 mm
from an AVX-512 one's; OPENBLAS_CORETYPE=Sandybridge or Prescott on one machine does the same, with the
same times, forces and modes). So the run's times and forces are pinned exactly, and its coordinates by
their sums and index-weighted sums to 1e-6 mm: far below any change of behaviour, far above that noise.

These pin behaviour, not accuracy: a deliberate change to a core or to the simulator's physics changes
them. Then check that the change is the one meant, and regenerate the table with
`PYTHONPATH=$PWD python tests/unit/tracking/test_drive_golden.py`.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np
import pytest

from drivers.sim.config import CellConfig
from drivers.sim.virtual import HostTiming
from fitting.library import get_builtin
from tracking.calibration import CalibrationParams
from tracking.localize import LocalizeParams, load_known_part, trial_setups
from tracking.params import TrackingParams
from tracking.wrist_calibration import CalibrationParams as WristParams
from virtual.jaw import run_virtual_calibration
from virtual.tracking import run_calibration_virtual, run_virtual
from virtual.trials import run_trial

EXPECTED: dict[str, Any] = {
    "track": ["completed", "length limit of 80 mm reached", 23.650000000000002, 539, "400fdd28135ccc30"],
    "bend": ["completed", "22 points from 23 to 150 g", 20.92, "5a170c8cd731aaa3"],
    "wrist": "1e367bfe83de6ed0",
    "trial": ["completed", 2, 78.75, "197c84f522b73435"],
}
# the tracking run's x, y, raw x, raw y: their sums, then their sums weighted by i / (n - 1) (see above)
TRACK_MOMENTS_MM = [207272.295982106, -21298.342440986, 207272.295982106, -21298.342440986,
                    107267.180581947, -10416.978125897, 107267.180581947, -10416.978125897]
MOMENTS_TOLERANCE_MM = 1e-6


def digest(values: Any) -> str:
    return hashlib.sha256(repr(values).encode()).hexdigest()[:16]


def moments_mm(xy: np.ndarray) -> list[float]:
    w = np.linspace(0.0, 1.0, len(xy))[:, None]
    return [float(v) for v in np.concatenate([xy.sum(axis=0), (w * xy).sum(axis=0)])]


def outputs() -> dict[str, Any]:
    out: dict[str, Any] = {}
    r = run_virtual(get_builtin("bean"), TrackingParams(speed_mm_s=20.0, max_length_mm=80.0), config=CellConfig(seed=4))
    out["track"] = [r.state.value, r.reason, r.duration_s, len(r.points),
                    digest([(p.t_s, p.fx_g, p.fy_g) for p in r.points])]
    out["track_moments_mm"] = moments_mm(np.array([(p.x_mm, p.y_mm, p.raw_x_mm, p.raw_y_mm) for p in r.points]))
    c = run_calibration_virtual(CalibrationParams(directions_deg=(180.0,)), config=CellConfig(seed=2))
    out["bend"] = [c.state, c.reason, c.figures["duration_s"], digest(c.records)]
    w = run_virtual_calibration(params=WristParams(positions_mm=(-50.0, -20.0, 0.0, 20.0, 50.0), outputs_per_point=30,
                                                   verify_positions_mm=(-30.0, 30.0), verify_outputs=20))
    out["wrist"] = digest(w.to_json())
    known = load_known_part("cam")
    seed, setup = trial_setups(known.part, 1, 3)[0]
    rec = run_trial(known, w, setup, params=LocalizeParams(method="seed"), seed=seed,
                    host=HostTiming(lag_s=0.02, stall_every_s=0.7, stall_s=0.3))
    d = rec.to_json()
    d.pop("wall_s")
    out["trial"] = [d["state"], d["rolls"], d["time_s"], digest(d)]
    return out


def test_virtual_procedures_are_bit_identical_to_the_loops_they_replaced() -> None:
    got = outputs()
    for name, expected in EXPECTED.items():
        assert got[name] == expected, name
    assert got["track_moments_mm"] == pytest.approx(TRACK_MOMENTS_MM, rel=0.0, abs=MOMENTS_TOLERANCE_MM)


if __name__ == "__main__":
    print(json.dumps(outputs(), indent=4))
