"""Strokes drawn as an RGBA overlay in map layout, coloured by local thickness (paper §6.1).

Each point's continuous scale `c = 1 + (m − 1)·p'` (`strokes.continuous_scale`) is mapped to a
colour ramp (pale yellow = finest scale, deep crimson = coarsest). `StrokeOverlay` keeps the
image of a stroke list up to date and redraws only the rectangle an edit touched.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from app.engine.cells import cell_index_map
from app.engine.strokes import (
    IDENTITY_CURVE,
    PressureCurve,
    Stroke,
    continuous_scale,
    mirror_points,
    stroke_pixels,
)
from app.engine.template import MASKED_CELL

RAMP = np.array([[1.00, 0.93, 0.55], [1.00, 0.62, 0.22], [0.86, 0.24, 0.20], [0.55, 0.05, 0.32]])
"""Colours at evenly spaced continuous scales from 1 to m."""

ALPHA = 0.9
WIDTH_PX = 3.0
MAX_SEGMENT_PX = 2.0

Box = tuple[int, int, int, int]  # (r0, r1, c0, c1), exclusive ends


def thickness_colors(pressure: np.ndarray, n_scales: int, curve: PressureCurve = IDENTITY_CURVE) -> np.ndarray:
    """RGB in [0, 1] per point, `(K, 3)`, from the continuous scale its pressure asks for."""
    c = continuous_scale(np.asarray(pressure, dtype=np.float64), n_scales, curve)
    t = (c - 1.0) / max(n_scales - 1, 1) * (len(RAMP) - 1)
    knots = np.arange(len(RAMP))
    return np.stack([np.interp(t, knots, RAMP[:, k]) for k in range(3)], axis=1)


def stroke_polylines(stroke: Stroke, size: int, n_scales: int, curve: PressureCurve = IDENTITY_CURVE,
                     placement=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The stroke (and its mirror image, if mirrored and a placement is given) as `(xy_px (K, 2), rgb (K, 3))`
    polylines in pixel coordinates `(col, row)` of a size-N image, resampled to ≤ 2 px segments."""
    rgb = thickness_colors(stroke.points[:, 2], n_scales, curve)
    lines = [stroke.points[:, :2]]
    if stroke.mirror and placement is not None:
        lines.append(mirror_points(stroke.points[:, :2], placement))
    return [subdivide(stroke_pixels(uv, size), rgb, MAX_SEGMENT_PX) for uv in lines]


def subdivide(xy: np.ndarray, values: np.ndarray, max_len: float) -> tuple[np.ndarray, np.ndarray]:
    """Split every segment into equal pieces no longer than `max_len` (values linear along each);
    the original points are kept, so a growing polyline keeps its subdivided prefix."""
    if len(xy) < 2:
        return xy.copy(), values.copy()
    pieces = np.maximum(np.ceil(np.hypot(*np.diff(xy, axis=0).T) / max_len), 1).astype(np.int64)
    seg = np.repeat(np.arange(len(xy) - 1), pieces)
    t = (np.arange(len(seg)) - np.repeat(np.cumsum(pieces) - pieces, pieces)) / np.repeat(pieces, pieces)
    out_xy = xy[seg] + t[:, None] * (xy[seg + 1] - xy[seg])
    out_v = values[seg] + t[:, None] * (values[seg + 1] - values[seg])
    return np.vstack([out_xy, xy[-1:]]), np.vstack([out_v, values[-1:]])


def polyline_box(xy: np.ndarray, size: int, pad: float) -> Box | None:
    """Pixel rectangle covering the points `(col, row)` grown by `pad`, clipped to the image."""
    if len(xy) == 0:
        return None
    r0 = max(math.floor(xy[:, 1].min() - pad), 0)
    r1 = min(math.ceil(xy[:, 1].max() + pad) + 1, size)
    c0 = max(math.floor(xy[:, 0].min() - pad), 0)
    c1 = min(math.ceil(xy[:, 0].max() + pad) + 1, size)
    return (r0, r1, c0, c1) if r0 < r1 and c0 < c1 else None


def union_box(a: Box | None, b: Box | None) -> Box | None:
    if a is None or b is None:
        return a or b
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


def rasterize(polylines: list[tuple[np.ndarray, np.ndarray]], box: Box, width_px: float = WIDTH_PX) -> np.ndarray:
    """The polylines drawn into the rectangle `box` as RGBA uint8 `(r1−r0, c1−c0, 4)`: antialiased
    lines of `width_px`, colour interpolated along each segment; where lines overlap, the one
    covering a pixel most wins (no darkening at joints)."""
    r0, r1, c0, c1 = box
    out = np.zeros((r1 - r0, c1 - c0, 4), dtype=np.uint8)
    half = 0.5 * width_px
    reach = half + 1.0
    starts, ends, ca, cb = [], [], [], []
    for xy, rgb in polylines:
        if len(xy) == 1:
            xy, rgb = np.repeat(xy, 2, axis=0), np.repeat(rgb, 2, axis=0)
        starts.append(xy[:-1])
        ends.append(xy[1:])
        ca.append(rgb[:-1])
        cb.append(rgb[1:])
    if not starts:
        return out
    a, b, ca, cb = (np.concatenate(x) for x in (starts, ends, ca, cb))
    lo, hi = np.minimum(a, b) - reach, np.maximum(a, b) + reach
    inside = np.nonzero((hi[:, 0] >= c0) & (lo[:, 0] < c1) & (hi[:, 1] >= r0) & (lo[:, 1] < r1))[0]
    best = np.zeros(out.shape[:2], dtype=np.float64).reshape(-1)
    pixels = out.reshape(-1, 4)
    for chunk in np.array_split(inside, max(1, math.ceil(len(inside) / CHUNK))):
        if len(chunk):
            _draw_segments(a[chunk], b[chunk], ca[chunk], cb[chunk], lo[chunk], box, half, best, pixels)
    return out


CHUNK = 4096


def _draw_segments(a, b, ca, cb, lo, box, half, best, pixels) -> None:
    """Draw segments a→b into the flat RGBA `pixels` of `box` where they cover more than `best`."""
    r0, r1, c0, c1 = box
    patch = math.ceil(MAX_SEGMENT_PX + 2 * (half + 1.0)) + 1
    offsets = np.arange(patch)
    cols = np.floor(lo[:, 0])[:, None, None] + offsets[None, None, :]
    rows = np.floor(lo[:, 1])[:, None, None] + offsets[None, :, None]
    ax, ay = a[:, 0, None, None], a[:, 1, None, None]
    dx, dy = (b - a)[:, 0, None, None], (b - a)[:, 1, None, None]
    length2 = np.maximum(dx * dx + dy * dy, 1e-12)
    t = np.clip(((cols - ax) * dx + (rows - ay) * dy) / length2, 0.0, 1.0)
    cover = np.clip(half + 0.5 - np.hypot(ax + t * dx - cols, ay + t * dy - rows), 0.0, 1.0)
    keep = (cover > 0) & (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)
    seg = np.broadcast_to(np.arange(len(a))[:, None, None], keep.shape)[keep]
    flat = ((np.broadcast_to(rows, keep.shape)[keep] - r0) * (c1 - c0) +
            np.broadcast_to(cols, keep.shape)[keep] - c0).astype(np.int64)
    cover, t = cover[keep], t[keep]
    order = np.lexsort((cover, flat))
    last = np.r_[flat[order][1:] != flat[order][:-1], True]
    win = order[last]
    win = win[cover[win] > best[flat[win]]]
    rgb = ca[seg[win]] + t[win, None] * (cb[seg[win]] - ca[seg[win]])
    best[flat[win]] = cover[win]
    pixels[flat[win], :3] = np.round(rgb * 255.0).astype(np.uint8)
    pixels[flat[win], 3] = np.round(cover[win] * ALPHA * 255.0).astype(np.uint8)


class StrokeOverlay:
    """The overlay image `(size, size, 4)` uint8 of the visible strokes, kept in step by `sync`."""

    def __init__(self, size: int, n_scales: int, placement=None, curve: PressureCurve = IDENTITY_CURVE,
                 width_px: float = WIDTH_PX) -> None:
        self.size, self.n_scales, self.placement, self.curve = int(size), int(n_scales), placement, curve
        self.width_px = float(width_px)
        self.image = np.zeros((self.size, self.size, 4), dtype=np.uint8)
        self._strokes: dict[str, Stroke] = {}
        self._lines: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}

    def sync(self, strokes: list[Stroke]) -> Box | None:
        """Bring the image up to date with `strokes` (hidden ones are left out); returns the
        rectangle that was redrawn, or None when nothing changed."""
        wanted = {s.id: s for s in strokes if s.visible}
        box = None
        for sid in list(self._strokes):
            if sid not in wanted:
                box = union_box(box, self._box(sid))
                del self._strokes[sid], self._lines[sid]
        for sid, stroke in wanted.items():
            old = self._strokes.get(sid)
            if old is stroke or (old is not None and old.mirror == stroke.mirror
                                 and np.array_equal(old.points, stroke.points)):
                self._strokes[sid] = stroke
                continue
            grows = old is not None and old.mirror == stroke.mirror and len(old.points) <= len(stroke.points) \
                and np.array_equal(old.points, stroke.points[:len(old.points)])
            before = None if grows else self._box(sid)
            self._strokes[sid] = stroke
            self._lines[sid] = stroke_polylines(stroke, self.size, self.n_scales, self.curve, self.placement)
            if grows:
                tail = stroke.points[max(len(old.points) - 1, 0):, :2]
                tails = [tail] + ([mirror_points(tail, self.placement)] if stroke.mirror and self.placement else [])
                for uv in tails:
                    box = union_box(box, polyline_box(stroke_pixels(uv, self.size), self.size, self.width_px + 2.0))
            else:
                box = union_box(box, union_box(before, self._box(sid)))
        if box is not None:
            self.redraw(box)
        return box

    def set_curve(self, curve: PressureCurve) -> Box | None:
        """Recolour every stroke for a new pressure curve (a full redraw)."""
        self.curve = curve
        strokes = list(self._strokes.values())
        self._strokes, self._lines = {}, {}
        self.image[:] = 0
        return self.sync(strokes)

    def redraw(self, box: Box) -> None:
        """Redraw the rectangle `box` from every stroke crossing it."""
        r0, r1, c0, c1 = box
        lines = [line for parts in self._lines.values() for line in parts]
        self.image[r0:r1, c0:c1] = rasterize(lines, box, self.width_px)

    def _box(self, sid: str) -> Box | None:
        box = None
        for xy, _rgb in self._lines.get(sid, []):
            box = union_box(box, polyline_box(xy, self.size, self.width_px + 2.0))
        return box


ENTRY_COLORS = np.array([[230, 159, 0], [86, 180, 233], [0, 158, 115], [240, 228, 66], [204, 121, 167],
                         [0, 114, 178], [213, 94, 0]], dtype=np.uint8)
"""Tint colours of the entries of a per-region mix (Okabe–Ito; repeated beyond seven entries)."""

ENTRY_ALPHA = 120
DEFAULT_TINT = (255, 255, 255, 30)
BORDER_TINT = (30, 30, 30, 170)


def entry_color(index: int) -> tuple[int, int, int]:
    """RGB of the `index`-th entry in `mix_tint`."""
    r, g, b = ENTRY_COLORS[int(index) % len(ENTRY_COLORS)]
    return int(r), int(g), int(b)


def mix_tint(placement, size: int, region_entries: Mapping[str, int]) -> np.ndarray:
    """Which entry each region takes in a per-region mix, as RGBA uint8 `(size, size, 4)` in map layout.

    A cell whose region is in `region_entries` is tinted with `entry_color` of its index; the
    other cells take the default entry (a faint white); masked cells and pixels outside the
    template stay clear. Region borders (and the edges of masked cells and of the template) are
    drawn dark, `max(1, size // 512)` px wide on each side."""
    cells = cell_index_map(placement, size)
    names = placement.template.cell_regions()
    labels = sorted(set(names))
    label_of = np.array([labels.index(name) for name in names] + [-1], dtype=np.int64)
    lab = label_of[cells]  # cell -1 (outside) picks the trailing -1
    lut = np.zeros((len(labels) + 1, 4), dtype=np.uint8)
    for k, name in enumerate(labels):
        if name == MASKED_CELL:
            continue
        index = region_entries.get(name)
        lut[k] = DEFAULT_TINT if index is None else (*entry_color(index), ENTRY_ALPHA)
    out = lut[lab]
    shown = lut[lab, 3] > 0
    width = max(1, size // 512)
    padded = np.pad(lab, width, mode="edge")
    border = np.zeros_like(shown)
    for step in range(1, width + 1):
        for dr, dc in ((-step, 0), (step, 0), (0, -step), (0, step)):
            border |= padded[width + dr:width + dr + size, width + dc:width + dc + size] != lab
    out[border & shown] = BORDER_TINT
    return out
