"""SPEC §2: face maps — the maps the engine works on, from a mesh, a normal-map image or a photo.

One place for each step:

- `load_mesh`: OBJ, PLY, STL, OFF, GLB/GLTF through trimesh (scenes flattened, UVs kept),
  refusing empty meshes, meshes without faces, with NaN/inf vertices or only degenerate
  triangles (`MeshError`). Holes and several pieces are fine: real scans have them.
- `align_mesh`: Umeyama similarity of the 3D landmarks onto `CANONICAL_LANDMARKS` (face looking
  along +z, +y up, +x the subject's left, unit RMS size).
- `fit_ellipsoid`, `ellipsoid_uv`: the §2.3 longitude/latitude parametrization.
- `rasterize`: per triangle in UV space, texel centres filled with barycentric-interpolated
  vertex attributes (positions, normals, ...) → maps and mask (Numba, parallel over row bands).
- `base_frame`: the smooth frame (T, B, Nb) and texel size of §2.6 from the position map.
- `photo_maps`: the §2.7 height proxy of a photo — an APPROXIMATION (shading is not geometry).
- `FaceMaps`, `save_facemaps`, `load_facemaps`: the output object and its HDF5 file.
- `load_face`: the one entry point that turns any FACE argument (SPEC §12) into `FaceMaps`.

Decisions:
- Mesh UVs are taken as trimesh reports them: v up, image row 0 at v = 1 (trimesh flips glTF's
  t so that glTF textures line up). Textures authored the other way round (e.g. the three.js
  LeePerrySmith textures, used with flipY) need `flip_v=True`.
- Frame layout: `frame[..., 0, :] = T̂`, `frame[..., 1, :] = B̂`, `frame[..., 2, :] = N̂b`,
  object-space unit rows, so tangent-space normals are `frame @ n_obj`. N̂b is turned to agree
  with the (smoothed) mesh normals, so a mirrored UV island gets a left-handed frame rather
  than an inward normal. Outside the mask the frame is the identity and the texel size is the
  median inside, so no consumer divides by zero.
- A mesh with a detail texture (tangent-space normal map, or displacement map turned into
  normals by `height_to_normals`): on its own UVs the texture IS the tangent-space detail and
  replaces the rasterized normals (the mesh's own tangent frame and the smooth base frame
  agree up to the smoothing); on the ellipsoid the texture is sampled at each texel's own UV,
  taken to object space through the mesh's own tangent frame and re-expressed in the
  ellipsoid base frame.
- Overlapping triangles in UV (folds of the ellipsoid projection under the nose, ears) keep
  the outermost surface (largest ellipsoid radius); on own UVs the lowest triangle id wins.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numba
import numpy as np
from scipy import ndimage

from app.engine import conventions, normalmaps
from app.engine import template as tpl
from app.engine.atomic import atomic_path
from app.engine.imagefiles import image_format, image_size, read_exr_header, read_image
from app.engine.profiles import file_source

FORMAT = "wrinkle-facemaps"
VERSION = 1
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")

LAMBDA_MAX = 0.62 * math.pi
"""Longitude at u = 0 / 1 (≈ 112°): the face, the cheeks and the ears fit, the back does not."""
PHI_MAX = 0.42 * math.pi
"""Latitude at v = 0 / 1 (≈ 76°): from the upper neck to the top of the forehead."""
FIT_RADIUS = 6.0
"""Vertices above the chin and within this distance (canonical units, about 6 face sizes) of
the landmarks' centroid fit the ellipsoid: the head, not the shoulders of a bust."""
FRAME_SIGMA_AT_1024 = 32.0
"""Gaussian σ (px at N = 1024) of the position-map smoothing for the base frame: as smooth as
the coarsest wrinkle scale, so wrinkles live in the normals, not in the frame."""
DISPLACEMENT_STRENGTH_AT_1024 = 4.0
"""Default height of a displacement texture's full grey range, px at N = 1024 (SPEC §11)."""
PHOTO_SIGMA_AT_1024 = 32.0
"""σ of G_big of the photo height proxy, px at N = 1024."""
PHOTO_STRENGTH_AT_1024 = 8.0
"""Default k of the photo height proxy: px of height per unit of intensity, at N = 1024."""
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


CANONICAL_LANDMARKS = _normalized(np.array([_CANONICAL_MM[n] for n in tpl.LANDMARK_NAMES]))
"""`(8, 3)` canonical landmarks in `LANDMARK_NAMES` order: typical adult proportions in mm,
centred and scaled to unit RMS distance from the centroid; +x the subject's left, +y up, the
face looking along +z."""


class MeshError(ValueError):
    """A mesh file that cannot be used; the message names the file and the problem."""


class FaceMapsError(ValueError):
    """A face-maps file or face argument that cannot be used; the message names the file."""


# --------------------------------------------------------------------------------------
# Meshes
# --------------------------------------------------------------------------------------


def load_mesh(path: str | os.PathLike):
    """Read a mesh file into one `trimesh.Trimesh` (scenes flattened with their transforms).

    UVs are kept when every piece has them (`mesh.visual.uv`, trimesh's v-up convention);
    vertex normals are the file's where given. Raises `MeshError` for unknown or unreadable
    files, empty meshes, no faces, NaN/inf vertices and meshes of degenerate triangles only.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: file not found")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path}: unknown mesh format '{path.suffix}' (expected OBJ, PLY, STL, OFF, GLB or GLTF)")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:  # trimesh raises anything from its many parsers
        raise MeshError(f"{path}: cannot be read as a mesh ({type(exc).__name__}: {exc})") from None
    pieces = _mesh_pieces(loaded)
    if not pieces:
        if isinstance(loaded, trimesh.PointCloud) or getattr(loaded, "vertices", np.empty(0)).size:
            raise MeshError(f"{path}: mesh has no faces (a point cloud?)")
        raise MeshError(f"{path}: mesh is empty (no vertices)")
    mesh = _concatenate(pieces)
    _check_mesh(mesh, path)
    return mesh


def _mesh_pieces(loaded) -> list:
    """(transformed) Trimesh pieces of whatever `trimesh.load` returned."""
    import trimesh

    if isinstance(loaded, trimesh.Trimesh):
        return [loaded] if loaded.faces.size and loaded.vertices.size else []
    if not isinstance(loaded, trimesh.Scene):
        return []
    pieces = []
    for node in loaded.graph.nodes_geometry:
        transform, name = loaded.graph[node]
        geom = loaded.geometry.get(name)
        if isinstance(geom, trimesh.Trimesh) and geom.faces.size and geom.vertices.size:
            piece = geom.copy()
            piece.apply_transform(transform)
            pieces.append(piece)
    return pieces


def _concatenate(pieces: list):
    """One Trimesh of all pieces, keeping UVs when every piece has them."""
    import trimesh

    uvs = [getattr(p.visual, "uv", None) for p in pieces]
    have_uv = all(uv is not None and len(uv) == len(p.vertices) for uv, p in zip(uvs, pieces))
    offsets = np.cumsum([0] + [len(p.vertices) for p in pieces])
    vertices = np.concatenate([np.asarray(p.vertices, dtype=np.float64) for p in pieces])
    faces = np.concatenate([np.asarray(p.faces, dtype=np.int64) + o for p, o in zip(pieces, offsets)])
    with np.errstate(all="ignore"):
        normals = np.concatenate([np.asarray(p.vertex_normals, dtype=np.float64) for p in pieces])
    visual = trimesh.visual.TextureVisuals(uv=np.concatenate(uvs).astype(np.float64)) if have_uv else None
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_normals=normals, visual=visual, process=False)
    return mesh


def _check_mesh(mesh, path: Path) -> None:
    v = np.asarray(mesh.vertices)
    f = np.asarray(mesh.faces)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MeshError(f"{path}: mesh has {int(bad.sum())} vertices with NaN or infinite coordinates "
                        f"(first: vertex {int(np.flatnonzero(bad)[0])})")
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(f"{path}: mesh has faces that refer to missing vertices")
    if not np.any(triangle_areas(v, f) > 1e-12 * max(float(np.ptp(v, axis=0).max()), 1e-300) ** 2):
        raise MeshError(f"{path}: all {len(f)} triangles are degenerate (zero area)")


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each triangle, `(F,)`."""
    p = np.asarray(vertices, dtype=np.float64)[faces]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def mesh_uv(mesh, flip_v: bool = False) -> np.ndarray | None:
    """The mesh's own UVs `(V, 2)` in SPEC UV (v up), or None; `flip_v` turns v into 1 − v."""
    uv = getattr(mesh.visual, "uv", None)
    if uv is None or len(uv) != len(mesh.vertices):
        return None
    uv = np.array(uv, dtype=np.float64)
    if flip_v:
        uv[:, 1] = 1.0 - uv[:, 1]
    return uv


def vertex_normals(mesh) -> np.ndarray:
    """Unit vertex normals `(V, 3)` (the file's, else area-weighted face normals)."""
    n = np.asarray(mesh.vertex_normals, dtype=np.float64)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0)


# --------------------------------------------------------------------------------------
# Landmarks on a mesh and alignment
# --------------------------------------------------------------------------------------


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
    marks = tpl.validate_landmarks(landmarks)
    return np.stack([marks[n] for n in tpl.LANDMARK_NAMES])


def align_mesh(vertices: np.ndarray, landmarks_xyz: Mapping[str, Any] | np.ndarray,
               source: str = "landmarks") -> tuple[np.ndarray, Similarity]:
    """Vertices in the canonical frame (SPEC §2.2) and the similarity used.

    Refuses (`LandmarkError`) landmarks that do not fit the canonical face even after the best
    similarity, typically L/R swapped or points on the wrong features.
    """
    pts = landmark_array(landmarks_xyz) if isinstance(landmarks_xyz, Mapping) else np.asarray(landmarks_xyz, float)
    if pts.shape != (len(tpl.LANDMARK_NAMES), 3):
        raise tpl.LandmarkError(f"{source}: a mesh needs 3D landmarks [x, y, z]")
    sim = umeyama(pts, CANONICAL_LANDMARKS)
    residual = float(np.sqrt(((sim(pts) - CANONICAL_LANDMARKS) ** 2).sum(axis=1).mean()))
    if residual > MAX_ALIGN_RESIDUAL:
        raise tpl.LandmarkError(f"{source}: landmarks do not fit a face (RMS residual {residual:.2f} after "
                                "alignment; are L and R swapped or points misplaced?)")
    return sim(vertices), sim


def uv_to_surface(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, points_uv: np.ndarray) -> np.ndarray:
    """3D surface points `(K, 3)` at UV points `(K, 2)` by barycentric lookup; NaN where no
    triangle covers the point (the first covering triangle wins)."""
    tri_uv = uv[faces]
    a, b, c = tri_uv[:, 0], tri_uv[:, 1], tri_uv[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-20
    out = np.full((len(points_uv), 3), np.nan)
    for k, p in enumerate(np.asarray(points_uv, dtype=np.float64)):
        with np.errstate(all="ignore"):
            w1 = ((p[0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[1] - a[:, 1])) / det
            w2 = ((b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (p[0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
            inside = ok & (w1 >= -1e-9) & (w2 >= -1e-9) & (w1 + w2 <= 1 + 1e-9)
        hits = np.flatnonzero(inside)
        if hits.size:
            t = hits[0]
            w = np.array([1.0 - w1[t] - w2[t], w1[t], w2[t]])
            out[k] = w @ vertices[faces[t]]
    return out


def surface_to_uv(mesh, uv: np.ndarray, points: np.ndarray, candidates: int = 48) -> np.ndarray:
    """UV `(K, 2)` of the closest surface point to each 3D point (triangles around the nearest
    vertices are searched; exact for points on or near the surface)."""
    import trimesh
    from scipy.spatial import cKDTree

    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    _, near = cKDTree(vertices).query(points, k=min(candidates, len(vertices)))
    near = np.atleast_2d(near)
    out = np.empty((len(points), 2))
    for k, p in enumerate(np.asarray(points, dtype=np.float64)):
        tris = np.flatnonzero(np.isin(faces, near[k]).any(axis=1))
        corners = vertices[faces[tris]]
        closest = trimesh.triangles.closest_point(corners, np.repeat(p[None], len(tris), axis=0))
        best = int(np.argmin(((closest - p) ** 2).sum(axis=1)))
        bary = trimesh.triangles.points_to_barycentric(corners[best:best + 1], closest[best:best + 1])[0]
        out[k] = bary @ uv[faces[tris[best]]]
    return out


# --------------------------------------------------------------------------------------
# Ellipsoid parametrization
# --------------------------------------------------------------------------------------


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
    above = aligned[:, 1] > CANONICAL_LANDMARKS[tpl.LANDMARK_NAMES.index("chin"), 1]
    return above & (np.linalg.norm(aligned, axis=1) < FIT_RADIUS)


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """A third of the area of the triangles around each vertex, `(V,)`."""
    out = np.zeros(len(vertices))
    third = triangle_areas(vertices, faces) / 3.0
    for corner in range(3):
        np.add.at(out, faces[:, corner], third)
    return out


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


# --------------------------------------------------------------------------------------
# Rasterization
# --------------------------------------------------------------------------------------

BAND_ROWS = 8
"""Rows per band of the parallel rasterizer: each band is filled by one thread."""
_EDGE_TOL = 1e-7
"""Slack on barycentrics so texel centres on shared edges are never missed."""


def rasterize(uv: np.ndarray, faces: np.ndarray, attributes: np.ndarray, size: int,
              depth: np.ndarray | None = None, skip: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Vertex attributes `(V, C)` interpolated at every covered texel centre → `(N, N, C)`
    float32 maps and the `(N, N)` bool mask.

    Where triangles overlap in UV the texel keeps the largest per-vertex `depth`
    (interpolated; ties: lowest triangle id). Triangles flagged in `skip (F,)` are ignored.
    """
    tri, bary = rasterize_coverage(uv, faces, size, depth, skip)
    attr = np.ascontiguousarray(attributes, dtype=np.float64)
    out = np.zeros((size, size, attr.shape[1]), dtype=np.float32)
    _interpolate_kernel(attr, np.ascontiguousarray(faces, dtype=np.int64), tri, bary, out)
    return out, tri >= 0


def rasterize_coverage(uv: np.ndarray, faces: np.ndarray, size: int, depth: np.ndarray | None = None,
                       skip: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Triangle id `(N, N) int32` (−1 uncovered) and barycentrics `(N, N, 2)` float32 of the
    first two corners at every texel centre (see `rasterize`)."""
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    row, col = conventions.uv_to_pixel(uv[:, 0], uv[:, 1], size)
    px = np.ascontiguousarray(col, dtype=np.float64)
    py = np.ascontiguousarray(row, dtype=np.float64)
    d = np.zeros(len(uv)) if depth is None else np.ascontiguousarray(depth, dtype=np.float64)
    keep = np.ones(len(faces), dtype=np.bool_) if skip is None else ~np.asarray(skip, dtype=bool)
    start, tris = _bin_kernel(px, py, faces, keep, int(size), BAND_ROWS)
    tri = np.full((size, size), -1, dtype=np.int32)
    bary = np.zeros((size, size, 2), dtype=np.float32)
    zbuf = np.zeros((size, size), dtype=np.float64)
    _raster_kernel(px, py, faces, d, start, tris, int(size), BAND_ROWS, numba.get_num_threads(),
                   _EDGE_TOL, tri, bary, zbuf)
    return tri, bary


@numba.njit(cache=True)
def _tri_rows(py, faces, t, size):
    """Pixel rows whose centres a triangle's bounding box spans (empty if r0 > r1)."""
    y0, y1, y2 = py[faces[t, 0]], py[faces[t, 1]], py[faces[t, 2]]
    r0 = max(int(math.ceil(min(y0, min(y1, y2)) - 1e-9)), 0)
    r1 = min(int(math.floor(max(y0, max(y1, y2)) + 1e-9)), size - 1)
    return r0, r1


@numba.njit(cache=True)
def _bin_kernel(px, py, faces, keep, size, band_rows):
    """CSR lists of the triangles overlapping each band of `band_rows` rows (ids ascending)."""
    n_bands = (size + band_rows - 1) // band_rows
    count = np.zeros(n_bands + 1, dtype=np.int64)
    for t in range(faces.shape[0]):
        if not keep[t]:
            continue
        r0, r1 = _tri_rows(py, faces, t, size)
        if r0 > r1:
            continue
        for b in range(r0 // band_rows, r1 // band_rows + 1):
            count[b + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    tris = np.empty(start[-1], dtype=np.int64)
    for t in range(faces.shape[0]):
        if not keep[t]:
            continue
        r0, r1 = _tri_rows(py, faces, t, size)
        if r0 > r1:
            continue
        for b in range(r0 // band_rows, r1 // band_rows + 1):
            tris[fill[b]] = t
            fill[b] += 1
    return start, tris


@numba.njit(cache=True, parallel=True)
def _raster_kernel(px, py, faces, depth, start, tris, size, band_rows, n_workers, tol, tri_out, bary_out, zbuf):
    """Fill each band's texels from its triangles; bands are dealt to workers round-robin, so no
    two threads write the same texel and the result does not depend on the thread count."""
    n_bands = start.size - 1
    for w in numba.prange(n_workers):
        for b in range(w, n_bands, n_workers):
            lo, hi = b * band_rows, min((b + 1) * band_rows, size) - 1
            for k in range(start[b], start[b + 1]):
                t = tris[k]
                i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
                x0, y0, x1, y1, x2, y2 = px[i0], py[i0], px[i1], py[i1], px[i2], py[i2]
                area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
                if area == 0.0:
                    continue
                inv = 1.0 / area
                r0, r1 = _tri_rows(py, faces, t, size)
                c0 = max(int(math.ceil(min(x0, min(x1, x2)) - 1e-9)), 0)
                c1 = min(int(math.floor(max(x0, max(x1, x2)) + 1e-9)), size - 1)
                for r in range(max(r0, lo), min(r1, hi) + 1):
                    for c in range(c0, c1 + 1):
                        w0 = ((x1 - c) * (y2 - r) - (x2 - c) * (y1 - r)) * inv
                        w1 = ((x2 - c) * (y0 - r) - (x0 - c) * (y2 - r)) * inv
                        w2 = 1.0 - w0 - w1
                        if w0 < -tol or w1 < -tol or w2 < -tol:
                            continue
                        z = w0 * depth[i0] + w1 * depth[i1] + w2 * depth[i2]
                        if tri_out[r, c] < 0 or z > zbuf[r, c]:
                            tri_out[r, c] = t
                            zbuf[r, c] = z
                            bary_out[r, c, 0] = w0
                            bary_out[r, c, 1] = w1


@numba.njit(cache=True, parallel=True)
def _interpolate_kernel(attr, faces, tri, bary, out):
    """`out[r, c] = Σ w_k attr[corner k]` at every covered texel."""
    size = tri.shape[0]
    for r in numba.prange(size):
        for c in range(tri.shape[1]):
            t = tri[r, c]
            if t < 0:
                continue
            w0, w1 = np.float64(bary[r, c, 0]), np.float64(bary[r, c, 1])
            w2 = 1.0 - w0 - w1
            i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
            for ch in range(attr.shape[1]):
                out[r, c, ch] = w0 * attr[i0, ch] + w1 * attr[i1, ch] + w2 * attr[i2, ch]


# --------------------------------------------------------------------------------------
# Smooth base frame
# --------------------------------------------------------------------------------------


def masked_smooth(values: np.ndarray, mask: np.ndarray, sigma_px: float) -> tuple[np.ndarray, int]:
    """Mask-aware Gaussian smoothing `G*(x m) / G*m`, computed on a k×-downsampled grid for
    speed (σ ≥ 8 px there); returns the low-resolution `(M, M, C)` result and k."""
    size = mask.shape[0]
    k = max(1, int(sigma_px // 8))
    low = max(size // k, 4)
    m = np.asarray(mask, dtype=np.float32)[..., None]
    stack = normalmaps.resample(np.concatenate([values * m, m], axis=-1), low)
    sig = sigma_px * low / size
    blurred = np.stack([ndimage.gaussian_filter(stack[..., i], sig, mode="nearest")
                        for i in range(stack.shape[-1])], axis=-1)
    weight = blurred[..., -1:]
    return blurred[..., :-1] / np.maximum(weight, 1e-6), size / low


def base_frame(positions: np.ndarray, mask: np.ndarray, normals_obj: np.ndarray,
               sigma_px: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Smooth frame `(N, N, 3, 3)` (rows T̂, B̂, N̂b) and texel size `ℓ = |∂P/∂u| / N` (SPEC §2.6).

    `T = ∂P/∂u`, `B = ∂P/∂v` of the mask-aware smoothed position map, Gram–Schmidt
    orthonormalized, `N̂b = ±T̂×B̂` turned towards the smoothed object normals `normals_obj`.
    """
    size = mask.shape[0]
    sigma = conventions.scale_px(FRAME_SIGMA_AT_1024, size) if sigma_px is None else sigma_px
    smooth, k = masked_smooth(np.concatenate([positions, normals_obj], axis=-1), mask, sigma)
    p_low, n_low = smooth[..., :3], smooth[..., 3:]
    dp_dcol = np.gradient(p_low, axis=1) / k
    dp_drow = np.gradient(p_low, axis=0) / k
    up = normalmaps.resample(np.concatenate([dp_dcol, -dp_drow, n_low], axis=-1), size).astype(np.float64)
    t_vec, b_vec, n_ref = up[..., 0:3] * size, up[..., 3:6] * size, up[..., 6:9]
    texel = (np.linalg.norm(t_vec, axis=-1) / size).astype(np.float32)
    frame = orthonormal_frame(t_vec, b_vec, n_ref)
    frame[~mask] = np.eye(3, dtype=np.float32)
    texel[~mask] = np.median(texel[mask]) if mask.any() else 1.0
    return frame, texel


def orthonormal_frame(t_vec: np.ndarray, b_vec: np.ndarray, n_ref: np.ndarray) -> np.ndarray:
    """Gram–Schmidt rows (T̂, B̂, N̂) with `N̂ = ±T̂×B̂` on the side of `n_ref`, float32."""
    t_hat = _unit(t_vec)
    b_hat = _unit(b_vec - (b_vec * t_hat).sum(-1, keepdims=True) * t_hat)
    n_hat = np.cross(t_hat, b_hat)
    flip = (n_hat * n_ref).sum(-1, keepdims=True) < 0
    n_hat = np.where(flip, -n_hat, n_hat)
    return np.stack([t_hat, b_hat, n_hat], axis=-2).astype(np.float32)


def tangent_normals(frame: np.ndarray, normals_obj: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """`n = (n_obj·T̂, n_obj·B̂, n_obj·N̂b)`, unit, (0, 0, 1) outside `mask`."""
    n = np.einsum("...ij,...j->...i", frame.astype(np.float64), normals_obj)
    n = _unit(n)
    n[~mask] = (0.0, 0.0, 1.0)
    return n.astype(np.float32)


def _unit(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(length > 1e-300, length, 1.0)


def vertex_tangents(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex ∂P/∂u and ∂P/∂v of a UV layout (area-weighted over incident triangles)."""
    p = vertices[faces]
    t = uv[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    area = np.abs(det)[:, None]
    with np.errstate(all="ignore"):
        inv = np.where(np.abs(det) > 1e-20, 1.0 / det, 0.0)[:, None]
    dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv * area
    dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv * area
    tu = np.zeros_like(vertices)
    tv = np.zeros_like(vertices)
    for corner in range(3):
        np.add.at(tu, faces[:, corner], dpdu)
        np.add.at(tv, faces[:, corner], dpdv)
    return tu, tv


COVERAGE_TEXELS = 4.0
"""How far (in texels) a vertex may lie from its texel's surface position and still be covered."""


def vertex_coverage(maps: FaceMaps) -> np.ndarray:
    """Per vertex, 1 where the face maps hold the surface at that vertex, else 0 `(V,)` float32.

    A vertex is covered when its UV falls on a masked texel whose position lies within a few
    texels of the vertex. Where the parametrization folds (over the ellipsoid the shoulders and
    the neck share UVs) the maps hold only one layer; the others must not be shaded, drawn on or
    picked through maps that describe another part of the surface."""
    mesh = maps.mesh
    size = maps.size
    row, col = conventions.uv_to_pixel(mesh.uv[:, 0], mesh.uv[:, 1], size)
    covered = np.zeros(len(mesh.vertices), dtype=bool)
    for r, c in ((np.floor(row), np.floor(col)), (np.floor(row), np.ceil(col)),
                 (np.ceil(row), np.floor(col)), (np.ceil(row), np.ceil(col))):  # the 2 × 2 texels around
        r, c = r.astype(np.int64), c.astype(np.int64)
        on_map = (r >= 0) & (r < size) & (c >= 0) & (c < size)
        rc, cc = np.clip(r, 0, size - 1), np.clip(c, 0, size - 1)
        near = on_map & maps.mask[rc, cc]
        if maps.positions is not None:
            gap = np.linalg.norm(maps.positions[rc, cc].astype(np.float64) - mesh.vertices, axis=1)
            near &= gap <= COVERAGE_TEXELS * np.maximum(maps.texel_size[rc, cc].astype(np.float64), 1e-12)
        covered |= near
    return covered.astype(np.float32)


def vertex_frames(maps: FaceMaps, coverage: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-vertex (N̂b, T̂, B̂) of the smooth base frame, for rendering the tangent-space maps
    (vertices the maps do not cover, `vertex_coverage` — pass it if already computed — keep the
    mesh's own frame).

    The maps' normals are relative to the smooth base frame (SPEC §2.6), not to the mesh's own
    shading frame: rendering them on the mesh's vertex normals would apply the nose, eyes and
    mouth twice. The frame map is sampled (bilinear) at each vertex UV; vertices off the mask
    keep the mesh's normal and UV tangents.
    """
    mesh = maps.mesh
    tu, tv = vertex_tangents(mesh.vertices, mesh.faces, mesh.uv)
    normal = _unit(np.asarray(mesh.vertex_normals, dtype=np.float64))
    size = maps.size
    row, col = conventions.uv_to_pixel(mesh.uv[:, 0], mesh.uv[:, 1], size)
    r0 = np.clip(np.floor(row).astype(int), 0, size - 2)
    c0 = np.clip(np.floor(col).astype(int), 0, size - 2)
    fr = np.clip(row - r0, 0.0, 1.0)[:, None, None]
    fc = np.clip(col - c0, 0.0, 1.0)[:, None, None]
    f = maps.frame.astype(np.float64)
    frame = ((f[r0, c0] * (1 - fc) + f[r0, c0 + 1] * fc) * (1 - fr)
             + (f[r0 + 1, c0] * (1 - fc) + f[r0 + 1, c0 + 1] * fc) * fr)
    inside = maps.mask[r0, c0] & maps.mask[r0, c0 + 1] & maps.mask[r0 + 1, c0] & maps.mask[r0 + 1, c0 + 1]
    inside &= (vertex_coverage(maps) if coverage is None else coverage) > 0.5
    tu = np.where(inside[:, None], frame[:, 0], tu)
    tv = np.where(inside[:, None], frame[:, 1], tv)
    normal = np.where(inside[:, None], _unit(frame[:, 2]), normal)
    return normal, tu, tv


# --------------------------------------------------------------------------------------
# FaceMaps
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(eq=False)
class MeshData:
    """The mesh behind face maps: vertices in its own (file) frame, the UVs the maps use."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    uv: np.ndarray  # (V, 2) float64, SPEC UV of the maps (may lie outside [0, 1] on the back)
    vertex_normals: np.ndarray  # (V, 3) float64


def surface_mesh(mesh) -> MeshData:
    """A mesh as it is, before any face maps: to look at and pick landmarks on in 3D (a scan
    without UVs needs its landmarks before it can be parametrized). `uv` is zero."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    return MeshData(vertices, np.asarray(mesh.faces, dtype=np.int64), np.zeros((len(vertices), 2)),
                    vertex_normals(mesh))


def surface_frames(mesh: MeshData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-vertex (N̂, T̂, B̂) for shading a mesh without UVs: its normals and any tangents
    perpendicular to them (with a flat detail map, shading follows the normals alone)."""
    normal = _unit(np.asarray(mesh.vertex_normals, dtype=np.float64))
    helper = np.where(np.abs(normal[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    tangent = _unit(np.cross(helper, normal))
    return normal, tangent, np.cross(normal, tangent)


def surface_view(mesh: MeshData) -> tuple[np.ndarray, np.ndarray, float, float]:
    """`face_view` of a bare mesh, which faces +z (glTF's front) by assumption: centred on its
    most forward point (a nose, on a frontal scan), as tall as 1.6 × the mesh's width at that
    height (a head's width; a bust's shoulders lie lower), the centre half a face behind."""
    vertices = mesh.vertices
    lo, hi = vertices.min(0), vertices.max(0)
    tip = vertices[int(np.argmax(vertices[:, 2]))]
    band = np.abs(vertices[:, 1] - tip[1]) <= 0.05 * (hi[1] - lo[1])
    width = float(np.ptp(vertices[band, 0])) if band.sum() >= 2 else float(hi[0] - lo[0])
    size = max(1.6 * width, 1e-6)
    centre = np.array([0.5 * (vertices[band, 0].min() + vertices[band, 0].max()) if band.sum() >= 2 else tip[0],
                       tip[1], tip[2] - 0.5 * size])
    return centre, np.array([0.0, 0.0, 1.0]), size, 0.5 * size


@dataclasses.dataclass(eq=False)
class FaceMaps:
    """Everything the engine needs of one face (SPEC §2 output).

    `normals (N, N, 3)` tangent-space unit normals, `mask (N, N)`, `frame (N, N, 3, 3)` rows
    T̂, B̂, N̂b in object space, `texel_size (N, N)` world length per pixel (1 for images:
    pixels), `landmarks_uv` {name: (u, v)} or None, `placement` of the template, optional
    `positions (N, N, 3)`, `mesh`. `kind` is "mesh-own-uv", "mesh-ellipsoid", "normal-map",
    "displacement" or "photo"; `approximate` is True for photos. `source` and `params` are
    JSON-able notes of where the maps came from and how.
    """

    normals: np.ndarray
    mask: np.ndarray
    frame: np.ndarray
    texel_size: np.ndarray
    landmarks_uv: dict[str, np.ndarray] | None
    placement: tpl.Placement
    positions: np.ndarray | None = None
    mesh: MeshData | None = None
    kind: str = "normal-map"
    approximate: bool = False
    source: dict = dataclasses.field(default_factory=dict)
    params: dict = dataclasses.field(default_factory=dict)

    @property
    def size(self) -> int:
        return int(self.normals.shape[0])


def face_view(maps: FaceMaps) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Where a camera should look at the face of mesh face maps: a centre, the face's outward
    normal, its size (largest extent) and how far its front lies before the centre.

    With landmarks the face is measured on them: centred between the eyes, as tall as twice the
    eyes-to-chin distance, facing along (chin − eyes) × (left − right eye corner), the centre half
    a face behind the nose tip. Otherwise: the mesh vertices whose UV lies in the template's
    bounding box, with their mean normal."""
    if maps.mesh is None:
        raise FaceMapsError("these face maps have no mesh to look at")
    if maps.landmarks_uv is not None and maps.positions is not None:
        points = surface_points(maps, np.stack([maps.landmarks_uv[n] for n in tpl.LANDMARK_NAMES]))
        if not np.isnan(points).any():
            p = dict(zip(tpl.LANDMARK_NAMES, points))
            eyes = 0.25 * (p["eye_outer_L"] + p["eye_inner_L"] + p["eye_inner_R"] + p["eye_outer_R"])
            down, right = p["chin"] - eyes, p["eye_outer_L"] - p["eye_outer_R"]
            normal = np.cross(down, right)
            length = float(np.linalg.norm(normal))
            height = 2.0 * float(np.linalg.norm(down))
            if length > 1e-12 and height > 1e-12:
                normal /= length
                centre = eyes - 0.5 * height * normal
                depth = float(np.dot(p["nose_tip"] - centre, normal))
                return centre, normal, height, max(depth, 0.0)
    vertices, uv = maps.mesh.vertices, maps.mesh.uv
    corners = maps.placement.vertices.reshape(-1, 2)
    inside = np.all((uv >= corners.min(0)) & (uv <= corners.max(0)), axis=1)
    if inside.sum() < 3:
        inside = np.ones(len(vertices), dtype=bool)
    face = vertices[inside]
    lo, hi = face.min(0), face.max(0)
    centre = 0.5 * (lo + hi)
    centre[2] = 0.5 * (vertices[:, 2].min() + vertices[:, 2].max())
    normal = np.average(maps.mesh.vertex_normals[inside], axis=0, weights=vertex_areas(vertices, maps.mesh.faces)[inside])
    length = float(np.linalg.norm(normal))
    normal = normal / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    return centre, normal, float(max(hi[0] - lo[0], hi[1] - lo[1], 1e-6)), float(hi[2] - centre[2])


def with_landmarks(maps: FaceMaps, landmarks_uv: Mapping[str, Any]) -> FaceMaps:
    """The same maps with new UV landmarks and the template placed on them afresh (the user
    picked or moved landmarks). Maps over the ellipsoid depend on the landmarks: re-load
    those with `surface_landmarks` instead."""
    if maps.kind == "mesh-ellipsoid":
        raise FaceMapsError("maps over the fitted ellipsoid depend on the landmarks; re-load the mesh "
                            "with 3D landmarks (facemaps.surface_landmarks)")
    marks = tpl.validate_landmarks(landmarks_uv, dim=2)
    return dataclasses.replace(maps, landmarks_uv=marks, placement=tpl.place_template(tpl.default_template(), marks))


def surface_landmarks(maps: FaceMaps, landmarks_uv: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The 3D points (the mesh's own frame) under UV landmarks of mesh face maps: each is the
    surface position of the nearest covered texel. Raises `LandmarkError` off the face."""
    marks = tpl.validate_landmarks(landmarks_uv, dim=2)
    points = surface_points(maps, np.stack([marks[n] for n in tpl.LANDMARK_NAMES]))
    for name, point, (u, v) in zip(tpl.LANDMARK_NAMES, points, (marks[n] for n in tpl.LANDMARK_NAMES)):
        if np.isnan(point).any():
            raise tpl.LandmarkError(f"landmarks: '{name}' at ({u:.3f}, {v:.3f}) is not on the face")
    return dict(zip(tpl.LANDMARK_NAMES, points))


def surface_points(maps: FaceMaps, uv: np.ndarray) -> np.ndarray:
    """Surface positions `(K, 3)` (the mesh's own frame) under UV points `(K, 2)`: each the position
    of the nearest covered texel, NaN where none lies within two pixels."""
    if maps.positions is None:
        raise FaceMapsError("these face maps have no surface positions (not made from a mesh)")
    size = maps.size
    out = np.full((len(uv), 3), np.nan)
    for k, (u, v) in enumerate(np.asarray(uv, dtype=np.float64).reshape(-1, 2)):
        r, c = conventions.uv_to_pixel(u, v, size)
        r0, r1 = max(int(np.floor(r)) - 2, 0), min(int(np.ceil(r)) + 3, size)
        c0, c1 = max(int(np.floor(c)) - 2, 0), min(int(np.ceil(c)) + 3, size)
        rows, cols = np.nonzero(maps.mask[r0:r1, c0:c1])  # only texels within two pixels can qualify
        if rows.size == 0:
            continue
        d2 = (rows + r0 - r) ** 2 + (cols + c0 - c) ** 2
        i = int(np.argmin(d2))
        if d2[i] <= 4.0:
            out[k] = maps.positions[rows[i] + r0, cols[i] + c0]
    return out


def source_landmarks(maps: FaceMaps, landmarks_uv: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Map-UV landmarks in the coordinates the face's source file takes (`load_face`): the
    photo's own [u, v] for photos, 3D surface points for meshes over the ellipsoid (the very
    points the maps were made from while the landmarks are unchanged), else UV."""
    if maps.kind == "mesh-ellipsoid":
        loaded = maps.params.get("landmarks_xyz")
        same = maps.landmarks_uv is not None and all(
            np.array_equal(np.asarray(landmarks_uv[n]), maps.landmarks_uv[n]) for n in tpl.LANDMARK_NAMES)
        if loaded is not None and same:  # unchanged: the points the maps were made from, exactly
            return {n: np.asarray(p, dtype=np.float64) for n, p in zip(tpl.LANDMARK_NAMES, loaded)}
        return surface_landmarks(maps, landmarks_uv)
    marks = tpl.validate_landmarks(landmarks_uv, dim=2)
    if maps.kind == "photo":
        width, height = maps.params["photo_size"]
        return {n: map_to_photo_uv(p, int(width), int(height)) for n, p in marks.items()}
    return marks


def flat_facemaps(normals: np.ndarray, mask: np.ndarray, landmarks_uv: Mapping[str, Any] | None = None,
                  **fields: Any) -> FaceMaps:
    """FaceMaps of a bare tangent-space map: identity frame, texel size 1 (pixels), template
    placed from the UV landmarks (else the identity placement of the default template)."""
    size = normals.shape[0]
    frame = np.broadcast_to(np.eye(3, dtype=np.float32), (size, size, 3, 3)).copy()
    marks = None if landmarks_uv is None else tpl.validate_landmarks(landmarks_uv, dim=2)
    return FaceMaps(normals, mask, frame, np.ones((size, size), dtype=np.float32), marks,
                    placement_for(marks), **fields)


def placement_for(landmarks_uv: Mapping[str, np.ndarray] | None) -> tpl.Placement:
    """The default template placed on UV landmarks, or its identity placement without them."""
    template = tpl.default_template()
    if landmarks_uv is None:
        return tpl.identity_placement(template)
    return tpl.place_template(template, landmarks_uv)


_ARRAYS = ("normals", "mask", "frame", "texel_size")
_MESH_ARRAYS = ("vertices", "faces", "uv", "vertex_normals")


def save_facemaps(maps: FaceMaps, path: str | os.PathLike) -> None:
    """Write `maps` to an HDF5 file (format "wrinkle-facemaps", version 1), atomically."""
    import h5py

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["version"] = VERSION
            f.attrs["kind"] = maps.kind
            f.attrs["approximate"] = bool(maps.approximate)
            f.attrs["source"] = json.dumps(maps.source)
            f.attrs["params"] = json.dumps(maps.params)
            f.attrs["placement"] = json.dumps(tpl.placement_to_dict(maps.placement))
            if maps.landmarks_uv is not None:
                f.attrs["landmarks_uv"] = json.dumps({k: [float(x) for x in v] for k, v in maps.landmarks_uv.items()})
            for name in _ARRAYS:
                f.create_dataset(name, data=getattr(maps, name), compression="gzip", compression_opts=1, shuffle=True)
            if maps.positions is not None:
                f.create_dataset("positions", data=maps.positions, compression="gzip", compression_opts=1, shuffle=True)
            if maps.mesh is not None:
                group = f.create_group("mesh")
                for name in _MESH_ARRAYS:
                    group.create_dataset(name, data=getattr(maps.mesh, name), compression="gzip", compression_opts=1)


def load_facemaps(path: str | os.PathLike) -> FaceMaps:
    """Read a face-maps HDF5 file; `FaceMapsError` names the file for foreign, truncated,
    newer or inconsistent files."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FaceMapsError(f"{path}: file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise FaceMapsError(f"{path}: not a readable HDF5 file (truncated or corrupt? {exc})") from None
    try:
        with f:
            return _read_facemaps(f, path)
    except (KeyError, OSError, TypeError, json.JSONDecodeError, tpl.PlacementError) as exc:
        raise FaceMapsError(f"{path}: damaged face-maps file ({type(exc).__name__}: {exc})") from None


def _read_facemaps(f, path: Path) -> FaceMaps:
    fmt = f.attrs.get("format")
    if fmt != FORMAT:
        raise FaceMapsError(f"{path}: not a face-maps file (format {fmt!r}, expected {FORMAT!r})")
    version = int(f.attrs.get("version", -1))
    if version > VERSION:
        raise FaceMapsError(f"{path}: face-maps version {version} is newer than this program reads ({VERSION})")
    if version < 1:
        raise FaceMapsError(f"{path}: face-maps file has no valid version")
    for name in _ARRAYS:
        if name not in f:
            raise FaceMapsError(f"{path}: face-maps file lacks the '{name}' array")
    arrays = {name: f[name][()] for name in _ARRAYS}
    n = arrays["normals"].shape[0]
    expect = {"normals": (n, n, 3), "mask": (n, n), "frame": (n, n, 3, 3), "texel_size": (n, n)}
    for name, shape in expect.items():
        if arrays[name].shape != shape:
            raise FaceMapsError(f"{path}: '{name}' has shape {arrays[name].shape}, expected {shape}")
    positions = f["positions"][()] if "positions" in f else None
    mesh = MeshData(**{name: f["mesh"][name][()] for name in _MESH_ARRAYS}) if "mesh" in f else None
    marks = f.attrs.get("landmarks_uv")
    landmarks = None if marks is None else {k: np.array(v, dtype=np.float64) for k, v in json.loads(marks).items()}
    placement = tpl.placement_from_dict(json.loads(f.attrs["placement"]), source=str(path))
    return FaceMaps(arrays["normals"], arrays["mask"].astype(bool), arrays["frame"], arrays["texel_size"],
                    landmarks, placement, positions, mesh, str(f.attrs.get("kind", "")),
                    bool(f.attrs.get("approximate", False)), json.loads(f.attrs.get("source", "{}")),
                    json.loads(f.attrs.get("params", "{}")))


def resize_facemaps(maps: FaceMaps, size: int) -> FaceMaps:
    """The same face maps at another size N (area-averaged down, linear up; texel size rescaled)."""
    if size == maps.size:
        return maps
    normals, mask = normalmaps.resample_normals(maps.normals, maps.mask, size)
    m = maps.mask.astype(np.float32)[..., None]
    rest = [maps.frame.reshape(maps.size, maps.size, 9), maps.texel_size[..., None]]
    if maps.positions is not None:
        rest.append(maps.positions)
    stack = normalmaps.resample(np.concatenate([np.concatenate(rest, axis=-1) * m, m], axis=-1), size)
    values = stack[..., :-1] / np.maximum(stack[..., -1:], 1e-6)
    frame9 = values[..., :9].reshape(size, size, 3, 3)
    frame = orthonormal_frame(frame9[..., 0, :], frame9[..., 1, :], frame9[..., 2, :])
    frame[~mask] = np.eye(3, dtype=np.float32)
    texel = (values[..., 9] * (maps.size / size)).astype(np.float32)
    texel[~mask] = np.median(texel[mask]) if mask.any() else 1.0
    positions = values[..., 10:13].astype(np.float32) if maps.positions is not None else None
    return dataclasses.replace(maps, normals=normals, mask=mask, frame=frame, texel_size=texel,
                               positions=positions, params={**maps.params, "resized_from": maps.size})


# --------------------------------------------------------------------------------------
# Detail textures and photos
# --------------------------------------------------------------------------------------


def is_grey_image(path: str | os.PathLike) -> bool:
    """Whether an image holds one grey channel (a height/displacement map), from its header."""
    image_size(path)  # refuses an image over the pixel limit in one clear line
    if image_format(path) == "exr":
        return len(read_exr_header(path)["channels"]) == 1
    from PIL import Image

    with Image.open(path) as im:
        return im.mode in ("1", "L", "LA", "I", "I;16", "I;16B", "F")


def guess_image_kind(path: str | os.PathLike) -> str:
    """What an image file most likely holds, from a small preview: "displacement" (one grey
    channel), "normal-map" (colours clustered around (0.5, 0.5, 1): mostly blue-violet) or
    "photo". A guess to preset a choice the user can change, never a refusal."""
    if is_grey_image(path):
        return "displacement"
    if image_format(path) == "exr":
        return "normal-map"
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.draft("RGB", (64, 64))
            rgb = np.asarray(im.convert("RGB").resize((32, 32)), dtype=np.float64) / 255.0
    except (OSError, ValueError):
        return "normal-map"
    blueish = (rgb[..., 2] > 0.6) & (np.abs(rgb[..., 0] - 0.5) < 0.25) & (np.abs(rgb[..., 1] - 0.5) < 0.25)
    return "normal-map" if blueish.mean() > 0.6 else "photo"


def load_detail(path: str | os.PathLike, size: int, flip_green: bool = False,
                displacement: float | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """A detail texture as tangent-space (normals, mask) at `size`, and how it was read.

    A grey image (or any image with `displacement` given) is a height map whose full grey range
    is `displacement` px of the size-N map (default 4 px at 1024); a colour image is a
    tangent-space normal map.
    """
    if displacement is not None or is_grey_image(path):
        strength = conventions.scale_px(DISPLACEMENT_STRENGTH_AT_1024, size) if displacement is None else displacement
        height = normalmaps.load_height_map(path, size=size)
        mask = np.ones(height.shape, dtype=bool)
        return normalmaps.height_to_normals(height, strength), mask, {"displacement_strength_px": float(strength)}
    normals, mask = normalmaps.load_normal_map(path, size=size, flip_green=flip_green)
    return normals, mask, {"flip_green": bool(flip_green)}


def photo_to_map_uv(points_uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """Photo [u, v] (u = (x+0.5)/W, v = 1 − (y+0.5)/H) → UV of the square map the photo is
    centred in (side max(W, H))."""
    side = max(width, height)
    off_x, off_y = (side - width) // 2, (side - height) // 2
    p = np.asarray(points_uv, dtype=np.float64)
    x = p[..., 0] * width - 0.5 + off_x
    y = (1.0 - p[..., 1]) * height - 0.5 + off_y
    return np.stack([(x + 0.5) / side, 1.0 - (y + 0.5) / side], axis=-1)


def map_to_photo_uv(points_uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """The inverse of `photo_to_map_uv`: map UV → the photo's own [u, v]."""
    side = max(width, height)
    off_x, off_y = (side - width) // 2, (side - height) // 2
    p = np.asarray(points_uv, dtype=np.float64)
    x = p[..., 0] * side - 0.5 - off_x
    y = (1.0 - p[..., 1]) * side - 0.5 - off_y
    return np.stack([(x + 0.5) / width, 1.0 - (y + 0.5) / height], axis=-1)


def photo_maps(path: str | os.PathLike, landmarks_uv: Mapping[str, Any] | None, size: int,
               strength: float | None = None, sigma_px: float | None = None) -> FaceMaps:
    """APPROXIMATE face maps of a photo (SPEC §2.7, paper §6.2, Fig. 19).

    Grey `I` (Rec. 709 luma) centred in a square map of side N, height proxy
    `h = −k (I − G_big * I)` (dark is deep; `k = strength` px per unit of intensity, default
    8 px at 1024; G_big σ 32 px at 1024, mask-aware), normals from its gradient. Shading is
    not geometry — lighting, albedo and glasses leak in — so the statistics are approximate.
    `landmarks_uv` are in the photo's own [u, v].
    """
    values = read_image(path)
    grey = values if values.ndim == 2 else values[..., :3] @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    h_px, w_px = grey.shape
    side = max(h_px, w_px)
    off_y, off_x = (side - h_px) // 2, (side - w_px) // 2
    canvas = np.zeros((side, side, 2), dtype=np.float32)
    canvas[off_y:off_y + h_px, off_x:off_x + w_px, 0] = grey
    canvas[off_y:off_y + h_px, off_x:off_x + w_px, 1] = 1.0
    square = normalmaps.resample(canvas, size)
    mask = square[..., 1] >= 0.5
    intensity = square[..., 0] / np.maximum(square[..., 1], 1e-6)
    k = conventions.scale_px(PHOTO_STRENGTH_AT_1024, size) if strength is None else float(strength)
    sigma = conventions.scale_px(PHOTO_SIGMA_AT_1024, size) if sigma_px is None else float(sigma_px)
    m = mask.astype(np.float64)
    big = ndimage.gaussian_filter(intensity * m, sigma) / np.maximum(ndimage.gaussian_filter(m, sigma), 1e-6)
    height = np.where(mask, -(intensity - big), 0.0)
    normals = normalmaps.height_to_normals(height, k, mask)
    marks = None
    if landmarks_uv is not None:
        raw = tpl.validate_landmarks(landmarks_uv, source="photo landmarks", dim=2)
        marks = {n: photo_to_map_uv(p, w_px, h_px) for n, p in raw.items()}
    return flat_facemaps(normals, mask, marks, kind="photo", approximate=True,
                         params={"photo_strength_px": k, "photo_sigma_px": sigma, "photo_size": [w_px, h_px],
                                 "note": "approximate: normals from shading (h = -k (I - G*I))"})


# --------------------------------------------------------------------------------------
# Meshes to face maps
# --------------------------------------------------------------------------------------


def mesh_maps(mesh, landmarks: Mapping[str, Any] | None, size: int, uv_mode: str | None = None,
              texture: str | os.PathLike | None = None, flip_v: bool = False, flip_green: bool = False,
              displacement: float | None = None, lambda_max: float = LAMBDA_MAX,
              phi_max: float = PHI_MAX, source: str = "mesh") -> FaceMaps:
    """Face maps of a mesh on its own UVs (`uv_mode="own"`) or over the fitted ellipsoid
    (`"ellipsoid"`; needs landmarks). Default: own UVs when the mesh has them.

    Landmarks are 3D points, or on a mesh with UVs [u, v] in its own UVs. `texture` is a detail
    texture in the mesh's own UVs (see `load_detail`); `flip_v` flips the own UVs' v to match it.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    normals = vertex_normals(mesh)
    own_uv = mesh_uv(mesh, flip_v)
    mode = uv_mode or ("own" if own_uv is not None else "ellipsoid")
    if mode not in ("own", "ellipsoid"):
        raise ValueError(f"uv mode must be 'own' or 'ellipsoid', not {mode!r}")
    if own_uv is None and (mode == "own" or texture is not None):
        raise MeshError(f"{source}: mesh has no UVs (use the ellipsoid parametrization, without a texture)")
    marks = None if landmarks is None else landmark_array(landmarks)
    if marks is not None and marks.shape[1] == 2:
        if own_uv is None:
            raise tpl.LandmarkError(f"{source}: [u, v] landmarks need a mesh with UVs; give [x, y, z]")
        marks_xyz = uv_to_surface(vertices, faces, own_uv, marks)
        if np.isnan(marks_xyz).any():
            missing = [n for n, p in zip(tpl.LANDMARK_NAMES, marks_xyz) if np.isnan(p).any()]
            raise tpl.LandmarkError(f"{source}: landmarks {', '.join(missing)} are not on the mesh's UV layout")
        marks_uv_own = marks
    else:
        marks_xyz = marks
        marks_uv_own = None
    params: dict[str, Any] = {"uv": mode, "flip_v": bool(flip_v)}
    skip = None
    depth = None
    if mode == "own":
        map_uv = own_uv
        if marks is not None and marks_uv_own is None:
            marks_uv_own = surface_to_uv(mesh, own_uv, marks_xyz)
        marks_uv = marks_uv_own
    else:
        if marks_xyz is None:
            raise tpl.LandmarkError(f"{source}: the ellipsoid parametrization needs landmarks (--landmarks)")
        aligned, sim = align_mesh(vertices, marks_xyz, source)
        head = head_vertices(aligned)
        if head.sum() < 9:
            raise MeshError(f"{source}: too few vertices above the chin to fit an ellipsoid")
        centre, axes = fit_ellipsoid(aligned[head], vertex_areas(vertices, faces)[head])
        lam, phi, radius = ellipsoid_coordinates(aligned, centre, axes)
        map_uv = ellipsoid_uv(lam, phi, lambda_max, phi_max)
        depth, skip = radius, seam_faces(lam, faces)
        ml, mp, _ = ellipsoid_coordinates(sim(marks_xyz), centre, axes)
        marks_uv = ellipsoid_uv(ml, mp, lambda_max, phi_max)
        params.update(lambda_max=lambda_max, phi_max=phi_max, ellipsoid_centre=centre.tolist(),
                      ellipsoid_axes=axes.tolist(), alignment_scale=sim.scale,
                      landmarks_xyz=np.asarray(marks_xyz, dtype=np.float64).tolist())
    attrs = [vertices, normals]
    if texture is not None and mode == "ellipsoid":
        tu, tv = vertex_tangents(vertices, faces, own_uv)
        attrs += [own_uv, tu, tv]
    maps, mask = rasterize(map_uv, faces, np.concatenate(attrs, axis=1), size, depth, skip)
    if not mask.any():
        raise MeshError(f"{source}: no triangle falls inside the map (check the UVs or the landmarks)")
    positions, n_obj = maps[..., 0:3].astype(np.float64), _unit(maps[..., 3:6].astype(np.float64))
    frame, texel = base_frame(positions, mask, n_obj)
    if texture is not None:
        detail, detail_mask, info = load_detail(texture, size, flip_green, displacement)
        params.update(texture=Path(texture).name, **info)
        if mode == "own":
            normals_ts = np.where(mask[..., None], detail, np.float32(0.0))
            mask = mask & detail_mask
            normals_ts[~mask] = (0.0, 0.0, 1.0)
        else:
            n_obj, mask = _detail_to_object(detail, detail_mask, maps[..., 6:8], maps[..., 8:11], maps[..., 11:14],
                                            n_obj, mask)
            normals_ts = tangent_normals(frame, n_obj, mask)
    else:
        normals_ts = tangent_normals(frame, n_obj, mask)
    positions = positions.astype(np.float32)
    positions[~mask] = 0.0
    landmarks_uv = None if marks_uv is None else {n: marks_uv[i] for i, n in enumerate(tpl.LANDMARK_NAMES)}
    kind = "mesh-own-uv" if mode == "own" else "mesh-ellipsoid"
    return FaceMaps(normals_ts.astype(np.float32), mask, frame, texel, landmarks_uv, placement_for(landmarks_uv),
                    positions, MeshData(vertices, faces, map_uv, normals), kind, params=params)


def _detail_to_object(detail, detail_mask, own_uv, tu, tv, n_obj, mask):
    """Tangent-space detail (in the mesh's own UVs) sampled at each texel's own UV and taken to
    object space through the mesh's own orthonormalized tangent frame."""
    size = detail.shape[0]
    row, col = conventions.uv_to_pixel(own_uv[..., 0], own_uv[..., 1], size)
    coords = np.stack([row.ravel(), col.ravel()])
    sampled = np.stack([ndimage.map_coordinates(detail[..., i], coords, order=1, mode="nearest")
                        for i in range(3)], axis=-1).reshape(n_obj.shape)
    valid = ndimage.map_coordinates(detail_mask.astype(np.float32), coords, order=0, mode="nearest")
    t_hat = _unit(tu - (tu * n_obj).sum(-1, keepdims=True) * n_obj)
    b_vec = tv - (tv * n_obj).sum(-1, keepdims=True) * n_obj
    b_hat = _unit(b_vec - (b_vec * t_hat).sum(-1, keepdims=True) * t_hat)
    obj = _unit(sampled[..., 0:1] * t_hat + sampled[..., 1:2] * b_hat + sampled[..., 2:3] * n_obj)
    return obj, mask & (valid.reshape(mask.shape) > 0.5)


# --------------------------------------------------------------------------------------
# The one entry point
# --------------------------------------------------------------------------------------


def load_face(source: str | os.PathLike, landmarks: str | os.PathLike | Mapping[str, Any] | None = None,
              size: int | None = 1024, flip_green: bool = False, texture: str | os.PathLike | None = None, *,
              uv: str | None = None, flip_v: bool = False, displacement: float | None = None,
              photo: bool = False) -> FaceMaps:
    """Any FACE argument (SPEC §12) as `FaceMaps` — the one function the app uses for faces.

    `source` is a face-maps `.h5` file (resampled if `size` differs), a mesh (OBJ, PLY, STL, OFF,
    GLB, GLTF; `landmarks` 3D, or [u, v] in its own UVs), a normal-map image (PNG/JPEG/EXR;
    `landmarks` [u, v]), with `displacement` a height image (STRENGTH px for the full grey
    range), or with `photo` a photo (APPROXIMATE; `landmarks` in the photo's [u, v],
    `displacement` sets k). `landmarks` is a SPEC §12 JSON path or a {name: point} dict.
    `size` None keeps an image's or face-maps file's own size (meshes and photos: 1024).
    Mesh-only: `texture` (detail normal/displacement map in the mesh's UVs), `uv` "own" or
    "ellipsoid", `flip_v`. Images: frame = identity, texel_size = 1, placement from the UV
    landmarks, else the identity placement of the default template.
    Raises ValueError subclasses (`FaceMapsError`, `MeshError`, `LandmarkError`,
    `ImageFileError`) whose message names the file and the problem.
    """
    path = Path(source)
    if not path.is_file():
        raise FaceMapsError(f"{path}: no such file")
    marks = _read_marks(landmarks)
    try:
        return _load_face(path, marks, landmarks, size, flip_green, texture, uv, flip_v, displacement, photo)
    except tpl.LandmarkError as exc:  # placing or aligning on the landmarks failed: name their file
        if landmarks is None:
            raise
        name, message = _marks_name(landmarks), str(exc)
        for anonymous in ("landmarks: ", "photo landmarks: "):
            if name != "landmarks" and message.startswith(anonymous):
                raise tpl.LandmarkError(f"{name}: {message.removeprefix(anonymous)}") from None
        raise


def _load_face(path: Path, marks, landmarks, size, flip_green, texture, uv, flip_v, displacement,
               photo) -> FaceMaps:
    if displacement is not None and displacement <= 0:
        raise ValueError(f"displacement strength must be positive, not {displacement}")
    src = file_source(path)
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head.startswith(HDF5_MAGIC):
        maps = load_facemaps(path)
        return maps if size is None else resize_facemaps(maps, int(size))
    if path.suffix.lower() in MESH_SUFFIXES:
        maps = mesh_maps(load_mesh(path), marks, 1024 if size is None else int(size), uv, texture, flip_v,
                         flip_green, displacement, source=path.name)
        maps.source = src
        return maps
    kind = image_format(path)
    if kind == "other":
        meshes = ", ".join(s[1:].upper() for s in MESH_SUFFIXES)
        raise FaceMapsError(f"{path}: not a PNG, JPEG or EXR image, a mesh ({meshes}) or a face-maps file")
    if marks is not None and landmark_array(marks).shape[1] != 2:
        raise tpl.LandmarkError(f"{_marks_name(landmarks)}: landmarks of an image must be [u, v] pairs")
    if photo:
        maps = photo_maps(path, marks, 1024 if size is None else int(size), displacement)
    elif displacement is not None:
        height = normalmaps.load_height_map(path, size=size)
        normals = normalmaps.height_to_normals(height, displacement)
        maps = flat_facemaps(normals, np.ones(height.shape, dtype=bool), marks, kind="displacement",
                             params={"displacement_strength_px": float(displacement)})
    else:
        normals, mask = normalmaps.load_normal_map(path, size=size, flip_green=flip_green)
        maps = flat_facemaps(normals, mask, marks, params={"flip_green": bool(flip_green)})
    maps.source = src
    return maps


def _read_marks(landmarks) -> dict[str, np.ndarray] | None:
    if landmarks is None:
        return None
    if isinstance(landmarks, Mapping):
        return tpl.validate_landmarks(landmarks)
    return tpl.read_landmarks(landmarks)


def _marks_name(landmarks) -> str:
    return "landmarks" if isinstance(landmarks, Mapping) else Path(landmarks).name
