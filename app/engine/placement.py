"""Placing the template on a face (paper §4.1): the template's vertices moved onto one face by a
thin-plate spline that takes the anchors onto the face's landmarks, then by the user dragging
vertices.

A placement is plain data (JSON), saved with projects, statistics and stroke sets.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from app.engine.landmarks import LANDMARK_NAMES, LandmarkError, validate_landmarks
from app.engine.template import DEFAULT_TEMPLATE_ID, Template, default_template, non_convex_cells
from stats_library.atomic import atomic_write_text

PLACEMENT_FORMAT = "wrinkle-placement"
PLACEMENT_VERSION = 1


class PlacementError(ValueError):
    """A placement (file or dict) does not fit its template or holds bad numbers."""


@dataclasses.dataclass(eq=False)
class Placement:
    """The template's vertices on one face, `(rows+1, cols+1, 2)` float64 UV.

    `fit_info` says how the placement was made (e.g. the thin-plate spline's regularization);
    it is informative only and not saved.
    """

    template: Template
    vertices: np.ndarray
    fit_info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        v = np.array(self.vertices, dtype=np.float64)
        t = self.template
        if v.shape != (t.rows + 1, t.cols + 1, 2):
            raise PlacementError(
                f"placement of template {t.id} needs {(t.rows + 1, t.cols + 1, 2)} vertices, "
                f"got shape {v.shape}"
            )
        if not np.all(np.isfinite(v)):
            raise PlacementError(f"placement of template {t.id} holds non-finite vertices")
        v.setflags(write=False)
        self.vertices = v

    @property
    def template_id(self) -> str:
        return self.template.id

    @property
    def template_sha256(self) -> str:
        return self.template.sha256

    def with_vertex(self, i: int, j: int, uv: tuple[float, float] | np.ndarray) -> Placement:
        """A new placement with vertex `(i, j)` moved to `uv` (the user dragged it)."""
        t = self.template
        if not (0 <= i <= t.rows and 0 <= j <= t.cols):
            raise IndexError(f"vertex ({i}, {j}) outside the {t.rows + 1} × {t.cols + 1} grid")
        v = np.array(self.vertices, copy=True)
        v[i, j] = np.asarray(uv, dtype=np.float64)
        return Placement(t, v, {**self.fit_info, "edited": True})

    def cell_centres(self) -> np.ndarray:
        """Mean of each cell's four corners, `(rows, cols, 2)`."""
        v = self.vertices
        return 0.25 * (v[:-1, :-1] + v[:-1, 1:] + v[1:, :-1] + v[1:, 1:])

    def non_convex_cells(self) -> np.ndarray:
        """Ids of cells that are folded or not strictly convex (the user may need to fix them)."""
        return non_convex_cells(self.vertices)


def identity_placement(template: Template) -> Placement:
    """The template placed as it is (its canonical frame)."""
    return Placement(template, np.array(template.vertices), {"method": "identity"})


def nearest_vertex(placement: Placement, uv: tuple[float, float] | np.ndarray,
                   radius: float) -> tuple[int, int] | None:
    """The grid vertex `(i, j)` nearest to `uv` if it lies within `radius` (UV units), else None
    (what a click on the template grid grabs)."""
    d2 = ((placement.vertices - np.asarray(uv, dtype=np.float64)) ** 2).sum(-1)
    i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
    return (int(i), int(j)) if d2[i, j] <= radius * radius else None


def _cell_areas(vertices: np.ndarray) -> np.ndarray:
    """Signed (positive for a proper cell) shoelace area of each cell, `(R, C)`."""
    tl, tr = vertices[:-1, :-1], vertices[:-1, 1:]
    bl, br = vertices[1:, :-1], vertices[1:, 1:]
    ring = [tl, tr, br, bl]
    s = np.zeros(tl.shape[:-1])
    for k in range(4):
        p, q = ring[k], ring[(k + 1) % 4]
        s += p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]
    return -0.5 * s


def _tps_kernel(r2: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        k = r2 * np.log(r2)
    return np.where(r2 > 0.0, k, 0.0)


def _tps_fit(src: np.ndarray, dst: np.ndarray, lam: float):
    """Thin-plate spline `src → dst` (2D) with regularization `lam` (in normalized units)."""
    n = src.shape[0]
    d2 = ((src[:, None, :] - src[None, :, :]) ** 2).sum(-1)
    k = _tps_kernel(d2) + lam * np.eye(n)
    p = np.hstack([np.ones((n, 1)), src])
    a = np.zeros((n + 3, n + 3))
    a[:n, :n], a[:n, n:], a[n:, :n] = k, p, p.T
    rhs = np.zeros((n + 3, 2))
    rhs[:n] = dst
    sol = np.linalg.solve(a, rhs)
    return sol[:n], sol[n:]


def _affine_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    p = np.hstack([np.ones((src.shape[0], 1)), src])
    return np.linalg.lstsq(p, dst, rcond=None)[0]


@dataclasses.dataclass(frozen=True, eq=False)
class AnchorWarp:
    """A 2D warp fitted to anchor → landmark pairs: TPS (`weights` set) or affine.

    Works in normalized coordinates `(x - centre) / scale` of the anchors for conditioning.
    `affine` is `(3, 2)`: row 0 the offset, rows 1–2 the linear part.
    """

    centre: np.ndarray
    scale: float
    anchors_n: np.ndarray
    affine: np.ndarray
    weights: np.ndarray | None
    method: str
    regularization: float | None

    def __call__(self, uv: np.ndarray) -> np.ndarray:
        """Warp points `(..., 2)`."""
        pts = np.asarray(uv, dtype=np.float64)
        flat = (pts.reshape(-1, 2) - self.centre) / self.scale
        out = self.affine[0] + flat @ self.affine[1:]
        if self.weights is not None:
            d2 = ((flat[:, None, :] - self.anchors_n[None, :, :]) ** 2).sum(-1)
            out = out + _tps_kernel(d2) @ self.weights
        return out.reshape(pts.shape)


_TPS_LAMBDAS = (0.0, 1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0, 3.0, 10.0, 100.0)
_MAX_AREA_CHANGE = 4.0


def fit_anchor_warp(template: Template, landmarks_uv: Mapping[str, Any]) -> AnchorWarp:
    """The warp of `place_template`: exact TPS when sane, else regularized, else affine.

    A thin-plate spline (with its affine part) interpolates the 8 anchor → landmark pairs
    exactly. Eight points can ask for a wild warp far from them (forehead, neck), so the fit
    is accepted only if every template cell stays convex and no cell's area changes by more
    than 4× relative to the least-squares affine map. Otherwise the spline is regularized
    step by step (anchors then land near, not exactly on, the landmarks) and at the end it
    falls back to that affine map. Mirrored landmarks (L/R swapped) raise `LandmarkError`.
    """
    lms = validate_landmarks(landmarks_uv, source="landmarks", dim=2)
    dst = np.stack([lms[n] for n in LANDMARK_NAMES])
    src = template.anchor_array()
    centre = src.mean(axis=0)
    scale = float(np.sqrt(((src - centre) ** 2).sum(-1).mean()))
    src_n = (src - centre) / scale
    aff = _affine_fit(src_n, dst)
    if np.linalg.det(aff[1:]) <= 0.0:
        raise LandmarkError(
            "landmarks: they are mirrored relative to the template (are L and R swapped? "
            "L/R are the subject's left/right; the subject's left has the larger u)"
        )
    affine = AnchorWarp(centre, scale, src_n, aff, None, "affine", None)
    aff_area = _cell_areas(affine(template.vertices))
    for lam in _TPS_LAMBDAS:
        w, a = _tps_fit(src_n, dst, lam)
        warp = AnchorWarp(centre, scale, src_n, a, w, "tps", lam)
        placed = warp(template.vertices)
        if not np.all(np.isfinite(placed)) or non_convex_cells(placed).size:
            continue
        ratio = _cell_areas(placed) / aff_area
        if np.all((ratio > 1.0 / _MAX_AREA_CHANGE) & (ratio < _MAX_AREA_CHANGE)):
            return warp
    return affine


def place_template(template: Template, landmarks_uv: Mapping[str, Any]) -> Placement:
    """Place the template on a face by warping its anchors onto the face's UV landmarks.

    See `fit_anchor_warp` for the warp; `fit_info` records the method, the regularization
    and the largest anchor-to-landmark distance (0 up to rounding for the exact spline).
    """
    warp = fit_anchor_warp(template, landmarks_uv)
    lms = validate_landmarks(landmarks_uv, source="landmarks", dim=2)
    dst = np.stack([lms[n] for n in LANDMARK_NAMES])
    err = float(np.abs(warp(template.anchor_array()) - dst).max())
    info = {"method": warp.method, "regularization": warp.regularization, "max_anchor_error": err}
    return Placement(template, warp(template.vertices), info)


def placement_to_dict(placement: Placement) -> dict[str, Any]:
    """JSON-able `{"id", "sha256", "vertices": [[u, v], ...]}` (vertices flattened row-major)."""
    return {
        "id": placement.template.id,
        "sha256": placement.template.sha256,
        "vertices": [[float(u), float(v)] for u, v in placement.vertices.reshape(-1, 2)],
    }


def placement_from_dict(
    data: Mapping[str, Any], template: Template | None = None, source: str = "placement"
) -> Placement:
    """Rebuild a placement; `template` defaults to the packaged one with the dict's id.

    Errors (`PlacementError`, naming `source`): template id mismatch or unknown, wrong vertex
    count, non-numeric or non-finite vertices. A different `sha256` under the same id only
    warns (the template file was edited; the cells may mean other regions now).
    """
    if not isinstance(data, Mapping):
        raise PlacementError(f"{source}: a placement must be a JSON object")
    tid = data.get("id")
    if not isinstance(tid, str):
        raise PlacementError(f"{source}: placement has no template \"id\"")
    if template is None:
        if tid != DEFAULT_TEMPLATE_ID:
            raise PlacementError(
                f"{source}: template '{tid}' is not built in; load it and pass it explicitly"
            )
        template = default_template()
    if tid != template.id:
        raise PlacementError(f"{source}: placement is for template '{tid}', not '{template.id}'")
    sha = data.get("sha256")
    if sha is not None and sha != template.sha256:
        warnings.warn(
            f"{source}: template '{tid}' differs from the one this placement was made with "
            "(sha256 mismatch)",
            stacklevel=2,
        )
    raw = data.get("vertices")
    expected = (template.rows + 1) * (template.cols + 1)
    if not isinstance(raw, list):
        raise PlacementError(f"{source}: \"vertices\" must be a list of [u, v]")
    if len(raw) != expected:
        raise PlacementError(
            f"{source}: {len(raw)} vertices, template '{tid}' needs {expected} "
            f"({template.rows + 1} × {template.cols + 1})"
        )
    if any(
        not isinstance(p, (list, tuple))
        or len(p) != 2
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in p)
        for p in raw
    ):
        raise PlacementError(f"{source}: every vertex must be a [u, v] pair of numbers")
    v = np.array(raw, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        k = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
        raise PlacementError(f"{source}: vertex {k} is not finite ({raw[k]})")
    return Placement(template, v.reshape(template.rows + 1, template.cols + 1, 2),
                     {"method": "loaded"})


def save_placement(placement: Placement, path: str | os.PathLike) -> None:
    """Write a placement JSON file atomically."""
    doc = {"format": PLACEMENT_FORMAT, "version": PLACEMENT_VERSION, **placement_to_dict(placement)}
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")


def load_placement(path: str | os.PathLike, template: Template | None = None) -> Placement:
    """Read a placement file written by `save_placement` (errors name the file)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise PlacementError(f"{path}: cannot read placement ({exc})") from None
    except json.JSONDecodeError as exc:
        raise PlacementError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise PlacementError(f"{path}: a placement must be a JSON object")
    fmt = data.get("format", PLACEMENT_FORMAT)
    if fmt != PLACEMENT_FORMAT:
        raise PlacementError(f"{path}: not a placement file (format '{fmt}')")
    version = data.get("version", PLACEMENT_VERSION)
    if not isinstance(version, int) or version > PLACEMENT_VERSION:
        raise PlacementError(
            f"{path}: placement version {version} is newer than this program reads "
            f"({PLACEMENT_VERSION})"
        )
    return placement_from_dict(data, template, source=str(path))
