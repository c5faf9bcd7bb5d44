"""`WrinkleStatistics`: one library entry, the patch statistics θ^P_s(k, t) of paper §4.4."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
from typing import Any

import numpy as np

MASKED_REGION = "masked"
"""`cell_regions` label of template cells that take no statistics (eyes, nose, mouth)."""


class StatisticsError(ValueError):
    """An entry is malformed or two entries cannot be combined; the message says why."""


@dataclasses.dataclass
class WrinkleStatistics:
    """Patch statistics of one example face (or of a recipe of operators).

    `theta[s, c, k, t]` is the mean normal-rotation angle (radians) at distance `t` pixels
    from a center-line, for scale `s`, template cell `c` and direction bin `k`; `lines`
    counts the traced cross-sections that carry weight in each profile. `noise_floor[s, c]` is
    the cell's noise level of Θ_s (radians: the RMS that noise alone gives, read from the lower
    quartile of its pixels' Θ_s), against which the lines were weighed (zeros: none known, e.g.
    a hand-made entry). Distances are in pixels of a map of side `resolution`.
    """

    theta: np.ndarray
    lines: np.ndarray
    extent: np.ndarray
    sigmas_px: np.ndarray
    resolution: int
    template_id: str
    template_sha256: str
    cell_regions: list[str]
    params: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: dict[str, Any] = dataclasses.field(default_factory=dict)
    description: str = ""
    created: str = dataclasses.field(
        default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    )
    provenance: dict[str, Any] = dataclasses.field(default_factory=dict)
    noise_floor: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.theta = np.ascontiguousarray(self.theta, dtype=np.float32)
        self.lines = np.ascontiguousarray(self.lines, dtype=np.int32)
        self.extent = np.ascontiguousarray(self.extent, dtype=np.float32)
        self.sigmas_px = np.ascontiguousarray(self.sigmas_px, dtype=np.float32)
        self.resolution = int(self.resolution)
        self.cell_regions = [str(r) for r in self.cell_regions]
        if self.noise_floor is None:
            self.noise_floor = np.zeros(self.theta.shape[:2], dtype=np.float32)
        self.noise_floor = np.ascontiguousarray(self.noise_floor, dtype=np.float32)
        self.validate()

    @property
    def n_scales(self) -> int:
        return int(self.theta.shape[0])

    @property
    def n_cells(self) -> int:
        return int(self.theta.shape[1])

    @property
    def max_radius(self) -> int:
        """R: profiles are sampled at t = 0..R pixels."""
        return int(self.theta.shape[3] - 1)

    @property
    def masked_cells(self) -> np.ndarray:
        return np.array([r == MASKED_REGION for r in self.cell_regions], dtype=bool)

    def validate(self) -> None:
        """Raise `StatisticsError` naming the first inconsistency."""
        t = self.theta
        if t.ndim != 4 or t.shape[2] != 8 or t.shape[3] < 2:
            raise StatisticsError(f"theta has shape {t.shape}, expected (scales, cells, 8, R+1)")
        m, cells = t.shape[:2]
        if self.lines.shape != (m, cells, 8):
            raise StatisticsError(f"lines has shape {self.lines.shape}, expected {(m, cells, 8)}")
        if self.extent.shape != (m,):
            raise StatisticsError(f"extent has shape {self.extent.shape}, expected ({m},)")
        if self.sigmas_px.shape != (m,):
            raise StatisticsError(f"sigmas_px has shape {self.sigmas_px.shape}, expected ({m},)")
        if len(self.cell_regions) != cells:
            raise StatisticsError(f"{len(self.cell_regions)} cell_regions for {cells} cells")
        if not np.all(np.isfinite(t)):
            raise StatisticsError("theta holds NaN or infinite values")
        if self.noise_floor.shape != (m, cells):
            raise StatisticsError(f"noise_floor has shape {self.noise_floor.shape}, expected {(m, cells)}")
        if not np.all(np.isfinite(self.noise_floor)) or np.any(self.noise_floor < 0):
            raise StatisticsError("noise_floor holds negative, NaN or infinite values")
        if np.any(self.lines < 0):
            raise StatisticsError("lines holds negative counts")
        if self.resolution <= 0:
            raise StatisticsError(f"resolution {self.resolution} is not positive")

    def with_theta(self, theta: np.ndarray, provenance: dict[str, Any], **changes: Any) -> "WrinkleStatistics":
        """A new entry with other profiles (extent recomputed) and the given provenance."""
        theta = np.asarray(theta, dtype=np.float32)
        fields = dict(
            theta=theta,
            extent=profile_extent(theta),
            provenance=provenance,
            created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        )
        fields.update(changes)
        return dataclasses.replace(self, **fields)

    def metadata(self) -> dict[str, Any]:
        """The JSON-able fields (everything but the arrays)."""
        return {
            "resolution": self.resolution,
            "template_id": self.template_id,
            "template_sha256": self.template_sha256,
            "params": self.params,
            "source": self.source,
            "description": self.description,
            "created": self.created,
            "provenance": self.provenance,
            "sigmas_px": [float(s) for s in self.sigmas_px],
            "extent": [float(e) for e in self.extent],
            "n_scales": self.n_scales,
            "n_cells": self.n_cells,
            "max_radius": self.max_radius,
        }

    def summary(self) -> dict[str, Any]:
        """Metadata plus per-region, per-scale peak profile angles and line counts."""
        info = self.metadata()
        regions: dict[str, dict[str, Any]] = {}
        for name in sorted(set(self.cell_regions) - {MASKED_REGION}):
            cells = [i for i, r in enumerate(self.cell_regions) if r == name]
            regions[name] = {
                "cells": len(cells),
                "peak_theta": [float(self.theta[s, cells].max()) for s in range(self.n_scales)],
                "lines": [int(self.lines[s, cells].sum()) for s in range(self.n_scales)],
                "noise_floor": [float(np.median(self.noise_floor[s, cells])) for s in range(self.n_scales)],
            }
        info["regions"] = regions
        return info

    def to_json(self) -> str:
        return json.dumps(self.summary(), indent=2)


def profile_extent(theta: np.ndarray, fraction: float = 0.01) -> np.ndarray:
    """Per scale, the largest t where any cell's profile exceeds `fraction` of that scale's max."""
    theta = np.asarray(theta)
    m = theta.shape[0]
    extent = np.zeros(m, dtype=np.float32)
    for s in range(m):
        peak = float(theta[s].max()) if theta[s].size else 0.0
        if peak <= 0.0:
            continue
        over = np.nonzero((theta[s] > fraction * peak).any(axis=(0, 1)))[0]
        extent[s] = float(over[-1]) if over.size else 0.0
    return extent
