"""The curl scripts of scripts/ against a real server: start a run, watch it, stop it, download its
points, fit it, as a lab PC would."""

from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path

import httpx
import pytest

from app.settings import Settings
from fitting.library import get_builtin
from tests.conftest import require_or_skip
from tests.system.conftest import (
    LiveServerFactory,
    StoredRun,
    WaitForPoints,
    run_lab_script,
)
from tracking.contour_csv import CONTOUR_CSV_HEADER

# localize.sh and calibrate_wrist.sh wait for a procedure of about a minute of robot time at the suite's
# time scale of 2: on a loaded 2-core host that took over 60 s of wall time
_PROCEDURE_TIMEOUT_S = 300.0


async def _script(host: str, name: str, *args: str, cwd: Path, timeout_s: float = 60.0) -> tuple[int, str, str]:
    env = {**os.environ, "TOUCHTRACE_URL": f"http://{host}"}
    return await run_lab_script(name, *args, cwd=cwd, env=env, timeout_s=timeout_s)


@pytest.mark.asyncio
async def test_lab_pc_scripts(tmp_path: Path, settings: Settings, stored_run: StoredRun, live_server: LiveServerFactory,
                              wait_for_points: WaitForPoints) -> None:
    require_or_skip(shutil.which("curl") is not None, "curl")
    _, outline = get_builtin("ellipse").curve.sample(0.5)
    traced = await stored_run(settings.db_path, "ellipse", outline)  # run 1: a finished run to fit
    async with live_server(settings) as host:
        code, out, err = await _script(host, "health.sh", cwd=tmp_path)
        assert code == 0 and json.loads(out)["status"] == "ok", err

        code, out, err = await _script(host, "start_run.sh", "ellipse", "5", "paper", cwd=tmp_path)
        assert code == 0, err
        run_id = out.strip()
        assert run_id == "2"
        code, out, err = await _script(host, "start_run.sh", "ellipse", "5", cwd=tmp_path)
        assert code == 1 and "HTTP 409" in err  # the robot is busy: the script says so and fails

        async with httpx.AsyncClient(base_url=f"http://{host}", timeout=10) as client:
            await wait_for_points(client, int(run_id), 5)  # stop once it has traced a little, however slow the host
        code, out, err = await _script(host, "stop_run.sh", run_id, cwd=tmp_path)
        assert code == 0 and out.strip() == "stopped", err
        code, out, err = await _script(host, "watch_run.sh", run_id, "0.2", cwd=tmp_path)
        assert code == 0 and f"run {run_id} stopped" in out and "reason:" in out, err
        lines = out.splitlines()  # one line per poll (the counters object stays on it), then reason and figures
        assert all(line.split()[1:3] == ["run", run_id] for line in lines[:-2]), out
        assert lines[-2].startswith("reason:") and lines[-1].startswith("figures: {"), out

        code, out, err = await _script(host, "download_points.sh", run_id, "csv", "contour.csv", cwd=tmp_path)
        assert code == 0, err
        rows = list(csv.reader((tmp_path / "contour.csv").read_text().splitlines()))
        assert ",".join(rows[0]) == CONTOUR_CSV_HEADER and len(rows) > 1
        assert f"contour.csv: {len(rows) - 1} points" in err

        code, out, err = await _script(host, "fit_run.sh", str(traced), "rr3l", "4", "fit.json", cwd=tmp_path)
        assert code == 0, err
        fit = json.loads((tmp_path / "fit.json").read_text())  # the fit file of docs/fit-format.md
        assert fit["format"] == "touchtrace-implicit-fit" and fit["method"] == "rr3l" and fit["degree"] == 4
        assert len(fit["coefficients_mm"]) == 15 and "state" not in fit
        assert json.loads(out)["bounded"] is True

        code, out, err = await _script(host, "download_points.sh", "999", "csv", "missing.csv", cwd=tmp_path)
        assert code == 1 and "HTTP 404" in err
        assert sorted(p.name for p in tmp_path.iterdir() if "missing" in p.name) == []  # nothing left behind

        code, out, err = await _script(host, "stop_run.sh", "999", cwd=tmp_path)
        assert code == 1 and "HTTP 404" in err and "no run 999" in err


@pytest.mark.asyncio
async def test_lab_pc_scripts_for_the_jaw(tmp_path: Path, loc_settings: Settings,
                                          live_server: LiveServerFactory) -> None:
    require_or_skip(shutil.which("curl") is not None, "curl")
    settings = loc_settings
    async with live_server(settings) as host:
        code, out, err = await _script(host, "localize.sh", "bean", cwd=tmp_path)
        assert code == 1 and "HTTP 409" in err and "not calibrated" in err

        code, out, err = await _script(host, "calibrate_wrist.sh", cwd=tmp_path, timeout_s=_PROCEDURE_TIMEOUT_S)
        assert code == 0, err
        verification = json.loads(out)
        assert len(verification["positions_mm"]) == 17 and verification["summary"]["max_abs_error_mm"] < 1.0

        code, out, err = await _script(host, "localize.sh", "bean", "ours", "45", cwd=tmp_path,
                                      timeout_s=_PROCEDURE_TIMEOUT_S)
        assert code == 0, err
        pose = json.loads(out)
        assert set(pose) == {"angle_deg", "tx_mm", "ty_mm"} and "completed" in err

        code, out, err = await _script(host, "segments.sh", "cam", "40", "0.8", cwd=tmp_path)
        assert code == 0, err
        segments = json.loads(out)
        assert segments and all(s["end_s_mm"] - s["start_s_mm"] == pytest.approx(40.0) for s in segments)
        code, out, err = await _script(host, "segments.sh", "cam", "0", "0.8", cwd=tmp_path)
        assert code == 1 and "HTTP 422" in err and "> 0" in err
