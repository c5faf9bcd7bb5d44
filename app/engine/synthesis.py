"""Augmenting strokes with statistics (paper §5.2): the incremental synthesis engine.

For each scale s and each wrinkle (a stroke, or its mirror image), a pixel `y` takes the
soft-nearest distance and direction to the wrinkle's segments (§5.2: `w_i ∝ exp(−(r_i² −
r_min²)/σ_w²)`, terms with `r_i > r_min + 3σ_w` dropped, `r = Σ w_i r_i`, `d = normalize(Σ
w_i d_i)`), and the wrinkle tilts the normal by `θ_s = μ · θ^{P(y)}_s(d, r·N_stats/N)`
towards itself, about `a = (d_y, −d_x, 0)`. How wrinkles and scales combine is the mode:

- `sum` (default): the rotation vectors of all wrinkles and all scales add up, as the slopes
  of nearby furrows add (paper Fig. 10), so a single stroke reproduces the example's
  multi-scale profile and neighbouring strokes never crease where one takes over. Sketchy
  strokes of one wrinkle (near-coincident, near-parallel) are counted once: along each
  stroke, its coverage is divided by the coverage of all strokes lying with it, beyond 1
  (`duplicate_coverage`). Wrinkles fade in and out at their ends over a length tied to the
  scale, and over the brush's taper on top; the direction follows the stroke's smoothed tangent; the
  profile is read with a C¹ interpolation in `r`; and each wrinkle is box-filtered (2×2
  samples) on the texels that straddle its centre-line.
- `paper`: §5.2 literally: within a scale the soft-nearest runs over all strokes together
  (the nearest takes over), the quaternions of the scales are averaged, no fades, no
  filtering.

In `sum` mode every wrinkle's contribution is independent of the others, so an edit adds the
difference between a changed wrinkle's new and old contribution, only on the pixels within
reach (statistics extent + 3σ_w) of the segments that changed — the edited stroke's and those
of the strokes whose coverage it changes: its per-pixel work does not depend on the number of
other strokes (the bookkeeping visits each once). `paper` mode recomputes those pixels from
all strokes.
"""

from __future__ import annotations

import dataclasses
import functools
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

SUBSAMPLE = 0.25
"""Offset of the 2×2 box-filter samples of texels near a centre-line, pixels."""

ANTIALIAS_RADIUS = 1.5
"""Texels whose centre is nearer than this to a wrinkle's centre-line are box-filtered."""

PAD = CUTOFF + SUBSAMPLE * math.sqrt(2.0)
"""How far beyond a scale's reach a segment can still change a texel."""

BUCKET = 8
"""Side of the buckets the map is recomputed by, in lattice nodes."""

TILE_BUCKETS = 8
"""Side of the tiles candidate segments are gathered for, in buckets."""

LATTICE_PER_SIGMA = 1.0 / 3.0
"""Scale s is evaluated on nodes `max(1, ⌊σ_{s−1}/3⌋)` pixels apart and interpolated
bilinearly: its profile is smooth over σ_{s−1} (it is traced on the band between σ_{s−1} and
σ_s), and continued oddly through the centre-line its rotation field is smooth everywhere."""

FADE_PER_SIGMA = 2.0
FADE_MIN_PX = 8.0
"""A wrinkle fades in and out over `max(FADE_MIN_PX, FADE_PER_SIGMA·σ_s)` pixels at each end."""

TANGENT_HALF_WINDOW_PX = 1.5
"""A stroke's direction at a point is the chord over ± this arc length (pen jitter smoothed)."""

MAX_SEGMENT_PX = 16.0
"""Longest segment kept by the simplification, so a growing stroke changes only its tail."""

DUPLICATE_RADIUS_PER_SIGMA = 1.0
DUPLICATE_RADIUS_MAX_AT_1024 = 8.0
DUPLICATE_CUTOFF = 3.0
DUPLICATE_MIN_COS = math.cos(math.radians(30.0))
COVERAGE_KNEE = 0.5
"""Strokes within ~`ρ_s = σ_s` (at most 8 px at N = 1024: sketchy strokes of one wrinkle lie a
few pixels apart whatever its scale) of each other (weight `exp(−δ²/ρ_s²)`, lowered to reach 0
at `DUPLICATE_CUTOFF·ρ_s`) whose directions agree (weight 1 when parallel, a smoothstep to
0 at 30°) are one wrinkle: their coverage adds up to 1 as it is and beyond 1 is divided
out, with a quadratic knee of this width so the result stays smooth. Strokes crossing at
more than 30°, or further apart than 3ρ_s, never interact."""

MODES = ("sum", "paper")

NEGLIGIBLE = 1e-6
"""Rotations below this (radians, before the gain) leave a normal as it is: what edits that
cancel out leave behind in the float32 rotation buffers, so a face whose strokes are all
removed is exactly the face it was."""

# Columns of a segment row.
AX, AY, BX, BY, CA, CB, TAX, TAY, TBX, TBY, GAIN, GROUP = range(12)
N_COLUMNS = 12


# --------------------------------------------------------------------------------------
# Stroke geometry
# --------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _simplify_kernel(xy, values, tol_px, tol_value, max_len, keep):
    """Greedy chord simplification with segments no longer than `max_len`; returns the kept count."""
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
            if length2 > max_len * max_len:
                break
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


def simplified(xy: np.ndarray, values: np.ndarray, tol_px: float = 0.05, tol_value: float = 0.01,
               max_len: float = MAX_SEGMENT_PX) -> np.ndarray:
    """Indices of the polyline points kept when merging away those within `tol_px` of a chord
    whose values are linear within `tol_value`: the same curve to well below a pixel (the
    soft-nearest smooths over σ_w = 0.5 px anyway), coverage within 1 %, tangents within 0.01."""
    if len(xy) <= 2:
        return np.arange(len(xy))
    keep = np.empty(len(xy), dtype=np.int64)
    count = _simplify_kernel(np.ascontiguousarray(xy, dtype=np.float64),
                             np.ascontiguousarray(values, dtype=np.float64), tol_px, tol_value, max_len, keep)
    return keep[:count]


def smoothstep(x: np.ndarray) -> np.ndarray:
    """`3x² − 2x³` on [0, 1], clamped: a C¹ ramp."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def end_fade(arc: np.ndarray, total: float, start, end) -> np.ndarray:
    """Fade-in over `start` and fade-out over `end` pixels of arc length (C¹ ramps; arrays of
    lengths broadcast against `arc`); on a stroke shorter than both, the lengths shrink in
    proportion."""
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    both = start + end
    shrink = np.where(both > total, total / np.where(both > 0, both, 1.0), 1.0)
    start, end = start * shrink, end * shrink
    rise = np.where(start > 0, smoothstep(arc / np.where(start > 0, start, 1.0)), 1.0)
    fall = np.where(end > 0, smoothstep((total - arc) / np.where(end > 0, end, 1.0)), 1.0)
    return rise * fall


def densified(xy: np.ndarray, values: np.ndarray, spacing: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The polyline without repeated points and with points at most `spacing` apart (values
    interpolated along the arc): `(xy (K, 2), values (K, C), arc (K,))`."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    values = np.asarray(values, dtype=np.float64).reshape(len(xy), -1)
    step = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
    keep = np.concatenate([[True], step > 1e-9])
    xy, values = xy[keep], values[keep]
    arc = np.concatenate([[0.0], np.cumsum(step[step > 1e-9])])
    gaps = np.ceil(np.diff(arc) / spacing).astype(np.int64)
    if len(gaps) == 0 or gaps.max() <= 1:
        return xy, values, arc
    seg = np.repeat(np.arange(len(gaps)), gaps)
    k = np.arange(len(seg)) - np.repeat(np.cumsum(gaps) - gaps, gaps)
    at = np.concatenate([arc[seg] + (arc[seg + 1] - arc[seg]) * k / gaps[seg], arc[-1:]])
    return (np.column_stack([np.interp(at, arc, xy[:, 0]), np.interp(at, arc, xy[:, 1])]),
            np.column_stack([np.interp(at, arc, values[:, k]) for k in range(values.shape[1])]), at)


def tangents(xy: np.ndarray, arc: np.ndarray) -> np.ndarray:
    """Unit tangents `(K, 2)`: the chord over ± `TANGENT_HALF_WINDOW_PX` of arc length (zero
    for a single point)."""
    if len(xy) < 2:
        return np.zeros((len(xy), 2))
    lo = np.clip(arc - TANGENT_HALF_WINDOW_PX, 0.0, arc[-1])
    hi = np.clip(arc + TANGENT_HALF_WINDOW_PX, 0.0, arc[-1])
    chord = np.column_stack([np.interp(hi, arc, xy[:, k]) - np.interp(lo, arc, xy[:, k]) for k in range(2)])
    length = np.hypot(chord[:, 0], chord[:, 1])
    return chord / np.where(length > 0, length, 1.0)[:, None]


def _bbox(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([xy.min(axis=0), xy.max(axis=0)]) if len(xy) else np.array([np.inf, np.inf, -np.inf, -np.inf])


@dataclasses.dataclass(frozen=True, eq=False)
class Wrinkle:
    """One wrinkle's centre-line in pixels `(col, row)`, densified to 1 px: points, tangents and
    per scale the coverage `μ_s(pressure) × end fades` (before duplicates are divided out)."""

    xy: np.ndarray
    tangents: np.ndarray
    coverage: np.ndarray
    gain: float
    group: int

    @functools.cached_property
    def box(self) -> np.ndarray:
        """`(min x, min y, max x, max y)` of its points."""
        return _bbox(self.xy)

    @functools.cached_property
    def scales(self) -> np.ndarray:
        """`(m,)` bool: the scales it has coverage at."""
        return self.coverage.max(axis=0, initial=0.0) > 0.0


def stroke_wrinkles(stroke: Stroke, size: int, n_scales: int, curve: PressureCurve = IDENTITY_CURVE,
                    mode: str = "sum", placement=None, fades: np.ndarray | None = None, group: int = 0,
                    open_end: bool = False) -> list[Wrinkle]:
    """The wrinkles of a stroke: itself and, with brush `mirror`, its reflection about the
    face's midline (group `group + 1`). `fades[s]` is the fade length at scale s in pixels
    (None: none); the brush taper (UV units) is a second fade on top; `open_end` leaves the end
    unfaded (a stroke still being drawn). In `paper`
    mode there are no fades and no tangents (the kernel then uses the geometric direction), and
    the kernels take all wrinkles as one."""
    if not stroke.visible or len(stroke.points) == 0:
        return []
    paper = mode == "paper"
    polylines = [stroke.points[:, :2]]
    if stroke.mirror and placement is not None:
        polylines.append(mirror_points(stroke.points[:, :2], placement))
    taper_start, taper_end = (float(t) * size for t in stroke.taper)
    out = []
    for k, uv in enumerate(polylines):
        xy, pressure, arc = densified(stroke_pixels(uv, size), stroke.points[:, 2])
        coverage = scale_weights(pressure[:, 0], n_scales, curve, mode)
        total = float(arc[-1])
        if not paper and total > 0.0:
            fade = np.zeros(n_scales) if fades is None else np.asarray(fades, dtype=np.float64)
            coverage *= end_fade(arc, total, taper_start, 0.0 if open_end else taper_end)[:, None]
            coverage *= end_fade(arc[:, None], total, fade[None, :], 0.0 * fade if open_end else fade[None, :])
        out.append(Wrinkle(xy, np.zeros_like(xy) if paper else tangents(xy, arc), coverage, stroke.gain, group + k))
    return out


def wrinkle_rows(wrinkle: Wrinkle, coverage: np.ndarray | None = None) -> list[np.ndarray]:
    """Per scale, the segment rows `(S_s, N_COLUMNS)` of a wrinkle where its coverage (by default
    its own, else `coverage (K, m)`) is positive at an end, simplified to well below a pixel."""
    coverage = wrinkle.coverage if coverage is None else coverage
    xy, tang = wrinkle.xy, wrinkle.tangents
    rows = []
    for s in range(coverage.shape[1]):
        idx = simplified(xy, np.column_stack([coverage[:, s], tang])) if len(xy) > 1 else np.array([0, 0])
        a, b = idx[:-1], idx[1:]
        seg = np.empty((len(a), N_COLUMNS), dtype=np.float64)
        seg[:, AX:AY + 1] = xy[a]
        seg[:, BX:BY + 1] = xy[b]
        seg[:, CA] = coverage[a, s]
        seg[:, CB] = coverage[b, s]
        seg[:, TAX:TAY + 1] = tang[a]
        seg[:, TBX:TBY + 1] = tang[b]
        seg[:, GAIN] = wrinkle.gain
        seg[:, GROUP] = wrinkle.group
        rows.append(np.ascontiguousarray(seg[(seg[:, CA] > 0) | (seg[:, CB] > 0)]))
    return rows


def segment_rows(segments: np.ndarray, groups: np.ndarray | None = None) -> np.ndarray:
    """Rows for raw segments `(S, 5)` `(ax, ay, bx, by, μ)` in pixels (coverage μ, gain 1, no
    tangent), e.g. an example's own centre-lines; `groups` says which segments form one
    wrinkle (default: each its own)."""
    segments = np.asarray(segments, dtype=np.float64).reshape(-1, 5)
    rows = np.zeros((len(segments), N_COLUMNS), dtype=np.float64)
    rows[:, AX:BY + 1] = segments[:, :4]
    rows[:, CA] = rows[:, CB] = segments[:, 4]
    rows[:, GAIN] = 1.0
    rows[:, GROUP] = np.arange(len(segments)) if groups is None else groups
    return rows


# --------------------------------------------------------------------------------------
# Sketchy strokes: duplicates counted once
# --------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _coverage_terms_kernel(pxy, ptan, pidx, qxy, qtan, qcov, qidx, rho, radius, out):
    """For each point `pidx[a]` of one wrinkle: the nearest of the points `qidx` of another
    (within `radius`), and its duplicate term per scale into `out[a]`."""
    m = rho.shape[0]
    for a in range(pidx.shape[0]):
        i = pidx[a]
        best = radius * radius
        found = -1
        for b in range(qidx.shape[0]):
            j = qidx[b]
            dx = qxy[j, 0] - pxy[i, 0]
            dy = qxy[j, 1] - pxy[i, 1]
            d2 = dx * dx + dy * dy
            if d2 <= best:
                if d2 < best or found < 0:
                    best = d2
                    found = j
        for s in range(m):
            out[a, s] = 0.0
        if found < 0:
            continue
        cos = abs(ptan[i, 0] * qtan[found, 0] + ptan[i, 1] * qtan[found, 1])
        align = min(max((cos - DUPLICATE_MIN_COS) / (1.0 - DUPLICATE_MIN_COS), 0.0), 1.0)
        align = align * align * (3.0 - 2.0 * align)
        if align == 0.0:
            continue
        floor = math.exp(-DUPLICATE_CUTOFF * DUPLICATE_CUTOFF)
        d = math.sqrt(best)
        for s in range(m):
            if d < DUPLICATE_CUTOFF * rho[s]:
                near = (math.exp(-best / (rho[s] * rho[s])) - floor) / (1.0 - floor)
                out[a, s] = near * align * qcov[found, s]


def _inside(xy: np.ndarray, box: np.ndarray, margin: float, start: int = 0) -> np.ndarray:
    """Indices (from `start` on) of the points within `margin` of a box."""
    part = xy[start:]
    return start + np.nonzero((part[:, 0] >= box[0] - margin) & (part[:, 0] <= box[2] + margin)
                              & (part[:, 1] >= box[1] - margin) & (part[:, 1] <= box[3] + margin))[0]


def coverage_terms(wrinkle: Wrinkle, other: Wrinkle, rho: np.ndarray, start: int = 0,
                   near_box: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """What `other` adds to the coverage sum of `wrinkle`'s points (from `start` on, or only
    those near the part of `other` in `near_box`): `(idx, terms (n, m))`, the distance weight
    times the alignment weight times `other`'s coverage at its point nearest to each."""
    rho = np.asarray(rho, dtype=np.float64)
    if other.group == wrinkle.group or not (wrinkle.scales & other.scales).any():
        return np.zeros(0, dtype=np.int64), np.zeros((0, len(rho)))
    radius = DUPLICATE_CUTOFF * float(rho.max())  # the same for every pair: edits add and remove alike
    idx = _inside(wrinkle.xy, other.box if near_box is None else near_box, radius, start)
    if len(idx) == 0:
        return idx, np.zeros((0, len(rho)))
    candidates = _inside(other.xy, _bbox(wrinkle.xy[idx]), radius)
    terms = np.empty((len(idx), len(rho)), dtype=np.float64)
    _coverage_terms_kernel(wrinkle.xy, wrinkle.tangents, idx, other.xy, other.tangents, other.coverage, candidates,
                           rho, radius, terms)
    hit = terms.any(axis=1)
    return idx[hit], terms[hit]


def coverage_sum(wrinkle: Wrinkle, others: Iterable[Wrinkle], rho: np.ndarray, start: int = 0,
                 known: np.ndarray | None = None) -> np.ndarray:
    """`c (K, m)`: the wrinkle's own coverage plus every other wrinkle's `coverage_terms`; the
    first `start` rows may be given as `known` (the same points of an earlier version)."""
    rho = np.asarray(rho, dtype=np.float64)
    total = wrinkle.coverage.copy()
    if start:
        total[:start] = known[:start]
    for other in others:
        idx, terms = coverage_terms(wrinkle, other, rho, start)
        total[idx] += terms
    return total


def _leading(same: np.ndarray) -> int:
    """How many leading entries of a bool array are True."""
    return len(same) if same.all() else int(np.argmin(same))


def shared_points(a: Wrinkle, b: Wrinkle) -> int:
    """How many leading points two versions of a wrinkle share exactly (position, tangent, coverage)."""
    n = min(len(a.xy), len(b.xy))
    return _leading(np.all(a.xy[:n] == b.xy[:n], axis=1) & np.all(a.tangents[:n] == b.tangents[:n], axis=1)
                    & np.all(a.coverage[:n] == b.coverage[:n], axis=1))


def duplicate_coverage(wrinkle: Wrinkle, others: Iterable[Wrinkle], rho: np.ndarray) -> np.ndarray:
    """The wrinkle's coverage `(K, m)` with sketchy duplicates counted once: its own coverage
    divided by `coverage_divisor` of the coverage sum of all wrinkles lying with it
    (`coverage_sum`). Two coincident strokes give one wrinkle (1.14× as strong), two strokes
    that continue each other with complementary fades give exactly one, parallel strokes
    further apart than ~2ρ_s and crossing strokes add fully."""
    return divided_coverage(wrinkle, coverage_sum(wrinkle, others, rho))


def divided_coverage(wrinkle: Wrinkle, total: np.ndarray) -> np.ndarray:
    """The wrinkle's own coverage divided by `coverage_divisor` of its coverage sum `total`."""
    return wrinkle.coverage / coverage_divisor(total)


def coverage_divisor(c: np.ndarray) -> np.ndarray:
    """1 up to full coverage, then the coverage itself, with a quadratic knee of COVERAGE_KNEE."""
    knee = COVERAGE_KNEE
    return np.where(c <= 1.0, 1.0, np.where(c < 1.0 + knee, 1.0 + (c - 1.0) ** 2 / (2.0 * knee), c - 0.5 * knee))


class WrinkleIndex:
    """The wrinkles' boxes and scales in arrays, to find the ones that can share coverage
    with a given wrinkle without visiting every other."""

    def __init__(self, wrinkles: Iterable[Wrinkle], rho: np.ndarray) -> None:
        self.wrinkles = list(wrinkles)
        self.rho = np.asarray(rho, dtype=np.float64)
        m = len(self.rho)
        self.boxes = np.array([w.box for w in self.wrinkles]).reshape(-1, 4)
        self.scales = np.array([w.scales for w in self.wrinkles], dtype=bool).reshape(-1, m)

    def neighbours(self, wrinkle: Wrinkle, start: int = 0) -> list[Wrinkle]:
        """The other wrinkles sharing a scale with `wrinkle` whose boxes come within the largest
        duplicate radius of its points from `start` on."""
        if not self.wrinkles or start >= len(wrinkle.xy):
            return []
        radius = DUPLICATE_CUTOFF * float(self.rho.max())
        box = wrinkle.box if start == 0 else _bbox(wrinkle.xy[start:])
        close = (((self.scales & wrinkle.scales[None, :]).any(axis=1))
                 & (self.boxes[:, 0] - radius <= box[2]) & (self.boxes[:, 2] + radius >= box[0])
                 & (self.boxes[:, 1] - radius <= box[3]) & (self.boxes[:, 3] + radius >= box[1]))
        return [self.wrinkles[i] for i in np.nonzero(close)[0] if self.wrinkles[i].group != wrinkle.group]


# --------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------


@numba.njit(cache=True, inline="always")
def _closest_xy(px, py, ax, ay, bx, by):
    """Squared distance from (px, py) to the segment (a, b) and the closest point's parameter t."""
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


@numba.njit(cache=True, inline="always")
def _closest_row(px, py, segs, k):
    """`_closest_xy` for row k of `segs`."""
    return _closest_xy(px, py, segs[k, AX], segs[k, AY], segs[k, BX], segs[k, BY])


@numba.njit(cache=True, parallel=True)
def _mark_buckets_kernel(segs, reach, n_buckets, step, out):
    """Buckets (of BUCKET × BUCKET nodes `step` pixels apart) whose nodes may lie within
    `reach` pixels of any of `segs`."""
    half = (BUCKET - 1) * step * 0.70710678118654757
    size = BUCKET * step
    for k in numba.prange(segs.shape[0]):
        seg = segs[k]
        j0 = max(int(math.floor((min(seg[0], seg[2]) - reach) / size)), 0)
        j1 = min(int(math.floor((max(seg[0], seg[2]) + reach) / size)), n_buckets - 1)
        i0 = max(int(math.floor((min(seg[1], seg[3]) - reach) / size)), 0)
        i1 = min(int(math.floor((max(seg[1], seg[3]) + reach) / size)), n_buckets - 1)
        for i in range(i0, i1 + 1):
            cy = (i * BUCKET + 0.5 * (BUCKET - 1)) * step
            for j in range(j0, j1 + 1):
                cx = (j * BUCKET + 0.5 * (BUCKET - 1)) * step
                d2, _ = _closest_row(cx, cy, segs, k)
                if math.sqrt(d2) - half <= reach:
                    out[i, j] = True


@numba.njit(cache=True)
def _tile_candidates_kernel(segs, reach, n_tiles, tile, tiles_wanted):
    """CSR lists of the segments whose reach overlaps each wanted tile (`tile` pixels square)."""
    counts = np.zeros(n_tiles * n_tiles + 1, dtype=np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            offsets = np.cumsum(counts)
            fill = offsets[:-1].copy()
            ids = np.empty(offsets[-1], dtype=np.int64)
        for k in range(segs.shape[0]):
            seg = segs[k]
            j0 = max(int(math.floor((min(seg[0], seg[2]) - reach) / tile)), 0)
            j1 = min(int(math.floor((max(seg[0], seg[2]) + reach) / tile)), n_tiles - 1)
            i0 = max(int(math.floor((min(seg[1], seg[3]) - reach) / tile)), 0)
            i1 = min(int(math.floor((max(seg[1], seg[3]) + reach) / tile)), n_tiles - 1)
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    t = i * n_tiles + j
                    if not tiles_wanted[t]:
                        continue
                    if pass_ == 0:
                        counts[t + 1] += 1
                    else:
                        ids[fill[t]] = k
                        fill[t] += 1
    return offsets, ids


@numba.njit(cache=True)
def _bucket_runs(cx, cy, spread, reach, segs, cand, literal):
    """The candidate rows that can matter to a bucket, grouped by wrinkle (all in one with
    `literal`, §5.2's soft-nearest over every stroke): `(kept, runs, n_runs)` with wrinkle g's
    rows `kept[runs[g]:runs[g + 1]]`.

    A wrinkle is kept if it can come within `reach` of a sample of the bucket; of its rows
    only those that can lie within 3σ_w of its nearest one (`spread`: bucket centre to its
    farthest sample).
    """
    n = cand.shape[0]
    group = np.zeros(n, dtype=np.float64)
    centre_d = np.empty(n, dtype=np.float64)
    for q in range(n):
        d2, _ = _closest_row(cx, cy, segs, cand[q])
        if not literal:
            group[q] = segs[cand[q], GROUP]
        centre_d[q] = math.sqrt(d2)
    order = np.argsort(group, kind="mergesort")
    kept = np.empty(n, dtype=np.int64)
    runs = np.empty(n + 1, dtype=np.int64)
    n_runs = 0
    n_seg = 0
    lo = 0
    while lo < n:
        hi = lo + 1
        while hi < n and group[order[hi]] == group[order[lo]]:
            hi += 1
        upper = np.inf
        lower = np.inf
        for q in range(lo, hi):
            upper = min(upper, centre_d[order[q]] + spread)
            lower = min(lower, centre_d[order[q]] - spread)
        if lower <= reach:
            runs[n_runs] = n_seg
            n_runs += 1
            bound = min(upper, reach) + CUTOFF
            for q in range(lo, hi):
                if centre_d[order[q]] - spread <= bound:
                    kept[n_seg] = cand[order[q]]
                    n_seg += 1
        lo = hi
    runs[n_runs] = n_seg
    return kept[:n_seg], runs[:n_runs + 1], n_runs


@numba.njit(cache=True, inline="always")
def _wrinkle_omega(px, py, segs, kept, lo, hi, dist2, param, reach, literal, profiles, valid, s, cell_ids, weights,
                   extent, ratio):
    """One wrinkle's rotation vector (ω_x, ω_y) at scale s at (px, py), and its distance.

    Soft-nearest over its rows `kept[lo:hi]` (§5.2); the direction is the normal of the
    interpolated tangent turned towards the pixel (the geometric one in `paper` mode or
    without tangents); `θ = μ · θ^P_s(d, r·ratio)`; ω = θ·(d_y, −d_x).
    """
    rmin2 = np.inf
    for q in range(lo, hi):
        d2, t = _closest_row(px, py, segs, kept[q])
        dist2[q] = d2
        param[q] = t
        rmin2 = min(rmin2, d2)
    rmin = math.sqrt(rmin2)
    if rmin > reach:
        return 0.0, 0.0, rmin
    lim2 = (rmin + CUTOFF) * (rmin + CUTOFF)
    inv_sigma2 = 1.0 / (SIGMA_W * SIGMA_W)
    sw = 0.0
    swr = 0.0
    sdc = 0.0
    sdr = 0.0
    smu = 0.0
    for q in range(lo, hi):
        d2 = dist2[q]
        if d2 > lim2:
            continue
        k = kept[q]
        t = param[q]
        w = 1.0 if d2 == rmin2 else math.exp(-(d2 - rmin2) * inv_sigma2)
        ri = math.sqrt(d2)
        gc = 0.0
        gr = 0.0
        if ri > 0.0:
            gc = (px - segs[k, AX] - t * (segs[k, BX] - segs[k, AX])) / ri
            gr = (py - segs[k, AY] - t * (segs[k, BY] - segs[k, AY])) / ri
        if not literal:
            tx = segs[k, TAX] + t * (segs[k, TBX] - segs[k, TAX])
            ty = segs[k, TAY] + t * (segs[k, TBY] - segs[k, TAY])
            tl2 = tx * tx + ty * ty
            if tl2 > 1e-18:
                inv = 1.0 / math.sqrt(tl2)
                nc = -ty * inv
                nr = tx * inv
                if nc * gc + nr * gr < 0.0:
                    nc = -nc
                    nr = -nr
                gc = nc
                gr = nr
        sw += w
        swr += w * ri
        sdc += w * gc
        sdr += w * gr
        smu += w * (segs[k, CA] + t * (segs[k, CB] - segs[k, CA])) * segs[k, GAIN]
    dl = math.sqrt(sdc * sdc + sdr * sdr)
    dx = 1.0
    dy = 0.0
    if dl > 0.0:
        dx = sdc / dl
        dy = -sdr / dl
    mu = smu / sw
    if mu == 0.0:
        return 0.0, 0.0, rmin
    theta = mu * blended_profile_value(profiles, valid, s, cell_ids, weights, dx, dy, swr / sw * ratio, extent,
                                       not literal)
    return theta * dy, -theta * dx, rmin


@numba.njit(cache=True)
def _box_filtered(px, py, segs, kept, lo, hi, dist2, param, reach, literal, profiles, valid, s, cell_ids, weights,
                  extent, ratio):
    """The mean of `_wrinkle_omega` over 2×2 samples of the texel at (px, py), for texels that
    straddle a wrinkle's centre-line."""
    wx = 0.0
    wy = 0.0
    for sample in range(4):
        ox = SUBSAMPLE if sample & 1 else -SUBSAMPLE
        oy = SUBSAMPLE if sample & 2 else -SUBSAMPLE
        sx, sy, _ = _wrinkle_omega(px + ox, py + oy, segs, kept, lo, hi, dist2, param, reach, literal, profiles,
                                   valid, s, cell_ids, weights, extent, ratio)
        wx += 0.25 * sx
        wy += 0.25 * sy
    return wx, wy


@numba.njit(cache=True, inline="always")
def _filtered_omega(px, py, segs, kept, lo, hi, dist2, param, reach, literal, filtered, profiles, valid, s, cell_ids,
                    weights, extent, ratio):
    """`_wrinkle_omega`, with `filtered` box-filtered (`_box_filtered`) on texels near the
    wrinkle's centre-line."""
    wx, wy, rmin = _wrinkle_omega(px, py, segs, kept, lo, hi, dist2, param, reach, literal, profiles, valid, s,
                                  cell_ids, weights, extent, ratio)
    if not filtered or rmin >= ANTIALIAS_RADIUS:
        return wx, wy
    return _box_filtered(px, py, segs, kept, lo, hi, dist2, param, reach, literal, profiles, valid, s, cell_ids,
                         weights, extent, ratio)


@numba.njit(cache=True, inline="always")
def _summed_omega(px, py, segs, kept, runs, n_runs, dist2, param, reach, literal, filtered, profiles, valid, s,
                  cell_ids, weights, extent, ratio):
    """Σ over the wrinkles `runs` of their (filtered) rotation vectors at (px, py)."""
    wx = 0.0
    wy = 0.0
    for g in range(n_runs):
        sx, sy = _filtered_omega(px, py, segs, kept, runs[g], runs[g + 1], dist2, param, reach, literal, filtered,
                                 profiles, valid, s, cell_ids, weights, extent, ratio)
        wx += sx
        wy += sy
    return wx, wy


@numba.njit(cache=True, inline="always")
def _near_changed(px, py, changed, near, n_near, limit):
    for q in range(n_near):
        d2, _ = _closest_row(px, py, changed, near[q])
        if d2 <= limit * limit:
            return True
    return False


@numba.njit(cache=True)
def _changed_near_bucket(cx, cy, half, limit, changed):
    near = np.empty(changed.shape[0], dtype=np.int64)
    n_near = 0
    for q in range(changed.shape[0]):
        d2, _ = _closest_row(cx, cy, changed, q)
        if math.sqrt(d2) - half <= limit:
            near[n_near] = q
            n_near += 1
    return near, n_near


@numba.njit(cache=True, parallel=True)
def _gather_kernel(buckets, step, tile_offsets, tile_ids, segs, changed, restrict, reach, literal, need, cell_ids,
                   weights, profiles, valid, s, extent, ratio, omega):
    """ω_s at the nodes of `buckets` (nodes `step` pixels apart) from all wrinkles, summed (one
    wrinkle in `paper` mode). With `restrict`, only nodes within `reach + PAD` of one of the
    `changed` rows are set."""
    n = need.shape[0]
    half = (BUCKET - 1) * step * 0.70710678118654757
    spread = half + SUBSAMPLE * 1.4142135623730951
    limit = reach + PAD
    n_tiles = -(-n // (BUCKET * TILE_BUCKETS))
    filtered = step == 1 and not literal
    for b in numba.prange(buckets.shape[0]):
        bi, bj = buckets[b, 0], buckets[b, 1]
        cy = (bi * BUCKET + 0.5 * (BUCKET - 1)) * step
        cx = (bj * BUCKET + 0.5 * (BUCKET - 1)) * step
        near, n_near = _changed_near_bucket(cx, cy, half, limit, changed)
        if restrict and n_near == 0:
            continue
        tile = (bi // TILE_BUCKETS) * n_tiles + bj // TILE_BUCKETS
        kept, runs, n_runs = _bucket_runs(cx, cy, spread, reach, segs, tile_ids[tile_offsets[tile]:tile_offsets[tile + 1]],
                                          literal)
        dist2 = np.empty(kept.shape[0], dtype=np.float64)
        param = np.empty(kept.shape[0], dtype=np.float64)
        for r in range(bi * BUCKET, min((bi + 1) * BUCKET, n)):
            for c in range(bj * BUCKET, min((bj + 1) * BUCKET, n)):
                px = np.float64(c * step)
                py = np.float64(r * step)
                if restrict and not _near_changed(px, py, changed, near, n_near, limit):
                    continue
                wx = 0.0
                wy = 0.0
                if need[r, c]:
                    wx, wy = _summed_omega(px, py, segs, kept, runs, n_runs, dist2, param, reach, literal, filtered,
                                           profiles, valid, s, cell_ids[r, c], weights[r, c], extent, ratio)
                omega[r, c, 0] = wx
                omega[r, c, 1] = wy


@numba.njit(cache=True, parallel=True)
def _delta_kernel(buckets, step, old, new, changed, reach, need, cell_ids, weights, profiles, valid, s, extent,
                  ratio, omega):
    """ω_s += (the `new` rows' wrinkles) − (the `old` rows' wrinkles) at the nodes within
    `reach + PAD` of a `changed` row; elsewhere both are equal."""
    n = need.shape[0]
    half = (BUCKET - 1) * step * 0.70710678118654757
    spread = half + SUBSAMPLE * 1.4142135623730951
    limit = reach + PAD
    filtered = step == 1
    all_old = np.arange(old.shape[0])
    all_new = np.arange(new.shape[0])
    for b in numba.prange(buckets.shape[0]):
        bi, bj = buckets[b, 0], buckets[b, 1]
        cy = (bi * BUCKET + 0.5 * (BUCKET - 1)) * step
        cx = (bj * BUCKET + 0.5 * (BUCKET - 1)) * step
        near, n_near = _changed_near_bucket(cx, cy, half, limit, changed)
        if n_near == 0:
            continue
        kept_o, runs_o, n_o = _bucket_runs(cx, cy, spread, reach, old, all_old, False)
        kept_n, runs_n, n_n = _bucket_runs(cx, cy, spread, reach, new, all_new, False)
        dist2 = np.empty(max(kept_o.shape[0], kept_n.shape[0]), dtype=np.float64)
        param = np.empty(dist2.shape[0], dtype=np.float64)
        for r in range(bi * BUCKET, min((bi + 1) * BUCKET, n)):
            for c in range(bj * BUCKET, min((bj + 1) * BUCKET, n)):
                px = np.float64(c * step)
                py = np.float64(r * step)
                if not need[r, c] or not _near_changed(px, py, changed, near, n_near, limit):
                    continue
                ids = cell_ids[r, c]
                wts = weights[r, c]
                nx, ny = _summed_omega(px, py, new, kept_n, runs_n, n_n, dist2, param, reach, False, filtered, profiles,
                                       valid, s, ids, wts, extent, ratio)
                ox, oy = _summed_omega(px, py, old, kept_o, runs_o, n_o, dist2, param, reach, False, filtered, profiles,
                                       valid, s, ids, wts, extent, ratio)
                wx = nx - ox
                wy = ny - oy
                omega[r, c, 0] += wx
                omega[r, c, 1] += wy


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


@numba.njit(cache=True, inline="always")
def _lattice_value(omega, offset, n, step, r, c):
    """ω of one scale at pixel (r, c): its node, or the bilinear interpolation of the four
    nodes around it on a lattice of `step` > 1."""
    if step == 1:
        k = offset + r * n + c
        return omega[k, 0], omega[k, 1]
    i = r // step
    j = c // step
    fi = (r - i * step) / step
    fj = (c - j * step) / step
    k00 = offset + i * n + j
    k01 = k00 + 1
    k10 = k00 + n
    k11 = k10 + 1
    w00 = (1.0 - fi) * (1.0 - fj)
    w01 = (1.0 - fi) * fj
    w10 = fi * (1.0 - fj)
    w11 = fi * fj
    return (w00 * omega[k00, 0] + w01 * omega[k01, 0] + w10 * omega[k10, 0] + w11 * omega[k11, 0],
            w00 * omega[k00, 1] + w01 * omega[k01, 1] + w10 * omega[k10, 1] + w11 * omega[k11, 1])


@numba.njit(cache=True, parallel=True)
def _compose_kernel(buckets, mask, normals, omega, offsets, nodes, steps, gain, paper, out):
    """Output normals of the given pixel buckets from the per-scale rotation vectors."""
    size = mask.shape[0]
    m = offsets.shape[0]
    for b in numba.prange(buckets.shape[0]):
        bi, bj = buckets[b, 0], buckets[b, 1]
        for r in range(bi * BUCKET, min((bi + 1) * BUCKET, size)):
            for c in range(bj * BUCKET, min((bj + 1) * BUCKET, size)):
                n0 = np.float64(normals[r, c, 0])
                n1 = np.float64(normals[r, c, 1])
                n2 = np.float64(normals[r, c, 2])
                if mask[r, c]:
                    if paper:
                        qw = 0.0
                        qx = 0.0
                        qy = 0.0
                        for s in range(m):
                            ox, oy = _lattice_value(omega, offsets[s], nodes[s], steps[s], r, c)
                            wx = gain * ox
                            wy = gain * oy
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
                            ox, oy = _lattice_value(omega, offsets[s], nodes[s], steps[s], r, c)
                            wx += ox
                            wy += oy
                        if wx * wx + wy * wy > NEGLIGIBLE * NEGLIGIBLE:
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


@dataclasses.dataclass
class Change:
    """What an edit recomputed: the bounding box `(r0, r1, c0, c1)` (exclusive ends) and the
    number of texels in the recomputed buckets."""

    box: tuple[int, int, int, int] | None
    texels: int


@dataclasses.dataclass
class _Lattice:
    """The nodes one scale is evaluated at: `n × n` nodes `step` pixels apart (the last row and
    column beyond the map, so every pixel has four around it), their place in the flat
    rotation buffer, which of them any masked-in pixel needs, and the dual-graph cells and
    weights at each."""

    step: int
    n: int
    offset: int
    need: np.ndarray
    cell_ids: np.ndarray
    weights: np.ndarray

    @property
    def n_buckets(self) -> int:
        return -(-self.n // BUCKET)


def lattice_steps(sigmas_px: np.ndarray, mode: str = "sum") -> np.ndarray:
    """Node spacing per scale, pixels: `max(1, ⌊σ_{s−1}/3⌋)` (1 for scale 1 and in `paper` mode)."""
    previous = np.concatenate([[0.0], np.asarray(sigmas_px, dtype=np.float64)[:-1]])
    steps = np.maximum(1, np.floor(previous * LATTICE_PER_SIGMA + 1e-9)).astype(np.int64)
    return np.ones_like(steps) if mode == "paper" else steps


class Synthesizer:
    """Synthesis state for one face and one statistics entry.

    `output` holds the current normal map. `add`, `replace` and `remove` edit strokes and
    recompute only the texels within reach of what changed; an in-progress stroke is
    replaced as it grows with `open_end=True` (its end fades once it is committed without).
    Statistics from a map of another size are looked up at `r·N_stats/N`.
    """

    def __init__(self, normals: np.ndarray, mask: np.ndarray, stats: WrinkleStatistics, placement,
                 mode: str = "sum", gain: float = 1.0, curve: PressureCurve = IDENTITY_CURVE,
                 dual_weights: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        from app.engine.cells import dual_graph_weights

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
        ids, weights = dual_weights if dual_weights is not None else dual_graph_weights(placement, self.size)
        self.cell_ids = np.ascontiguousarray(ids, dtype=np.int16)
        self.weights = np.ascontiguousarray(weights, dtype=np.float32)
        self.n_scales = 0
        self._steps: tuple[int, ...] = ()
        self._take_statistics(stats)
        self.strokes: dict[str, Stroke] = {}
        self._open: set[str] = set()
        self._groups: dict[str, int] = {}
        self._next_group = 0
        self._wrinkles: dict[int, Wrinkle] = {}
        self._totals: dict[int, np.ndarray] = {}
        self._rows: dict[int, list[np.ndarray]] = {}
        self._raw = [np.empty((0, N_COLUMNS)) for _ in range(self.n_scales)]
        self.n_buckets = -(-self.size // BUCKET)

    # ---- editing -------------------------------------------------------------------

    def add(self, stroke: Stroke) -> Change:
        """Add a stroke (or replace the one with its id)."""
        return self.replace(stroke)

    def replace(self, stroke: Stroke, open_end: bool = False) -> Change:
        """Add or edit a stroke; only what differs from its old geometry is redone.

        `open_end`: the stroke is still being drawn, so its end does not fade yet (the fade
        would move with the pen and make every update redo the whole fade length)."""
        stroke.validate()
        old = self._stroke_wrinkles(stroke.id)
        if open_end:
            self._open.add(stroke.id)
        else:
            self._open.discard(stroke.id)
        self.strokes[stroke.id] = stroke
        for w in old:
            del self._wrinkles[w.group]
        new = self._make_wrinkles(stroke)
        for w in new:
            self._wrinkles[w.group] = w
        return self._refresh(old, new)

    def remove(self, stroke_id: str) -> Change:
        """Remove a stroke; unknown ids change nothing."""
        if stroke_id not in self.strokes:
            return Change(None, 0)
        old = self._stroke_wrinkles(stroke_id)
        for w in old:
            del self._wrinkles[w.group]
        del self.strokes[stroke_id]
        del self._groups[stroke_id]
        self._open.discard(stroke_id)
        return self._refresh(old, [])

    def set_strokes(self, strokes: Iterable[Stroke]) -> Change:
        """Replace all strokes and re-synthesize from scratch."""
        strokes = list(strokes)
        for stroke in strokes:
            stroke.validate()
        self._open &= {s.id for s in strokes}
        self.strokes = {s.id: s for s in strokes}
        self._groups = {}
        self._next_group = 0
        self._wrinkles = {w.group: w for s in strokes for w in self._make_wrinkles(s)}
        index = WrinkleIndex(self._wrinkles.values(), self.duplicate_radius)
        self._totals = {g: coverage_sum(w, index.neighbours(w), self.duplicate_radius)
                        for g, w in self._wrinkles.items()} if self.mode == "sum" else {}
        self._rows = {g: self._wrinkle_rows(w) for g, w in self._wrinkles.items()}
        return self.resynthesize()

    def set_segments(self, per_scale: list[np.ndarray]) -> Change:
        """Replace all geometry by raw segment rows `(S_s, N_COLUMNS)` per scale (no strokes; see
        `segment_rows`), e.g. an example's own centre-lines for the realism benchmark, and
        re-synthesize."""
        self.strokes, self._groups, self._wrinkles, self._rows, self._totals = {}, {}, {}, {}, {}
        self._open = set()
        raw = []
        for segs in per_scale:
            segs = np.array(segs, dtype=np.float64).reshape(-1, N_COLUMNS)
            segs[:, GROUP] = -1.0 - segs[:, GROUP]  # never a stroke's group (those are ≥ 0)
            raw.append(segs)
        self._raw = raw
        return self.resynthesize()

    def set_parameters(self, gain: float | None = None, mode: str | None = None,
                       curve: PressureCurve | None = None) -> Change:
        """Change the global gain, the combination mode or the pressure curve."""
        if mode is not None and mode not in MODES:
            raise ValueError(f"unknown synthesis mode '{mode}' (use {' or '.join(MODES)})")
        mode_changes = mode is not None and mode != self.mode
        geometry_changes = mode_changes or (curve is not None and curve != self.curve)
        self.gain = self.gain if gain is None else float(gain)
        self.mode = mode or self.mode
        self.curve = curve or self.curve
        if mode_changes:
            self._take_statistics(self.stats)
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
        self._raw = [np.empty((0, N_COLUMNS)) for _ in range(self.n_scales)]
        return self.set_strokes(list(self.strokes.values()))

    def resynthesize(self) -> Change:
        """Recompute every texel from all strokes."""
        for s, lattice in enumerate(self.lattices):
            segs = self.segment_table(s)
            if len(segs):
                everything = np.argwhere(np.ones((lattice.n_buckets,) * 2, dtype=bool)).astype(np.int64)
                self._gather(s, everything, segs)
            else:
                self._omega(s).fill(0.0)
        everything = self._all_buckets()
        self._compose(everything)
        return self._change(everything)

    def segment_table(self, s: int) -> np.ndarray:
        """All segment rows of scale s (strokes and raw segments), as the kernels see them."""
        parts = [rows[s] for rows in self._rows.values()] + [self._raw[s]]
        return np.ascontiguousarray(np.concatenate(parts), dtype=np.float64)

    def rotation(self, s: int) -> np.ndarray:
        """Scale s's rotation vectors `(N, N, 2)` at every pixel (the lattice interpolated)."""
        lattice = self.lattices[s]
        omega = self._omega(s)
        if lattice.step == 1:
            return omega[:self.size, :self.size].copy()
        rows = np.arange(self.size)
        i, fi = rows // lattice.step, (rows % lattice.step) / lattice.step
        a = omega[i] * (1 - fi)[:, None, None] + omega[i + 1] * fi[:, None, None]
        return a[:, i] * (1 - fi)[None, :, None] + a[:, i + 1] * fi[None, :, None]

    # ---- internals -----------------------------------------------------------------

    def _take_statistics(self, stats: WrinkleStatistics) -> None:
        """Lookup tables of `stats`; the lattices and the rotation buffer are (re)made when the
        scales or their node spacing change."""
        self.stats = stats
        self.profiles = filled_profiles(stats.theta, stats.lines)
        self.valid = valid_cells(stats.lines, stats.masked_cells)
        self.ratio = stats.resolution / self.size
        self.extent_stats = np.asarray(stats.extent, dtype=np.float64)
        self.reach = self.extent_stats / self.ratio
        sigmas = np.asarray(stats.sigmas_px, dtype=np.float64) / self.ratio
        self.fades = np.maximum(FADE_MIN_PX, FADE_PER_SIGMA * sigmas)
        self.duplicate_radius = np.clip(DUPLICATE_RADIUS_PER_SIGMA * sigmas, 1.0,
                                        max(1.0, DUPLICATE_RADIUS_MAX_AT_1024 * self.size / 1024.0))
        steps = tuple(int(h) for h in lattice_steps(sigmas, self.mode))
        if stats.n_scales != self.n_scales or steps != self._steps:
            self.n_scales = stats.n_scales
            self._steps = steps
            self._make_lattices(steps)

    def _make_lattices(self, steps: tuple[int, ...]) -> None:
        from scipy.ndimage import maximum_filter

        self.lattices = []
        offset = 0
        last = self.size - 1
        for step in steps:
            n = last // step + 2
            at = np.minimum(np.arange(n) * step, last)
            grown = self.mask if step == 1 else maximum_filter(self.mask, size=2 * step + 1)
            inside = np.arange(n) * step <= last + step - 1
            need = grown[np.ix_(at, at)] & inside[:, None] & inside[None, :]
            self.lattices.append(_Lattice(step, n, offset, np.ascontiguousarray(need),
                                          np.ascontiguousarray(self.cell_ids[np.ix_(at, at)]),
                                          np.ascontiguousarray(self.weights[np.ix_(at, at)])))
            offset += n * n
        self._flat = np.empty((offset, 2), dtype=np.float32)
        self._flat.fill(0.0)  # touch every page now, not during the first strokes
        self._offsets = np.array([lat.offset for lat in self.lattices], dtype=np.int64)
        self._nodes = np.array([lat.n for lat in self.lattices], dtype=np.int64)
        self._step_array = np.array(steps, dtype=np.int64)

    def _omega(self, s: int) -> np.ndarray:
        lattice = self.lattices[s]
        return self._flat[lattice.offset:lattice.offset + lattice.n * lattice.n].reshape(lattice.n, lattice.n, 2)

    def _stroke_wrinkles(self, stroke_id: str) -> list[Wrinkle]:
        base = self._groups.get(stroke_id)
        return [] if base is None else [self._wrinkles[g] for g in (base, base + 1) if g in self._wrinkles]

    def _make_wrinkles(self, stroke: Stroke) -> list[Wrinkle]:
        if stroke.id not in self._groups:
            self._groups[stroke.id] = self._next_group
            self._next_group += 2
        return stroke_wrinkles(stroke, self.size, self.n_scales, self.curve, self.mode, self.placement, self.fades,
                               self._groups[stroke.id], stroke.id in self._open)

    def _wrinkle_rows(self, wrinkle: Wrinkle) -> list[np.ndarray]:
        if self.mode == "paper":
            return wrinkle_rows(wrinkle)
        return wrinkle_rows(wrinkle, divided_coverage(wrinkle, self._totals[wrinkle.group]))

    def _update_coverage(self, old: list[Wrinkle], new: list[Wrinkle]) -> set[int]:
        """Coverage sums after a stroke's wrinkles `old` became `new`: the new wrinkles' own
        (reusing the points they share with their old version, unless the stroke is mirrored and
        its two wrinkles may lie together), and what the change adds to and removes from the
        sums of the wrinkles lying with them. Returns the groups whose divided coverage changed."""
        rho = self.duplicate_radius
        index = WrinkleIndex(self._wrinkles.values(), rho)
        before = {w.group: w for w in old}
        known = {w.group: self._totals.pop(w.group) for w in old if w.group in self._totals}
        mirrored = len(old) > 1 or len(new) > 1
        kept = {w.group: shared_points(before[w.group], w) if w.group in before and not mirrored else 0 for w in new}
        own = {w.group for w in new}
        region: dict[int, np.ndarray] = {}
        partners: dict[int, Wrinkle] = {}
        for w in new + old:
            start = kept.get(w.group, 0) if w.group in known else 0
            near = index.neighbours(w, start)
            if w.group in own and w in new:
                self._totals[w.group] = coverage_sum(w, near, rho, start, known.get(w.group))
            box = _bbox(w.xy[start:])
            seen = region.get(w.group, box)
            region[w.group] = np.concatenate([np.minimum(seen[:2], box[:2]), np.maximum(seen[2:], box[2:])])
            partners.update((o.group, o) for o in near if o.group not in own)
        changed = set()
        for g, other in partners.items():
            delta = np.zeros_like(other.coverage)
            for sign, versions in ((1.0, new), (-1.0, old)):
                for w in versions:
                    idx, terms = coverage_terms(other, w, rho, near_box=region[w.group])
                    delta[idx] += sign * terms
            if np.any(delta != 0.0):
                total = self._totals[g] + delta
                if not np.array_equal(coverage_divisor(self._totals[g]), coverage_divisor(total)):
                    changed.add(g)
                self._totals[g] = total
        return changed

    def _refresh(self, old: list[Wrinkle], new: list[Wrinkle]) -> Change:
        """Bring the rows of a stroke's wrinkles (`old` replaced by `new`) up to date, and in
        `sum` mode the coverage sums of the wrinkles lying with them, and redo the nodes whose
        rows changed."""
        groups = {w.group for w in old} | {w.group for w in new}
        if self.mode == "sum":
            groups |= self._update_coverage(old, new)
        edits = self._update_rows(groups)
        union = np.zeros((self.n_buckets, self.n_buckets), dtype=np.bool_)
        for s, lattice in enumerate(self.lattices):
            if not edits[s]:
                continue
            diff = np.concatenate([rows for _, _, rows in edits[s]])
            reach = float(self.reach[s]) + PAD
            if not any(len(rows[s]) for rows in self._rows.values()) and not len(self._raw[s]):
                self._omega(s).fill(0.0)
            elif self.mode == "paper":
                self._gather(s, self._buckets_near(diff, reach, lattice), self.segment_table(s), diff)
            else:
                for before, after, rows in edits[s]:
                    _delta_kernel(self._buckets_near(rows, reach, lattice), lattice.step, before, after, rows,
                                  float(self.reach[s]), lattice.need, lattice.cell_ids, lattice.weights,
                                  self.profiles, self.valid, s, float(self.extent_stats[s]), float(self.ratio),
                                  self._omega(s))
            _mark_buckets_kernel(diff, reach + lattice.step, self.n_buckets, 1, union)
        buckets = np.argwhere(union).astype(np.int64)
        if len(buckets):
            self._compose(buckets)
        return self._change(buckets)

    def _update_rows(self, groups: set[int]) -> list[list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        """New segment rows of the given wrinkles; per scale, `(old rows, new rows, rows that
        differ)` of each wrinkle whose rows changed there."""
        empty = np.empty((0, N_COLUMNS))
        edits: list[list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = [[] for _ in range(self.n_scales)]
        for g in sorted(groups):
            before = self._rows.pop(g, None)
            after = self._wrinkle_rows(self._wrinkles[g]) if g in self._wrinkles else None
            if after is not None:
                self._rows[g] = after
            for s in range(self.n_scales):
                a = before[s] if before is not None else empty
                b = after[s] if after is not None else empty
                diff = _differing_rows(a, b)
                if len(diff):
                    edits[s].append((a, b, diff))
        return edits

    @staticmethod
    def _buckets_near(rows: np.ndarray, reach: float, lattice: _Lattice) -> np.ndarray:
        marks = np.zeros((lattice.n_buckets,) * 2, dtype=np.bool_)
        _mark_buckets_kernel(rows, reach, lattice.n_buckets, lattice.step, marks)
        return np.argwhere(marks).astype(np.int64)

    def _all_buckets(self) -> np.ndarray:
        return np.argwhere(np.ones((self.n_buckets, self.n_buckets), dtype=np.bool_)).astype(np.int64)

    def _gather(self, s: int, buckets: np.ndarray, segs: np.ndarray, changed: np.ndarray | None = None) -> None:
        """Set scale s at the nodes of `buckets` from all rows: every node, or with `changed` rows
        only the nodes they can reach."""
        if len(buckets) == 0:
            return
        lattice = self.lattices[s]
        n_tiles = -(-lattice.n_buckets // TILE_BUCKETS)
        wanted = np.zeros(n_tiles * n_tiles, dtype=np.bool_)
        wanted[(buckets[:, 0] // TILE_BUCKETS) * n_tiles + buckets[:, 1] // TILE_BUCKETS] = True
        offsets, ids = _tile_candidates_kernel(segs, float(self.reach[s]) + PAD, n_tiles,
                                               BUCKET * TILE_BUCKETS * lattice.step, wanted)
        restrict = changed is not None
        changed = np.empty((0, N_COLUMNS)) if changed is None else np.ascontiguousarray(changed, dtype=np.float64)
        _gather_kernel(buckets, lattice.step, offsets, ids, segs, changed, restrict, float(self.reach[s]),
                       self.mode == "paper", lattice.need, lattice.cell_ids, lattice.weights, self.profiles,
                       self.valid, s, float(self.extent_stats[s]), float(self.ratio), self._omega(s))

    def _compose(self, buckets: np.ndarray) -> None:
        _compose_kernel(buckets, self.mask, self.input, self._flat, self._offsets, self._nodes, self._step_array,
                        self.gain, self.mode == "paper", self.output)

    def _change(self, buckets: np.ndarray) -> Change:
        if len(buckets) == 0:
            return Change(None, 0)
        r0, c0 = buckets.min(axis=0) * BUCKET
        r1, c1 = np.minimum((buckets.max(axis=0) + 1) * BUCKET, self.size)
        return Change((int(r0), int(r1), int(c0), int(c1)), int(len(buckets)) * BUCKET * BUCKET)


def _differing_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rows of two segment arrays that are not in their common prefix or suffix."""
    n = min(len(a), len(b))
    prefix = _leading(np.all(a[:n] == b[:n], axis=1))
    m = n - prefix
    suffix = _leading(np.all(a[len(a) - m:] == b[len(b) - m:], axis=1)[::-1]) if m else 0
    return np.concatenate([a[prefix:len(a) - suffix], b[prefix:len(b) - suffix]])


def synthesize(normals: np.ndarray, mask: np.ndarray, stats: WrinkleStatistics, placement, strokes: Iterable[Stroke],
               mode: str = "sum", gain: float = 1.0, curve: PressureCurve = IDENTITY_CURVE) -> np.ndarray:
    """The output normal map of a face with the given strokes (from scratch)."""
    engine = Synthesizer(normals, mask, stats, placement, mode=mode, gain=gain, curve=curve)
    engine.set_strokes(strokes)
    return engine.output
