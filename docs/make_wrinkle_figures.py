"""Regenerate the wrinkle pictures in docs/ from the real data in ../shared/data (read in place):
the Lee Perry-Smith head before and after an aging sketch under grazing light (forehead, crow's
feet, nasolabial), the same at 1:1 in the normal map, and strokes that meet, end and cross,
this engine beside the paper's literal §5.2.

    python docs/make_wrinkle_figures.py

The statistics are extracted from Grace Hopper's photo (an aged face; photo statistics are
approximate) and drawn at gain 1, the example's own strength.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/ (the uniform statistics)

from app.engine import (  # noqa: E402
    conventions,  # noqa: E402
    facemaps,
    previews,
    profiles,
    synthesis,
)
from app.engine.faces import load_face  # noqa: E402
from app.engine.strokes import Stroke, StrokeSet, save_stroke_set  # noqa: E402

DOCS = Path(__file__).resolve().parent
DATA = DOCS.parent.parent / "shared" / "data"
TESTS = DOCS.parent / "tests" / "data"
SIZE = 2048
CREDIT = ("Head: Infinite, 3D Head Scan by Lee Perry-Smith, www.triplegangers.com / www.ir-ltd.net (CC BY 3.0); "
          "statistics from Commodore Grace M. Hopper, US Navy photo by James S. Davis (public domain)")


def _stroke(sid: str, points, pressures, n: int = 60, mirror: bool = True) -> Stroke:
    from scipy.interpolate import make_interp_spline

    pts = np.asarray(points, dtype=np.float64)
    knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    s = np.linspace(0.0, knots[-1], n)
    uv = make_interp_spline(knots, pts, k=min(3, len(pts) - 1))(s)
    p = np.interp(s / knots[-1], np.linspace(0, 1, len(pressures)), pressures)
    return Stroke(np.column_stack([uv, p]), id=sid, brush={"gain": 1.0, "mirror": mirror})


def aging_sketch() -> list[Stroke]:
    """Forehead lines, glabella, crow's feet and nasolabial folds in the Lee Perry-Smith UVs
    (eyes at v ≈ 0.70, mouth corners at (0.45 | 0.55, 0.54)); all but the forehead mirrored."""
    return [
        _stroke("forehead-1", [(0.44, 0.772), (0.47, 0.778), (0.50, 0.780), (0.53, 0.778), (0.56, 0.772)],
                [0.2, 0.55, 0.6, 0.55, 0.2], mirror=False),
        _stroke("forehead-2", [(0.45, 0.797), (0.50, 0.803), (0.55, 0.797)], [0.2, 0.5, 0.2], mirror=False),
        _stroke("forehead-3", [(0.455, 0.822), (0.50, 0.827), (0.545, 0.822)], [0.15, 0.4, 0.15], mirror=False),
        _stroke("glabella", [(0.487, 0.714), (0.484, 0.748)], [0.5, 0.2], n=25),
        _stroke("crowsfeet-1", [(0.611, 0.708), (0.640, 0.721)], [0.4, 0.1], n=25),
        _stroke("crowsfeet-2", [(0.613, 0.700), (0.644, 0.698)], [0.45, 0.1], n=25),
        _stroke("crowsfeet-3", [(0.611, 0.692), (0.636, 0.676)], [0.35, 0.1], n=25),
        _stroke("nasolabial", [(0.532, 0.602), (0.548, 0.583), (0.560, 0.560), (0.566, 0.528)], [0.3, 0.65, 0.6, 0.25]),
    ]


def load():
    head = load_face(DATA / "leeperrysmith" / "LeePerrySmith.glb", TESTS / "leeperrysmith_uv_landmarks.json",
                     size=SIZE, flip_v=True)
    photo = load_face(DATA / "photo_gracehopper" / "grace_hopper.jpg", TESTS / "gracehopper_landmarks_uv.json",
                      size=1024, photo=True)
    stats = profiles.extract_statistics(photo.normals, photo.mask, photo.placement)
    return head, stats


def _label(image: np.ndarray, text: str) -> np.ndarray:
    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture)
    draw.rectangle([0, 0, 8 * len(text) + 12, 22], fill=(20, 20, 20))
    draw.text((6, 5), text, fill=(235, 235, 235))
    return np.asarray(picture)


def _centre(head, strokes: list[Stroke], mirrored: bool = False) -> np.ndarray:
    """The mean surface point of the strokes (of their mirror images: the side the light is on)."""
    from app.engine.strokes import mirror_points

    uv = np.concatenate([mirror_points(s.points[:, :2], head.placement) if mirrored else s.points[:, :2]
                         for s in strokes])
    return np.nanmean(facemaps.surface_points(head, uv), axis=0)


def before_after(head, stats, strokes: list[Stroke]) -> Path:
    """The head before and after, whole and in three close-ups, under a grazing light."""
    after = synthesis.synthesize(head.normals, head.mask, stats, head.placement, strokes)
    by_name = {s.id.split("-")[0]: [t for t in strokes if t.id.startswith(s.id.split("-")[0])] for s in strokes}
    views = [("whole head", dict(zoom=1.0), None),
             ("forehead", dict(zoom=2.6), by_name["forehead"] + by_name["glabella"]),
             ("crow's feet", dict(zoom=4.0), by_name["crowsfeet"]),
             ("nasolabial fold", dict(zoom=3.2), by_name["nasolabial"])]
    rows = []
    for name, view, group in views:
        kw = dict(view, target=_centre(head, group, mirrored=name != "forehead") if group else None)
        rows.append(_label(previews.render_face(head, head.normals, size=560, **kw), f"{name}: before"))
        rows.append(_label(previews.render_face(head, after, size=560, **kw), f"{name}: after"))
    out = DOCS / "wrinkles_leeperrysmith.png"
    Image.fromarray(previews.tile(rows, 2)).save(out, optimize=True)
    return out


def map_crops(head, stats, strokes: list[Stroke]) -> Path:
    """1:1 crops of the normal map (shaded by a grazing light), before and after."""
    after = synthesis.synthesize(head.normals, head.mask, stats, head.placement, strokes)
    boxes = {"forehead": (0.43, 0.76, 0.57, 0.84), "crow's feet": (0.59, 0.66, 0.66, 0.73),
             "nasolabial": (0.51, 0.51, 0.59, 0.62)}
    tiles = []
    for name, (u0, v0, u1, v1) in boxes.items():
        r0, c0 = (int(x) for x in conventions.uv_to_pixel(u0, v1, SIZE))
        r1, c1 = (int(x) for x in conventions.uv_to_pixel(u1, v0, SIZE))
        pair = [previews.shaded_view(n[r0:r1, c0:c1], light=(-0.2, 0.75, 0.63)) for n in (head.normals, after)]
        tiles.append(_label(previews.tile(pair, 2), f"{name}, 1:1 at N = {SIZE}: before | after"))
    width = max(t.shape[1] for t in tiles)
    padded = [np.pad(t, ((0, 0), (0, width - t.shape[1]), (0, 0)), constant_values=255) for t in tiles]
    out = DOCS / "wrinkles_map_crops.png"
    Image.fromarray(np.concatenate([np.pad(t, ((0, 6), (0, 0), (0, 0)), constant_values=255) for t in padded])).save(
        out, optimize=True)
    return out


def meeting_strokes() -> Path:
    """Strokes that run close (8 px apart), cross, are drawn twice, overlap (two sketchy halves)
    and end, on a flat face with the same statistics in every cell and direction, at 3×
    magnification: this engine (`sum`) beside §5.2 literally (`paper`: the nearest stroke takes
    over, and its quaternion average over the six scales thins a stroke's tilt about sixfold,
    so it is shown at gain 6)."""
    from app.engine.placement import identity_placement
    from app.engine.template import default_template
    from benchmarks.ground_truth import uniform_statistics

    def line(sid, u0, v0, u1, v1, n=40):
        s = np.linspace(0.0, 1.0, n)[:, None]
        return Stroke(np.column_stack([u0 + s * (u1 - u0), v0 + s * (v1 - v0), np.full((n, 1), 0.5)]), id=sid)

    size = 1024
    stats = uniform_statistics(size)
    placement = identity_placement(default_template())
    px = 1.0 / size
    strokes = [line("close-1", 0.40, 0.84, 0.47, 0.84), line("close-2", 0.40, 0.84 + 8 * px, 0.47, 0.84 + 8 * px),
               line("cross-1", 0.49, 0.845, 0.56, 0.845), line("cross-2", 0.525, 0.825, 0.525, 0.865),
               line("twice-1", 0.58, 0.84, 0.63, 0.84), line("twice-2", 0.58, 0.84, 0.63, 0.84),
               line("half-1", 0.40, 0.81, 0.45, 0.811), line("half-2", 0.43, 0.811, 0.48, 0.81)]
    flat = np.zeros((size, size, 3), dtype=np.float32)
    flat[..., 2] = 1.0
    light = np.array([-0.45, 0.55, 0.7])
    r0, c0 = (int(x) for x in conventions.uv_to_pixel(0.39, 0.875, size))
    panels = []
    for mode, gain in (("sum", 1.0), ("paper", 6.0)):
        out = synthesis.synthesize(flat, np.ones((size, size), bool), stats, placement, strokes, mode=mode, gain=gain)
        shade = out[r0:r0 + 80, c0:c0 + 250] @ (light / np.linalg.norm(light))
        grey = np.clip(128 + (shade - 0.7) * 600, 0, 255).astype(np.uint8)
        crop = np.repeat(grey[..., None], 3, axis=2)
        crop = np.asarray(Image.fromarray(crop).resize((crop.shape[1] * 3, crop.shape[0] * 3), Image.NEAREST))
        panels.append(_label(crop, f"{mode} mode, gain {gain:g} (3x): close pair | crossing | drawn twice; "
                                   "below left: two overlapping halves"))
    out = DOCS / "wrinkles_meeting_strokes.png"
    Image.fromarray(previews.tile(panels, 1)).save(out, optimize=True)
    return out


def main() -> None:
    head, stats = load()
    strokes = aging_sketch()
    save_stroke_set(StrokeSet(strokes), DOCS / "leeperrysmith_aging.strokes.json")
    for path in (before_after(head, stats, strokes), map_crops(head, stats, strokes), meeting_strokes()):
        print(path)
    print(json.dumps({"credit": CREDIT}))


if __name__ == "__main__":
    main()
