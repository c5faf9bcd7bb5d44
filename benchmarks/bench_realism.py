"""Realism by self-reconstruction (SPEC §11): an example face's own center-lines per scale,
drawn as strokes at that scale on its smoothest map n_m with its own statistics, against its
real n_0 — mean angular error beside (a) no wrinkles (n_m itself, the reference) and (b) the
same strokes with a Gaussian-furrow profile fitted globally per scale."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from benchmarks.harness import Figure, wanted

SIZE = 1024
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "leeperrysmith"


def _faces():
    from app.engine import demo, normalmaps, template

    yield "demo", *demo.demo_normals(SIZE), template.identity_placement(template.default_template())
    disp = SHARED / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"
    marks = Path(__file__).resolve().parents[1] / "tests" / "data" / "leeperrysmith_uv_landmarks.json"
    if disp.is_file() and marks.is_file():
        normals = normalmaps.height_to_normals(normalmaps.load_height_map(disp, size=SIZE), 4.0)
        placement = template.place_template(template.default_template(), template.read_landmarks(marks))
        yield "leeperrysmith", normals, np.ones((SIZE, SIZE), bool), placement


def gaussian_profile(t: np.ndarray, depth: float, width: float) -> np.ndarray:
    """Normal-rotation angle across a Gaussian furrow −a·exp(−r²/w²) (the parametric model)."""
    return np.arctan(2.0 * depth * t / width ** 2 * np.exp(-(t / width) ** 2))


def fitted_gaussian_statistics(stats):
    """The entry with every cell's profile replaced by one Gaussian furrow per scale, fitted
    (least squares) to the line-weighted mean profile over all cells and directions."""
    from scipy.optimize import curve_fit

    t = np.arange(stats.max_radius + 1, dtype=np.float64)
    theta = np.zeros_like(stats.theta)
    for s in range(stats.n_scales):
        lines = stats.lines[s].astype(np.float64)
        mean = (stats.theta[s] * lines[..., None]).sum(axis=(0, 1)) / max(lines.sum(), 1.0)
        guess = (float(mean.max()) * 3.0, float(np.argmax(mean)) * 1.4 + 1.0)
        (depth, width), _ = curve_fit(gaussian_profile, t, mean, p0=guess, maxfev=20000)
        theta[s] = gaussian_profile(t, depth, width)[None, None, :]
    theta[:, stats.masked_cells] = 0.0
    return stats.with_theta(theta, {"op": "gaussian-fit", "input": stats.provenance})


def centerline_segments(normals, mask, params, size):
    """Each scale's center-line pixels as zero-length segments with μ = 1 at that scale."""
    from app.engine.detail import iter_detail_maps
    from app.engine.profiles import centerlines_and_boundaries

    out = []
    for v, theta in iter_detail_maps(normals, mask, params.sigmas_px(size)):
        centre, _ = centerlines_and_boundaries(theta, v, mask, params.max_length_px(size))
        rows, cols = np.nonzero(centre)
        out.append(np.column_stack([cols, rows, cols, rows, np.ones(len(rows)), np.ones(len(rows))]).astype(float))
    return out


def mean_angle(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    cross = np.linalg.norm(np.cross(a[mask], b[mask]), axis=-1)
    return float(np.arctan2(cross, (a[mask] * b[mask]).sum(-1)).mean())


def run(select: list[str]) -> Iterator[Figure]:
    from app.engine import profiles
    from app.engine.detail import smoothed_normals
    from app.engine.synthesis import Synthesizer

    params = profiles.ExtractionParams()
    for label, normals, mask, placement in _faces():
        names = [f"realism_{label}_{k}" for k in ("none", "gaussian", "statistics")]
        if not any(wanted(n, select) for n in names):
            continue
        stats = profiles.extract_statistics(normals, mask, placement, params)
        *_, smoothest = smoothed_normals(normals, mask, params.sigmas_px(SIZE))
        segments = centerline_segments(normals, mask, params, SIZE)
        none = mean_angle(smoothest, normals, mask)
        errors = {}
        for kind, entry in (("gaussian", fitted_gaussian_statistics(stats)), ("statistics", stats)):
            engine = Synthesizer(smoothest, mask, entry, placement)
            engine.set_segments(segments)
            errors[kind] = mean_angle(engine.output, normals, mask)
        note = f"{label}: mean angle to n_0 over the mask; reference: no wrinkles (n_m)"
        yield Figure(names[0], none * 1000, "mrad", none * 1000, None, note=note)
        yield Figure(names[1], errors["gaussian"] * 1000, "mrad", none * 1000, None, note=note)
        yield Figure(names[2], errors["statistics"] * 1000, "mrad", none * 1000, None,
                     note=note + f"; statistics beat the Gaussian profile: {errors['statistics'] < errors['gaussian']}")
