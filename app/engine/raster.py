"""Rasterization: per triangle in UV space, texel centres filled with barycentric-interpolated
vertex attributes (positions, normals, ...) → maps and mask (Numba, parallel over row bands).

Where triangles overlap in UV the texel keeps the largest interpolated depth (over the
ellipsoid: the outermost surface); on a mesh's own UVs the lowest triangle id wins.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from app.engine import conventions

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
