"""Wrinkle shape functions and patch statistics (paper §4.3–4.4; SPEC §4.3–4.6).

Per scale: center-lines and boundaries by walking along ±v_s (§4.3), cross-sections traced
from every pixel between the first center-line and boundary pixels it reaches, sampled on
Θ_s, and averaged per template patch and direction bin (Eq. 2, §4.4). The lookup
`θ^P_s(d, r)` interpolates the eight direction bins in polar coordinates (Fig. 9 left) and is
blended over the extended dual graph of the template (Fig. 9 right) by the caller.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numba
import numpy as np

from app.engine import conventions as cv
from app.engine.detail import iter_detail_maps
from stats_library.statistics import WrinkleStatistics, profile_extent

ProgressCallback = Callable[[float, str], None]
"""`progress(fraction, message)`; raise from it (e.g. `Cancelled`) to stop the work."""

_DROW = cv.NEIGHBOUR_DROW
_DCOL = cv.NEIGHBOUR_DCOL


@numba.njit(cache=True, inline="always")
def _neighbour_bin(dx, dy):
    """Direction bin (8-neighbour step) nearest the map direction (dx, dy)."""
    k = int(np.floor(np.arctan2(dy, dx) / (np.pi / 4.0) + 0.5))
    return k % 8


@numba.njit(cache=True, parallel=True)
def _step_kernel(v, mask, sign, drow, dcol, out):
    h, w = mask.shape
    for r in numba.prange(h):
        for c in range(w):
            k = _neighbour_bin(sign * v[r, c, 0], sign * v[r, c, 1])
            rr = np.int64(r) + drow[k]
            cc = c + dcol[k]
            if rr < 0 or rr >= h or cc < 0 or cc >= w or not mask[rr, cc]:
                out[r * w + c] = -1
            else:
                out[r * w + c] = rr * w + cc


def walk_steps(v: np.ndarray, mask: np.ndarray, sign: float) -> np.ndarray:
    """Flat index of the 8-neighbour each pixel steps to along sign·v (−1: leaves the mask)."""
    out = np.empty(mask.size, dtype=np.int32)
    _step_kernel(np.ascontiguousarray(v, dtype=np.float32), np.ascontiguousarray(mask, dtype=np.bool_),
                 float(sign), _DROW, _DCOL, out)
    return out


_WALK_GROUP = 8
"""Walks advanced in lock-step per thread: their memory loads overlap (≈ 3× faster)."""


@numba.njit(cache=True, parallel=True)
def _mark_kernel(packed, steps, max_steps, eps, marked):
    """From every pixel p0 with Θ > ε, walk the steps until Θ < ε or v·v(p0) < ε; mark the stop.

    `packed[p] = (Θ, v_x, v_y)` keeps one step's reads in one cache line.
    """
    n = packed.shape[0]
    groups = (n + _WALK_GROUP - 1) // _WALK_GROUP
    for g in numba.prange(groups):
        at = np.empty(_WALK_GROUP, dtype=np.int64)
        vx0 = np.empty(_WALK_GROUP, dtype=np.float32)
        vy0 = np.empty(_WALK_GROUP, dtype=np.float32)
        alive = np.zeros(_WALK_GROUP, dtype=np.bool_)
        active = 0
        for j in range(_WALK_GROUP):
            p0 = g * _WALK_GROUP + j
            if p0 < n and packed[p0, 0] > eps:
                at[j] = p0
                vx0[j] = packed[p0, 1]
                vy0[j] = packed[p0, 2]
                alive[j] = True
                active += 1
        taken = 0
        while active > 0 and taken < max_steps:
            taken += 1
            for j in range(_WALK_GROUP):
                if not alive[j]:
                    continue
                p = steps[at[j]]
                if p < 0:
                    alive[j] = False
                    active -= 1
                elif packed[p, 0] < eps or packed[p, 1] * vx0[j] + packed[p, 2] * vy0[j] < eps:
                    marked[p] = True
                    alive[j] = False
                    active -= 1
                else:
                    at[j] = p


def centerlines_and_boundaries(theta: np.ndarray, v: np.ndarray, mask: np.ndarray, max_steps: int,
                               eps: float = cv.EPSILON, steps: tuple[np.ndarray, np.ndarray] | None = None
                               ) -> tuple[np.ndarray, np.ndarray]:
    """§4.3: boolean maps of center-line (walk along v) and boundary (along −v) pixels.

    From every pixel `x0` with Θ > ε the walk steps to the 8-neighbour nearest ±v of the
    current pixel until Θ < ε or `v·v(x0) < ε` (at most `max_steps` steps, never leaving the
    mask) and marks the pixel where it stops.
    """
    plus, minus = steps if steps is not None else (walk_steps(v, mask, 1.0), walk_steps(v, mask, -1.0))
    packed = np.empty((theta.size, 3), dtype=np.float32)
    packed[:, 0] = np.where(np.ravel(mask), np.ravel(theta), 0.0)
    packed[:, 1:] = np.reshape(v, (-1, 2))
    centre = np.zeros(theta.size, dtype=np.bool_)
    boundary = np.zeros(theta.size, dtype=np.bool_)
    _mark_kernel(packed, plus, int(max_steps), float(eps), centre)
    _mark_kernel(packed, minus, int(max_steps), float(eps), boundary)
    return centre.reshape(theta.shape), boundary.reshape(theta.shape)


@numba.njit(cache=True)
def _first_marked_kernel(steps, marked, target, dist):
    """For every pixel, the first marked pixel on its walk (itself included) and the steps to it.

    The walk is deterministic, so a pixel's answer is its successor's plus one step: each
    chain is followed once and unwound (pixels on a loop without marks get −1).
    """
    n = steps.shape[0]
    state = np.zeros(n, dtype=np.int8)
    stack = np.empty(n, dtype=np.int32)
    for start in range(n):
        if state[start] == 2:
            continue
        top = 0
        p = start
        while True:
            if state[p] == 2:
                t, d = target[p], dist[p]
                break
            if state[p] == 1:
                t, d = -1, 0
                break
            if marked[p]:
                state[p] = 2
                target[p] = p
                dist[p] = 0
                t, d = p, 0
                break
            state[p] = 1
            stack[top] = p
            top += 1
            q = steps[p]
            if q < 0:
                t, d = -1, 0
                break
            p = q
        while top > 0:
            top -= 1
            p = stack[top]
            state[p] = 2
            if t >= 0:
                d += 1
            target[p] = t
            dist[p] = d


def first_marked(steps: np.ndarray, marked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(target, dist)`: first marked pixel along each pixel's walk (−1: none) and its step count."""
    target = np.empty(steps.shape[0], dtype=np.int32)
    dist = np.empty(steps.shape[0], dtype=np.int32)
    _first_marked_kernel(steps, np.ascontiguousarray(marked, dtype=np.bool_).ravel(), target, dist)
    return target, dist


@numba.njit(cache=True)
def _bilinear(img, w, row, col):
    """Bilinear sample of a flat (h·w) image at continuous (row, col), clamped to the image."""
    h = img.shape[0] // w
    row = min(max(row, 0.0), h - 1.0)
    col = min(max(col, 0.0), w - 1.0)
    r0 = min(int(row), max(h - 2, 0))
    c0 = min(int(col), max(w - 2, 0))
    fr = row - r0
    fc = col - c0
    r1 = min(r0 + 1, h - 1)
    c1 = min(c0 + 1, w - 1)
    top = img[r0 * w + c0] * (1.0 - fc) + img[r0 * w + c1] * fc
    bottom = img[r1 * w + c0] * (1.0 - fc) + img[r1 * w + c1] * fc
    return top * (1.0 - fr) + bottom * fr


@numba.njit(cache=True, inline="always")
def _traced_line(p, theta, mask, to_centre, centre_dist, to_boundary, boundary_dist, cells, max_steps, eps):
    """(x0, x1) of the line traced from pixel p, or (−1, −1) when it yields none."""
    if not mask[p] or theta[p] <= eps:
        return -1, -1
    x0 = to_centre[p]
    x1 = to_boundary[p]
    if x0 < 0 or x1 < 0 or centre_dist[p] > max_steps or boundary_dist[p] > max_steps or cells[x0] < 0:
        return -1, -1
    return x0, x1


@numba.njit(cache=True)
def _group_lines(theta, mask, to_centre, centre_dist, to_boundary, boundary_dist, cells, max_steps, eps):
    """Pixels grouped by their line's center-line pixel x0: (order, offsets) of a counting sort."""
    n = theta.shape[0]
    count = np.zeros(n + 1, dtype=np.int64)
    for p in range(n):
        x0, _ = _traced_line(p, theta, mask, to_centre, centre_dist, to_boundary, boundary_dist, cells,
                             max_steps, eps)
        if x0 >= 0:
            count[x0 + 1] += 1
    offsets = np.cumsum(count)
    fill = offsets[:-1].copy()
    order = np.empty(offsets[-1], dtype=np.int64)
    for p in range(n):
        x0, x1 = _traced_line(p, theta, mask, to_centre, centre_dist, to_boundary, boundary_dist, cells,
                              max_steps, eps)
        if x0 >= 0:
            order[fill[x0]] = x1
            fill[x0] += 1
    return order, offsets


_N_CHUNKS = 16


@numba.njit(cache=True, parallel=True)
def _accumulate_kernel(theta, w, order, offsets, cells, n_cells, max_len, floor, power):
    """Sample each distinct line (x0, x1) once and add it with its weight (see `trace_cross_sections`)."""
    n = theta.shape[0]
    sums = np.zeros((_N_CHUNKS, n_cells, 8, max_len + 1), dtype=np.float64)
    weights = np.zeros((_N_CHUNKS, n_cells, 8), dtype=np.float64)
    counts = np.zeros((_N_CHUNKS, n_cells, 8), dtype=np.int64)
    per_chunk = (n + _N_CHUNKS - 1) // _N_CHUNKS
    for chunk in numba.prange(_N_CHUNKS):
        samples = np.empty(max_len + 1, dtype=np.float64)
        for x0 in range(chunk * per_chunk, min(n, (chunk + 1) * per_chunk)):
            a, b = offsets[x0], offsets[x0 + 1]
            if a == b:
                continue
            ends = np.sort(order[a:b])
            cell = cells[x0]
            f2 = np.float64(floor[cell]) ** 2
            r0 = x0 // w
            c0 = x0 - r0 * w
            i = 0
            while i < ends.shape[0]:
                x1 = ends[i]
                j = i
                while j < ends.shape[0] and ends[j] == x1:
                    j += 1
                multiplicity = j - i
                i = j
                r1 = x1 // w
                c1 = x1 - r1 * w
                dx = np.float64(c1 - c0)
                dy = np.float64(r0 - r1)
                length = np.sqrt(dx * dx + dy * dy)
                if length <= 0.0 or length > max_len:
                    continue
                dx /= length
                dy /= length
                k = _neighbour_bin(dx, dy)
                n_t = int(np.floor(length)) + 1
                peak = 0.0
                for t in range(n_t):
                    value = _bilinear(theta, w, r0 - t * dy, c0 + t * dx)
                    if f2 > 0.0:
                        value = np.sqrt(max(value * value - f2, 0.0))
                    samples[t] = value
                    peak = max(peak, value)
                weight = multiplicity * peak ** power if power != 0.0 else np.float64(multiplicity)
                if weight <= 0.0:
                    continue
                for t in range(n_t):
                    sums[chunk, cell, k, t] += weight * samples[t]
                weights[chunk, cell, k] += weight
                counts[chunk, cell, k] += multiplicity
    return sums.sum(axis=0), weights.sum(axis=0), counts.sum(axis=0)


def trace_cross_sections(theta: np.ndarray, v: np.ndarray, mask: np.ndarray, centre: np.ndarray,
                         boundary: np.ndarray, cells: np.ndarray, n_cells: int, max_len: int,
                         eps: float = cv.EPSILON, steps: tuple[np.ndarray, np.ndarray] | None = None,
                         floor: np.ndarray | None = None, power: float = 0.0
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """§4.3–4.4 for one scale: `(sums (cells, 8, R+1), weights (cells, 8), lines (cells, 8))`.

    From every pixel with Θ > ε, the first center-line pixel `x0` along v and the first
    boundary pixel `x1` along −v are found (walks of at most `max_len` steps, the pixel
    itself included); lines longer than `max_len` are skipped. `Θ` is sampled bilinearly at
    `x0 + t·d`, `t = 0…⌊|x1−x0|⌋`, `d` is snapped to its direction bin and the samples are
    added to the cell of `x0` (`cells[x0] < 0`: no cell, the line is dropped). Past its own
    end a line adds zero. Pixels sharing a line are counted, and the line sampled once.

    Robust estimation (see `ExtractionParams`): with a `floor (cells,)` each sample is
    reduced in quadrature, `√max(θ² − floor², 0)`, and each line is weighted by its pixel
    count times its reduced peak to the `power`; lines that never rise above the floor carry
    no weight and are not counted in `lines`. `floor=None, power=0` is the plain mean of Eq. 2
    (`weights == lines`).
    """
    h, w = theta.shape
    flat_mask = np.ascontiguousarray(mask, dtype=np.bool_).ravel()
    flat_theta = np.ascontiguousarray(theta, dtype=np.float32).ravel()
    plus, minus = steps if steps is not None else (walk_steps(v, mask, 1.0), walk_steps(v, mask, -1.0))
    to_centre, centre_dist = first_marked(plus, centre)
    to_boundary, boundary_dist = first_marked(minus, boundary)
    flat_cells = np.ascontiguousarray(cells, dtype=np.int32).ravel()
    order, offsets = _group_lines(flat_theta, flat_mask, to_centre, centre_dist, to_boundary, boundary_dist,
                                  flat_cells, int(max_len), float(eps))
    floor = np.zeros(max(int(n_cells), 1), dtype=np.float64) if floor is None else np.asarray(floor, np.float64)
    return _accumulate_kernel(flat_theta, w, order, offsets, flat_cells, int(n_cells), int(max_len),
                              np.ascontiguousarray(floor), float(power))


class CellGroups:
    """The pixels of each template cell, sorted once, for per-cell order statistics."""

    def __init__(self, cells: np.ndarray, mask: np.ndarray, n_cells: int) -> None:
        flat = np.where(np.ravel(mask), np.ravel(cells), -1)
        self.order = np.argsort(flat, kind="stable")
        self.bounds = np.searchsorted(flat[self.order], np.arange(n_cells + 1))
        self.n_cells = n_cells

    def quantiles(self, values: np.ndarray, q: float) -> np.ndarray:
        """The `q`-quantile of `values` over each cell's pixels (0 for a cell without pixels)."""
        ordered = np.ravel(values)[self.order]
        out = np.zeros(self.n_cells, dtype=np.float32)
        for c in range(self.n_cells):
            lo, hi = self.bounds[c], self.bounds[c + 1]
            if hi > lo:
                out[c] = np.quantile(ordered[lo:hi], q)
        return out


NOISE_QUANTILE = 0.25
"""Θ_s quantile a cell's noise floor is read from: the median would be a wrinkle's level once
wrinkles cover half a cell, the lower quartile only beyond three quarters."""

RAYLEIGH_RMS_PER_Q25 = float(np.sqrt(2.0) / np.sqrt(2.0 * np.log(4.0 / 3.0)))
"""RMS / lower quartile of a Rayleigh variable: the length of a 2D Gaussian noise vector."""


def noise_floors(theta: np.ndarray, groups: CellGroups) -> np.ndarray:
    """Per cell, the RMS level of Θ_s that noise alone would give.

    Pores and sensor noise make `Δn_s` a roughly Gaussian 2D vector, so Θ_s is Rayleigh
    distributed; its RMS is read from the lower quartile (wrinkles over a quarter of a cell
    raise it by about a fifth).
    """
    return groups.quantiles(theta, NOISE_QUANTILE) * np.float32(RAYLEIGH_RMS_PER_Q25)


@dataclasses.dataclass(frozen=True)
class ExtractionParams:
    """Parameters of §4 (defaults from paper §6.1), lengths in pixels at N = 1024.

    `noise_floor_factor` and `strength_power` make the patch profiles statistics of wrinkles
    rather than of skin texture and sensor noise: per scale and cell the noise floor is the RMS
    of Θ_s that noise alone gives (`noise_floors`), each traced sample is reduced in quadrature
    by `noise_floor_factor` × that floor (noise adds to an angle magnitude in quadrature) and
    each line is weighted by its reduced peak to the `strength_power`, so the few strong lines
    of real wrinkles outweigh the many weak ones of pores. `0, 0` gives the paper's plain mean
    (Eq. 2). The defaults were chosen by measurement (README, "Statistics of wrinkles"): they
    keep mid-scale profiles within 10 % when pores of a tenth of the furrow depth are added,
    while a full reduction (factor 1) trims the profiles' tails and reconstructs furrows less well.
    """

    sigmas_at_1024: tuple[float, ...] = cv.SIGMAS_AT_1024
    epsilon: float = cv.EPSILON
    max_length_at_1024: float = cv.MAX_LENGTH_AT_1024
    noise_floor_factor: float = 0.75
    strength_power: float = 3.0

    def sigmas_px(self, size: int) -> np.ndarray:
        return cv.sigmas_px(size, self.sigmas_at_1024)

    def max_length_px(self, size: int) -> int:
        return int(round(cv.scale_px(self.max_length_at_1024, size)))

    def to_dict(self) -> dict:
        return {"sigmas_at_1024": list(self.sigmas_at_1024), "epsilon": self.epsilon,
                "max_length_at_1024": self.max_length_at_1024, "noise_floor_factor": self.noise_floor_factor,
                "strength_power": self.strength_power}


def patch_statistics(normals: np.ndarray, mask: np.ndarray, cells: np.ndarray, cell_regions: list[str],
                     template_id: str, template_sha256: str, params: ExtractionParams = ExtractionParams(),
                     progress: ProgressCallback | None = None, source: dict | None = None,
                     description: str = "", extra_params: dict | None = None) -> WrinkleStatistics:
    """§4 end to end on a tangent-space normal map: the patch statistics of an example face.

    `cells[i, j]` is the template cell of each pixel (−1 outside or masked: no statistics).
    Profiles are the weighted means of `trace_cross_sections` with the noise floor and
    strength weighting of `params`; `lines` counts the lines that carry weight.
    """
    size = normals.shape[0]
    sigmas = params.sigmas_px(size)
    max_len = params.max_length_px(size)
    n_cells = len(cell_regions)
    m = len(sigmas)
    theta = np.zeros((m, n_cells, 8, max_len + 1), dtype=np.float32)
    lines = np.zeros((m, n_cells, 8), dtype=np.int32)
    noise_floor = np.zeros((m, n_cells), dtype=np.float32)
    groups = CellGroups(cells, mask, n_cells)
    if progress:
        progress(0.0, "smoothing normals")
    for s, (v, th) in enumerate(iter_detail_maps(normals, mask, sigmas)):
        if progress:
            progress((s + 0.3) / m, f"scale {s + 1}/{m}: center-lines and boundaries")
        noise_floor[s] = noise_floors(th, groups)
        steps = (walk_steps(v, mask, 1.0), walk_steps(v, mask, -1.0))
        centre, boundary = centerlines_and_boundaries(th, v, mask, max_len, params.epsilon, steps)
        if progress:
            progress((s + 0.6) / m, f"scale {s + 1}/{m}: tracing cross-sections")
        sums, weights, counts = trace_cross_sections(th, v, mask, centre, boundary, cells, n_cells, max_len,
                                                     params.epsilon, steps,
                                                     params.noise_floor_factor * noise_floor[s],
                                                     params.strength_power)
        with np.errstate(invalid="ignore", divide="ignore"):
            theta[s] = np.where(weights[..., None] > 0, sums / np.where(weights > 0, weights, 1.0)[..., None], 0.0)
        lines[s] = counts
    if progress:
        progress(1.0, "done")
    all_params = dict(params.to_dict(), size=size)
    all_params.update(extra_params or {})
    return WrinkleStatistics(
        theta=theta, lines=lines, extent=profile_extent(theta), sigmas_px=sigmas, resolution=size,
        template_id=template_id, template_sha256=template_sha256, cell_regions=cell_regions,
        params=all_params, source=source or {}, description=description,
        provenance={"op": "extract", "source": (source or {}).get("file", "")}, noise_floor=noise_floor,
    )


def filled_profiles(theta: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """Profiles with empty direction bins filled from their nearest non-empty neighbours.

    A bin without traced lines is missing data, not a flat profile: it is interpolated in
    angle between the nearest non-empty bins on either side (a cell with a single non-empty
    bin takes it everywhere). Cells with no lines at a scale stay zero; the dual-graph
    lookup drops them. The sample at t = 0 is set to 0: the direction to a stroke is
    undefined on it, so a tilt there would make the normals jump across every stroke (the
    measured value is the Θ of the discrete center-line pixel, up to a pixel off the valley).
    """
    theta = np.asarray(theta, dtype=np.float32)
    out = theta.copy()
    m, n_cells = lines.shape[:2]
    for s in range(m):
        for c in range(n_cells):
            have = np.nonzero(lines[s, c] > 0)[0]
            if have.size == 0 or have.size == 8:
                continue
            for k in set(range(8)) - set(have.tolist()):
                after = have[(have - k) % 8 == ((have - k) % 8).min()][0]
                before = have[(k - have) % 8 == ((k - have) % 8).min()][0]
                da, db = (after - k) % 8, (k - before) % 8
                out[s, c, k] = (theta[s, c, before] * da + theta[s, c, after] * db) / (da + db)
    out[..., 0] = 0.0
    return out


def valid_cells(lines: np.ndarray, masked: np.ndarray) -> np.ndarray:
    """`(m, cells)` bool: cells that carry statistics at each scale (not masked, some lines)."""
    return (lines.sum(axis=2) > 0) & ~np.asarray(masked, dtype=bool)[None, :]


@numba.njit(cache=True, inline="always")
def _polar_coordinates(dx, dy, r):
    """Bins (k0, k1), angular fraction, radius sample and fraction of a lookup at (d, r ≥ 0)."""
    a = math.atan2(dy, dx) * (4.0 / math.pi)
    if a < 0.0:
        a += 8.0
    floor_a = math.floor(a)
    k0 = int(floor_a) % 8
    i0 = int(r)
    return k0, (k0 + 1) % 8, a - floor_a, i0, r - i0


@numba.njit(cache=True, inline="always")
def _radial_weights(i0, fr, n_samples, cubic):
    """Weights of the samples i0 − 1 … i0 + 2 of a profile read at r = i0 + fr: linear, or
    Catmull-Rom (C¹) continued oddly through r = 0 (θ(−1) = −θ(1), so the signed tilt is
    smooth across a centre-line) and by zeros past the last sample."""
    if not cubic:
        return 0.0, 1.0 - fr, fr, 0.0
    f2 = fr * fr
    f3 = f2 * fr
    w0 = 0.5 * (-fr + 2.0 * f2 - f3)
    w1 = 0.5 * (2.0 - 5.0 * f2 + 3.0 * f3)
    w2 = 0.5 * (fr + 4.0 * f2 - 3.0 * f3)
    w3 = 0.5 * (f3 - f2)
    if i0 == 0:
        w2 -= w0
        w0 = 0.0
    if i0 + 2 >= n_samples:
        w3 = 0.0
    return w0, w1, w2, w3


@numba.njit(cache=True, inline="always")
def _bin_value(profiles, s, cell, k, i0, w0, w1, w2, w3):
    """One bin's profile from the radial weights; never negative."""
    value = w1 * profiles[s, cell, k, i0] + w2 * profiles[s, cell, k, i0 + 1]
    if w0 != 0.0:
        value += w0 * profiles[s, cell, k, i0 - 1]
    if w3 != 0.0:
        value += w3 * profiles[s, cell, k, i0 + 2]
    return max(value, 0.0)


@numba.njit(cache=True, inline="always")
def _cell_value(profiles, s, cell, k0, k1, fa, i0, w0, w1, w2, w3):
    return ((1.0 - fa) * _bin_value(profiles, s, cell, k0, i0, w0, w1, w2, w3)
            + fa * _bin_value(profiles, s, cell, k1, i0, w0, w1, w2, w3))


@numba.njit(cache=True)
def profile_value(profiles, s, cell, dx, dy, r, extent, cubic=False):
    """θ^P_s(d, r) of one cell: polar interpolation between direction bins, linear (or with
    `cubic`, C¹ Catmull-Rom) in r."""
    if r < 0.0 or r > extent or r >= profiles.shape[3] - 1:
        return 0.0
    k0, k1, fa, i0, fr = _polar_coordinates(dx, dy, r)
    w0, w1, w2, w3 = _radial_weights(i0, fr, profiles.shape[3], cubic)
    return _cell_value(profiles, s, cell, k0, k1, fa, i0, w0, w1, w2, w3)


@numba.njit(cache=True, inline="always")
def blended_profile_value(profiles, valid, s, cell_ids, weights, dx, dy, r, extent, cubic=False):
    """θ^{P(y)}_s(d, r): the cells' lookups blended by dual-graph weights, invalid cells dropped;
    linear in r, or with `cubic` C¹ (see `_radial_weights`)."""
    if r < 0.0 or r > extent or r >= profiles.shape[3] - 1:
        return 0.0
    k0, k1, fa, i0, fr = _polar_coordinates(dx, dy, r)
    w0, w1, w2, w3 = _radial_weights(i0, fr, profiles.shape[3], cubic)
    total = 0.0
    norm = 0.0
    for j in range(cell_ids.shape[0]):
        cell = cell_ids[j]
        wj = weights[j]
        if cell < 0 or wj <= 0.0 or not valid[s, cell]:
            continue
        total += wj * _cell_value(profiles, s, cell, k0, k1, fa, i0, w0, w1, w2, w3)
        norm += wj
    if norm <= 0.0:
        return 0.0
    return total / norm


@numba.njit(cache=True)
def _sample_kernel(profiles, dx, dy, r, extent, out):
    for i in range(out.shape[0]):
        out[i] = profile_value(profiles, 0, 0, dx[i], dy[i], r[i], extent, True)


def _sample_cell(stats, s: int, cell: int, dx: np.ndarray, dy: np.ndarray, r: np.ndarray) -> np.ndarray:
    """θ^P_s(d, r) of one cell at directions (dx, dy) and radii r, as `sum`-mode synthesis looks
    it up (C¹ in r; `paper` mode reads it linearly)."""
    if not (0 <= s < stats.n_scales and 0 <= cell < stats.n_cells):
        raise ValueError(f"scale {s} / cell {cell} outside {stats.n_scales} scales × {stats.n_cells} cells")
    profiles = filled_profiles(stats.theta[s:s + 1, cell:cell + 1], stats.lines[s:s + 1, cell:cell + 1])
    out = np.zeros(np.size(r), dtype=np.float64)
    _sample_kernel(profiles, *(np.ascontiguousarray(np.ravel(a), dtype=np.float64) for a in (dx, dy, r)),
                   float(stats.extent[s]), out)
    return out.reshape(np.shape(r))


def polar_profile(stats, s: int, cell: int, n_angles: int = 64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ^P_s(d, r) of one cell around the circle (Fig. 9/11) with the lookup `sum`-mode synthesis uses.

    Returns `angles (n_angles,)` in radians (direction d = (cos a, sin a), x along columns, y
    up), `radii (R+1,)` in pixels of the statistics' map and `values (n_angles, R+1)` in
    radians; zero beyond the scale's extent, as in synthesis.
    """
    angles = np.linspace(0.0, 2.0 * np.pi, n_angles, endpoint=False)
    radii = np.arange(stats.max_radius + 1, dtype=np.float64)
    a, r = np.meshgrid(angles, radii, indexing="ij")
    return angles, radii, _sample_cell(stats, s, cell, np.cos(a), np.sin(a), r)


def polar_image(stats, s: int, cell: int, n: int = 129) -> tuple[np.ndarray, np.ndarray]:
    """The polar profile of one cell as an `(n, n)` image over the disc of the scale's extent.

    Returns `coords (n,)` (pixels from the center-line, the same for x and y) and `image` with
    `image[i, j]` = θ at (x = coords[j], y = coords[i]), y up.
    """
    reach = float(stats.extent[s]) if stats.extent[s] > 0 else float(stats.max_radius)
    coords = np.linspace(-reach, reach, n)
    x, y = np.meshgrid(coords, coords)
    return coords, _sample_cell(stats, s, cell, x, y, np.hypot(x, y))


def extraction_cells(placement, size: int) -> np.ndarray:
    """Template cell of each pixel for extraction: −1 outside the template and in masked cells."""
    from app.engine.cells import cell_index_map

    cells = cell_index_map(placement, size)
    masked = np.asarray(placement.template.masked, dtype=bool).ravel()
    cells[(cells >= 0) & masked[np.maximum(cells, 0)]] = -1
    return cells


def extract_statistics(normals: np.ndarray, mask: np.ndarray, placement, params: ExtractionParams = ExtractionParams(),
                       progress: ProgressCallback | None = None, source: dict | None = None,
                       description: str = "", extra_params: dict | None = None) -> WrinkleStatistics:
    """Statistics of an example face whose template placement is given (§4.1–4.4)."""
    size = normals.shape[0]
    template = placement.template
    stats = patch_statistics(normals, mask, extraction_cells(placement, size), template.cell_regions(),
                             template.id, template.sha256, params, progress, source, description, extra_params)
    stats.params["placement"] = [[float(u), float(v)] for u, v in np.asarray(placement.vertices).reshape(-1, 2)]
    return stats
