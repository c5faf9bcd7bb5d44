"""Alignment: a face's 3D landmarks taken onto a canonical face by the least-squares similarity
(Umeyama 1991), before the ellipsoid parametrization (paper §4.1).

The canonical frame: the face looking along +z, +y up, +x the subject's left, unit RMS size.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from app.engine.landmarks import LANDMARK_NAMES, LandmarkError, validate_landmarks

MAX_ALIGN_RESIDUAL = 0.35
"""Landmarks whose aligned RMS residual exceeds this (canonical units) do not describe a face."""

_CANONICAL_MM = {
    "eye_outer_L": (45.0, 45.0, -20.0),
    "eye_inner_L": (16.0, 45.0, -5.0),
    "eye_inner_R": (-16.0, 45.0, -5.0),
    "eye_outer_R": (-45.0, 45.0, -20.0),
    "nose_tip": (0.0, 8.0, 25.0),
    "mouth_L": (22.0, -20.0, 5.0),
    "mouth_R": (-22.0, -20.0, 5.0),
    "chin": (0.0, -62.0, 0.0),
}


def _normalized(points: np.ndarray) -> np.ndarray:
    centred = points - points.mean(axis=0)
    return centred / math.sqrt((centred ** 2).sum(axis=1).mean())


CANONICAL_LANDMARKS = _normalized(np.array([_CANONICAL_MM[n] for n in LANDMARK_NAMES]))
"""`(8, 3)` canonical landmarks in `LANDMARK_NAMES` order: typical adult proportions in mm,
centred and scaled to unit RMS distance from the centroid; +x the subject's left, +y up, the
face looking along +z."""


@dataclasses.dataclass(frozen=True)
class Similarity:
    """`x ↦ scale · R x + t`."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def __call__(self, points: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation


def umeyama(src: np.ndarray, dst: np.ndarray) -> Similarity:
    """Least-squares similarity taking points `src (K, 3)` onto `dst (K, 3)` (Umeyama 1991)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, sv, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[-1] = -1.0
    rotation = u @ np.diag(d) @ vt
    var_s = (xs ** 2).sum() / len(src)
    scale = float((sv * d).sum() / var_s)
    return Similarity(scale, rotation, mu_d - scale * rotation @ mu_s)


def landmark_array(landmarks: Mapping[str, Any]) -> np.ndarray:
    """Validated landmarks as `(8, D)` in `LANDMARK_NAMES` order."""
    marks = validate_landmarks(landmarks)
    return np.stack([marks[n] for n in LANDMARK_NAMES])


def align_mesh(vertices: np.ndarray, landmarks_xyz: Mapping[str, Any] | np.ndarray,
               source: str = "landmarks") -> tuple[np.ndarray, Similarity]:
    """Vertices in the canonical frame (SPEC §2.2) and the similarity used.

    Refuses (`LandmarkError`) landmarks that do not fit the canonical face even after the best
    similarity, typically L/R swapped or points on the wrong features.
    """
    pts = landmark_array(landmarks_xyz) if isinstance(landmarks_xyz, Mapping) else np.asarray(landmarks_xyz, float)
    if pts.shape != (len(LANDMARK_NAMES), 3):
        raise LandmarkError(f"{source}: a mesh needs 3D landmarks [x, y, z]")
    sim = umeyama(pts, CANONICAL_LANDMARKS)
    residual = float(np.sqrt(((sim(pts) - CANONICAL_LANDMARKS) ** 2).sum(axis=1).mean()))
    if residual > MAX_ALIGN_RESIDUAL:
        raise LandmarkError(f"{source}: landmarks do not fit a face (RMS residual {residual:.2f} after "
                            "alignment; are L and R swapped or points misplaced?)")
    return sim(vertices), sim
