"""Normal-to-height (SPEC §9: lsq at N = 2048 ≤ 0.4 s on the full rectangle, ≤ 1.5 s on a face
mask; RMS error ≤ 1e-4 / 1e-3 of the height range), beside a Frankot–Chellappa FFT integration
of the same normals in the same process as the time reference.

Ground truth: `ground_truth_height` (Gaussian furrows + a non-periodic sinusoid + a tilt) →
`normalmaps.height_to_normals` → each method; the error is the RMS over the mask of the
difference after removing its mean, divided by the true height range there, printed in
parts per million (1e-4 = 100 ppm).

The `delta` height (what strokes add), beside the same change integrated over the whole mask
as the reference: three wrinkles of known cross-section (`added_wrinkles`) turned onto the
face's normals the way synthesis adds them; its time, its largest value further than twice a
wrinkle's reach from every wrinkle (% of its peak; target ≤ 1 %) and its RMS error against
the wrinkles (ppm of their peak).
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from benchmarks.harness import Figure, median_time, wanted

SIZES = (1024, 2048)
TIME_TARGETS = {("full", 2048): 0.4, ("face", 2048): 1.5}
ERROR_TARGETS = {"full": 1e-4, "face": 1e-3}

_FURROWS = (  # centre (u, v), angle, curvature, width and depth as fractions of N
    (0.50, 0.70, 0.15, 0.8, 0.010, 0.010),
    (0.42, 0.58, 1.10, -1.5, 0.006, 0.006),
    (0.62, 0.30, -0.40, 0.5, 0.020, 0.015),
    (0.30, 0.35, 2.00, 0.0, 0.004, 0.003),
)


def texel_uv(size: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) of every texel centre, `(N, N)` each (SPEC §1: u along columns, v up)."""
    from app.engine.conventions import pixel_to_uv

    idx = np.arange(size)
    u, v = pixel_to_uv(idx[:, None], idx[None, :], size)
    return np.broadcast_to(u, (size, size)), np.broadcast_to(v, (size, size))


def ground_truth_height(size: int) -> np.ndarray:
    """An analytic `(N, N)` height in pixels: curved Gaussian furrows `−a·exp(−d²/w²)` of
    several widths, a sinusoid whose period does not divide the image, and a tilt."""
    u, v = texel_uv(size)
    h = 0.02 * size * np.sin(2 * np.pi * (1.3 * u + 0.7 * v) + 0.4) + 0.05 * size * u - 0.03 * size * v
    for cu, cv, angle, bend, width, depth in _FURROWS:
        across = (u - cu) * np.sin(angle) - (v - cv) * np.cos(angle)
        along = (u - cu) * np.cos(angle) + (v - cv) * np.sin(angle)
        h -= depth * size * np.exp(-((across + bend * along ** 2) / width) ** 2)
    return h


def face_mask(size: int) -> np.ndarray:
    """A face-shaped `(N, N)` mask: an ellipse with holes for the eyes and the mouth."""
    u, v = texel_uv(size)
    mask = ((u - 0.5) / 0.42) ** 2 + ((v - 0.5) / 0.48) ** 2 < 1.0
    for cu, cv, ru, rv in ((0.33, 0.60, 0.08, 0.04), (0.67, 0.60, 0.08, 0.04), (0.50, 0.25, 0.14, 0.035)):
        mask &= ((u - cu) / ru) ** 2 + ((v - cv) / rv) ** 2 > 1.0
    return mask


def relative_rms(height: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None) -> float:
    """RMS over `mask` of `height − truth` after removing the mean, over the truth's range."""
    m = np.ones(truth.shape, dtype=bool) if mask is None else mask
    err = height[m] - truth[m]
    err = err - err.mean()
    return float(np.sqrt(np.mean(err * err)) / (truth[m].max() - truth[m].min()))


_WRINKLES = (  # start and end (row, col) as fractions of N, depth and half-width in px at 1024
    ((0.25, 0.35), (0.22, 0.65), 3.0, 5.0),
    ((0.45, 0.30), (0.70, 0.40), 4.0, 12.0),
    ((0.60, 0.62), (0.66, 0.75), 2.0, 4.0),
)
WRINKLE_REACH = 6.0
"""A wrinkle's cross-section is 0 further than this many half-widths from its centre-line."""


def added_wrinkles(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Heights `(N, N)` of `_WRINKLES` (valleys with low bulges, fading in and out at their ends,
    exactly 0 beyond their reach) and every texel's distance to the nearest one's reach."""
    r, c = np.mgrid[0:size, 0:size].astype(np.float64)
    total = np.zeros((size, size))
    beyond = np.full((size, size), np.inf)
    scale = size / 1024.0
    for (ra, ca), (rb, cb), depth, width in _WRINKLES:
        r0, c0, r1, c1 = ra * size, ca * size, rb * size, cb * size
        dr, dc = r1 - r0, c1 - c0
        length = np.hypot(dr, dc)
        along = ((r - r0) * dr + (c - c0) * dc) / length
        t = np.clip(along / length, 0.0, 1.0)
        distance = np.hypot(r - r0 - t * dr, c - c0 - t * dc)
        q = (distance / (width * scale)) ** 2
        fade = np.clip(np.minimum(along, length - along) / (20.0 * scale), 0.0, 1.0)
        total += np.where(q < WRINKLE_REACH ** 2, -depth * scale * (1.0 - 0.5 * q) * np.exp(-q), 0.0) * (
            fade * fade * (3.0 - 2.0 * fade))
        beyond = np.minimum(beyond, distance / (WRINKLE_REACH * width * scale))
    return total, beyond


def turned_onto(detail: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Detail normals (relative to +z) carried onto `base` by the smallest rotation taking +z to
    each base normal, as synthesis adds a wrinkle's rotation to the surface's normal."""
    a = np.stack([-base[..., 1], base[..., 0], np.zeros(base.shape[:2])], axis=-1)
    c = base[..., 2:3]
    return detail * c + np.cross(a, detail) + a * np.sum(a * detail, axis=-1, keepdims=True) / (1.0 + c)


def _delta_figures(size: int, select: list[str]) -> Iterator[Figure]:
    from app.engine import height as hm
    from app.engine.normalmaps import height_to_normals

    names = [f"height_delta_{size}_{kind}" for kind in ("time", "far", "rms")]
    if not any(wanted(n, select) for n in names):
        return
    mask = face_mask(size)
    base = height_to_normals(ground_truth_height(size), 1.0, mask)
    wrinkles, beyond = added_wrinkles(size)
    output = turned_onto(height_to_normals(wrinkles, 1.0), base).astype(np.float32)
    output[~mask] = base[~mask]
    gx, gy = hm.slopes(hm.relative_normals(output, base), 1.0, mask)
    local = hm.delta_height(output, base, mask)
    whole = hm.integrate_slopes(gx, gy, mask)
    t_local = median_time(lambda: hm.delta_height(output, base, mask), repeat=3, warmup=0)
    t_whole = median_time(lambda: hm.integrate_slopes(gx, gy, mask), repeat=3, warmup=0)
    far = mask & (beyond > 2.0)
    peak = float(np.abs(wrinkles[mask]).max())

    def far_value(h):
        return float(np.abs(h[far]).max()) / float(np.abs(h[mask]).max()) * 100.0

    def rms(h):
        err = h[mask] - wrinkles[mask]
        return float(np.sqrt(np.mean(err * err))) / peak * 1e6

    yield Figure(names[0], t_local, "s", t_whole, None, note="reference: the change integrated over the whole mask")
    yield Figure(names[1], far_value(local), "%", far_value(whole), 1.0,
                 note="largest |delta| beyond twice a wrinkle's reach, % of its peak")
    yield Figure(names[2], rms(local), "ppm", rms(whole), None, note="RMS error against the added wrinkles / peak")


def run(select: list[str]) -> Iterator[Figure]:
    from app.engine import height
    from app.engine.normalmaps import height_to_normals

    for size in SIZES:
        yield from _delta_figures(size, select)

    for size in SIZES:
        truth = ground_truth_height(size)
        for region in ("full", "face"):
            mask = None if region == "full" else face_mask(size)
            names = {m: f"height_{m}_{region}_{size}" for m in height.METHODS}
            if not any(wanted(f"{n}_{kind}", select) for n in names.values() for kind in ("time", "rms")):
                continue
            normals = height_to_normals(truth, 1.0, mask)
            results, times = {}, {}
            for method in ("fft", "lsq", "dm11"):
                results[method] = height.integrate(normals, mask, method=method)
                repeat = 3 if method != "dm11" else 1
                times[method] = median_time(lambda: height.integrate(normals, mask, method=method),
                                            repeat=repeat, warmup=0)
            for method in height.METHODS:
                error = relative_rms(results[method], truth, mask)
                yield Figure(f"{names[method]}_time", times[method], "s", times["fft"],
                             TIME_TARGETS.get((region, size)) if method == "lsq" else None,
                             note="reference: Frankot–Chellappa FFT")
                yield Figure(f"{names[method]}_rms", error * 1e6, "ppm", None,
                             ERROR_TARGETS[region] * 1e6 if method == "lsq" else None,
                             note="RMS error / height range, parts per million" + (
                                 "; dm11 drops shapes wider than its rays" if method == "dm11" else ""))
