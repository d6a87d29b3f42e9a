"""Request and response models of the jaw's endpoints: wrist calibrations, localizations, segment matching.
Units are in the names (mm, rad, deg, s)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

ProcedureStateName = Literal["running", "completed", "stopped", "failed", "interrupted"]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


# -- segment matching --------------------------------------------------------------------------------
class SegmentsRequest(_Request):
    length_mm: float = Field(description="the rolled arc length L; > 0 and shorter than the perimeter")
    total_curvature_rad: float = Field(description="θ: the tangent angle's change along the part's point order")
    tolerance_rad: float = Field(1e-4, gt=0, le=0.1, description="how far off θ a touching root may be")


class SegmentOut(BaseModel):
    start_mm: tuple[float, float]
    end_mm: tuple[float, float]
    start_s_mm: float
    end_s_mm: float  # may exceed the perimeter when the segment runs past s = 0
    residual_rad: float
    extent_mm: float = 0.0  # > 0: every start up to start_s_mm + extent_mm matches too (straight stretches)


class SegmentsOut(BaseModel):
    shape: str
    perimeter_mm: float
    length_mm: float
    total_curvature_rad: float
    segments: list[SegmentOut]
    compute_ms: float


# -- wrist calibrations --------------------------------------------------------------------------------
class WristCalibrationRequest(_Request):
    """Empty: measure with the seed's defaults. `calibration`: store one measured elsewhere."""

    calibration: dict[str, Any] | None = Field(None, description="a WristCalibration JSON to store as is")
    contact_mm: tuple[float, float] | None = Field(None, description="real cell: where the jaw touches the clamped part")
    yaw_deg: float | None = Field(None, description="real cell: the jaw's fixed yaw for the calibration")
    positions_mm: list[float] | None = Field(None, description="calibration contacts on the jaw (±50 mm)")
    outputs_per_point: int | None = None
    verify_positions_mm: list[float] | None = None
    verify_outputs: int | None = None
    chunk_outputs: int | None = None


class WristVerification(BaseModel):
    positions_mm: list[float]
    estimated_mm: list[float]
    errors_mm: list[float]
    sigma_mm: list[float]
    summary: dict[str, float]


class WristCalibrationStatus(BaseModel):
    id: int
    state: ProcedureStateName
    reason: str
    source: Literal["measured", "uploaded"]
    simulated: bool
    params: dict[str, Any]
    progress: float
    points: list[dict[str, Any]]
    created_at: str
    ended_at: str | None
    verification: WristVerification | None
    calibration: dict[str, Any] | None


# -- localizations ------------------------------------------------------------------------------------
class Placement(_Request):
    rotation_deg: float = 0.0
    shift_mm: tuple[float, float] = (0.0, 0.0)


class LocalizationRequest(_Request):
    shape: str | None = Field(None, description="a shape's name (built-in or custom)")
    run_id: int | None = Field(None, description="or: the completed tracking run whose contour is the known part")
    method: Literal["ours", "seed"] = "ours"
    approach_yaw_deg: float = Field(0.0, description="the jaw's yaw at the start, facing the part's nominal centre")
    uncertainty_mm: float = Field(10.0, description="how far the part may lie off its nominal place")
    start_contact_mm: float = Field(-30.0, description="where on the jaw the first contact is brought (±50 mm)")
    calibration_id: int | None = Field(None, description="a completed wrist calibration; default: the newest")
    placement: Placement | None = Field(None, description="simulation: the part's true pose (hidden from the procedure)")
    placement_seed: int | None = Field(None, description="simulation: seed of a random placement")


class LocalizationStatus(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: int
    state: ProcedureStateName
    reason: str
    shape: str
    part_source: Literal["builtin", "custom", "run"]
    run_id: int | None
    method: str
    simulated: bool
    calibration_id: int | None
    params: dict[str, Any]
    progress: float
    created_at: str
    ended_at: str | None
    counters: dict[str, Any]
    rolls: list[dict[str, Any]]
    estimate: dict[str, Any] | None
    pose: dict[str, float] | None
    final_contact: dict[str, Any] | None
    truth: dict[str, Any] | None
    figures: dict[str, Any]
    part: dict[str, Any] | None = None
