"""Cells of a placed template on the map: which cell holds each pixel, the per-pixel weights on the
extended dual graph (paper §4.4, Fig. 9 right), and UV ↔ in-cell coordinates (for re-targeting
strokes, paper §5.1). Numba kernels invert the bilinear cell maps.

Inside a cell, bilinear coordinates `(a, b)` run from the left edge (`a = 0`) to the right
edge (`a = 1`) and from the top edge (`b = 0`) to the bottom edge (`b = 1`):
`P(a, b) = (1-a)(1-b) V[r,c] + a(1-b) V[r,c+1] + (1-a) b V[r+1,c] + a b V[r+1,c+1]`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from app.engine.placement import Placement

_INSIDE_TOL = 1e-7
"""Slack on the bilinear coordinates so that pixels on shared edges belong to some quad."""


# --------------------------------------------------------------------------------------
# Bilinear inversion and the per-pixel kernels
# --------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11):
    """(a, b, ok) with `P(a, b) = p`; analytic root then Newton polish.

    `P(a,b) = p00 + a e + b f + a b g`. Crossing `h = p - p00` with `e + b g` gives the
    quadratic `k2 b² + k1 b + k0 = 0`; of its roots the one nearest `[0, 1]` is kept, `a`
    follows by projection on `e + b g`; two Newton steps polish it. `ok` is False when
    there is no real root (the point is outside the quad, beyond where its map folds).
    """
    ex, ey = x01 - x00, y01 - y00
    fx, fy = x10 - x00, y10 - y00
    gx, gy = x00 - x01 - x10 + x11, y00 - y01 - y10 + y11
    hx, hy = px - x00, py - y00
    k2 = fx * gy - fy * gx
    k1 = (fx * ey - fy * ex) - (hx * gy - hy * gx)
    k0 = -(hx * ey - hy * ex)
    scale = abs(k1) + abs(k0) + 1e-300
    ok = True
    if abs(k2) <= 1e-12 * scale:
        if k1 == 0.0:
            ok = False
            b = 0.5
        else:
            b = -k0 / k1
    else:
        disc = k1 * k1 - 4.0 * k2 * k0
        if disc < 0.0:
            if disc > -1e-12 * k1 * k1:
                disc = 0.0
            else:
                ok = False
                disc = 0.0
        sq = math.sqrt(disc)
        q = -0.5 * (k1 + sq) if k1 >= 0.0 else -0.5 * (k1 - sq)
        b1 = q / k2
        if q != 0.0:
            b2 = k0 / q
        else:
            b2 = b1
        d1 = max(0.0, -b1, b1 - 1.0)
        d2 = max(0.0, -b2, b2 - 1.0)
        b = b1 if d1 <= d2 else b2
    dx, dy = ex + b * gx, ey + b * gy
    dd = dx * dx + dy * dy
    if dd > 0.0:
        a = ((hx - b * fx) * dx + (hy - b * fy) * dy) / dd
    else:
        a = 0.5
        ok = False
    if not ok:
        return a, b, False
    for _ in range(2):
        rx = x00 + a * ex + b * fx + a * b * gx - px
        ry = y00 + a * ey + b * fy + a * b * gy - py
        j11, j12 = ex + b * gx, fx + a * gx
        j21, j22 = ey + b * gy, fy + a * gy
        det = j11 * j22 - j12 * j21
        if det == 0.0:
            break
        a -= (j22 * rx - j12 * ry) / det
        b -= (-j21 * rx + j11 * ry) / det
    rx = x00 + a * ex + b * fx + a * b * gx - px
    ry = y00 + a * ey + b * fy + a * b * gy - py
    size2 = ex * ex + ey * ey + fx * fx + fy * fy
    ok = (rx * rx + ry * ry) <= 1e-18 * (size2 + 1e-300) and math.isfinite(a) and math.isfinite(b)
    return a, b, ok


@numba.njit(cache=True)
def _pixel_range(lo, hi, size):
    """Pixel indices whose centres `(k + 0.5) / size` lie within `[lo, hi]` (clipped)."""
    k0 = int(math.ceil(lo * size - 0.5 - 1e-9))
    k1 = int(math.floor(hi * size - 0.5 + 1e-9))
    return max(k0, 0), min(k1, size - 1)


@numba.njit(cache=True)
def _quad_pixels(nodes, q, s, size):
    """Corners of quad `(q, s)` of a node grid and the pixel box around it."""
    x00, y00 = nodes[q, s, 0], nodes[q, s, 1]
    x01, y01 = nodes[q, s + 1, 0], nodes[q, s + 1, 1]
    x10, y10 = nodes[q + 1, s, 0], nodes[q + 1, s, 1]
    x11, y11 = nodes[q + 1, s + 1, 0], nodes[q + 1, s + 1, 1]
    c0, c1 = _pixel_range(min(min(x00, x01), min(x10, x11)), max(max(x00, x01), max(x10, x11)), size)
    vmin = min(min(y00, y01), min(y10, y11))
    vmax = max(max(y00, y01), max(y10, y11))
    r0, r1 = _pixel_range(1.0 - vmax, 1.0 - vmin, size)
    return x00, y00, x01, y01, x10, y10, x11, y11, r0, r1, c0, c1


@numba.njit(cache=True)
def _cell_scan_kernel(verts, size, tol, out):
    """`out[r, c]` = id of the first cell (quad of `verts`) containing pixel centre (r, c)."""
    nr, nc = verts.shape[0] - 1, verts.shape[1] - 1
    for q in range(nr):
        for s in range(nc):
            x00, y00, x01, y01, x10, y10, x11, y11, r0, r1, c0, c1 = _quad_pixels(verts, q, s, size)
            for r in range(r0, r1 + 1):
                py = 1.0 - (r + 0.5) / size
                for c in range(c0, c1 + 1):
                    if out[r, c] >= 0:
                        continue
                    px = (c + 0.5) / size
                    a, b, ok = _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11)
                    if ok and -tol <= a <= 1.0 + tol and -tol <= b <= 1.0 + tol:
                        out[r, c] = q * nc + s


@numba.njit(cache=True)
def _dual_scan_kernel(nodes, node_ids, size, tol, out_ids, out_w, out_quad):
    """Fill each pixel with the four node ids and bilinear weights of its dual quad.

    `nodes (R, C, 2)` are the extended dual graph's positions, `node_ids (R, C)` their cell
    ids. The first quad containing a pixel centre wins; `(a, b)` are clamped to `[0, 1]`
    so the weights are ≥ 0 and sum to 1. `out_quad` gets the quad index `q * (C-1) + s`.
    """
    nr, nc = nodes.shape[0] - 1, nodes.shape[1] - 1
    for q in range(nr):
        for s in range(nc):
            x00, y00, x01, y01, x10, y10, x11, y11, r0, r1, c0, c1 = _quad_pixels(nodes, q, s, size)
            i00, i01 = node_ids[q, s], node_ids[q, s + 1]
            i10, i11 = node_ids[q + 1, s], node_ids[q + 1, s + 1]
            for r in range(r0, r1 + 1):
                py = 1.0 - (r + 0.5) / size
                for c in range(c0, c1 + 1):
                    if out_quad[r, c] >= 0:
                        continue
                    px = (c + 0.5) / size
                    a, b, ok = _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11)
                    if not ok or a < -tol or a > 1.0 + tol or b < -tol or b > 1.0 + tol:
                        continue
                    a = min(max(a, 0.0), 1.0)
                    b = min(max(b, 0.0), 1.0)
                    out_quad[r, c] = q * nc + s
                    out_ids[r, c, 0] = i00
                    out_ids[r, c, 1] = i01
                    out_ids[r, c, 2] = i10
                    out_ids[r, c, 3] = i11
                    out_w[r, c, 0] = (1.0 - a) * (1.0 - b)
                    out_w[r, c, 1] = a * (1.0 - b)
                    out_w[r, c, 2] = (1.0 - a) * b
                    out_w[r, c, 3] = a * b


@numba.njit(cache=True)
def _seg_dist2(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    dd = dx * dx + dy * dy
    t = 0.0 if dd == 0.0 else ((px - ax) * dx + (py - ay) * dy) / dd
    t = min(max(t, 0.0), 1.0)
    qx, qy = ax + t * dx - px, ay + t * dy - py
    return qx * qx + qy * qy


@numba.njit(cache=True)
def _p_ext(a, b, x00, y00, x01, y01, x10, y10, x11, y11):
    """The cell map continued outside `[0, 1]²`: bilinear where at most one of `a`, `b` is
    outside (the edge strips), linear from the corner beyond the corners (see
    `cell_coords_to_uv`); continuous and one-to-one unless the cell's sides cross far out."""
    ca = min(max(a, 0.0), 1.0)
    cb = min(max(b, 0.0), 1.0)
    ex, ey = x01 - x00, y01 - y00
    fx, fy = x10 - x00, y10 - y00
    gx, gy = x00 - x01 - x10 + x11, y00 - y01 - y10 + y11
    bx = x00 + ca * ex + cb * fx + ca * cb * gx
    by = y00 + ca * ey + cb * fy + ca * cb * gy
    da, db = a - ca, b - cb
    return (bx + (ex + cb * gx) * da + (fx + ca * gx) * db,
            by + (ey + cb * gy) * da + (fy + ca * gy) * db)


@numba.njit(cache=True)
def _inv_extended(px, py, x00, y00, x01, y01, x10, y10, x11, y11, tol):
    """Inverse of `_p_ext` for a point outside the cell: edge strips by the bilinear inverse,
    corner regions by the corner's linear map; a Newton walk on `_p_ext` if neither fits."""
    a, b, ok = _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11)
    if ok and ((-tol <= a <= 1.0 + tol) or (-tol <= b <= 1.0 + tol)):
        return a, b
    ex, ey = x01 - x00, y01 - y00
    fx, fy = x10 - x00, y10 - y00
    gx, gy = x00 - x01 - x10 + x11, y00 - y01 - y10 + y11
    for corner in range(4):
        ca, cb = float(corner % 2), float(corner // 2)
        bx = x00 + ca * ex + cb * fx + ca * cb * gx
        by = y00 + ca * ey + cb * fy + ca * cb * gy
        j11, j12 = ex + cb * gx, fx + ca * gx
        j21, j22 = ey + cb * gy, fy + ca * gy
        det = j11 * j22 - j12 * j21
        if det == 0.0:
            continue
        da = (j22 * (px - bx) - j12 * (py - by)) / det
        db = (-j21 * (px - bx) + j11 * (py - by)) / det
        if (da <= tol if ca == 0.0 else da >= -tol) and (db <= tol if cb == 0.0 else db >= -tol):
            return ca + da, cb + db
    a, b = 0.5, 0.5
    h = 1e-7
    for _ in range(50):
        qx, qy = _p_ext(a, b, x00, y00, x01, y01, x10, y10, x11, y11)
        ax, ay = _p_ext(a + h, b, x00, y00, x01, y01, x10, y10, x11, y11)
        bx, by = _p_ext(a, b + h, x00, y00, x01, y01, x10, y10, x11, y11)
        j11, j21 = (ax - qx) / h, (ay - qy) / h
        j12, j22 = (bx - qx) / h, (by - qy) / h
        det = j11 * j22 - j12 * j21
        if det == 0.0:
            break
        rx, ry = qx - px, qy - py
        a -= (j22 * rx - j12 * ry) / det
        b -= (-j21 * rx + j11 * ry) / det
    return a, b


@numba.njit(cache=True)
def _uv_to_cell_kernel(verts, pts, tol, out_cell, out_a, out_b):
    """Containing cell (or, outside all cells, the nearest by boundary distance) and (a, b)."""
    nr, nc = verts.shape[0] - 1, verts.shape[1] - 1
    for k in range(pts.shape[0]):
        px, py = pts[k, 0], pts[k, 1]
        best, best_d = -1, np.inf
        found = False
        for r in range(nr):
            for c in range(nc):
                x00, y00 = verts[r, c, 0], verts[r, c, 1]
                x01, y01 = verts[r, c + 1, 0], verts[r, c + 1, 1]
                x10, y10 = verts[r + 1, c, 0], verts[r + 1, c, 1]
                x11, y11 = verts[r + 1, c + 1, 0], verts[r + 1, c + 1, 1]
                a, b, ok = _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11)
                if ok and -tol <= a <= 1.0 + tol and -tol <= b <= 1.0 + tol:
                    out_cell[k], out_a[k], out_b[k] = r * nc + c, a, b
                    found = True
                    break
                d = min(
                    min(_seg_dist2(px, py, x00, y00, x01, y01), _seg_dist2(px, py, x01, y01, x11, y11)),
                    min(_seg_dist2(px, py, x11, y11, x10, y10), _seg_dist2(px, py, x10, y10, x00, y00)),
                )
                if d < best_d:
                    best_d, best = d, r * nc + c
            if found:
                break
        if not found:
            r, c = best // nc, best % nc
            a, b = _inv_extended(
                px, py, verts[r, c, 0], verts[r, c, 1], verts[r, c + 1, 0], verts[r, c + 1, 1],
                verts[r + 1, c, 0], verts[r + 1, c, 1], verts[r + 1, c + 1, 0],
                verts[r + 1, c + 1, 1], tol,
            )
            out_cell[k], out_a[k], out_b[k] = best, a, b


@numba.njit(cache=True)
def _dual_points_kernel(nodes, node_ids, pts, tol, out_ids, out_w):
    """`_dual_scan_kernel` for arbitrary UV points instead of pixel centres."""
    nr, nc = nodes.shape[0] - 1, nodes.shape[1] - 1
    for k in range(pts.shape[0]):
        px, py = pts[k, 0], pts[k, 1]
        done = False
        for q in range(nr):
            for s in range(nc):
                a, b, ok = _inv_bilinear(
                    px, py, nodes[q, s, 0], nodes[q, s, 1], nodes[q, s + 1, 0],
                    nodes[q, s + 1, 1], nodes[q + 1, s, 0], nodes[q + 1, s, 1],
                    nodes[q + 1, s + 1, 0], nodes[q + 1, s + 1, 1],
                )
                if not ok or a < -tol or a > 1.0 + tol or b < -tol or b > 1.0 + tol:
                    continue
                a = min(max(a, 0.0), 1.0)
                b = min(max(b, 0.0), 1.0)
                out_ids[k, 0], out_ids[k, 1] = node_ids[q, s], node_ids[q, s + 1]
                out_ids[k, 2], out_ids[k, 3] = node_ids[q + 1, s], node_ids[q + 1, s + 1]
                out_w[k, 0] = (1.0 - a) * (1.0 - b)
                out_w[k, 1] = a * (1.0 - b)
                out_w[k, 2] = (1.0 - a) * b
                out_w[k, 3] = a * b
                done = True
                break
            if done:
                break


# --------------------------------------------------------------------------------------
# Maps from a placement
# --------------------------------------------------------------------------------------


def cell_index_map(placement: Placement, size: int) -> np.ndarray:
    """`(N, N) int32`: id of the template cell holding each pixel centre, -1 outside all.

    Masked cells keep their ids; the caller decides what to do with them. A pixel on an
    edge shared by two cells goes to the one with the lower id.
    """
    out = np.full((size, size), -1, dtype=np.int32)
    verts = np.ascontiguousarray(placement.vertices, dtype=np.float64)
    _cell_scan_kernel(verts, int(size), _INSIDE_TOL, out)
    return out


def extended_dual_graph(placement: Placement) -> tuple[np.ndarray, np.ndarray]:
    """Nodes of the extended dual graph: `(rows+2, cols+2, 2)` UV and their cell ids.

    Inner nodes are the cell centres (mean of the four corners). The ghost ring is
    extrapolated linearly, `2 * edge - inner` (corners by the same rule applied twice,
    i.e. bilinear extrapolation), and each ghost takes the id of the nearest real cell.
    """
    t = placement.template
    centres = placement.cell_centres()
    rows_ext = np.concatenate(
        [2 * centres[:1] - centres[1:2], centres, 2 * centres[-1:] - centres[-2:-1]], axis=0
    )
    nodes = np.concatenate(
        [2 * rows_ext[:, :1] - rows_ext[:, 1:2], rows_ext, 2 * rows_ext[:, -1:] - rows_ext[:, -2:-1]],
        axis=1,
    )
    r = np.clip(np.arange(t.rows + 2) - 1, 0, t.rows - 1)
    c = np.clip(np.arange(t.cols + 2) - 1, 0, t.cols - 1)
    ids = (r[:, None] * t.cols + c[None, :]).astype(np.int16)
    return np.ascontiguousarray(nodes), ids


def dual_graph_weights(
    placement: Placement, size: int, return_quad: bool = False
) -> tuple[np.ndarray, ...]:
    """SPEC §3 per-pixel interpolation weights on the extended dual graph.

    Returns `cell_ids (N, N, 4) int16` and `weights (N, N, 4) float32`: the cells at the
    corners (TL, TR, BL, BR) of the dual quad holding each pixel centre and the bilinear
    weights there (≥ 0, summing to 1). Ghost nodes repeat the id of their nearest real cell,
    so one id may appear in several slots. Pixels outside the extended graph get ids -1 and
    weights 0. Masked cells are NOT dropped here: the statistics lookup drops masked or
    empty cells per scale and renormalizes the remaining weights. With `return_quad`, also
    the `(N, N) int32` index `q * (cols+1) + s` of each pixel's dual quad (-1 outside).
    """
    nodes, node_ids = extended_dual_graph(placement)
    ids = np.full((size, size, 4), -1, dtype=np.int16)
    w = np.zeros((size, size, 4), dtype=np.float32)
    quad = np.full((size, size), -1, dtype=np.int32)
    _dual_scan_kernel(nodes, node_ids, int(size), _INSIDE_TOL, ids, w, quad)
    return (ids, w, quad) if return_quad else (ids, w)


def dual_weights_at(placement: Placement, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`dual_graph_weights` at arbitrary UV points `(K, 2)`: ids `(K, 4)`, weights `(K, 4)`."""
    pts = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 2))
    nodes, node_ids = extended_dual_graph(placement)
    ids = np.full((pts.shape[0], 4), -1, dtype=np.int16)
    w = np.zeros((pts.shape[0], 4), dtype=np.float32)
    _dual_points_kernel(nodes, node_ids, pts, _INSIDE_TOL, ids, w)
    return ids, w


def uv_to_cell_coords(
    placement: Placement, uv: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell id and bilinear `(a, b)` of each UV point, `(K,)` each (for re-targeting strokes).

    A point outside every cell gets the cell whose boundary is nearest, with `(a, b)`
    extrapolated outside `[0, 1]` by the continued cell map of `cell_coords_to_uv`, so the
    round trip gives the point back (exactly, unless the point is so far out that the
    continued map folds; then approximately).
    """
    pts = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 2))
    if not np.all(np.isfinite(pts)):
        raise ValueError("uv_to_cell_coords: points must be finite")
    k = pts.shape[0]
    cell = np.zeros(k, dtype=np.int64)
    a = np.zeros(k, dtype=np.float64)
    b = np.zeros(k, dtype=np.float64)
    verts = np.ascontiguousarray(placement.vertices, dtype=np.float64)
    _uv_to_cell_kernel(verts, pts, _INSIDE_TOL, cell, a, b)
    return cell, a, b


def cell_coords_to_uv(
    placement: Placement, cell: np.ndarray, a: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """UV `(K, 2)` of bilinear coordinates `(a, b)` in the given cells of `placement`.

    Inside `[0, 1]²` this is the bilinear cell map. Outside it is continued: with one of
    `a`, `b` outside, the same bilinear formula (the cell's column/row lines extended);
    with both outside, linearly from the nearest corner along the cell's two edge
    directions there (the bilinear formula would fold back beyond the corners).
    """
    t = placement.template
    cell = np.asarray(cell, dtype=np.int64).ravel()
    if cell.size and (cell.min() < 0 or cell.max() >= t.n_cells):
        raise ValueError(f"cell ids must be in [0, {t.n_cells})")
    a = np.asarray(a, dtype=np.float64).ravel()[:, None]
    b = np.asarray(b, dtype=np.float64).ravel()[:, None]
    ca, cb = np.clip(a, 0.0, 1.0), np.clip(b, 0.0, 1.0)
    r, c = np.divmod(cell, t.cols)
    v = placement.vertices
    p00, p01, p10, p11 = v[r, c], v[r, c + 1], v[r + 1, c], v[r + 1, c + 1]
    e, f, g = p01 - p00, p10 - p00, p00 - p01 - p10 + p11
    base = p00 + ca * e + cb * f + ca * cb * g
    return base + (e + cb * g) * (a - ca) + (f + ca * g) * (b - cb)


def region_at(placement: Placement, uv: tuple[float, float] | np.ndarray) -> str | None:
    """Region label of the cell of `placement` holding the UV point (`MASKED_CELL` for a
    masked cell), or None when the point is outside every cell."""
    cell, a, b = uv_to_cell_coords(placement, np.asarray(uv, dtype=np.float64).reshape(1, 2))
    tol = 1e-6
    if not (-tol <= a[0] <= 1.0 + tol and -tol <= b[0] <= 1.0 + tol):
        return None
    return placement.template.cell_regions()[int(cell[0])]
