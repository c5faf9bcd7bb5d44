"""Strokes and stroke sets (paper §5.1; SPEC §6, §12).

A stroke is a polyline in UV `[0, 1]²` with a pressure per point (optional tilt and
timestamps) and brush settings; it marks a wrinkle's center-line and its pressure picks the
scale. A stroke set is the ordered strokes plus the template placement they were drawn on,
saved as JSON (`*.strokes.json`). Unknown keys are kept on a round trip.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import uuid
from typing import Any

import numpy as np

from app.engine import conventions
from stats_library.atomic import atomic_write_text, read_json

STROKES_FORMAT = "wrinkle-strokes"
STROKES_VERSION = 1


class StrokeError(ValueError):
    """A stroke or stroke-set file is malformed; the message names the file and the problem."""


# --------------------------------------------------------------------------------------
# Pressure → scale (SPEC §6)
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PressureCurve:
    """Editable pressure response: monotone piecewise-linear through `points`, sampled to a LUT."""

    points: tuple[tuple[float, float], ...] = ((0.0, 0.0), (1.0, 1.0))
    lut_size: int = 256

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError("a pressure curve needs at least two (pressure, output) points")
        if not np.all(np.isfinite(pts)) or pts.min() < 0 or pts.max() > 1:
            raise ValueError("pressure curve points must lie in [0, 1]²")
        if np.any(np.diff(pts[:, 0]) <= 0):
            raise ValueError("pressure curve points must have increasing pressures")

    def lut(self) -> np.ndarray:
        """The curve sampled at `lut_size` evenly spaced pressures."""
        pts = np.asarray(self.points, dtype=np.float64)
        x = np.linspace(0.0, 1.0, self.lut_size)
        return np.interp(x, pts[:, 0], pts[:, 1]).astype(np.float32)

    def __call__(self, pressure: np.ndarray) -> np.ndarray:
        """p' for pressures p (linear between LUT samples)."""
        lut = self.lut()
        x = np.clip(np.asarray(pressure, dtype=np.float64), 0.0, 1.0) * (self.lut_size - 1)
        return np.interp(x, np.arange(self.lut_size), lut)


IDENTITY_CURVE = PressureCurve()


def continuous_scale(pressure: np.ndarray, n_scales: int, curve: PressureCurve = IDENTITY_CURVE) -> np.ndarray:
    """`c = 1 + (m − 1)·p'`: the continuous scale a pressure asks for."""
    return 1.0 + (n_scales - 1) * curve(pressure)


CURVE_GAP = 0.02
"""Smallest pressure distance between neighbouring control points of an edited curve."""


def editable_points(curve: PressureCurve, count: int = 5) -> tuple[tuple[float, float], ...]:
    """Control points for the curve editor: the curve's own points, or (if it has fewer than
    `count`) the curve sampled at `count` evenly spaced pressures."""
    if len(curve.points) >= count:
        return tuple((float(x), float(y)) for x, y in curve.points)
    x = np.linspace(0.0, 1.0, count)
    pts = np.asarray(curve.points, dtype=np.float64)
    return tuple((float(a), float(b)) for a, b in zip(x, np.interp(x, pts[:, 0], pts[:, 1])))


def move_curve_point(points: tuple[tuple[float, float], ...], index: int, x: float,
                     y: float) -> tuple[tuple[float, float], ...]:
    """Control point `index` dragged to (x, y), kept monotone: the end points stay at pressure 0
    and 1, pressures stay `CURVE_GAP` apart and increasing, outputs stay non-decreasing in [0, 1]."""
    pts = [tuple(map(float, p)) for p in points]
    last = len(pts) - 1
    if index == 0:
        x = 0.0
    elif index == last:
        x = 1.0
    else:
        x = min(max(x, pts[index - 1][0] + CURVE_GAP), pts[index + 1][0] - CURVE_GAP)
    low = pts[index - 1][1] if index > 0 else 0.0
    high = pts[index + 1][1] if index < last else 1.0
    pts[index] = (float(x), float(min(max(y, low), high)))
    return tuple(pts)


def scale_weights(pressure: np.ndarray, n_scales: int, curve: PressureCurve = IDENTITY_CURVE,
                  mode: str = "sum") -> np.ndarray:
    """`μ_s` per point and scale, `(K, m)`: soft `1 − smoothstep(|c − s|)` (a C¹ partition of
    unity, so a pressure passing through a scale leaves no kink across the wrinkle), or paper
    §5.1's integer scale."""
    c = continuous_scale(pressure, n_scales, curve)
    s = np.arange(1, n_scales + 1, dtype=np.float64)
    if mode == "paper":
        hard = np.clip(np.floor(c + 0.5), 1, n_scales)
        return (hard[:, None] == s[None, :]).astype(np.float64)
    d = np.minimum(np.abs(c[:, None] - s[None, :]), 1.0)
    return 1.0 - d * d * (3.0 - 2.0 * d)


# --------------------------------------------------------------------------------------
# Strokes and stroke sets
# --------------------------------------------------------------------------------------


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def new_stroke_id() -> str:
    return "s" + uuid.uuid4().hex[:10]


@dataclasses.dataclass
class Stroke:
    """One stroke: `points (K, 3)` of `[u, v, pressure]`, optional `tilt (K, 2)` and `t (K,)`."""

    points: np.ndarray
    id: str = dataclasses.field(default_factory=new_stroke_id)
    tilt: np.ndarray | None = None
    t: np.ndarray | None = None
    brush: dict[str, Any] = dataclasses.field(default_factory=dict)
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        if self.tilt is not None:
            self.tilt = np.asarray(self.tilt, dtype=np.float64).reshape(-1, 2)
        if self.t is not None:
            self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)

    @property
    def gain(self) -> float:
        return float(self.brush.get("gain", 1.0))

    @property
    def mirror(self) -> bool:
        return bool(self.brush.get("mirror", False))

    @property
    def visible(self) -> bool:
        return bool(self.brush.get("visible", True))

    @property
    def taper(self) -> tuple[float, float]:
        """Brush taper: fade-in and fade-out lengths at the start and end, in UV units (fractions
        of the map side), on top of the fade every wrinkle has at its ends (`sum` mode; `paper`
        mode has neither)."""
        value = self.brush.get("taper", (0.0, 0.0))
        return float(value[0]), float(value[1])

    def copy(self, **changes: Any) -> "Stroke":
        fields = dict(points=self.points.copy(), id=self.id,
                      tilt=None if self.tilt is None else self.tilt.copy(),
                      t=None if self.t is None else self.t.copy(),
                      brush=copy.deepcopy(self.brush), extra=copy.deepcopy(self.extra))
        fields.update(changes)
        return Stroke(**fields)

    def validate(self, where: str = "stroke") -> None:
        """Raise `StrokeError` if points are empty, non-finite or out of range."""
        p = self.points
        if p.shape[0] == 0:
            raise StrokeError(f"{where} '{self.id}' has no points")
        if not np.all(np.isfinite(p)):
            raise StrokeError(f"{where} '{self.id}' has non-finite coordinates or pressures")
        if p[:, :2].min() < 0 or p[:, :2].max() > 1:
            raise StrokeError(f"{where} '{self.id}' has points outside the UV square [0, 1]²")
        if p[:, 2].min() < 0 or p[:, 2].max() > 1:
            raise StrokeError(f"{where} '{self.id}' has pressures outside [0, 1]")
        for name, arr, width in (("tilt", self.tilt, 2), ("t", self.t, 1)):
            if arr is not None and len(arr) != len(p):
                raise StrokeError(f"{where} '{self.id}': {len(arr)} {name} values for {len(p)} points")
            if arr is not None and not np.all(np.isfinite(arr)):
                raise StrokeError(f"{where} '{self.id}' has non-finite {name} values")
        gain = self.brush.get("gain", 1.0)
        if not _is_number(gain) or gain < 0:
            raise StrokeError(f"{where} '{self.id}': brush gain must be a number ≥ 0")
        taper = self.brush.get("taper", (0.0, 0.0))
        if (not isinstance(taper, (list, tuple)) or len(taper) != 2 or not all(_is_number(t) for t in taper)
                or min(taper) < 0 or max(taper) > 1):
            raise StrokeError(f"{where} '{self.id}': brush taper must be [start, end] lengths in [0, 1] (UV units)")

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.extra)
        out["id"] = self.id
        out["points"] = [[float(u), float(v), float(p)] for u, v, p in self.points]
        if self.tilt is not None:
            out["tilt"] = [[float(a), float(b)] for a, b in self.tilt]
        if self.t is not None:
            out["t"] = [float(x) for x in self.t]
        if self.brush:
            out["brush"] = copy.deepcopy(self.brush)
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "stroke") -> "Stroke":
        if not isinstance(data, dict):
            raise StrokeError(f"{where} must be a JSON object")
        known = {"id", "points", "tilt", "t", "brush"}
        sid = data.get("id", new_stroke_id())
        if not isinstance(sid, str) or not sid:
            raise StrokeError(f"{where}: \"id\" must be a non-empty string")
        try:
            points = np.array(data.get("points"), dtype=np.float64)
            tilt = None if data.get("tilt") is None else np.array(data["tilt"], dtype=np.float64)
            times = None if data.get("t") is None else np.array(data["t"], dtype=np.float64)
        except (TypeError, ValueError):
            raise StrokeError(f"{where} '{sid}': points, tilt and t must be arrays of numbers") from None
        if points.ndim != 2 or points.shape[1] != 3:
            raise StrokeError(f"{where} '{sid}': \"points\" must be a list of [u, v, pressure]")
        if tilt is not None and (tilt.ndim != 2 or tilt.shape[1] != 2):
            raise StrokeError(f"{where} '{sid}': \"tilt\" must be a list of [tx, ty]")
        brush = data.get("brush", {})
        if not isinstance(brush, dict):
            raise StrokeError(f"{where} '{sid}': \"brush\" must be an object")
        stroke = cls(points=points, id=sid, tilt=tilt, t=times, brush=copy.deepcopy(brush),
                     extra={k: copy.deepcopy(v) for k, v in data.items() if k not in known})
        stroke.validate(where)
        return stroke


@dataclasses.dataclass
class StrokeSet:
    """Ordered strokes plus the template placement they were drawn on (`None`: default placement)."""

    strokes: list[Stroke] = dataclasses.field(default_factory=list)
    template: dict[str, Any] | None = None
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.extra)
        out["format"] = STROKES_FORMAT
        out["version"] = STROKES_VERSION
        if self.template is not None:
            out["template"] = copy.deepcopy(self.template)
        out["strokes"] = [s.to_dict() for s in self.strokes]
        return out

    @classmethod
    def from_dict(cls, data: Any, source: str = "<stroke set>") -> "StrokeSet":
        if not isinstance(data, dict):
            raise StrokeError(f"{source}: a stroke set must be a JSON object")
        if data.get("format") != STROKES_FORMAT:
            raise StrokeError(f"{source}: not a stroke set (\"format\" must be \"{STROKES_FORMAT}\")")
        version = data.get("version")
        if not isinstance(version, int) or isinstance(version, bool) or version < 1:
            raise StrokeError(f"{source}: \"version\" must be a positive integer")
        if version > STROKES_VERSION:
            raise StrokeError(f"{source}: stroke-set version {version} is newer than this program reads "
                              f"({STROKES_VERSION}); update Wrinkle Studio")
        raw = data.get("strokes")
        if not isinstance(raw, list):
            raise StrokeError(f"{source}: \"strokes\" must be a list")
        strokes = [Stroke.from_dict(s, where=f"{source}: stroke {i}") for i, s in enumerate(raw)]
        ids = [s.id for s in strokes]
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise StrokeError(f"{source}: stroke id '{dup}' is used twice")
        template = data.get("template")
        if template is not None and (not isinstance(template, dict) or not isinstance(template.get("id", ""), str)):
            raise StrokeError(f"{source}: \"template\" must be an object with an \"id\"")
        extra = {k: copy.deepcopy(v) for k, v in data.items() if k not in {"format", "version", "strokes", "template"}}
        return cls(strokes, copy.deepcopy(template), extra)


def load_stroke_set(path: str | os.PathLike) -> StrokeSet:
    """Read and validate a `*.strokes.json` file."""
    return StrokeSet.from_dict(read_json(path, StrokeError), str(path))


def save_stroke_set(stroke_set: StrokeSet, path: str | os.PathLike) -> None:
    """Write a stroke set atomically."""
    atomic_write_text(path, json.dumps(stroke_set.to_dict(), indent=1))


# --------------------------------------------------------------------------------------
# Geometry in pixels of a size-N map
# --------------------------------------------------------------------------------------


def stroke_pixels(points_uv: np.ndarray, size: int) -> np.ndarray:
    """UV points → continuous pixel coordinates `(K, 2)` as `(col, row)`."""
    row, col = conventions.uv_to_pixel(points_uv[:, 0], points_uv[:, 1], size)
    return np.stack([col, row], axis=1)


def resample_polyline(xy: np.ndarray, values: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every `spacing` along a polyline (ends kept), values interpolated by arc length."""
    xy = np.asarray(xy, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64).reshape(len(xy), -1)
    if len(xy) < 2:
        return xy.copy(), values.copy()
    seg = np.hypot(*np.diff(xy, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0:
        return xy[:1].copy(), values[:1].copy()
    n = max(int(math.ceil(arc[-1] / spacing)), 1)
    at = np.linspace(0.0, arc[-1], n + 1)
    new_xy = np.stack([np.interp(at, arc, xy[:, k]) for k in range(2)], axis=1)
    new_values = np.stack([np.interp(at, arc, values[:, k]) for k in range(values.shape[1])], axis=1)
    return new_xy, new_values


class StrokeBuilder:
    """Turns raw pen samples into stroke points as they arrive (the app's stabilizer).

    Causal on purpose, so a growing stroke only changes at its tail (cheap `Synthesizer.replace`):
    positions are exponentially smoothed (`smoothing` in [0, 1): 0 = raw, 0.9 = heavy), a sample
    closer than `spacing_px` to the last kept point is held back, and a jump of more than
    `break_px` (a UV seam or leaving the mesh) means the stroke must end there.
    """

    def __init__(self, size: int, spacing_px: float = 1.0, smoothing: float = 0.5, break_px: float = 40.0) -> None:
        if not 0.0 <= smoothing < 1.0:
            raise ValueError(f"smoothing must be in [0, 1), not {smoothing}")
        self.size = int(size)
        self.spacing = max(float(spacing_px), 0.0) / self.size
        self.smoothing = float(smoothing)
        self.break_uv = float(break_px) / self.size
        self._rows: list[tuple[float, ...]] = []
        self._state: np.ndarray | None = None
        self._pending: tuple[float, ...] | None = None
        self._raw_last = np.zeros(2)

    def jumps(self, u: float, v: float) -> bool:
        """Whether a raw sample at (u, v) is too far from the last one to continue this stroke."""
        if self._state is None:
            return False
        return math.hypot(u - self._raw_last[0], v - self._raw_last[1]) > self.break_uv

    def add(self, u: float, v: float, pressure: float, tilt: tuple[float, float] = (0.0, 0.0),
            t: float = 0.0) -> bool:
        """Feed one raw sample; returns True when it produced a new stroke point."""
        raw = np.array([u, v], dtype=np.float64)
        self._raw_last = raw
        if self._state is None:
            self._state = raw
        else:
            self._state = self.smoothing * self._state + (1.0 - self.smoothing) * raw
        row = (float(self._state[0]), float(self._state[1]), float(np.clip(pressure, 0.0, 1.0)),
               float(tilt[0]), float(tilt[1]), float(t))
        if self._rows and math.hypot(row[0] - self._rows[-1][0], row[1] - self._rows[-1][1]) < self.spacing:
            self._pending = row
            return False
        self._rows.append(row)
        self._pending = None
        return True

    def finish(self) -> None:
        """Keep the last held-back sample, so the stroke ends where the pen lifted."""
        if self._pending is not None:
            self._rows.append(self._pending)
            self._pending = None

    def __len__(self) -> int:
        return len(self._rows)

    def stroke(self, stroke_id: str, brush: dict[str, Any] | None = None) -> "Stroke":
        """The stroke so far (points `[u, v, pressure]`, tilt and time per point)."""
        rows = np.asarray(self._rows, dtype=np.float64).reshape(-1, 6)
        return Stroke(rows[:, :3], id=stroke_id, tilt=rows[:, 3:5], t=rows[:, 5], brush=dict(brush or {}))


def polyline_distance(points_uv: np.ndarray, uv: tuple[float, float]) -> float:
    """Distance in UV from a point to a polyline `(K, 2)` (to its segments; a point for K = 1)."""
    a = np.asarray(points_uv, dtype=np.float64).reshape(-1, 2)
    p = np.asarray(uv, dtype=np.float64)
    if len(a) == 0:
        return math.inf
    if len(a) == 1:
        return float(np.hypot(*(p - a[0])))
    d = a[1:] - a[:-1]
    length2 = np.maximum((d * d).sum(axis=1), 1e-30)
    t = np.clip(((p - a[:-1]) * d).sum(axis=1) / length2, 0.0, 1.0)
    closest = a[:-1] + t[:, None] * d
    return float(np.hypot(*(closest - p).T).min())


def strokes_near(strokes: list[Stroke], uv: tuple[float, float], radius_uv: float, placement=None) -> list[str]:
    """Ids of the strokes passing within `radius_uv` of `uv` (the eraser); with a placement, a
    mirrored stroke is also hit through its reflection."""
    hits = []
    for stroke in strokes:
        lines = [stroke.points[:, :2]]
        if stroke.mirror and placement is not None:
            lines.append(mirror_points(stroke.points[:, :2], placement))
        if min(polyline_distance(line, uv) for line in lines) <= radius_uv:
            hits.append(stroke.id)
    return hits


def simplify_polyline(xy: np.ndarray, values: np.ndarray, tol_px: float = 0.05,
                      tol_value: float = 0.005) -> np.ndarray:
    """Indices of the points kept when dropping those within `tol_px` of the chord (and whose
    values are within `tol_value` of linear interpolation): the same curve, fewer segments."""
    n = len(xy)
    if n <= 2:
        return np.arange(n)
    keep = [0]
    start = 0
    while start < n - 1:
        end = start + 1
        while end + 1 < n and _chord_fits(xy, values, start, end + 1, tol_px, tol_value):
            end += 1
        keep.append(end)
        start = end
    return np.asarray(keep)


def _chord_fits(xy, values, a, b, tol_px, tol_value) -> bool:
    inner = slice(a + 1, b)
    if b - a < 2:
        return True
    p0, p1 = xy[a], xy[b]
    d = p1 - p0
    length = math.hypot(d[0], d[1])
    pts = xy[inner]
    if length <= 1e-12:
        dist = np.hypot(*(pts - p0).T)
        t = np.zeros(len(pts))
    else:
        rel = pts - p0
        t = (rel @ d) / (length * length)
        if t.min() < 0.0 or t.max() > 1.0:
            return False
        dist = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / length
    if dist.max() > tol_px:
        return False
    lin = values[a] + t[:, None] * (values[b] - values[a])
    return bool(np.abs(values[inner] - lin).max() <= tol_value)


# --------------------------------------------------------------------------------------
# Re-targeting through template-cell coordinates (SPEC §6)
# --------------------------------------------------------------------------------------


def transfer_points(points_uv: np.ndarray, source, target) -> np.ndarray:
    """UV points drawn on placement `source` mapped to the same template cell coordinates of `target`."""
    from app.engine.cells import cell_coords_to_uv, uv_to_cell_coords

    if source.template.id != target.template.id:
        raise StrokeError(f"cannot transfer strokes between templates '{source.template.id}' and "
                          f"'{target.template.id}'")
    cell, a, b = uv_to_cell_coords(source, points_uv)
    return cell_coords_to_uv(target, cell, a, b)


def mirror_points(points_uv: np.ndarray, placement) -> np.ndarray:
    """UV points mirrored about the face's midline: cell (r, c) at (a, b) → (r, cols−1−c) at (1−a, b)."""
    from app.engine.cells import cell_coords_to_uv, uv_to_cell_coords

    cols = placement.template.cols
    cell, a, b = uv_to_cell_coords(placement, points_uv)
    r, c = np.divmod(cell, cols)
    return cell_coords_to_uv(placement, r * cols + (cols - 1 - c), 1.0 - a, b)


def transfer_stroke_set(stroke_set: StrokeSet, source, target) -> StrokeSet:
    """A stroke set drawn on placement `source` re-targeted to placement `target`."""
    from app.engine.placement import placement_to_dict

    moved = []
    for stroke in stroke_set.strokes:
        uv = np.clip(transfer_points(stroke.points[:, :2], source, target), 0.0, 1.0)
        moved.append(stroke.copy(points=np.column_stack([uv, stroke.points[:, 2]])))
    return StrokeSet(moved, placement_to_dict(target), copy.deepcopy(stroke_set.extra))


def strokes_placement(stroke_set: StrokeSet, template=None):
    """The placement a stroke set was drawn on (the template's default placement when absent)."""
    from app.engine.placement import identity_placement, placement_from_dict
    from app.engine.template import default_template

    template = template or default_template()
    if stroke_set.template is None or "vertices" not in stroke_set.template:
        return identity_placement(template)
    return placement_from_dict(stroke_set.template, template)

