"""Augmenting strokes with statistics (paper §5.2; SPEC §6): the incremental synthesis engine.

For each scale s, `H_s` is every stroke's geometry where `μ_s > 0`, all strokes together,
as segments between consecutive points with `μ_s` linear along each segment. A pixel `y`
takes the soft-nearest distance and direction to `H_s` over the segments' closest points
`x_i`: `w_i ∝ exp(−(r_i² − r_min²)/σ_w²)`, terms with `r_i > r_min + 3σ_w` dropped,
`r = Σ w_i r_i`, `d = normalize(Σ w_i d_i)`, `μ = Σ w_i μ_s(x_i)`. The normal change at s is
`θ_s = μ · θ^{P(y)}_s(d, r·N_stats/N)`, a tilt towards the stroke about `a = (d_y, −d_x, 0)`.
Scales combine by summing rotation vectors (`sum`, default) or by averaging quaternions
(`paper`, §5.2 literally); the result rotates the input normal; masked texels are untouched.

The map is divided into 8×8-pixel buckets. An edit recomputes only the buckets within the
reach (statistics extent + 3σ_w) of the segments it changed, using for each bucket only the
segments that can be nearest to one of its pixels: the cost of an edit does not grow with
the number of other strokes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable

import numba
import numpy as np

from app.engine.profiles import blended_profile_value, filled_profiles, valid_cells
from app.engine.strokes import IDENTITY_CURVE, PressureCurve, Stroke, mirror_points, scale_weights, stroke_pixels
from stats_library.statistics import WrinkleStatistics

SIGMA_W = 0.5
"""σ of the soft-nearest weights, pixels (paper §5.2)."""

CUTOFF = 3.0 * SIGMA_W
"""Terms with `r_i > r_min + CUTOFF` are dropped."""

BUCKET = 8
"""Side of the buckets the map is recomputed by, pixels."""

TILE = 64
"""Side of the tiles candidate segments are gathered for, pixels (a multiple of BUCKET)."""

MODES = ("sum", "paper")


# --------------------------------------------------------------------------------------
# Stroke geometry
# --------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _simplify_kernel(xy, values, tol_px, tol_value, keep):
    """Greedy chord simplification (see `strokes.simplify_polyline`); returns the kept count."""
    n = xy.shape[0]
    keep[0] = 0
    count = 1
    start = 0
    while start < n - 1:
        end = start + 1
        while end + 1 < n:
            b = end + 1
            dx = xy[b, 0] - xy[start, 0]
            dy = xy[b, 1] - xy[start, 1]
            length2 = dx * dx + dy * dy
            fits = True
            for i in range(start + 1, b):
                rx = xy[i, 0] - xy[start, 0]
                ry = xy[i, 1] - xy[start, 1]
                if length2 <= 1e-24:
                    t = 0.0
                    dist = math.sqrt(rx * rx + ry * ry)
                else:
                    t = (rx * dx + ry * dy) / length2
                    dist = abs(rx * dy - ry * dx) / math.sqrt(length2)
                if t < 0.0 or t > 1.0 or dist > tol_px:
                    fits = False
                    break
                for k in range(values.shape[1]):
                    lin = values[start, k] + t * (values[b, k] - values[start, k])
                    if abs(values[i, k] - lin) > tol_value:
                        fits = False
                        break
                if not fits:
                    break
            if not fits:
                break
            end = b
        keep[count] = end
        count += 1
        start = end
    return count


def polyline_segments(xy: np.ndarray, mu: np.ndarray, tol_px: float = 0.02, tol_value: float = 0.002) -> np.ndarray:
    """Segments `(S, m, 6)` rows `(ax, ay, bx, by, μa, μb)` of a polyline in pixels `(col, row)`.

    Points within `tol_px` of a chord (and whose μ are linear within `tol_value`) are merged
    away first: the same curve to well below a pixel, with fewer segments. A single point
    gives one zero-length segment.
    """
    xy = np.ascontiguousarray(xy, dtype=np.float64)
    mu = np.ascontiguousarray(mu, dtype=np.float64)
    if len(xy) == 1:
        idx = np.array([0, 0])
    else:
        keep = np.empty(len(xy), dtype=np.int64)
        idx = keep[:_simplify_kernel(xy, mu, tol_px, tol_value, keep)]
    a, b = idx[:-1], idx[1:]
    out = np.empty((len(a), mu.shape[1], 6), dtype=np.float64)
    out[:, :, 0] = xy[a, 0, None]
    out[:, :, 1] = xy[a, 1, None]
    out[:, :, 2] = xy[b, 0, None]
    out[:, :, 3] = xy[b, 1, None]
    out[:, :, 4] = mu[a]
    out[:, :, 5] = mu[b]
    return out


def stroke_geometry(stroke: Stroke, size: int, n_scales: int, curve: PressureCurve = IDENTITY_CURVE,
                    mode: str = "sum", placement=None) -> list[np.ndarray]:
    """Per scale, the stroke's segments `(S_s, 6)` where `μ_s > 0` at an end (gain folded into μ).

    A mirrored stroke (brush `mirror`) adds its reflection about the face's midline.
    """
    if not stroke.visible or len(stroke.points) == 0:
        return [np.empty((0, 6)) for _ in range(n_scales)]
    mu = scale_weights(stroke.points[:, 2], n_scales, curve, mode) * stroke.gain
    polylines = [stroke.points[:, :2]]
    if stroke.mirror and placement is not None:
        polylines.append(mirror_points(stroke.points[:, :2], placement))
    parts = [polyline_segments(stroke_pixels(uv, size), mu) for uv in polylines]
    segs = np.concatenate(parts, axis=0)
    return [np.ascontiguousarray(segs[(segs[:, s, 4] > 0) | (segs[:, s, 5] > 0), s]) for s in range(n_scales)]


# --------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------


@numba.njit(cache=True, inline="always")
def _closest(px, py, seg):
    """Squared distance from (px, py) to a segment and the closest point's parameter t."""
    ax, ay, bx, by = seg[0], seg[1], seg[2], seg[3]
    dx = bx - ax
    dy = by - ay
    length2 = dx * dx + dy * dy
    t = 0.0
    if length2 > 0.0:
        t = ((px - ax) * dx + (py - ay) * dy) / length2
        t = min(max(t, 0.0), 1.0)
    qx = ax + t * dx - px
    qy = ay + t * dy - py
    return qx * qx + qy * qy, t


@numba.njit(cache=True, parallel=True)
def _mark_buckets_kernel(segs, reach, n_brows, n_bcols, bucket, out):
    """Buckets whose pixel centres may lie within `reach` of any of `segs`."""
    half = (bucket - 1) * 0.70710678118654757
    for k in numba.prange(segs.shape[0]):
        seg = segs[k]
        lo_c = min(seg[0], seg[2]) - reach
        hi_c = max(seg[0], seg[2]) + reach
        lo_r = min(seg[1], seg[3]) - reach
        hi_r = max(seg[1], seg[3]) + reach
        j0 = max(int(math.floor(lo_c / bucket)), 0)
        j1 = min(int(math.floor(hi_c / bucket)), n_bcols - 1)
        i0 = max(int(math.floor(lo_r / bucket)), 0)
        i1 = min(int(math.floor(hi_r / bucket)), n_brows - 1)
        for i in range(i0, i1 + 1):
            cy = i * bucket + 0.5 * (bucket - 1)
            for j in range(j0, j1 + 1):
                cx = j * bucket + 0.5 * (bucket - 1)
                d2, _ = _closest(cx, cy, seg)
                if math.sqrt(d2) - half <= reach:
                    out[i, j] = True


@numba.njit(cache=True)
def _tile_candidates_kernel(segs, alive, reach, n_trows, n_tcols, tile, tiles_wanted):
    """CSR lists of the live segments whose reach overlaps each wanted tile."""
    n_tiles = n_trows * n_tcols
    counts = np.zeros(n_tiles + 1, dtype=np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            offsets = np.cumsum(counts)
            fill = offsets[:-1].copy()
            ids = np.empty(offsets[-1], dtype=np.int64)
        for k in range(segs.shape[0]):
            if not alive[k]:
                continue
            seg = segs[k]
            j0 = max(int(math.floor((min(seg[0], seg[2]) - reach) / tile)), 0)
            j1 = min(int(math.floor((max(seg[0], seg[2]) + reach) / tile)), n_tcols - 1)
            i0 = max(int(math.floor((min(seg[1], seg[3]) - reach) / tile)), 0)
            i1 = min(int(math.floor((max(seg[1], seg[3]) + reach) / tile)), n_trows - 1)
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    t = i * n_tcols + j
                    if not tiles_wanted[t]:
                        continue
                    if pass_ == 0:
                        counts[t + 1] += 1
                    else:
                        ids[fill[t]] = k
                        fill[t] += 1
    return offsets, ids


@numba.njit(cache=True, parallel=True)
def _scale_kernel(buckets, bucket, tile_per_row, tile_offsets, tile_ids, segs, changed, full, reach, mask,
                  cell_ids, weights, profiles, valid, s, extent_stats, ratio, omega, nearest):
    """ω_s = θ_s·a for the pixels of the given buckets (SPEC §6, one scale).

    Unless `full`, a pixel is recomputed only if one of the `changed` segments (added or
    removed) lies within `min(r_min, reach) + 3σ_w` of it, `r_min` being its distance to the
    nearest segment before the change (`nearest`, kept up to date): otherwise the change
    cannot reach its soft-nearest terms and its ω_s stays as it was.
    """
    size = mask.shape[0]
    half = (bucket - 1) * 0.70710678118654757
    sigma2 = 0.25
    for b in numba.prange(buckets.shape[0]):
        bi, bj = buckets[b, 0], buckets[b, 1]
        r_lo, r_hi = bi * bucket, min((bi + 1) * bucket, size)
        c_lo, c_hi = bj * bucket, min((bj + 1) * bucket, size)
        cy = bi * bucket + 0.5 * (bucket - 1)
        cx = bj * bucket + 0.5 * (bucket - 1)
        redo = np.ones((bucket, bucket), dtype=np.bool_)
        if not full:
            near = np.empty(changed.shape[0], dtype=np.int64)
            n_near = 0
            for q in range(changed.shape[0]):
                d2, _ = _closest(cx, cy, changed[q])
                if math.sqrt(d2) - half <= reach + CUTOFF:
                    near[n_near] = q
                    n_near += 1
            any_redo = False
            for r in range(r_lo, r_hi):
                for c in range(c_lo, c_hi):
                    dc2 = np.inf
                    for q in range(n_near):
                        d2, _ = _closest(np.float64(c), np.float64(r), changed[near[q]])
                        dc2 = min(dc2, d2)
                    bound = min(np.float64(nearest[r, c]), reach) + CUTOFF
                    redo[r - r_lo, c - c_lo] = dc2 <= bound * bound
                    any_redo = any_redo or redo[r - r_lo, c - c_lo]
            if not any_redo:
                continue
        tile = (bi * bucket // TILE) * tile_per_row + (bj * bucket // TILE)
        cand = tile_ids[tile_offsets[tile]:tile_offsets[tile + 1]]
        centre_d = np.empty(cand.shape[0], dtype=np.float64)
        upper = np.inf
        for q in range(cand.shape[0]):
            d2, _ = _closest(cx, cy, segs[cand[q]])
            centre_d[q] = math.sqrt(d2)
            upper = min(upper, centre_d[q] + half)
        limit = min(upper, reach) + CUTOFF
        kept = np.empty(cand.shape[0], dtype=np.int64)
        nk = 0
        for q in range(cand.shape[0]):
            if centre_d[q] - half <= limit:
                kept[nk] = cand[q]
                nk += 1
        dist2 = np.empty(nk, dtype=np.float64)
        param = np.empty(nk, dtype=np.float64)
        for r in range(r_lo, r_hi):
            for c in range(c_lo, c_hi):
                if not redo[r - r_lo, c - c_lo]:
                    continue
                omega[r, c, 0] = 0.0
                omega[r, c, 1] = 0.0
                nearest[r, c] = np.inf
                if nk == 0 or not mask[r, c]:
                    continue
                px = np.float64(c)
                py = np.float64(r)
                rmin2 = np.inf
                for q in range(nk):
                    d2, t = _closest(px, py, segs[kept[q]])
                    dist2[q] = d2
                    param[q] = t
                    rmin2 = min(rmin2, d2)
                rmin = math.sqrt(rmin2)
                nearest[r, c] = rmin
                if rmin > reach:
                    continue
                lim2 = (rmin + CUTOFF) * (rmin + CUTOFF)
                sw = 0.0
                swr = 0.0
                sdc = 0.0
                sdr = 0.0
                smu = 0.0
                for q in range(nk):
                    d2 = dist2[q]
                    if d2 > lim2:
                        continue
                    seg = segs[kept[q]]
                    t = param[q]
                    w = math.exp(-(d2 - rmin2) / sigma2)
                    ri = math.sqrt(d2)
                    sw += w
                    swr += w * ri
                    if ri > 0.0:
                        sdc += w * (px - (seg[0] + t * (seg[2] - seg[0]))) / ri
                        sdr += w * (py - (seg[1] + t * (seg[3] - seg[1]))) / ri
                    smu += w * (seg[4] + t * (seg[5] - seg[4]))
                rr = swr / sw
                mu = smu / sw
                dl = math.sqrt(sdc * sdc + sdr * sdr)
                if dl > 0.0:
                    dx = sdc / dl
                    dy = -sdr / dl
                else:
                    dx = 1.0
                    dy = 0.0
                theta = mu * blended_profile_value(profiles, valid, s, cell_ids[r, c], weights[r, c], dx, dy,
                                                   rr * ratio, extent_stats)
                omega[r, c, 0] = theta * dy
                omega[r, c, 1] = -theta * dx


@numba.njit(cache=True, inline="always")
def _rotate(n0, n1, n2, kx, ky, angle):
    """Rodrigues rotation of n about the in-plane unit axis (kx, ky, 0)."""
    ca = math.cos(angle)
    sa = math.sin(angle)
    cx = ky * n2
    cy = -kx * n2
    cz = kx * n1 - ky * n0
    dot = kx * n0 + ky * n1
    return (n0 * ca + cx * sa + kx * dot * (1.0 - ca),
            n1 * ca + cy * sa + ky * dot * (1.0 - ca),
            n2 * ca + cz * sa)


@numba.njit(cache=True, parallel=True)
def _compose_kernel(buckets, bucket, mask, normals, omega, gain, paper, out):
    """Output normals of the given buckets from the per-scale rotation vectors."""
    size = mask.shape[0]
    m = omega.shape[0]
    for b in numba.prange(buckets.shape[0]):
        bi, bj = buckets[b, 0], buckets[b, 1]
        for r in range(bi * bucket, min((bi + 1) * bucket, size)):
            for c in range(bj * bucket, min((bj + 1) * bucket, size)):
                n0 = np.float64(normals[r, c, 0])
                n1 = np.float64(normals[r, c, 1])
                n2 = np.float64(normals[r, c, 2])
                if mask[r, c]:
                    if paper:
                        qw = 0.0
                        qx = 0.0
                        qy = 0.0
                        for s in range(m):
                            wx = gain * omega[s, r, c, 0]
                            wy = gain * omega[s, r, c, 1]
                            ang = math.sqrt(wx * wx + wy * wy)
                            qw += math.cos(0.5 * ang)
                            if ang > 0.0:
                                qx += math.sin(0.5 * ang) * wx / ang
                                qy += math.sin(0.5 * ang) * wy / ang
                        vl = math.sqrt(qx * qx + qy * qy)
                        if vl > 0.0:
                            angle = 2.0 * math.atan2(vl, qw)
                            n0, n1, n2 = _rotate(n0, n1, n2, qx / vl, qy / vl, angle)
                    else:
                        wx = 0.0
                        wy = 0.0
                        for s in range(m):
                            wx += omega[s, r, c, 0]
                            wy += omega[s, r, c, 1]
                        wx *= gain
                        wy *= gain
                        angle = math.sqrt(wx * wx + wy * wy)
                        if angle > 0.0:
                            n0, n1, n2 = _rotate(n0, n1, n2, wx / angle, wy / angle, angle)
                out[r, c, 0] = n0
                out[r, c, 1] = n1
                out[r, c, 2] = n2


# --------------------------------------------------------------------------------------
# The incremental state
# --------------------------------------------------------------------------------------


class _SegmentTable:
    """All strokes' segments of one scale, with lazy deletion."""

    def __init__(self) -> None:
        self.segs = np.empty((64, 6), dtype=np.float64)
        self.alive = np.zeros(64, dtype=np.bool_)
        self.count = 0
        self.live = 0

    def add(self, segs: np.ndarray) -> np.ndarray:
        n = len(segs)
        if self.count + n > len(self.segs):
            cap = max(2 * len(self.segs), self.count + n)
            grown = np.empty((cap, 6), dtype=np.float64)
            grown[:self.count] = self.segs[:self.count]
            alive = np.zeros(cap, dtype=np.bool_)
            alive[:self.count] = self.alive[:self.count]
            self.segs, self.alive = grown, alive
        idx = np.arange(self.count, self.count + n)
        self.segs[idx] = segs
        self.alive[idx] = True
        self.count += n
        self.live += n
        return idx

    def remove(self, idx: np.ndarray) -> None:
        self.alive[idx] = False
        self.live -= len(idx)

    def view(self) -> tuple[np.ndarray, np.ndarray]:
        return self.segs[:self.count], self.alive[:self.count]


@dataclasses.dataclass
class Change:
    """What an edit recomputed: the bounding box `(r0, r1, c0, c1)` (exclusive ends) and the
    number of texels whose normal changed."""

    box: tuple[int, int, int, int] | None
    texels: int


class Synthesizer:
    """Synthesis state for one face and one statistics entry (SPEC §6 "Incremental").

    `output` holds the current normal map. `add`, `replace` and `remove` edit strokes and
    recompute only the texels within reach of what changed; an in-progress stroke is simply
    replaced as it grows (only its tail changes). Statistics from a map of another size are
    looked up at `r·N_stats/N`.
    """

    def __init__(self, normals: np.ndarray, mask: np.ndarray, stats: WrinkleStatistics, placement,
                 mode: str = "sum", gain: float = 1.0, curve: PressureCurve = IDENTITY_CURVE,
                 dual_weights: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        from app.engine.template import dual_graph_weights

        if mode not in MODES:
            raise ValueError(f"unknown synthesis mode '{mode}' (use {' or '.join(MODES)})")
        if placement.template.id != stats.template_id:
            raise ValueError(f"statistics use template '{stats.template_id}' but the face is placed with "
                             f"'{placement.template.id}'")
        self.size = int(normals.shape[0])
        self.input = np.ascontiguousarray(normals, dtype=np.float32)
        self.mask = np.ascontiguousarray(mask, dtype=np.bool_)
        self.output = self.input.copy()
        self.placement = placement
        self.mode = mode
        self.gain = float(gain)
        self.curve = curve
        self.n_scales = 0
        self._take_statistics(stats)
        ids, weights = dual_weights if dual_weights is not None else dual_graph_weights(placement, self.size)
        self.cell_ids = np.ascontiguousarray(ids, dtype=np.int16)
        self.weights = np.ascontiguousarray(weights, dtype=np.float32)
        self.tables = [_SegmentTable() for _ in range(self.n_scales)]
        self.strokes: dict[str, Stroke] = {}
        self._geometry: dict[str, list[np.ndarray]] = {}
        self._slots: dict[str, list[np.ndarray]] = {}
        self.n_brows = -(-self.size // BUCKET)
        self.n_trows = -(-self.size // TILE)

    # ---- editing -------------------------------------------------------------------

    def add(self, stroke: Stroke) -> Change:
        """Add a stroke (or replace the one with its id)."""
        return self.replace(stroke)

    def replace(self, stroke: Stroke) -> Change:
        """Add or edit a stroke; only the segments that differ from its old geometry are redone."""
        stroke.validate()
        old = self._geometry.get(stroke.id)
        new = stroke_geometry(stroke, self.size, self.n_scales, self.curve, self.mode, self.placement)
        self.strokes[stroke.id] = stroke
        changed = []
        for s in range(self.n_scales):
            before = old[s] if old is not None else np.empty((0, 6))
            keep = _common_prefix(before, new[s])
            changed.append(np.concatenate([before[keep:], new[s][keep:]]))
            self._swap_segments(stroke.id, s, keep, new[s])
        self._geometry[stroke.id] = new
        return self._recompute(changed)

    def remove(self, stroke_id: str) -> Change:
        """Remove a stroke; unknown ids change nothing."""
        if stroke_id not in self.strokes:
            return Change(None, 0)
        old = self._geometry.pop(stroke_id)
        for s in range(self.n_scales):
            self.tables[s].remove(self._slots[stroke_id][s])
        del self._slots[stroke_id]
        del self.strokes[stroke_id]
        return self._recompute(old)

    def set_strokes(self, strokes: Iterable[Stroke]) -> Change:
        """Replace all strokes and re-synthesize from scratch."""
        self.strokes = {}
        self._geometry = {}
        self._slots = {}
        self.tables = [_SegmentTable() for _ in range(self.n_scales)]
        for stroke in strokes:
            stroke.validate()
            self.strokes[stroke.id] = stroke
            geometry = stroke_geometry(stroke, self.size, self.n_scales, self.curve, self.mode, self.placement)
            self._geometry[stroke.id] = geometry
            self._slots[stroke.id] = [self.tables[s].add(geometry[s]) for s in range(self.n_scales)]
        return self.resynthesize()

    def set_segments(self, per_scale: list[np.ndarray]) -> Change:
        """Replace all geometry by raw `H_s` segments `(S_s, 6)` per scale (no strokes), e.g. an
        example's own center-lines for the self-reconstruction benchmark, and re-synthesize."""
        self.strokes, self._geometry, self._slots = {}, {}, {}
        self.tables = [_SegmentTable() for _ in range(self.n_scales)]
        for s, segs in enumerate(per_scale):
            self.tables[s].add(np.ascontiguousarray(segs, dtype=np.float64).reshape(-1, 6))
        return self.resynthesize()

    def set_parameters(self, gain: float | None = None, mode: str | None = None,
                       curve: PressureCurve | None = None) -> Change:
        """Change the global gain, the combination mode or the pressure curve."""
        if mode is not None and mode not in MODES:
            raise ValueError(f"unknown synthesis mode '{mode}' (use {' or '.join(MODES)})")
        geometry_changes = (mode is not None and mode != self.mode) or (curve is not None and curve != self.curve)
        self.gain = self.gain if gain is None else float(gain)
        self.mode = mode or self.mode
        self.curve = curve or self.curve
        if geometry_changes:
            return self.set_strokes(list(self.strokes.values()))
        everything = self._all_buckets()
        self._compose(everything)
        return self._change(everything)

    def set_statistics(self, stats: WrinkleStatistics) -> Change:
        """Synthesize the same strokes with another statistics entry (same template), from scratch."""
        if stats.template_id != self.placement.template.id:
            raise ValueError(f"statistics use template '{stats.template_id}' but the face is placed with "
                             f"'{self.placement.template.id}'")
        self._take_statistics(stats)
        return self.set_strokes(list(self.strokes.values()))

    def resynthesize(self) -> Change:
        """Recompute every texel from all strokes."""
        everything = self._all_buckets()
        for s in range(self.n_scales):
            segs, alive = self.tables[s].view()
            if alive.any():
                self._scale_update(s, everything)
            else:
                self.omega[s] = 0.0
                self.nearest[s] = np.inf
        self._compose(everything)
        return self._change(everything)

    # ---- internals -----------------------------------------------------------------

    def _take_statistics(self, stats: WrinkleStatistics) -> None:
        """Lookup tables of `stats`; the per-scale buffers are (re)allocated when the scale count changes."""
        self.stats = stats
        self.profiles = filled_profiles(stats.theta, stats.lines)
        self.valid = valid_cells(stats.lines, stats.masked_cells)
        self.ratio = stats.resolution / self.size
        self.extent_stats = np.asarray(stats.extent, dtype=np.float64)
        self.reach = self.extent_stats / self.ratio + CUTOFF
        if stats.n_scales != self.n_scales:
            self.n_scales = stats.n_scales
            self.omega = np.empty((self.n_scales, self.size, self.size, 2), dtype=np.float32)
            self.omega.fill(0.0)  # touch every page now, not during the first strokes
            self.nearest = np.empty((self.n_scales, self.size, self.size), dtype=np.float32)
            self.nearest.fill(np.inf)

    def _swap_segments(self, stroke_id: str, s: int, keep: int, segs: np.ndarray) -> None:
        slots = self._slots.setdefault(stroke_id, [np.empty(0, dtype=np.int64) for _ in range(self.n_scales)])
        self.tables[s].remove(slots[s][keep:])
        slots[s] = slots[s][:keep]
        if self.tables[s].count - self.tables[s].live > max(4096, 2 * self.tables[s].live):
            self._compact(s)
        slots[s] = np.concatenate([slots[s], self.tables[s].add(segs[keep:])]).astype(np.int64)

    def _compact(self, s: int) -> None:
        """Drop dead segments of scale s and renumber every stroke's slots."""
        segs, alive = self.tables[s].view()
        new_index = np.cumsum(alive) - 1
        fresh = _SegmentTable()
        fresh.add(segs[alive])
        self.tables[s] = fresh
        for slots in self._slots.values():
            slots[s] = new_index[slots[s]]

    def _all_buckets(self) -> np.ndarray:
        grid = np.ones((self.n_brows, self.n_brows), dtype=np.bool_)
        return np.argwhere(grid).astype(np.int64)

    def _recompute(self, changed: list[np.ndarray]) -> Change:
        union = np.zeros((self.n_brows, self.n_brows), dtype=np.bool_)
        for s, segs in enumerate(changed):
            if len(segs) == 0:
                continue
            marks = np.zeros((self.n_brows, self.n_brows), dtype=np.bool_)
            _mark_buckets_kernel(np.ascontiguousarray(segs, dtype=np.float64), float(self.reach[s]),
                                 self.n_brows, self.n_brows, BUCKET, marks)
            buckets = np.argwhere(marks).astype(np.int64)
            self._scale_update(s, buckets, segs)
            union |= marks
        buckets = np.argwhere(union).astype(np.int64)
        if len(buckets):
            self._compose(buckets)
        return self._change(buckets)

    def _scale_update(self, s: int, buckets: np.ndarray, changed: np.ndarray | None = None) -> None:
        """Recompute scale s in `buckets`: every pixel, or with `changed` segments only the
        pixels they can reach."""
        if len(buckets) == 0:
            return
        segs, alive = self.tables[s].view()
        per_tile = TILE // BUCKET
        wanted = np.zeros(self.n_trows * self.n_trows, dtype=np.bool_)
        wanted[(buckets[:, 0] // per_tile) * self.n_trows + buckets[:, 1] // per_tile] = True
        offsets, ids = _tile_candidates_kernel(np.ascontiguousarray(segs), np.ascontiguousarray(alive),
                                               float(self.reach[s]), self.n_trows, self.n_trows, TILE, wanted)
        full = changed is None
        changed = np.empty((0, 6)) if full else np.ascontiguousarray(changed, dtype=np.float64)
        _scale_kernel(buckets, BUCKET, self.n_trows, offsets, ids, np.ascontiguousarray(segs), changed, full,
                      float(self.reach[s]), self.mask, self.cell_ids, self.weights, self.profiles, self.valid, s,
                      float(self.extent_stats[s]), float(self.ratio), self.omega[s], self.nearest[s])

    def _compose(self, buckets: np.ndarray) -> None:
        _compose_kernel(buckets, BUCKET, self.mask, self.input, self.omega, self.gain, self.mode == "paper",
                        self.output)

    def _change(self, buckets: np.ndarray) -> Change:
        if len(buckets) == 0:
            return Change(None, 0)
        r0, c0 = buckets.min(axis=0) * BUCKET
        r1, c1 = np.minimum((buckets.max(axis=0) + 1) * BUCKET, self.size)
        return Change((int(r0), int(r1), int(c0), int(c1)), int(len(buckets)) * BUCKET * BUCKET)


def _common_prefix(a: np.ndarray, b: np.ndarray) -> int:
    """Number of leading rows two segment arrays share exactly."""
    n = min(len(a), len(b))
    if n == 0:
        return 0
    same = np.all(a[:n] == b[:n], axis=1)
    return n if same.all() else int(np.argmin(same))


def synthesize(normals: np.ndarray, mask: np.ndarray, stats: WrinkleStatistics, placement, strokes: Iterable[Stroke],
               mode: str = "sum", gain: float = 1.0, curve: PressureCurve = IDENTITY_CURVE) -> np.ndarray:
    """The output normal map of a face with the given strokes (from scratch)."""
    engine = Synthesizer(normals, mask, stats, placement, mode=mode, gain=gain, curve=curve)
    engine.set_strokes(strokes)
    return engine.output
