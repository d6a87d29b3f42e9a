"""Calibrations of the jaw's wrist (seed 001 §2.2): the spline of Δv2/Δv1 against the contact's place on
the jaw, measured through the drivers against an immobilised part, or uploaded as a calibration measured
elsewhere. A measurement holds the robot like a run does (one procedure at a time).

In simulation the immobilised part is the fixture of `tracking.wrist_calibration` (a 40 mm disc), placed in the
simulated world for the calibration's time. On the real cell the request says where the jaw touches the
part the lab clamped (`contact_mm`, `yaw_deg`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from app.cell.host import CellHost
from app.cell.lease import CellLease
from app.cell.loop import ServiceChannel, unwrap
from app.errors import Conflict, NotFound, Rejected
from app.procedures.base import (
    SETUP_MARGIN_S,
    LiveProcedure,
    ProcedureManager,
    Record,
    Records,
    Status,
)
from app.procedures.requests import WristCalibrationRequest
from app.store.records import ProcedureRecords
from app.store.storage import Storage
from app.streams import EventChannel
from tracking.jaw_runner import run_jaw_procedure
from tracking.wrist_calibration import calibration_fixture
from tracking.types import RunState
from tracking.wrist_calibration import (
    CalibrationError,
    CalibrationParams,
    CalibrationPoint,
    CalibrationProcedure,
    CalibrationSetup,
    ContactOffJaw,
    WristCalibration,
)

log = logging.getLogger("touchtrace.wrist")

SHUTDOWN_REASON = "the service shut down during the wrist calibration"
DAQ_RATE_HZ = 100.0  # the wrist DAQ's nominal output rate (for the wall-time bound)
CONTACT_ROBOT_S = 5.0  # leave one contact, reach the next, robot time
MOVES_ROBOT_S = 120.0  # to the fixture and away, robot time
OUTPUT_WALL_S = 0.05  # three round trips per output on a loaded host


class WristCalibrationRejected(Rejected):
    """Bad calibration options or an invalid uploaded calibration (HTTP 422); the message says why."""


class WristNotCalibrated(Conflict):
    """No completed wrist calibration to use (HTTP 409): calibrate first."""


class WristCalibrationNotFound(NotFound):
    pass


@dataclass(eq=False, kw_only=True)
class LiveWristCalibration(LiveProcedure):
    procedure: CalibrationProcedure
    progress: float = 0.0
    points: list[dict[str, Any]] = field(default_factory=list)


def status_of(row: dict[str, Any], progress: float | None = None) -> dict[str, Any]:
    """The API's view of a stored record: the verification as Figure 6 reports it."""
    result = row.get("result") or {}
    calibration = result.get("calibration")
    verification = None
    if calibration and calibration.get("verification"):
        v = calibration["verification"]
        verification = {
            "positions_mm": v["actual_mm"], "estimated_mm": v["estimated_mm"],
            "errors_mm": [round(e - a, 4) for a, e in zip(v["actual_mm"], v["estimated_mm"], strict=True)],
            "sigma_mm": v.get("sigma_mm", []), "summary": v["summary"],
        }
    done = row["state"] != "running"
    return {
        "id": row["id"], "state": row["state"], "reason": row["reason"], "source": row["header"]["source"],
        "simulated": row["header"].get("simulated", False), "params": row["params"],
        "progress": 1.0 if done and row["state"] == "completed" else (progress or result.get("progress", 0.0)),
        "points": result.get("points", []), "created_at": row["created_at"], "ended_at": row["ended_at"],
        "verification": verification, "calibration": calibration, "actor": row.get("actor", "anonymous"),
    }


class WristCalibrationManager(ProcedureManager[LiveWristCalibration, None]):
    holder = "wrist calibration"
    not_found = WristCalibrationNotFound
    shutdown_reason = SHUTDOWN_REASON
    uses_jaw = True
    log = log

    def __init__(self, *, storage: Storage, cell: CellHost, lease: CellLease, events: EventChannel) -> None:
        super().__init__(cell=cell, lease=lease, events=events)
        self.storage = storage
        self.records = ProcedureRecords(storage, "wrist_calibrations")

    # -- the stored calibration a procedure uses ------------------------------------------------------
    async def calibration(self, cal_id: int | None = None) -> tuple[WristCalibration, int]:
        """The named completed calibration, or the newest; WristNotCalibrated if there is none."""
        row = await (self.records.get(cal_id) if cal_id is not None else self.records.latest_completed())
        if row is None or row["state"] != "completed":
            if cal_id is not None:
                raise WristNotCalibrated(f"wrist calibration {cal_id} does not exist or did not complete")
            raise WristNotCalibrated("the wrist is not calibrated: calibrate it first (POST /api/calibrations/wrist)")
        try:
            return WristCalibration.from_json(row["result"]["calibration"]), row["id"]
        except (CalibrationError, KeyError, TypeError) as exc:
            raise WristNotCalibrated(f"wrist calibration {row['id']} cannot be used: {exc}") from None

    # -- requests -------------------------------------------------------------------------------------
    async def post(self, request: WristCalibrationRequest) -> tuple[bool, Status]:
        """Store the uploaded calibration (True) or start measuring one (False)."""
        if request.calibration is not None:
            return True, await self.upload(request.calibration)
        return False, await self.measure(request)

    async def upload(self, calibration: dict[str, Any]) -> Status:
        """Store a calibration measured elsewhere (the JSON `WristCalibration.to_json` writes)."""
        try:
            cal = WristCalibration.from_json(calibration)
        except (CalibrationError, TypeError, ValueError, KeyError) as exc:
            raise WristCalibrationRejected(f"invalid wrist calibration: {exc}") from None
        cal_id = await self.records.create(
            {"source": "uploaded", "simulated": self.cell.simulated}, {}, state="completed",
            result={"calibration": cal.to_json(), "progress": 1.0},
        )
        self.events.publish("wrist_calibration", {"id": cal_id, "state": "completed", "progress": 1.0})
        return await self.status(cal_id)

    def parse(self, request: WristCalibrationRequest) -> tuple[CalibrationSetup, CalibrationParams]:
        """The fixture contact and the procedure's parameters; WristCalibrationRejected before anything moves."""
        contact, yaw = request.contact_mm, request.yaw_deg
        if contact is None and yaw is None and self.cell.sim is not None:
            _, setup = calibration_fixture()
        elif contact is None or yaw is None:
            raise WristCalibrationRejected(
                "contact_mm [x, y] and yaw_deg are required on the real cell: where the jaw touches the clamped part"
            )
        elif self.cell.sim is not None:
            raise WristCalibrationRejected("the simulated cell calibrates against its own fixture: omit contact_mm")
        else:
            setup = CalibrationSetup(contact, yaw)
        try:
            params = CalibrationParams(**request.procedure_options())
            params.validate()
        except ContactOffJaw as exc:
            raise WristCalibrationRejected(str(exc)) from None
        except (TypeError, ValueError) as exc:
            raise WristCalibrationRejected(f"bad calibration options: {exc}") from None
        return setup, params

    async def measure(self, request: WristCalibrationRequest) -> Status:
        """Start the procedure (CellBusy if the robot is taken, CellUnavailable without a wrist)."""
        setup, params = self.parse(request)

        async def create() -> LiveWristCalibration:
            stored = {"contact_mm": list(setup.contact_mm), "yaw_deg": setup.yaw_deg,
                      "positions_mm": list(params.positions_mm), "outputs_per_point": params.outputs_per_point,
                      "verify_positions_mm": list(params.verify_positions_mm), "verify_outputs": params.verify_outputs}
            cal_id = await self.records.create({"source": "measured", "simulated": self.cell.simulated}, stored)
            return LiveWristCalibration(id=cal_id, procedure=CalibrationProcedure(setup, params))

        live = await self._launch(create)
        return await self.status(live.id)

    def wall_bound_s(self, live: LiveWristCalibration) -> float:
        """Three times the outputs' robot time and the moves between contacts, on this cell's clock, and
        the round trips (three per output) in wall time, and the setup."""
        p = live.procedure.params
        outputs = len(p.positions_mm) * p.outputs_per_point + len(p.verify_positions_mm) * p.verify_outputs
        contacts = len(p.positions_mm) + len(p.verify_positions_mm)
        robot_s = 3 * (outputs / DAQ_RATE_HZ + contacts * CONTACT_ROBOT_S) + MOVES_ROBOT_S
        return robot_s / self.cell.time_scale + outputs * OUTPUT_WALL_S + SETUP_MARGIN_S

    # -- on the cell ------------------------------------------------------------------------------------
    async def _place(self, live: LiveWristCalibration) -> None:
        if self.cell.sim is not None:
            fixture, _ = calibration_fixture()
            self.cell.sim.set_part(fixture)

    async def _drive(self, live: LiveWristCalibration, channel: ServiceChannel) -> None:
        """On the cell loop: the procedure through the drivers; its events go into `channel`."""
        wrist, robot = (unwrap(d) for d in self.devices())
        await run_jaw_procedure(live.procedure, wrist, robot,
                                on_event=lambda ev: channel.put(self._on_event, live, ev),
                                progress=lambda f: channel.put(self._on_progress, live, f), stop=live.stop,
                                time_scale=self.cell.time_scale, io_timeout_s=self.cell.settings.device_timeout_s)

    async def _halt(self, live: LiveWristCalibration) -> None:
        await super()._halt(live)
        if self.cell.sim is not None:
            self.cell.sim.set_part(None)  # the fixture leaves the simulated world

    def _completed(self, live: LiveWristCalibration, result: None) -> None:
        live.state, live.reason = live.procedure.state.value, live.procedure.reason

    def _on_event(self, live: LiveWristCalibration, event: Any) -> None:
        if isinstance(event, CalibrationPoint):
            point = {"phase": event.phase, "index": event.index, "of": event.of, "actual_mm": event.actual_mm,
                     "ratio": round(event.ratio, 6),
                     "estimated_mm": None if event.estimated_mm is None else round(event.estimated_mm, 4)}
            live.points.append(point)
            self.events.publish("wrist_calibration", {"id": live.id, "state": "running", "progress": live.progress,
                                                      "point": point})

    def _on_progress(self, live: LiveWristCalibration, fraction: float) -> None:
        live.progress = round(fraction, 4)

    # -- the end ----------------------------------------------------------------------------------------
    def _result(self, live: LiveWristCalibration) -> WristCalibration | None:
        proc = live.procedure
        return proc.result if live.state == RunState.COMPLETED.value and proc.state is RunState.COMPLETED else None

    async def _store_end(self, live: LiveWristCalibration) -> None:
        calibration = self._result(live)
        result: dict[str, Any] = {"points": live.points, "progress": 1.0 if calibration else live.progress}
        if calibration is not None:
            result["calibration"] = calibration.to_json()
        await self.records.finish(live.id, state=live.state, reason=live.reason, result=result)

    def _announce(self, live: LiveWristCalibration) -> None:
        if self.active is live:
            body: dict[str, Any] = {"id": live.id, "state": "running", "progress": 0.0}
        else:
            body = {"id": live.id, "state": live.state, "reason": live.reason,
                    "progress": 1.0 if self._result(live) else live.progress}
        self.events.publish("wrist_calibration", body)

    # -- records and views ------------------------------------------------------------------------------
    async def _record(self, proc_id: int) -> Record | None:
        return await self.records.get(proc_id)

    async def _records(self, limit: int, offset: int) -> Records:
        return await self.records.list(limit)

    async def _live_status(self, live: LiveWristCalibration, *, listed: bool = False) -> Status:
        row = await self.records.get(live.id)
        assert row is not None
        if row["state"] == "running":  # once its end is stored the record is the whole truth (its result)
            row["result"] = {"points": list(live.points), "progress": live.progress}
        return status_of(row)

    def _listed(self, record: Record) -> Status:
        return status_of(record)
