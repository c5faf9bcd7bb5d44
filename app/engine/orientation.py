"""Which way a mesh's own UVs run against its detail texture and its [u, v] landmarks.

A texture (and landmarks read off it) may be stored with v, or u, the other way from the mesh
file's UVs — trimesh flips glTF's t, three.js samples with flipY — and a wrong guess puts the
detail and the template on the back of the head. Both are found, not guessed:

- The texture: a displacement or normal map baked from a scan onto a smoother mesh holds what
  the smoothing took away, so it is high on the mesh's ridges and low in its creases. The
  Laplacian of the detail's height (−div of its slopes) is correlated with the mesh's own mean
  curvature rasterized in its UVs, both band-passed, for the texture as it is and mirrored in
  v, u and both (Lee Perry-Smith: 0.26 the right way, 0.19 mirrored in u — a face is nearly
  symmetric —, ≤ 0.01 upside down).
- The landmarks: looked up on the surface through the UVs, the eight points must fit the
  canonical face (`align.umeyama`, residual ≤ `align.MAX_ALIGN_RESIDUAL`) with the nose facing
  out; the orientation with the clearly smallest residual wins (Lee Perry-Smith: 0.10, against
  0.20 mirrored in u and 0.48 upside down).

Each axis is decided on its own (v first, then u): from the texture when its best orientation
beats the other side of that axis by `MIN_MARGIN`, from the landmarks when their best residual
beats the other side by `RESIDUAL_RATIO`; an axis the caller gives is kept; an axis nothing
decides stays as in the file. A texture and landmarks that disagree on an axis stop the load.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy import ndimage, sparse

from app.engine.align import CANONICAL_LANDMARKS, MAX_ALIGN_RESIDUAL, umeyama
from app.engine.landmarks import LANDMARK_NAMES
from app.engine.meshes import MeshError, uv_to_surface
from app.engine.raster import rasterize

DETECTION_SIZE = 256
"""Side of the UV maps the texture is compared with the mesh on."""
BAND_PX = (1.0, 8.0)
"""σ of the difference of Gaussians both signals are band-passed with, px at DETECTION_SIZE."""
MIN_CORRELATION = 0.08
"""A texture correlating less than this with the mesh's curvature in every orientation tells nothing."""
MIN_MARGIN = 0.05
"""How much better the texture's best orientation must correlate than the other side of an axis."""
RESIDUAL_RATIO = 1.5
"""How many times larger the landmarks' best residual on the other side of an axis must be."""

ORIENTATIONS = ((False, False), (False, True), (True, False), (True, True))
"""`(flip_u, flip_v)` candidates."""
NAMES = {(False, False): "as-is", (False, True): "v", (True, False): "u", (True, True): "uv"}


class OrientationError(MeshError):
    """The texture and the landmarks disagree on which way the mesh's UVs run."""


@dataclasses.dataclass(frozen=True)
class UVOrientation:
    """The orientation used and how each axis was found: "given", "texture", "landmarks",
    "texture and landmarks" or "as in the file" (nothing decided it)."""

    flip_u: bool
    flip_v: bool
    found_u: str
    found_v: str
    texture_scores: dict[str, float | None] | None = None
    landmark_residuals: dict[str, float | None] | None = None
    note: str | None = None

    def params(self) -> dict[str, Any]:
        """JSON-able record for the face maps' params."""
        out: dict[str, Any] = {"flip_u": self.flip_u, "flip_v": self.flip_v,
                               "found": {"u": self.found_u, "v": self.found_v}}
        if self.texture_scores is not None:
            out["texture_correlation"] = self.texture_scores
        if self.landmark_residuals is not None:
            out["landmark_residual"] = self.landmark_residuals
        if self.note:
            out["note"] = self.note
        return out


def flip_uv(uv: np.ndarray, flip_u: bool, flip_v: bool) -> np.ndarray:
    """`uv (V, 2)` with u → 1 − u and/or v → 1 − v."""
    out = np.array(uv, dtype=np.float64)
    if flip_u:
        out[:, 0] = 1.0 - out[:, 0]
    if flip_v:
        out[:, 1] = 1.0 - out[:, 1]
    return out


def mean_curvature(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Per-vertex mean curvature `(V,)`, positive on ridges: the umbrella Laplacian's normal
    component over the squared mean edge length, on the mesh welded by position (UV seams split
    vertices; the curvature must not see them)."""
    v = np.asarray(vertices, dtype=np.float64)
    scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
    _, first, weld = np.unique(np.round(v / scale, 9), axis=0, return_index=True, return_inverse=True)
    weld = weld.ravel()
    pos = v[first]
    nrm = np.zeros_like(pos)
    np.add.at(nrm, weld, np.asarray(normals, dtype=np.float64))
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    f = weld[np.asarray(faces, dtype=np.int64)]
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edges = edges[edges[:, 0] != edges[:, 1]]
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    edges = np.concatenate([edges, edges[:, ::-1]])
    n = len(pos)
    adjacency = sparse.csr_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    degree = np.maximum(np.asarray(adjacency.sum(axis=1)).ravel(), 1.0)
    umbrella = adjacency @ pos / degree[:, None] - pos
    length = np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1)
    mean_edge = np.bincount(edges[:, 0], length, n) / degree
    curvature = -(umbrella * nrm).sum(axis=1) / np.maximum(mean_edge, 1e-300) ** 2
    return curvature[weld]


def _band_pass(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Mask-aware difference of Gaussians (σ `BAND_PX`, scaled to the map), 0 outside `mask`."""
    m = mask.astype(np.float64)
    x = np.where(mask, values, 0.0)
    scale = mask.shape[0] / DETECTION_SIZE
    fine, coarse = (ndimage.gaussian_filter(x, s * scale) / np.maximum(ndimage.gaussian_filter(m, s * scale), 1e-6)
                    for s in BAND_PX)
    return np.where(mask, fine - coarse, 0.0)


def detail_laplacian(detail: np.ndarray) -> np.ndarray:
    """−∇²h of tangent-space detail normals `(M, M, 3)` (x = +u, y = +v): −div of the slopes
    `(−n_x/n_z, −n_y/n_z)`, high on ridges. A scalar, so mirroring the map mirrors it."""
    nz = np.maximum(detail[..., 2].astype(np.float64), 0.2)
    slope_x, slope_y = -detail[..., 0] / nz, -detail[..., 1] / nz
    return -(np.gradient(slope_x, axis=1) - np.gradient(slope_y, axis=0))


def texture_scores(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, uv: np.ndarray,
                   detail: np.ndarray, detail_mask: np.ndarray | None = None) -> dict[tuple[bool, bool], float]:
    """Correlation of the detail's −∇²h with the mesh's band-passed mean curvature, for the
    texture seen through the UVs flipped each way (`ORIENTATIONS`); NaN where too little overlaps."""
    size = detail.shape[0]
    curvature = mean_curvature(vertices, faces, normals)
    maps, mask = rasterize(uv, faces, curvature[:, None], size)
    inner = ndimage.binary_erosion(mask, iterations=3)
    mesh_signal = _band_pass(maps[..., 0].astype(np.float64), mask)
    signal = detail_laplacian(detail)
    if detail_mask is None:
        detail_mask = np.ones(detail.shape[:2], dtype=bool)
    out = {}
    for flip_u, flip_v in ORIENTATIONS:
        rows = slice(None, None, -1) if flip_v else slice(None)
        cols = slice(None, None, -1) if flip_u else slice(None)
        seen, seen_mask = signal[rows, cols], detail_mask[rows, cols]
        both = mask & seen_mask
        texture_signal = _band_pass(seen, both)
        sel = inner & seen_mask
        a, b = texture_signal[sel], mesh_signal[sel]
        ok = sel.sum() >= 200 and a.std() > 0 and b.std() > 0
        out[(flip_u, flip_v)] = float(np.corrcoef(a, b)[0, 1]) if ok else float("nan")
    return out


def landmark_residuals(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, uv: np.ndarray,
                       marks_uv: np.ndarray) -> dict[tuple[bool, bool], float]:
    """RMS residual of the [u, v] landmarks `(8, 2)`, looked up on the surface through the UVs
    flipped each way, after the best similarity onto the canonical face; inf where a landmark
    misses the UV layout or the nose faces into the head."""
    nose = LANDMARK_NAMES.index("nose_tip")
    out = {}
    for flip_u, flip_v in ORIENTATIONS:
        flipped = flip_uv(uv, flip_u, flip_v)
        xyz = uv_to_surface(vertices, faces, flipped, marks_uv)
        if np.isnan(xyz).any():
            out[(flip_u, flip_v)] = float("inf")
            continue
        sim = umeyama(xyz, CANONICAL_LANDMARKS)
        residual = float(np.sqrt(((sim(xyz) - CANONICAL_LANDMARKS) ** 2).sum(axis=1).mean()))
        facing = (sim.rotation @ uv_to_surface(normals, faces, flipped, marks_uv[nose:nose + 1])[0])[2]
        out[(flip_u, flip_v)] = residual if facing > 0 else float("inf")
    return out


def _texture_axis(scores: dict[tuple[bool, bool], float], axis: int,
                  fixed: tuple[bool | None, bool | None]) -> bool | None:
    """Flip of `axis` (0 = u, 1 = v) the correlations decide, the other axis as in `fixed`
    or free (None); None when they do not."""
    sides: dict[bool, float] = {}
    for o, s in scores.items():
        if fixed[1 - axis] is not None and o[1 - axis] != fixed[1 - axis]:
            continue
        if np.isfinite(s):
            sides[o[axis]] = max(sides.get(o[axis], -np.inf), s)
    if len(sides) < 2 or max(sides.values()) < MIN_CORRELATION or abs(sides[True] - sides[False]) < MIN_MARGIN:
        return None
    return sides[True] > sides[False]


def _landmark_axis(residuals: dict[tuple[bool, bool], float], axis: int,
                   fixed: tuple[bool | None, bool | None]) -> bool | None:
    """Flip of `axis` the landmark residuals decide (see `_texture_axis`); None when they do not."""
    sides: dict[bool, float] = {}
    for o, r in residuals.items():
        if fixed[1 - axis] is not None and o[1 - axis] != fixed[1 - axis]:
            continue
        sides[o[axis]] = min(sides.get(o[axis], np.inf), r)
    best = min(sides.values())
    if best > MAX_ALIGN_RESIDUAL or max(sides.values()) < RESIDUAL_RATIO * best:
        return None
    return sides[True] < sides[False]


def upright_axes(marks_uv: np.ndarray) -> tuple[bool | None, bool | None]:
    """`(flip_u, flip_v)` that stand a face upright in UV — eyes above the mouth, the subject's
    left at the larger u, as the template has it — from the UV `(8, 2)` of its landmarks; None
    for an axis the face lies across (turned sideways in UV)."""
    p = np.asarray(marks_uv, dtype=np.float64)
    up = p[[0, 1, 2, 3]].mean(axis=0) - p[[5, 6]].mean(axis=0)
    left = p[[0, 1, 5]].mean(axis=0) - p[[2, 3, 6]].mean(axis=0)
    flip_u = None if abs(left[0]) < 2 * abs(left[1]) else bool(left[0] < 0)
    flip_v = None if abs(up[1]) < 2 * abs(up[0]) else bool(up[1] < 0)
    return flip_u, flip_v


def find_orientation(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, uv: np.ndarray,
                     detail: np.ndarray | None = None, detail_mask: np.ndarray | None = None,
                     marks_uv: np.ndarray | None = None, flip_u: bool | None = None, flip_v: bool | None = None,
                     texture_name: str = "the texture", landmarks_name: str = "the landmarks",
                     source: str = "mesh", upright_uv: np.ndarray | None = None) -> UVOrientation:
    """Which way to read the mesh's UVs `uv (V, 2)` (as in the file) against its detail texture
    (`detail (M, M, 3)` tangent-space normals and mask, as stored, at about `DETECTION_SIZE`)
    and its [u, v] landmarks `marks_uv (8, 2)`; `flip_u` / `flip_v` not None are kept as given.
    `upright_uv (8, 2)` instead: the file-UV positions of 3D landmarks, whose face must come out
    upright in the maps (`upright_axes`).

    Raises `OrientationError` when the texture and the landmarks decide an axis differently.
    """
    scores = None if detail is None else texture_scores(vertices, faces, normals, uv, detail, detail_mask)
    residuals = None if marks_uv is None else landmark_residuals(vertices, faces, normals, uv, marks_uv)
    upright = None if upright_uv is None else upright_axes(upright_uv)
    chosen: list[bool | None] = [flip_u, flip_v]
    found = ["given" if flip_u is not None else "", "given" if flip_v is not None else ""]
    for axis in (1, 0):
        if chosen[axis] is not None:
            continue
        fixed = (chosen[0], chosen[1])
        by_texture = None if scores is None else _texture_axis(scores, axis, fixed)
        by_marks = (None if residuals is None else _landmark_axis(residuals, axis, fixed)) if upright is None \
            else upright[axis]
        if by_texture is not None and by_marks is not None and by_texture != by_marks:
            letter = "uv"[axis]
            how = {True: f"with {letter} flipped", False: "as they are"}
            marks_say = (f"{landmarks_name} fit them {how[by_marks]}" if upright is None else
                         f"then {landmarks_name} lie {('upside down', 'mirrored')[axis == 0]} in the maps")
            raise OrientationError(
                f"{source}: {texture_name} fits the mesh's UVs {how[by_texture]} but {marks_say}; check them, "
                f"or set flip {letter} yourself (--flip-{letter} / --no-flip-{letter})")
        if by_texture is None and by_marks is None:
            chosen[axis], found[axis] = False, "as in the file"
        else:
            chosen[axis] = by_texture if by_texture is not None else by_marks
            found[axis] = " and ".join(word for word, said in (("texture", by_texture), ("landmarks", by_marks))
                                       if said is not None)
    result = UVOrientation(bool(chosen[0]), bool(chosen[1]), found[0], found[1],
                           None if scores is None else {NAMES[o]: _rounded(s) for o, s in scores.items()},
                           None if residuals is None else {NAMES[o]: _rounded(r) for o, r in residuals.items()})
    against = [name for name, given in ((texture_name, detail is not None), (landmarks_name, marks_uv is not None))
               if given]
    return dataclasses.replace(result, note=_note(result, against, upright is not None))


def _rounded(x: float) -> float | None:
    return round(float(x), 4) if np.isfinite(x) else None


def _note(o: UVOrientation, against: list[str], upright: bool) -> str | None:
    """One line for the user when the UVs are read flipped or nothing could tell; None otherwise."""
    if not against and not upright:
        return None
    flipped = [letter for letter, f, how in (("u", o.flip_u, o.found_u), ("v", o.flip_v, o.found_v))
               if f and how != "given"]
    if flipped:
        how = " and ".join(dict.fromkeys(h for f, h in ((o.flip_u, o.found_u), (o.flip_v, o.found_v))
                                         if f and h != "given"))
        goal = f"to match {' and '.join(against)}" if against else "so that the face stands upright in the maps"
        return f"read the mesh's UVs with {' and '.join(flipped)} flipped {goal} (found from the {how})"
    if o.found_v == "as in the file":
        what = " and ".join(against) if against else "the landmarks"
        return f"could not tell which way the mesh's UVs run against {what}; read them as in the file"
    return None
