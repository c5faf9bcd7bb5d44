"""Rasterizing a 1 M-triangle mesh to N = 2048 maps (SPEC §9: ≤ 5 s), beside a plain NumPy
rasterizer (per triangle: bounding box, barycentrics, depth test) on a small mesh, compared
per triangle."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Iterator

import numpy as np

from benchmarks.harness import Figure, median_time, wanted

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "leeperrysmith"
MARKS = Path(__file__).resolve().parents[1] / "tests" / "data" / "leeperrysmith_landmarks_xyz.json"
TARGET_S = 5.0
TRIANGLES = 1_000_000


def rasterize_reference(uv: np.ndarray, faces: np.ndarray, attributes: np.ndarray, size: int,
                        depth: np.ndarray | None = None, tol: float = 1e-7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain NumPy version of `raster.rasterize` (same rules): maps, mask, triangle ids."""
    from app.engine import conventions

    row, col = conventions.uv_to_pixel(uv[:, 0], uv[:, 1], size)
    d = np.zeros(len(uv)) if depth is None else np.asarray(depth, dtype=np.float64)
    tri = np.full((size, size), -1, dtype=np.int64)
    zbuf = np.zeros((size, size))
    out = np.zeros((size, size, attributes.shape[1]))
    for t, (i0, i1, i2) in enumerate(faces):
        xs, ys = col[[i0, i1, i2]], row[[i0, i1, i2]]
        area = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (xs[2] - xs[0]) * (ys[1] - ys[0])
        if area == 0.0:
            continue
        c0, c1 = max(int(np.ceil(xs.min() - 1e-9)), 0), min(int(np.floor(xs.max() + 1e-9)), size - 1)
        r0, r1 = max(int(np.ceil(ys.min() - 1e-9)), 0), min(int(np.floor(ys.max() + 1e-9)), size - 1)
        if c0 > c1 or r0 > r1:
            continue
        rr, cc = np.mgrid[r0:r1 + 1, c0:c1 + 1]
        w0 = ((xs[1] - cc) * (ys[2] - rr) - (xs[2] - cc) * (ys[1] - rr)) / area
        w1 = ((xs[2] - cc) * (ys[0] - rr) - (xs[0] - cc) * (ys[2] - rr)) / area
        w2 = 1.0 - w0 - w1
        z = w0 * d[i0] + w1 * d[i1] + w2 * d[i2]
        region = (slice(r0, r1 + 1), slice(c0, c1 + 1))
        win = (w0 >= -tol) & (w1 >= -tol) & (w2 >= -tol) & ((tri[region] < 0) | (z > zbuf[region]))
        tri[region][win] = t
        zbuf[region][win] = z[win]
        value = w0[..., None] * attributes[i0] + w1[..., None] * attributes[i1] + w2[..., None] * attributes[i2]
        out[region][win] = value[win]
    return out, tri >= 0, tri


def big_mesh(triangles: int = TRIANGLES):
    """The LPS bust subdivided to ≥ `triangles` over its ellipsoid UVs, else an icosphere."""
    import trimesh

    from app.engine.align import CANONICAL_LANDMARKS, align_mesh
    from app.engine.ellipsoid import ellipsoid_coordinates, ellipsoid_uv, fit_ellipsoid, head_vertices, seam_faces
    from app.engine.landmarks import LANDMARK_NAMES, read_landmarks
    from app.engine.meshes import load_mesh, vertex_areas, vertex_normals

    glb = SHARED / "LeePerrySmith.glb"
    if glb.is_file() and MARKS.is_file():
        mesh = load_mesh(glb)
        label = "LeePerrySmith.glb subdivided"
    else:
        mesh = trimesh.creation.icosphere(subdivisions=7)
        mesh.vertices[:, 2] *= 0.8
        label = "icosphere"
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    while len(faces) < triangles:
        vertices, faces = trimesh.remesh.subdivide(vertices, faces)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if label == "icosphere":
        marks = CANONICAL_LANDMARKS
    else:
        raw = read_landmarks(MARKS)
        marks = np.stack([raw[n] for n in LANDMARK_NAMES])
    aligned, _ = align_mesh(vertices, marks)
    head = head_vertices(aligned)
    centre, axes = fit_ellipsoid(aligned[head], vertex_areas(vertices, faces)[head])
    lam, phi, radius = ellipsoid_coordinates(aligned, centre, axes)
    uv = ellipsoid_uv(lam, phi)
    attrs = np.concatenate([vertices, vertex_normals(mesh)], axis=1)
    return uv, faces, attrs, radius, seam_faces(lam, faces), f"{label}, {len(faces):,} triangles"


def run(select: list[str]) -> Iterator[Figure]:
    from app.engine.raster import rasterize

    name = "facemaps_rasterize_2048"
    if not wanted(name, select):
        return
    uv, faces, attrs, depth, skip, label = big_mesh()
    ours = median_time(lambda: rasterize(uv, faces, attrs, 2048, depth, skip), repeat=3)
    small = np.flatnonzero(~skip)[:: max(1, len(faces) // 20_000)]
    t0 = time.perf_counter()
    rasterize_reference(uv, faces[small], attrs, 2048, depth)
    per_triangle_ref = (time.perf_counter() - t0) / len(small)
    yield Figure(name, ours, "s", per_triangle_ref * len(faces), TARGET_S,
                 note=f"{label}; reference: plain NumPy rasterizer on {len(small):,} of them, "
                      f"{per_triangle_ref * 1e6:.1f} µs per triangle, scaled to the full count")
