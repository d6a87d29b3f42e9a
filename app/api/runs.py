"""Runs: start (one per robot at a time), list, status, stop, points as JSON or contour.csv, live stream."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, Body, Depends, HTTPException, Query, Response, WebSocket, status

from app.api.deps import services, stop_and_report
from app.cellhost import CellUnavailable
from app.lease import CellBusy
from app.runs import RunNotFound, RunRejected
from app.schemas import EstimatorOptions, RunRequest, RunStatus
from app.streams import serve_subscriber
from tracking.params import DEFAULT_ESTIMATOR, ESTIMATORS

router = APIRouter(tags=["runs"])

STOP_WAIT_S = 5.0
RUN_EXAMPLE = {"shape": "circle", "speed_mm_s": 5, "estimator": "paper", "k": 14}


@router.post(
    "/runs", response_model=RunStatus, status_code=status.HTTP_201_CREATED, summary="Start a tracking run",
    responses={
        409: {"description": "another run or a calibration holds the robot"},
        422: {"description": "bad parameters; `detail` names the problem"},
        503: {"description": "a device is not connected"},
    },
)
async def start_run(
    body: RunRequest = Body(..., examples=[RUN_EXAMPLE]), svc=Depends(services)
) -> dict[str, Any]:
    """Any other field of `tracking.params.TrackingParams` (e.g. `force_target_g`) may be given too."""
    try:
        return await svc.runs.start(body.model_dump(exclude_unset=True))
    except RunRejected as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    except CellBusy as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except CellUnavailable as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None


@router.get("/estimators", response_model=EstimatorOptions, summary="The tangent estimators a run may use")
async def estimators() -> EstimatorOptions:
    return EstimatorOptions(estimators=list(ESTIMATORS), default=DEFAULT_ESTIMATOR)


@router.get("/runs", response_model=list[RunStatus], summary="Runs, newest first")
async def list_runs(
    limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0), svc=Depends(services)
) -> list[dict[str, Any]]:
    return await svc.runs.list(limit=limit, offset=offset)


@router.get("/runs/{run_id}", response_model=RunStatus, summary="A run's state, counters and figures")
async def get_run(run_id: int, svc=Depends(services)) -> dict[str, Any]:
    try:
        return await svc.runs.status(run_id)
    except RunNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, exc.args[0]) from None


@router.post(
    "/runs/{run_id}/stop", response_model=RunStatus, summary="Stop a running run (the robot halts, data is kept)",
    responses={409: {"description": "the run is not running"}},
)
async def stop_run(run_id: int, svc=Depends(services)) -> dict[str, Any]:
    live = svc.runs.active
    return await stop_and_report(svc.runs.stop(run_id), live.task if live else None, lambda: svc.runs.status(run_id),
                                 RunNotFound, f"run {run_id}", STOP_WAIT_S)


@router.get(
    "/runs/{run_id}/points", summary="A run's contact points as JSON or as contour.csv",
    responses={200: {"content": {"application/json": {}, "text/csv": {}}}},
)
async def get_points(
    run_id: int, format: Literal["json", "csv"] = Query("json"), svc=Depends(services)
) -> Response:
    """Every stored point. For a run still going, the points committed so far (at most one flush
    interval behind the live stream)."""
    try:
        await svc.runs.status(run_id)
    except RunNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, exc.args[0]) from None
    text = await svc.storage.points_export(run_id, format)
    if format == "csv":
        return Response(
            text, media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="run-{run_id}-contour.csv"'},
        )
    return Response(text, media_type="application/json")


@router.websocket("/runs/{run_id}/stream")
async def stream_run(ws: WebSocket, run_id: int) -> None:
    """First a snapshot of everything so far, then one message per event, last an `end` message."""
    svc = ws.app.state.services
    try:
        channel = await svc.runs.channel(run_id)
    except RunNotFound as exc:
        await ws.close(code=4404, reason=exc.args[0][:120])
        return
    await ws.accept()
    await serve_subscriber(ws, channel.subscribe(), svc.settings.stream_send_timeout_s)
