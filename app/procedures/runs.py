"""The run manager: one tracking run per robot at a time, run as a task through the real drivers.

`tracking.runner.run_tracking` owns the control loop. It runs on the cell loop (app.cell.loop: the
drivers' own thread and event loop), so nothing the service loop does (HTTP, WebSockets, the database
batcher) can delay an iteration. Its events (plain, sync callbacks) and every sample it takes (through
a thin recording wrapper around the Adept client, app.cell.recording) cross to the service loop through a
`ServiceChannel`, in order, and there feed the live stream and the database batcher. When the run
ends, whatever the reason, the channel is drained, its points flushed, its final figures computed
(errors against the true part in simulation) and its state stored; the robot is stopped in every case.

A run of an unknown part (no `shape`: the real cell's usual case) is planned without one: it starts at
`start_mm`, at a saved position (`start_position`) or where the stick is, and approaches along
`approach_deg`. In simulation such a run traces the part already placed in the simulated world, planned
just as blind; that part is only its truth, for the figures.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.cell.host import CellHost, CellUnavailable
from app.cell.lease import CellLease
from app.cell.loop import ServiceChannel, unwrap
from app.cell.positioning import NoClearPoint, back_away, outward_point
from app.cell.recording import ControlTiming, RecordingRobot
from app.errors import Conflict, NotFound
from app.procedures.base import (
    SETUP_MARGIN_S,
    STORE_ERRORS,
    LiveProcedure,
    Record,
    Records,
    Status,
    StreamedProcedureManager,
)
from app.procedures.requests import RunRequest, tracking_fields
from app.procedures.run_plan import RunRejected, plan_run
from app.store.batcher import BatchWriter
from app.store.positions import PositionStore
from app.store.shapes import ShapeRegistry
from app.store.storage import Storage
from app.streams import EventChannel, RunChannel
from drivers.errors import DeviceError
from drivers.interfaces import ForceReading, Location
from fitting.parts import Part
from tracking.adjustment import BendCalibration, CalibrationError
from tracking.metrics import contour_errors
from tracking.params import TrackingParams
from tracking.result import TrackingResult
from tracking.runner import run_tracking
from tracking.types import ContactPoint, Event, Finished, ModeChange, TangentUpdate

log = logging.getLogger("touchtrace.runs")

SHUTDOWN_REASON = "the service shut down during the run"
RUN_MAX_ROBOT_S = 1800.0  # robot time a run without max_time_s may take before it is ended failed
APPROACH_ROBOT_S = 120.0  # backing away from the part and the approach, robot time, at most


class RunNotFound(NotFound):
    pass


class Uncalibrated(Conflict):
    """A real cell without a bend calibration: a run would silently miss 0.1 mm (HTTP 409)."""


UNCALIBRATED = (
    "no completed bend calibration: on a real cell a run is not started uncalibrated, since its contour would "
    "come out a few tenths of a millimetre small. Calibrate first: POST /api/calibrations (scripts/calibrate.sh, "
    "or the dashboard's Calibration tab) with the calibration pin in place; or send \"use_calibration\": false "
    "to run uncalibrated on purpose"
)


# -- one live run -----------------------------------------------------------------------------------
@dataclass(eq=False, kw_only=True)
class LiveRun(LiveProcedure):
    part: Part | None  # the shape the run was given (None: an unknown part)
    truth: Part | None  # what the figures are scored against: the simulated world's part, else None
    params: TrackingParams
    calibration_id: int | None
    calibration: BendCalibration | None
    channel: RunChannel
    record: Record  # the DB row as stored at creation, then at the end
    result: TrackingResult | None = None
    t0_loop: float = 0.0
    points: int = 0
    samples: int = 0
    tangents: int = 0
    modes: int = 0
    mode: str | None = None
    last_tangent: TangentUpdate | None = None
    timing: ControlTiming = field(default_factory=ControlTiming)
    last_sample_mono: float = 0.0  # time.monotonic() when the newest sample's frame arrived
    t_first_host: float | None = None  # the first sample's loop time: the core's t = 0


class RunManager(StreamedProcedureManager[LiveRun, TrackingResult, RunChannel]):
    holder = "run"
    not_found = RunNotFound
    shutdown_reason = SHUTDOWN_REASON
    ends_with = (NoClearPoint,)
    stop_wait_s = 5.0
    log = log

    def __init__(
        self, *, storage: Storage, batcher: BatchWriter, cell: CellHost, lease: CellLease, shapes: ShapeRegistry,
        events: EventChannel, queue_size: int,
    ) -> None:
        super().__init__(cell=cell, lease=lease, events=events)
        self.storage = storage
        self.batcher = batcher
        self.shapes = shapes
        self.positions = PositionStore(storage)
        self.queue_size = queue_size
        batcher.listen_full(self._backlog_full)

    # -- start ------------------------------------------------------------------------------------
    async def start(self, request: RunRequest) -> Status:
        """Check the request, take the cell (CellBusy if taken), store the run and start it. Returns its status."""
        given = tracking_fields(request)
        if request.start_position is not None:
            position = await self.positions.get(request.start_position)  # PositionNotFound: 404
            given["start_mm"] = (position["x_mm"], position["y_mm"])
        part, truth, params = plan_run(request, given, self.shapes, self.cell)
        live = await self._launch(lambda: self._create(request, part, truth, params))
        return live.channel.status

    async def _create(
        self, request: RunRequest, part: Part | None, truth: Part | None, params: TrackingParams,
    ) -> LiveRun:
        """With the robot held: the calibration, the start point, the stored run and its live state."""
        calibration, cal_id = await self._calibration(request.use_calibration, request.calibration_id)
        if params.start_mm is None and part is not None:  # an unknown part: start where the stick is
            params = dataclasses.replace(params, start_mm=await self._start_point(part))
        stored = part if part is not None else truth  # in simulation the truth is kept for fits
        run_id = await self.storage.create_run(
            shape=part.name if part is not None else None, part=stored.to_json() if stored is not None else None,
            params=params.to_json(), simulated=self.cell.simulated, calibration_id=cal_id,
        )
        record = await self.storage.get_run(run_id)
        assert record is not None
        channel = RunChannel(run_id, {}, self.queue_size)
        live = LiveRun(id=run_id, part=part, truth=truth, params=params, calibration_id=cal_id,
                       calibration=calibration, channel=channel, record=record)
        channel.status = self._status_of_live(live)
        channel.status_fn = lambda: self._status_of_live(live)
        self._keep(run_id, channel)
        return live

    async def _start_point(self, part: Part) -> tuple[float, float]:
        """Where the approach starts: the nearest clear point outward from where the robot is."""
        _, robot = self.devices()
        try:
            loc = await robot.where()
        except DeviceError as exc:
            raise CellUnavailable(f"the robot did not say where it is: {exc}") from None
        try:
            return outward_point(part, (loc.x_mm, loc.y_mm), robot.spec.workspace)
        except NoClearPoint as exc:
            raise RunRejected(str(exc)) from None

    async def _calibration(self, use: bool, cal_id: int | None) -> tuple[BendCalibration | None, int | None]:
        if cal_id is not None:
            row = await self.storage.get_calibration(cal_id)
            if row is None or row["state"] != "completed":
                raise RunRejected(f"calibration {cal_id} does not exist or did not complete")
        elif use:
            row = await self.storage.latest_calibration()
            if row is None:
                if not self.cell.simulated:  # the simulated cell is calibrated at its first start
                    raise Uncalibrated(UNCALIBRATED)
                return None, None
        else:
            return None, None
        try:
            return BendCalibration.from_json(row["table"]), row["id"]
        except CalibrationError as exc:
            raise RunRejected(f"calibration {row['id']} cannot be used: {exc}") from None

    def _backlog_full(self, run_id: int, reason: str) -> None:
        """The database has kept none of the newest rows (the backlog is full): the run stops now."""
        live = self._live(run_id)
        if live is not None and not live.forced:
            live.forced = reason
            live.stop.set()

    def wall_bound_s(self, live: LiveRun) -> float:
        """The run's own time limit (or the longest a run may take), its approach, and the setup."""
        robot_s = (live.params.max_time_s or RUN_MAX_ROBOT_S) + APPROACH_ROBOT_S
        return robot_s / self.cell.time_scale + SETUP_MARGIN_S

    # -- on the cell --------------------------------------------------------------------------------
    async def _place(self, live: LiveRun) -> None:
        if self.cell.sim is not None and live.part is not None:  # a shapeless run traces what is there
            self.cell.sim.set_part(live.part)

    async def _drive(self, live: LiveRun, channel: ServiceChannel) -> TrackingResult:
        """On the cell loop: back out from the part, then the control loop. Events go into `channel`."""
        joystick, robot = (unwrap(d) for d in self.devices())
        cell_loop = asyncio.get_running_loop()

        def on_sample(r: ForceReading, loc: Location, taken: float) -> None:
            live.timing.tick(taken, r.seq)
            arrived_mono = time.monotonic() - (cell_loop.time() - r.t_host_s)  # the frame's arrival
            channel.put(self._on_sample, live, r, loc, arrived_mono)

        recorder = RecordingRobot(robot, joystick, on_sample, live.timing)
        # Off a contact first, along the force the stick feels (a run ends touching the part: the next one
        # must not start by pushing along it), then, for a known part, out to the clearance from its centroid.
        await back_away(
            robot, live.part, speed_mm_s=live.params.transit_speed_mm_s, time_scale=self.cell.time_scale,
            stop=live.stop, sensor=joystick,
        )
        live.t0_loop = cell_loop.time()
        return await run_tracking(
            joystick, recorder, live.params,
            calibration=live.calibration, on_event=lambda ev: channel.put(self._on_event, live, ev), stop=live.stop,
            **self.cell.core_options(),
        )

    def _completed(self, live: LiveRun, result: TrackingResult) -> None:
        live.result = result
        live.state, live.reason = result.state.value, result.reason

    def _on_sample(self, live: LiveRun, r: ForceReading, loc: Location, arrived_mono: float) -> None:
        """On the service loop, one control-loop sample: a row for the DB (t_s as the core sees it)."""
        live.last_sample_mono = arrived_mono
        if live.t_first_host is None:
            live.t_first_host = r.t_host_s
        t_s = (r.t_host_s - live.t_first_host) * self.cell.time_scale
        self.batcher.add("samples", live.id, (t_s, r.seq, r.fx_g, r.fy_g, loc.x_mm, loc.y_mm))
        live.samples += 1

    def _on_event(self, live: LiveRun, ev: Event) -> None:
        """The runner's event, on the service loop: plain and quick. Stream first, then queue for the DB."""
        if isinstance(ev, ContactPoint):
            mode = ev.mode.value
            seq = self.batcher.add(
                "points", live.id, (ev.t_s, ev.x_mm, ev.y_mm, ev.raw_x_mm, ev.raw_y_mm, ev.fx_g, ev.fy_g, mode)
            )
            live.points += 1
            live.channel.add_point({
                "seq": seq, "t_s": ev.t_s, "x_mm": ev.x_mm, "y_mm": ev.y_mm, "raw_x_mm": ev.raw_x_mm,
                "raw_y_mm": ev.raw_y_mm, "fx_g": ev.fx_g, "fy_g": ev.fy_g, "mode": mode,
                "t_sample_mono_s": live.last_sample_mono, "t_published_mono_s": time.monotonic(),
            })
        elif isinstance(ev, TangentUpdate):
            self.batcher.add(
                "tangents", live.id, (ev.t_s, ev.s_mm, ev.theta_rad, ev.curvature_per_mm, ev.speed_mm_s)
            )
            live.tangents += 1
            live.last_tangent = ev
            live.channel.add_tangent({
                "t_s": ev.t_s, "s_mm": ev.s_mm, "theta_rad": ev.theta_rad,
                "curvature_per_mm": ev.curvature_per_mm, "speed_mm_s": ev.speed_mm_s,
            })
        elif isinstance(ev, ModeChange):
            self.batcher.add("modes", live.id, (ev.t_s, ev.mode.value, ev.previous.value))
            live.modes += 1
            live.mode = ev.mode.value
            live.channel.add_mode({"t_s": ev.t_s, "mode": ev.mode.value, "previous": ev.previous.value})
        elif isinstance(ev, Finished):
            live.mode = "done"

    # -- the end ------------------------------------------------------------------------------------
    async def _store_end(self, live: LiveRun) -> None:
        try:
            await self.batcher.flush()
        except STORE_ERRORS:
            raise  # the disk refuses writes: the whole end is retried (points first, then the state)
        except Exception as exc:  # keep going: the run's state must still be stored
            log.error("run %d: final flush failed: %s", live.id, exc)
        figures = await self._figures(live, live.result)
        await self.storage.finish_run(live.id, state=live.state, reason=live.reason, figures=figures)
        record = await self.storage.get_run(live.id)
        if record is not None:
            live.record = record

    def _announce(self, live: LiveRun) -> None:
        if self.active is live:
            self.events.publish("run", {"run": live.channel.status})
            return
        status = self._status_of_live(live, final=True)
        if live.unstored:  # ended, not yet stored: the stream says so and stays open until it is stored
            live.channel.set_status(status)
        else:
            live.channel.end(status)
            self.batcher.forget(live.id)
        self.events.publish("run", {"run": status})

    async def _figures(self, live: LiveRun, result: TrackingResult | None) -> dict[str, Any]:
        figures: dict[str, Any] = {
            "points": live.points,
            "samples": live.samples,
            "tangent_updates": live.tangents,
            "mode_changes": live.modes,
            "duration_s": round(result.duration_s, 3) if result else None,  # robot time
            "wall_s": round(time.monotonic() - live.t0_wall, 3),
            "calibrated": live.calibration is not None,
            **live.timing.figures(),
        }
        if result is not None:
            figures["corrections"] = result.corrections
            figures["tracker_compute_ms_p99"] = round(result.compute_stats_ms()["p99"], 4)
            figures["arm_stops"] = result.arm_stop_counts()  # e.g. {"lease": 3}: the host was late 3 times
            figures["lease_renewals"] = result.renewals
        if live.truth is None and live.part is None:
            figures["errors"] = None  # an unknown part on a real cell: no truth to score against
        elif live.truth is not None and result is not None and len(result.points) >= 2:
            try:
                errors = await asyncio.to_thread(
                    contour_errors, result.points_xy, live.truth.curve, raw_xy=result.raw_xy,
                    t_s=[p.t_s for p in result.points],
                )
            except ValueError as exc:
                figures["errors_unavailable"] = str(exc)
            else:
                figures["errors"] = _plain(errors)
        return figures

    # -- records and views ----------------------------------------------------------------------------
    @property
    def active_run_id(self) -> int | None:
        return self.active_id

    def status_now(self) -> Status | None:
        """The active run's status, without touching the database."""
        return self._status_of_live(self.active) if self.active else None

    async def _record(self, proc_id: int) -> Record | None:
        return await self.storage.get_run(proc_id)

    async def _records(self, limit: int, offset: int) -> Records:
        return await self.storage.list_runs(limit=limit, offset=offset)

    async def _live_status(self, live: LiveRun, *, listed: bool = False) -> Status:
        return self._status_of_live(live)

    def _listed(self, record: Record) -> Status:
        return _status(record, _stored_counters(record))

    async def _record_status(self, record: dict[str, Any]) -> dict[str, Any]:
        counters = _stored_counters(record)
        counters["points_stored"] = await self.storage.count_rows("points", record["id"])
        counters["samples_stored"] = await self.storage.count_rows("samples", record["id"])
        counters["points"] = max(counters["points"], counters["points_stored"])
        counters["samples"] = max(counters["samples"], counters["samples_stored"])
        return _status(record, counters)

    def _status_of_live(self, live: LiveRun, final: bool = False) -> dict[str, Any]:
        t = live.last_tangent
        counters = {
            "points": live.points,
            "points_stored": live.points if final and not live.unstored else self.batcher.stored(live.id, "points"),
            "samples": live.samples,
            "samples_stored": live.samples if final and not live.unstored else self.batcher.stored(live.id, "samples"),
            "tangent_updates": live.tangents,
            "mode_changes": live.modes,
            "elapsed_s": round(time.monotonic() - live.t0_wall, 3),
            "mode": live.mode,
            "s_mm": t.s_mm if t else None,
            "speed_mm_s": t.speed_mm_s if t else None,
            "curvature_per_mm": t.curvature_per_mm if t else None,
        }
        status = _status(live.record, counters)
        return status if self.active is live else self._truthful(live, status)

    async def _replay(self, proc_id: int, status: Status) -> RunChannel:
        ch = RunChannel(proc_id, status, self.queue_size)
        history = await self.storage.history_json(proc_id)
        ch.points, ch.tangents, ch.modes = history["points"], history["tangents"], history["modes"]
        ch.end(status)
        return ch


# -- helpers ----------------------------------------------------------------------------------------
def _status(record: dict[str, Any], counters: dict[str, Any]) -> dict[str, Any]:
    return {
        "id": record["id"], "shape": record["shape"], "state": record["state"], "reason": record["reason"],
        "params": record["params"], "simulated": record["simulated"],
        "calibrated": record["calibration_id"] is not None, "calibration_id": record["calibration_id"],
        "created_at": record["created_at"], "ended_at": record["ended_at"], "counters": counters,
        "figures": record["figures"], "actor": record.get("actor", "anonymous"),
    }


def _stored_counters(record: dict[str, Any]) -> dict[str, Any]:
    f = record.get("figures") or {}
    return {
        "points": int(f.get("points", 0)), "points_stored": int(f.get("points", 0)),
        "samples": int(f.get("samples", 0)), "samples_stored": int(f.get("samples", 0)),
        "tangent_updates": int(f.get("tangent_updates", 0)), "mode_changes": int(f.get("mode_changes", 0)),
        "elapsed_s": float(f.get("wall_s", 0.0)), "mode": None, "s_mm": None, "speed_mm_s": None,
        "curvature_per_mm": None,
    }


def _plain(obj: Any) -> Any:
    """numpy scalars and arrays to JSON-able Python values (non-finite floats become None)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
