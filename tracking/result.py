"""What a tracking run hands back, whichever runner ran it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracking.types import (
    ContactPoint,
    Event,
    Finished,
    ModeChange,
    RunState,
    TangentUpdate,
)


@dataclass
class TrackingResult:
    state: RunState
    reason: str
    points: list[ContactPoint]
    tangent_updates: list[TangentUpdate]
    duration_s: float  # robot time from the first sample to the end
    calibrated: bool
    samples: int
    corrections: int = 0  # TRACK -> SEEK/BACKOFF switches (normal-direction corrections)
    mode_changes: int = 0
    wall_s: float = 0.0  # wall-clock time the run took
    compute_s: list[float] = field(default_factory=list, repr=False)  # tracker time per sample
    arm_stops: list[str] = field(default_factory=list)  # why the arm stopped on its own (lease, watchdog...)
    renewals: int = 0  # velocities re-sent only to keep their lease

    def arm_stop_counts(self) -> dict[str, int]:
        """The arm's own stops by reason: a host that let its leases lapse shows here as `lease`."""
        counts: dict[str, int] = {}
        for reason in self.arm_stops:
            counts[reason] = counts.get(reason, 0) + 1
        return counts

    @property
    def points_xy(self) -> np.ndarray:
        return np.array([(p.x_mm, p.y_mm) for p in self.points], dtype=float).reshape(-1, 2)

    @property
    def raw_xy(self) -> np.ndarray:
        return np.array([(p.raw_x_mm, p.raw_y_mm) for p in self.points], dtype=float).reshape(-1, 2)

    def compute_stats_ms(self) -> dict[str, float]:
        """Tracker compute time per sample (ms): mean, p50, p99, max."""
        if not self.compute_s:
            return {"mean": 0.0, "p50": 0.0, "p99": 0.0, "max": 0.0}
        c = np.asarray(self.compute_s) * 1e3
        return {
            "mean": float(c.mean()),
            "p50": float(np.percentile(c, 50)),
            "p99": float(np.percentile(c, 99)),
            "max": float(c.max()),
        }


class ResultCollector:
    """Collects a run's events as they come, and forwards each to the caller's callback."""

    def __init__(self, on_event=None) -> None:  # type: ignore[no-untyped-def]
        self.on_event = on_event
        self.points: list[ContactPoint] = []
        self.tangent_updates: list[TangentUpdate] = []
        self.mode_changes = 0
        self.finished: Finished | None = None

    def add(self, events: list[Event]) -> None:
        for e in events:
            if isinstance(e, ContactPoint):
                self.points.append(e)
            elif isinstance(e, TangentUpdate):
                self.tangent_updates.append(e)
            elif isinstance(e, ModeChange):
                self.mode_changes += 1
            elif isinstance(e, Finished):
                self.finished = e
            if self.on_event is not None:
                self.on_event(e)
