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
from scipy.interpolate import make_interp_spline
from scipy.ndimage import gaussian_filter

from app.engine import conventions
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
        furrows.append(Furrow(wave, depth=2.4 - 0.3 * i, width=3.5 + 0.5 * i))
    for du in (0.018, -0.018):
        furrows.append(Furrow(((0.5 + du, 0.725), (0.5 + 0.8 * du, 0.765)), depth=2.2, width=3.0))
    for side in (1, -1):
        corner = (0.5 + side * 0.108, 0.702)
        crow = []
        for ang in (-0.45, -0.15, 0.15, 0.45):
            d = np.array([side * np.cos(ang), np.sin(ang)])
            crow.append(Furrow((tuple(corner + 0.012 * d), tuple(corner + 0.055 * d)), depth=1.3, width=2.5))
        under = _arc(0.5 + side * 0.073, 0.70, 0.045, 0.03, -2.6, -0.55)
        naso = ((0.5 + side * 0.045, 0.60), (0.5 + side * 0.068, 0.57), (0.5 + side * 0.075, 0.53),
                (0.5 + side * 0.07, 0.49))
        marionette = ((0.5 + side * 0.06, 0.515), (0.5 + side * 0.065, 0.47), (0.5 + side * 0.06, 0.43))
        for f in crow:
            furrows.append(f)
        furrows.append(Furrow(under, depth=1.2, width=4.0))
        furrows.append(Furrow(naso, depth=5.0, width=14.0))
        furrows.append(Furrow(marionette, depth=2.5, width=7.0))
    furrows.append(Furrow(_arc(0.5, 0.49, 0.04, 0.012, -2.6, -0.54), depth=2.0, width=6.0))
    for v in (0.37, 0.35):
        furrows.append(Furrow(tuple((u, v + 0.01 * np.cos(8 * u)) for u in np.linspace(0.36, 0.64, 10)),
                              depth=1.8, width=7.0))
    return furrows


def _segment_distance(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / max(length2, 1e-12), 0.0, 1.0)
    return np.hypot(px - ax - t * dx, py - ay - t * dy)


def furrow_height(furrow: Furrow, size: int) -> tuple[tuple[slice, slice], np.ndarray]:
    """Height of one furrow on its bounding window of a size-N map (pixels as units)."""
    width = conventions.scale_px(furrow.width, size)
    depth = conventions.scale_px(furrow.depth, size)
    pts = np.array(furrow.points, dtype=np.float64)
    rows, cols = conventions.uv_to_pixel(pts[:, 0], pts[:, 1], size)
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


def demo_height(size: int = conventions.DEFAULT_SIZE, seed: int = 7) -> np.ndarray:
    """The demo face's detail height field in pixels of a size-N map (`(N, N)` float32).

    Where furrows overlap, the stronger one wins, so crossings keep clean valleys.
    """
    height = np.zeros((size, size), dtype=np.float64)
    for furrow in demo_furrows():
        window, h = furrow_height(furrow, size)
        current = height[window]
        height[window] = np.where(np.abs(h) > np.abs(current), h, current)
    noise = np.random.default_rng(seed).standard_normal((size, size))
    texture = gaussian_filter(noise, conventions.scale_px(1.5, size))
    height += 0.04 * conventions.scale_px(1.0, size) * texture / max(texture.std(), 1e-12)
    return height.astype(np.float32)


def demo_normals(size: int = conventions.DEFAULT_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """Tangent-space normal map and mask (all valid) of the demo example face."""
    normals = height_to_normals(demo_height(size), 1.0)
    return normals.astype(np.float32), np.ones((size, size), dtype=bool)


DEMO_ENTRY = "demo-example"


def _bump(u, v, cu, cv, su, sv, amount):
    return amount * np.exp(-(((u - cu) / su) ** 2 + ((v - cv) / sv) ** 2))


def demo_head_mesh(rows: int = 200, cols: int = 170, lambda_max: float = 1.75, phi_max: float = 1.15):
    """A procedurally modelled head (face, brows, nose, lips, chin) whose own UVs are the default
    template's canonical frame, so the template anchors are its landmarks. Returns a trimesh."""
    import trimesh

    u, v = np.meshgrid(np.linspace(0.0, 1.0, cols), np.linspace(0.0, 1.0, rows))
    lam = (u - 0.5) * 2.0 * lambda_max
    phi = (v - 0.5) * 2.0 * phi_max
    anchors = _anchors()
    eye_l = 0.5 * (anchors["eye_outer_L"] + anchors["eye_inner_L"])
    eye_r = 0.5 * (anchors["eye_outer_R"] + anchors["eye_inner_R"])
    nose, chin = anchors["nose_tip"], anchors["chin"]
    mouth = 0.5 * (anchors["mouth_L"] + anchors["mouth_R"])
    relief = (_bump(u, v, nose[0], nose[1] + 0.04, 0.022, 0.06, 0.16)
              + _bump(u, v, nose[0], nose[1], 0.03, 0.02, 0.06)
              - _bump(u, v, *eye_l, 0.045, 0.025, 0.05) - _bump(u, v, *eye_r, 0.045, 0.025, 0.05)
              + _bump(u, v, 0.5, eye_l[1] + 0.045, 0.16, 0.018, 0.035)
              + _bump(u, v, *mouth, 0.05, 0.02, 0.035) + _bump(u, v, chin[0], chin[1] + 0.02, 0.05, 0.03, 0.05)
              + _bump(u, v, eye_l[0] + 0.02, eye_l[1] - 0.1, 0.06, 0.05, 0.03)
              + _bump(u, v, eye_r[0] - 0.02, eye_r[1] - 0.1, 0.06, 0.05, 0.03))
    radius = 1.0 + relief
    x = 0.78 * radius * np.cos(phi) * np.sin(lam)
    y = 1.05 * radius * np.sin(phi)
    z = 0.92 * radius * np.cos(phi) * np.cos(lam)
    vertices = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    uv = np.stack([u, v], axis=-1).reshape(-1, 2)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv))
    return mesh


def _anchors() -> dict[str, np.ndarray]:
    from app.engine.template import default_template

    return {k: np.asarray(p, dtype=np.float64) for k, p in default_template().anchors.items()}


def demo_face(size: int = conventions.DEFAULT_SIZE):
    """Face maps of the demo head on its own UVs, landmarks = the template anchors."""
    from app.engine.faces import mesh_maps

    maps = mesh_maps(demo_head_mesh(), _anchors(), size, uv_mode="own", source="built-in demo head")
    maps.source = {"file": "built-in demo head", "sha256": ""}
    return maps


def demo_stroke_set():
    """An aging sketch for the demo: forehead lines, glabella, crow's feet (mirrored),
    nasolabial folds (mirrored) and marionette lines, with tablet-like pressure."""
    from app.engine.strokes import Stroke, StrokeSet

    def stroke(sid, points, pressures, mirror=False, n=60):
        pts = np.asarray(points, dtype=np.float64)
        knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        t = np.linspace(0.0, knots[-1], n)
        curve = make_interp_spline(knots, pts, k=min(3, len(pts) - 1))
        uv = curve(t)
        p = np.interp(t / knots[-1], np.linspace(0, 1, len(pressures)), pressures)
        return Stroke(np.column_stack([uv, p]), id=sid, brush={"gain": 1.0, "mirror": mirror})

    strokes = [
        stroke("forehead-1", [(0.36, 0.80), (0.45, 0.81), (0.55, 0.812), (0.64, 0.80)], [0.2, 0.6, 0.65, 0.2]),
        stroke("forehead-2", [(0.38, 0.84), (0.50, 0.852), (0.62, 0.84)], [0.15, 0.5, 0.15]),
        stroke("forehead-3", [(0.41, 0.875), (0.50, 0.885), (0.59, 0.875)], [0.1, 0.35, 0.1]),
        stroke("glabella", [(0.485, 0.725), (0.478, 0.765)], [0.5, 0.2], mirror=True, n=20),
        stroke("crowsfeet-1", [(0.615, 0.71), (0.655, 0.725)], [0.35, 0.05], mirror=True, n=20),
        stroke("crowsfeet-2", [(0.617, 0.697), (0.66, 0.69)], [0.35, 0.05], mirror=True, n=20),
        stroke("nasolabial", [(0.548, 0.60), (0.568, 0.57), (0.575, 0.53), (0.57, 0.50)], [0.3, 0.9, 0.8, 0.3],
               mirror=True),
        stroke("marionette", [(0.56, 0.51), (0.565, 0.47), (0.56, 0.44)], [0.4, 0.5, 0.1], mirror=True, n=30),
    ]
    return StrokeSet(strokes)


def run_demo(out_dir: Path, size: int = conventions.DEFAULT_SIZE, progress=None, **export_options) -> dict:
    """The whole pipeline on the built-in demo, headless (SPEC §12 `wrinkles demo`).

    Example face → statistics (`library.h5#demo-example`, Fig. 7 view); demo head → face maps
    (`face.h5`); the demo sketch (`demo.strokes.json`) → synthesis → normal maps, heights,
    displaced mesh and `report.json`; `preview.png` shows the head before and after.
    `export_options` (margin, subdivide) go to `pipeline.apply_strokes`.
    """
    from app.engine import imagefiles, previews, profiles
    from app.engine.facemaps import save_facemaps
    from app.engine.normalmaps import encode_normal_map
    from app.engine.pipeline import apply_strokes
    from app.engine.placement import identity_placement
    from app.engine.strokes import save_stroke_set
    from app.engine.template import default_template
    from stats_library.atomic import atomic_write_text
    from stats_library.stores.hdf5 import HDF5Store

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda fraction, message: None)
    timings: dict[str, float] = {}

    say(0.0, "example face")
    t0 = time.perf_counter()
    normals, mask = demo_normals(size)
    imagefiles.write_png16(out_dir / "example_normal.png", encode_normal_map(normals))
    stats = profiles.extract_statistics(normals, mask, identity_placement(default_template()),
                                        source={"file": "built-in demo example face", "sha256": ""},
                                        description="procedural demo example face")
    HDF5Store(out_dir / "library.h5").put(DEMO_ENTRY, stats, overwrite=True)
    timings["statistics"] = time.perf_counter() - t0
    params = profiles.ExtractionParams()
    r0, c0 = (int(x) for x in conventions.uv_to_pixel(0.36, 0.90, size))
    span = int(conventions.scale_px(256, size))
    figure = previews.figure7(normals, mask, params.sigmas_px(size)[:4], params.max_length_px(size),
                              (slice(r0, r0 + span), slice(c0, c0 + span)))
    imagefiles.write_png8(out_dir / "figure7.png", figure)

    say(0.3, "demo head face maps")
    t0 = time.perf_counter()
    face = demo_face(size)
    save_facemaps(face, out_dir / "face.h5")
    timings["face_maps"] = time.perf_counter() - t0
    sketch = demo_stroke_set()
    save_stroke_set(sketch, out_dir / "demo.strokes.json")

    say(0.5, "synthesis and exports")
    report = apply_strokes(face, stats, sketch, out_dir, gain=1.0, **export_options,
                           inputs={"face": "built-in demo head", "strokes": "demo.strokes.json",
                                   "statistics": f"h5:{out_dir / 'library.h5'}#{DEMO_ENTRY}"})
    from app.engine.imagefiles import read_image

    after = np.clip(read_image(out_dir / "normal.png") * 2.0 - 1.0, -1, 1)
    r0, r1 = (int(x) for x in conventions.uv_to_pixel(0.5, 0.93, size)[0:1]
              + conventions.uv_to_pixel(0.5, 0.40, size)[0:1])
    c0, c1 = (int(x) for x in (conventions.uv_to_pixel(0.28, 0.5, size)[1],
                               conventions.uv_to_pixel(0.72, 0.5, size)[1]))
    window = (slice(r0, r1), slice(c0, c1))
    imagefiles.write_png8(out_dir / "preview.png", previews.tile(
        [previews.shaded_view(face.normals[window]), previews.shaded_view(after[window])], columns=2))

    report.update({
        "command": "demo",
        "timings_s": {**report["timings_s"], **{k: round(v, 3) for k, v in timings.items()}},
        "statistics_entry": f"h5:{out_dir / 'library.h5'}#{DEMO_ENTRY}",
        "extraction": {"traced_lines": int(stats.lines.sum()), "extent_px": [float(e) for e in stats.extent]},
        "outputs": sorted(set(report["outputs"]) | {"example_normal.png", "library.h5", "figure7.png", "face.h5",
                                                    "demo.strokes.json", "preview.png"}),
    })
    atomic_write_text(out_dir / "report.json", json.dumps(report, indent=2))
    say(1.0, "done")
    return report
