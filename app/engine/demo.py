"""The built-in demo face, modelled procedurally (no data files needed).

An aged example face as a height field in the default template's canonical UV frame:
forehead lines, glabella creases, crow's feet, under-eye and nasolabial folds, marionette
lines, a chin crease and neck lines, each a furrow of known cross-section along a curve,
plus faint skin texture. Its landmarks are the template's anchors, so the identity
placement fits it. The same furrows serve as ground truth in tests.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from app.engine import conventions as cv
from app.engine.normalmaps import height_to_normals


@dataclasses.dataclass(frozen=True)
class Furrow:
    """A wrinkle: a polyline in UV, its depth and half-width in pixels at N = 1024."""

    points: tuple[tuple[float, float], ...]
    depth: float
    width: float


def furrow_profile(distance: np.ndarray, depth: float, width: float) -> np.ndarray:
    """Cross-section of a furrow: a valley of `depth` with low bulges on both sides."""
    q = (distance / width) ** 2
    return -depth * (1.0 - 0.5 * q) * np.exp(-q)


def _arc(cx: float, cy: float, rx: float, ry: float, a0: float, a1: float, n: int = 12):
    t = np.linspace(a0, a1, n)
    return tuple((float(cx + rx * np.cos(a)), float(cy + ry * np.sin(a))) for a in t)


def demo_furrows() -> list[Furrow]:
    """The demo face's wrinkles, laid out on the default template's canonical frame."""
    furrows: list[Furrow] = []
    for i, v in enumerate((0.785, 0.815, 0.845, 0.875)):
        wave = tuple((u, v + 0.006 * np.sin(9.0 * u + i)) for u in np.linspace(0.33, 0.67, 14))
        furrows.append(Furrow(wave, depth=1.2 - 0.15 * i, width=3.0 + 0.5 * i))
    for du in (0.018, -0.018):
        furrows.append(Furrow(((0.5 + du, 0.725), (0.5 + 0.8 * du, 0.765)), depth=1.0, width=2.5))
    for side in (1, -1):
        corner = (0.5 + side * 0.108, 0.702)
        crow = []
        for ang in (-0.45, -0.15, 0.15, 0.45):
            d = np.array([side * np.cos(ang), np.sin(ang)])
            crow.append(Furrow((tuple(corner + 0.012 * d), tuple(corner + 0.055 * d)), depth=0.6, width=2.0))
        under = _arc(0.5 + side * 0.073, 0.70, 0.045, 0.03, -2.6, -0.55)
        naso = ((0.5 + side * 0.045, 0.60), (0.5 + side * 0.068, 0.57), (0.5 + side * 0.075, 0.53),
                (0.5 + side * 0.07, 0.49))
        marionette = ((0.5 + side * 0.06, 0.515), (0.5 + side * 0.065, 0.47), (0.5 + side * 0.06, 0.43))
        for f in crow:
            furrows.append(f)
        furrows.append(Furrow(under, depth=0.7, width=3.5))
        furrows.append(Furrow(naso, depth=2.0, width=7.0))
        furrows.append(Furrow(marionette, depth=1.0, width=4.0))
    furrows.append(Furrow(_arc(0.5, 0.49, 0.04, 0.012, -2.6, -0.54), depth=1.0, width=4.0))
    for v in (0.37, 0.35):
        furrows.append(Furrow(tuple((u, v + 0.01 * np.cos(8 * u)) for u in np.linspace(0.36, 0.64, 10)),
                              depth=0.9, width=5.0))
    return furrows


def _segment_distance(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / max(length2, 1e-12), 0.0, 1.0)
    return np.hypot(px - ax - t * dx, py - ay - t * dy)


def furrow_height(furrow: Furrow, size: int) -> tuple[tuple[slice, slice], np.ndarray]:
    """Height of one furrow on its bounding window of a size-N map (pixels as units)."""
    width = cv.scale_px(furrow.width, size)
    depth = cv.scale_px(furrow.depth, size)
    pts = np.array(furrow.points, dtype=np.float64)
    rows, cols = cv.uv_to_pixel(pts[:, 0], pts[:, 1], size)
    reach = 3.0 * width
    r0 = max(int(np.floor(rows.min() - reach)), 0)
    r1 = min(int(np.ceil(rows.max() + reach)) + 1, size)
    c0 = max(int(np.floor(cols.min() - reach)), 0)
    c1 = min(int(np.ceil(cols.max() + reach)) + 1, size)
    rr, cc = np.mgrid[r0:r1, c0:c1].astype(np.float64)
    dist = np.full(rr.shape, np.inf)
    for k in range(len(pts) - 1):
        dist = np.minimum(dist, _segment_distance(cc, rr, cols[k], rows[k], cols[k + 1], rows[k + 1]))
    return (slice(r0, r1), slice(c0, c1)), furrow_profile(dist, depth, width)


def demo_height(size: int = cv.DEFAULT_SIZE, seed: int = 7) -> np.ndarray:
    """The demo face's detail height field in pixels of a size-N map (`(N, N)` float32).

    Where furrows overlap, the stronger one wins, so crossings keep clean valleys.
    """
    height = np.zeros((size, size), dtype=np.float64)
    for furrow in demo_furrows():
        window, h = furrow_height(furrow, size)
        current = height[window]
        height[window] = np.where(np.abs(h) > np.abs(current), h, current)
    noise = np.random.default_rng(seed).standard_normal((size, size))
    texture = gaussian_filter(noise, cv.scale_px(1.5, size))
    height += 0.04 * cv.scale_px(1.0, size) * texture / max(texture.std(), 1e-12)
    return height.astype(np.float32)


def demo_normals(size: int = cv.DEFAULT_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """Tangent-space normal map and mask (all valid) of the demo example face."""
    normals = height_to_normals(demo_height(size), 1.0)
    return normals.astype(np.float32), np.ones((size, size), dtype=bool)


DEMO_ENTRY = "demo-example"


def run_demo(out_dir: Path, size: int = cv.DEFAULT_SIZE, progress=None) -> dict:
    """The pipeline stages available so far on the demo face, with a `report.json`.

    Writes the example face's normal map (16-bit PNG) and a shaded preview, its statistics
    as entry `demo-example` of `library.h5`, and a Fig. 7 inspection picture of Θ_s with
    center-lines and boundaries. Every file is written atomically.
    """
    from app.engine import imagefiles, previews, profiles
    from app.engine.atomic import atomic_write_text
    from app.engine.normalmaps import encode_normal_map
    from app.engine.template import default_template, identity_placement
    from stats_library.stores.hdf5 import HDF5Store

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    normals, mask = demo_normals(size)
    timings["example_face"] = time.perf_counter() - t0
    imagefiles.write_png16(out_dir / "example_normal.png", encode_normal_map(normals))
    imagefiles.write_png8(out_dir / "example_shaded.png", previews.shaded_view(normals))

    placement = identity_placement(default_template())
    t0 = time.perf_counter()
    stats = profiles.extract_statistics(normals, mask, placement, progress=progress,
                                        source={"file": "built-in demo face", "sha256": ""},
                                        description="procedural demo example face")
    timings["statistics"] = time.perf_counter() - t0
    library = HDF5Store(out_dir / "library.h5")
    library.put(DEMO_ENTRY, stats, overwrite=True)

    t0 = time.perf_counter()
    params = profiles.ExtractionParams()
    r0, c0 = (int(x) for x in cv.uv_to_pixel(0.36, 0.90, size))
    span = int(cv.scale_px(256, size))
    window = (slice(r0, r0 + span), slice(c0, c0 + span))
    figure = previews.figure7(normals, mask, params.sigmas_px(size)[:4], params.max_length_px(size), window)
    imagefiles.write_png8(out_dir / "figure7.png", figure)
    timings["figure7"] = time.perf_counter() - t0

    summary = stats.summary()
    report = {
        "command": "demo",
        "size": size,
        "stages_run": ["example face", "statistics", "library", "inspection"],
        "stages_not_yet_available": ["synthesis with strokes", "normal-to-height", "mesh export"],
        "statistics_entry": f"h5:{out_dir / 'library.h5'}#{DEMO_ENTRY}",
        "parameters": stats.params | {"placement": "identity (default template)"},
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "counts": {"traced_lines": int(stats.lines.sum()), "cells": stats.n_cells},
        "region_peaks_mrad": {r: [round(p * 1000, 3) for p in info["peak_theta"]]
                              for r, info in summary["regions"].items()},
        "outputs": ["example_normal.png", "example_shaded.png", "library.h5", "figure7.png", "report.json"],
    }
    atomic_write_text(out_dir / "report.json", json.dumps(report, indent=2))
    return report
