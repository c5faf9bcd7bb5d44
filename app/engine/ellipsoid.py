"""The ellipsoid parametrization of paper §4.1 (Fig. 4 b): an axis-aligned ellipsoid fitted to
the aligned head, and the longitude/latitude UV of every vertex over it.

Overlapping triangles in UV (folds of the projection under the nose, ears) are resolved by the
rasterizer, which keeps the outermost surface (largest ellipsoid radius, see `raster`).
"""

from __future__ import annotations

import math

import numpy as np

from app.engine.align import CANONICAL_LANDMARKS
from app.engine.landmarks import LANDMARK_NAMES

LAMBDA_MAX = 0.62 * math.pi
"""Longitude at u = 0 / 1 (≈ 112°): the face, the cheeks and the ears fit, the back does not."""
PHI_MAX = 0.42 * math.pi
"""Latitude at v = 0 / 1 (≈ 76°): from the upper neck to the top of the forehead."""
FIT_RADIUS = 6.0
"""Vertices above the chin and within this distance (canonical units, about 6 face sizes) of
the landmarks' centroid fit the ellipsoid: the head, not the shoulders of a bust."""


def fit_ellipsoid(points: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned least-squares ellipsoid `Σ a_i x_i² + b_i x_i = 1` → (centre, semi-axes).

    `weights` (e.g. vertex areas) make the fit a surface integral rather than a vertex count,
    so densely meshed parts (face, ears) do not outweigh the rest of the head.
    """
    w2 = np.ones(len(points)) if weights is None else np.asarray(weights, dtype=np.float64)
    shift = (np.asarray(points, dtype=np.float64) * w2[:, None]).sum(axis=0) / w2.sum()
    p = np.asarray(points, dtype=np.float64) - shift  # the "= 1" form needs the origin inside
    w = np.sqrt(w2)
    design = np.hstack([p ** 2, p]) * w[:, None]
    coef, *_ = np.linalg.lstsq(design, w, rcond=None)
    a, b = coef[:3], coef[3:]
    if np.any(a <= 0):
        raise ValueError("the points do not fit an ellipsoid (a non-positive quadratic term)")
    centre = -b / (2 * a)
    g = 1.0 + (a * centre ** 2).sum()
    return centre + shift, np.sqrt(g / a)


def head_vertices(aligned: np.ndarray) -> np.ndarray:
    """Bool `(V,)`: aligned vertices of the head — above the canonical chin and within
    `FIT_RADIUS` of the landmarks' centroid — not the neck and shoulders of a bust."""
    above = aligned[:, 1] > CANONICAL_LANDMARKS[LANDMARK_NAMES.index("chin"), 1]
    return above & (np.linalg.norm(aligned, axis=1) < FIT_RADIUS)


def ellipsoid_coordinates(points: np.ndarray, centre: np.ndarray, axes: np.ndarray):
    """Longitude λ, latitude φ and radius |q| of points, `q = (p − c) / axes`."""
    q = (np.asarray(points, dtype=np.float64) - centre) / axes
    radius = np.linalg.norm(q, axis=1)
    lam = np.arctan2(q[:, 0], q[:, 2])
    phi = np.arcsin(np.clip(q[:, 1] / np.maximum(radius, 1e-300), -1.0, 1.0))
    return lam, phi, radius


def ellipsoid_uv(lam: np.ndarray, phi: np.ndarray, lambda_max: float = LAMBDA_MAX,
                 phi_max: float = PHI_MAX) -> np.ndarray:
    """`u = 0.5 + λ / (2 λmax)`, `v = 0.5 + φ / (2 φmax)`, `(V, 2)`."""
    return np.stack([0.5 + lam / (2 * lambda_max), 0.5 + phi / (2 * phi_max)], axis=1)


def seam_faces(lam: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Bool `(F,)`: triangles crossing the λ = ±π seam (their longitudes span more than π)."""
    tl = lam[faces]
    return (tl.max(axis=1) - tl.min(axis=1)) > math.pi
