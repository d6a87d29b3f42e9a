"""Wrist calibrations (seed 001 §2.2): measure the spline against a clamped part, or store one; Figure 6."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Depends, HTTPException, Response, status

from app.api.deps import services, stop_and_report
from app.cellhost import CellUnavailable
from app.lease import CellBusy
from app.schemas_jaw import WristCalibrationRequest, WristCalibrationStatus
from app.wrist_calibrations import WristCalibrationNotFound, WristCalibrationRejected

router = APIRouter(tags=["wrist calibrations"])

STOP_WAIT_S = 3.0


@router.post(
    "/calibrations/wrist", response_model=WristCalibrationStatus, status_code=status.HTTP_202_ACCEPTED,
    summary="Calibrate the wrist (202), or store a calibration measured elsewhere (201)",
    responses={
        201: {"description": "an uploaded calibration, stored"},
        409: {"description": "another procedure holds the robot"},
        422: {"description": "bad options (e.g. a contact outside ±50 mm) or calibration; `detail` says why"},
        503: {"description": "the wrist DAQ or the robot is not connected"},
    },
)
async def post_wrist_calibration(
    response: Response,
    body: WristCalibrationRequest = Body(default_factory=WristCalibrationRequest, examples=[{}]),
    svc=Depends(services),
) -> dict[str, Any]:
    try:
        if body.calibration is not None:
            if body.model_dump(exclude_none=True).keys() - {"calibration"}:
                raise WristCalibrationRejected("an uploaded calibration takes no measuring options")
            response.status_code = status.HTTP_201_CREATED
            return await svc.wrist_calibrations.upload(body.calibration)
        return await svc.wrist_calibrations.measure(body.model_dump(exclude_none=True))
    except WristCalibrationRejected as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from None
    except CellBusy as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except CellUnavailable as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None


@router.get("/calibrations/wrist", response_model=list[WristCalibrationStatus],
            summary="Wrist calibrations, newest first")
async def list_wrist_calibrations(svc=Depends(services)) -> list[dict[str, Any]]:
    return await svc.wrist_calibrations.list()


@router.get("/calibrations/wrist/{cal_id}", response_model=WristCalibrationStatus,
            summary="One wrist calibration, with its Figure 6 verification")
async def get_wrist_calibration(cal_id: int, svc=Depends(services)) -> dict[str, Any]:
    try:
        return await svc.wrist_calibrations.status(cal_id)
    except WristCalibrationNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, exc.args[0]) from None


@router.post("/calibrations/wrist/{cal_id}/stop", response_model=WristCalibrationStatus,
             summary="Stop a running wrist calibration (the robot halts)",
             responses={409: {"description": "it is not running"}})
async def stop_wrist_calibration(cal_id: int, svc=Depends(services)) -> dict[str, Any]:
    return await stop_and_report(svc.wrist_calibrations.stop(cal_id), svc.wrist_calibrations.task,
                                 lambda: svc.wrist_calibrations.status(cal_id), WristCalibrationNotFound,
                                 f"wrist calibration {cal_id}", STOP_WAIT_S)
