"""Normal-to-height (SPEC §9: lsq at N = 2048 ≤ 0.4 s on the full rectangle, ≤ 1.5 s on a face
mask; RMS error ≤ 1e-4 / 1e-3 of the height range), beside a Frankot–Chellappa FFT integration
of the same normals in the same process as the time reference.

Ground truth: `ground_truth_height` (Gaussian furrows + a non-periodic sinusoid + a tilt) →
`normalmaps.height_to_normals` → each method; the error is the RMS over the mask of the
difference after removing its mean, divided by the true height range there, printed in
parts per million (1e-4 = 100 ppm).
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


def run(select: list[str]) -> Iterator[Figure]:
    from app.engine import height
    from app.engine.normalmaps import height_to_normals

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
