"""Localizations: roll the jaw on a known part to find where it lies (seed 001); list, status, stop, stream."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Depends, HTTPException, Query, WebSocket, status

from app.api.deps import services, stop_and_report
from app.cellhost import CellUnavailable
from app.lease import CellBusy
from app.localizations import KnownPartNotFound, LocalizationNotFound, LocalizationRejected
from app.schemas_jaw import LocalizationRequest, LocalizationStatus
from app.streams import serve_subscriber
from app.wrist_calibrations import WristNotCalibrated

router = APIRouter(tags=["localizations"])

STOP_WAIT_S = 3.0


@router.post(
    "/localizations", response_model=LocalizationStatus, status_code=status.HTTP_201_CREATED,
    response_model_exclude_none=False, summary="Localize a known part by rolling the jaw on it",
    responses={
        404: {"description": "no such shape or run, or the run has no usable contour"},
        409: {"description": "the robot is busy, or the wrist is not calibrated"},
        422: {"description": "bad parameters (e.g. a jaw contact outside ±50 mm); `detail` says why"},
        503: {"description": "the wrist DAQ or the robot is not connected"},
    },
)
async def start_localization(
    body: LocalizationRequest = Body(..., examples=[{"shape": "bean", "method": "ours", "approach_yaw_deg": 0}]),
    svc=Depends(services),
) -> dict[str, Any]:
    try:
        return await svc.localizations.start(body.model_dump(exclude_none=True))
    except KnownPartNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc.args[0])) from None
    except LocalizationRejected as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    except (CellBusy, WristNotCalibrated) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc.args[0])) from None
    except CellUnavailable as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None


@router.get("/localizations", response_model=list[LocalizationStatus], summary="Localizations, newest first")
async def list_localizations(limit: int = Query(100, ge=1, le=1000), svc=Depends(services)) -> list[dict[str, Any]]:
    return await svc.localizations.list(limit)


@router.get("/localizations/{loc_id}", response_model=LocalizationStatus,
            summary="One localization: rolls, candidates, the chosen pose, and the part's outline")
async def get_localization(loc_id: int, svc=Depends(services)) -> dict[str, Any]:
    try:
        return await svc.localizations.status(loc_id)
    except LocalizationNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, exc.args[0]) from None


@router.post("/localizations/{loc_id}/stop", response_model=LocalizationStatus,
             summary="Stop a running localization (the robot halts, the rolls so far are kept)",
             responses={409: {"description": "it is not running"}})
async def stop_localization(loc_id: int, svc=Depends(services)) -> dict[str, Any]:
    live = svc.localizations.active
    return await stop_and_report(svc.localizations.stop(loc_id), live.task if live else None,
                                 lambda: svc.localizations.status(loc_id), LocalizationNotFound,
                                 f"localization {loc_id}", STOP_WAIT_S)


@router.websocket("/localizations/{loc_id}/stream")
async def stream_localization(ws: WebSocket, loc_id: int) -> None:
    """A snapshot (status and every event so far), then one message per event, last an `end` message."""
    svc = ws.app.state.services
    try:
        channel = await svc.localizations.channel(loc_id)
    except LocalizationNotFound as exc:
        await ws.close(code=4404, reason=exc.args[0][:120])
        return
    await ws.accept()
    await serve_subscriber(ws, channel.subscribe(), svc.settings.stream_send_timeout_s)
