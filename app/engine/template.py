"""SPEC §3: the face grid template, its placement on a face, and the dual-graph weights.

A template is a `(rows+1) × (cols+1)` grid of UV vertices with one anatomical region label
per cell, a `masked` flag (eyes, nose, mouth opening take no statistics) and landmark
anchors, all in a canonical frontal face frame (u right = the subject's LEFT side, v up).
Vertex `(i, j)` is row `i` from the top, column `j` from the left; cell `(r, c)` has id
`r * cols + c` and corners `(r, c)`, `(r, c+1)`, `(r+1, c)`, `(r+1, c+1)`.

Inside a cell, bilinear coordinates `(a, b)` run from the left edge (`a = 0`) to the right
edge (`a = 1`) and from the top edge (`b = 0`) to the bottom edge (`b = 1`):
`P(a, b) = (1-a)(1-b) V[r,c] + a(1-b) V[r,c+1] + (1-a) b V[r+1,c] + a b V[r+1,c+1]`.

A *placement* is the template's vertices moved onto one face: by a thin-plate spline that
takes the anchors onto the face's landmarks, then by the user dragging vertices. It is plain
data (JSON), saved with projects, statistics and stroke sets.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import warnings
from collections.abc import Mapping
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numba
import numpy as np

from stats_library.atomic import atomic_write_text

TEMPLATE_FORMAT = "wrinkle-template"
TEMPLATE_VERSION = 1
PLACEMENT_FORMAT = "wrinkle-placement"
PLACEMENT_VERSION = 1
DEFAULT_TEMPLATE_ID = "default-v1"

LANDMARK_NAMES = (
    "eye_outer_L",
    "eye_inner_L",
    "eye_inner_R",
    "eye_outer_R",
    "nose_tip",
    "mouth_L",
    "mouth_R",
    "chin",
)
"""SPEC §12 landmark names; L/R are the subject's left and right."""

MASKED_REGIONS = ("eye_L", "eye_R", "nose", "mouth")
"""Labels of cells that take no statistics."""

REGIONS = (
    "forehead", "glabella", "brow_L", "brow_R", "temple_L", "temple_R",
    "crowsfeet_L", "crowsfeet_R", "eyelid_L", "eyelid_R", "undereye_L", "undereye_R",
    "nose_side_L", "nose_side_R", "cheek_L", "cheek_R", "nasolabial_L", "nasolabial_R",
    "upper_lip", "lower_lip", "chin", "jaw_L", "jaw_R", "neck",
)  # fmt: skip
"""Region labels of cells that take statistics (other templates may add their own)."""

MASKED_CELL = "masked"
"""What `Template.cell_regions()` reports for a masked cell."""

_INSIDE_TOL = 1e-7
"""Slack on the bilinear coordinates so that pixels on shared edges belong to some quad."""


class TemplateError(ValueError):
    """A template file is malformed or of an unknown format/version."""


class PlacementError(ValueError):
    """A placement (file or dict) does not fit its template or holds bad numbers."""


class LandmarkError(ValueError):
    """Landmarks are missing, malformed or degenerate."""


# --------------------------------------------------------------------------------------
# Template
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(eq=False)
class Template:
    """A grid face template (SPEC §3). Arrays are read-only; cell id = `r * cols + c`."""

    id: str
    version: int
    rows: int
    cols: int
    vertices: np.ndarray  # (rows+1, cols+1, 2) float64 UV
    regions: np.ndarray  # (rows, cols) str
    masked: np.ndarray  # (rows, cols) bool
    anchors: dict[str, tuple[float, float]]
    sha256: str
    source: str = ""
    description: str = ""

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    def cell_regions(self) -> list[str]:
        """Region label per cell id (row-major, row 0 at the top); masked cells → "masked"."""
        return [
            MASKED_CELL if self.masked[r, c] else str(self.regions[r, c])
            for r in range(self.rows)
            for c in range(self.cols)
        ]

    def cell_rc(self, cell: int) -> tuple[int, int]:
        """(row, col) of a cell id."""
        return divmod(int(cell), self.cols)

    def anchor_array(self) -> np.ndarray:
        """Anchors as an `(8, 2)` array in `LANDMARK_NAMES` order."""
        return np.array([self.anchors[n] for n in LANDMARK_NAMES], dtype=np.float64)


def _fail(source: str, problem: str) -> TemplateError:
    return TemplateError(f"{source}: {problem}")


def _parse_template(raw: bytes, source: str) -> Template:
    """Validate the JSON bytes of a template file and build the `Template`."""
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _fail(source, f"not a valid JSON file ({exc})") from None
    if not isinstance(data, dict):
        raise _fail(source, "a template must be a JSON object")
    if data.get("format") != TEMPLATE_FORMAT:
        raise _fail(source, f"not a template file (\"format\" must be \"{TEMPLATE_FORMAT}\")")
    version = data.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise _fail(source, "\"version\" must be an integer")
    if version != TEMPLATE_VERSION:
        raise _fail(
            source,
            f"template version {version} is not supported (this program reads version "
            f"{TEMPLATE_VERSION})",
        )
    tid = data.get("id")
    if not isinstance(tid, str) or not tid:
        raise _fail(source, "\"id\" must be a non-empty string")
    rows, cols = data.get("rows"), data.get("cols")
    for name, value in (("rows", rows), ("cols", cols)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 2:
            raise _fail(source, f"\"{name}\" must be an integer ≥ 2")
    if rows * cols > np.iinfo(np.int16).max:
        raise _fail(source, f"{rows} × {cols} cells are too many (cell ids are int16)")

    try:
        vertices = np.array(data.get("vertices"), dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(source, "\"vertices\" must be a (rows+1) × (cols+1) array of [u, v]") from None
    if vertices.shape != (rows + 1, cols + 1, 2):
        raise _fail(
            source,
            f"\"vertices\" has shape {vertices.shape}, expected {(rows + 1, cols + 1, 2)}",
        )
    if not np.all(np.isfinite(vertices)):
        raise _fail(source, "\"vertices\" holds non-finite numbers")

    regions = data.get("regions")
    if (
        not isinstance(regions, list)
        or len(regions) != rows
        or any(not isinstance(r, list) or len(r) != cols for r in regions)
    ):
        raise _fail(source, f"\"regions\" must be {rows} rows of {cols} labels")
    if any(not isinstance(x, str) or not x for r in regions for x in r):
        raise _fail(source, "\"regions\" labels must be non-empty strings")
    masked = data.get("masked")
    if (
        not isinstance(masked, list)
        or len(masked) != rows
        or any(not isinstance(r, list) or len(r) != cols for r in masked)
        or any(not isinstance(x, bool) for r in masked for x in r)
    ):
        raise _fail(source, f"\"masked\" must be {rows} rows of {cols} true/false flags")
    regions_arr = np.array(regions, dtype=str)
    masked_arr = np.array(masked, dtype=bool)
    for r in range(rows):
        for c in range(cols):
            if (regions_arr[r, c] in MASKED_REGIONS) and not masked_arr[r, c]:
                raise _fail(source, f"cell ({r}, {c}) is labelled {regions_arr[r, c]} but not masked")
    if masked_arr.all():
        raise _fail(source, "every cell is masked")

    anchors_raw = data.get("anchors")
    if not isinstance(anchors_raw, dict):
        raise _fail(source, "\"anchors\" must be an object {name: [u, v]}")
    anchors: dict[str, tuple[float, float]] = {}
    for name in LANDMARK_NAMES:
        if name not in anchors_raw:
            raise _fail(source, f"anchor '{name}' is missing")
        value = anchors_raw[name]
        if (
            not isinstance(value, list)
            or len(value) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
            or not all(math.isfinite(x) for x in value)
        ):
            raise _fail(source, f"anchor '{name}' must be a finite [u, v] pair")
        anchors[name] = (float(value[0]), float(value[1]))
    try:
        validate_landmarks(anchors, source=f"{source} anchors", dim=2)
    except LandmarkError as exc:
        raise TemplateError(str(exc)) from None

    bad = _non_convex_cells(vertices)
    if bad.size:
        r, c = divmod(int(bad[0]), cols)
        raise _fail(source, f"cell ({r}, {c}) is folded or not convex")

    for arr in (vertices, regions_arr, masked_arr):
        arr.setflags(write=False)
    return Template(
        id=tid,
        version=version,
        rows=rows,
        cols=cols,
        vertices=vertices,
        regions=regions_arr,
        masked=masked_arr,
        anchors=anchors,
        sha256=hashlib.sha256(raw).hexdigest(),
        source=source,
        description=str(data.get("description", "")),
    )


def load_template(path: str | os.PathLike) -> Template:
    """Read and validate a template JSON file; `TemplateError` names the file and problem."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise TemplateError(f"{path}: cannot read template ({exc.strerror or exc})") from None
    return _parse_template(raw, str(path))


@lru_cache(maxsize=1)
def default_template() -> Template:
    """The packaged default template `default-v1` (cached; its arrays are read-only)."""
    res = resources.files("app.engine").joinpath("templates", f"{DEFAULT_TEMPLATE_ID}.json")
    return _parse_template(res.read_bytes(), f"{DEFAULT_TEMPLATE_ID}.json (package data)")


# --------------------------------------------------------------------------------------
# Landmarks
# --------------------------------------------------------------------------------------


def validate_landmarks(
    points: Mapping[str, Any], source: str = "landmarks", dim: int | None = None
) -> dict[str, np.ndarray]:
    """Check the 8 landmarks (present, same dimension 2 or 3, finite, not collinear).

    Returns `{name: float64 array}` for the 8 `LANDMARK_NAMES` (other keys are ignored);
    raises `LandmarkError` naming `source` and the problem.
    """
    out: dict[str, np.ndarray] = {}
    dims: dict[str, int] = {}
    for name in LANDMARK_NAMES:
        if name not in points:
            raise LandmarkError(f"{source}: landmark '{name}' is missing")
        value = points[name]
        if isinstance(value, (str, bytes, dict)) or (
            not isinstance(value, np.ndarray) and not hasattr(value, "__len__")
        ):
            raise LandmarkError(f"{source}: landmark '{name}' must be a list of 2 or 3 numbers")
        items = list(value)
        if any(isinstance(x, bool) or not isinstance(x, (int, float, np.number)) for x in items):
            raise LandmarkError(f"{source}: landmark '{name}' must hold numbers only")
        arr = np.array(items, dtype=np.float64)
        if arr.ndim != 1 or arr.size not in (2, 3):
            raise LandmarkError(
                f"{source}: landmark '{name}' has {arr.size} coordinates; expected 2 ([u, v]) "
                "or 3 ([x, y, z])"
            )
        if not np.all(np.isfinite(arr)):
            raise LandmarkError(f"{source}: landmark '{name}' is not finite ({items})")
        out[name] = arr
        dims[name] = arr.size
    kinds = sorted(set(dims.values()))
    if len(kinds) > 1:
        two = [n for n, d in dims.items() if d == 2]
        three = [n for n, d in dims.items() if d == 3]
        raise LandmarkError(
            f"{source}: landmarks mix 2D and 3D points (2D: {', '.join(two)}; "
            f"3D: {', '.join(three)})"
        )
    if dim is not None and kinds[0] != dim:
        raise LandmarkError(f"{source}: expected {dim}D landmarks, got {kinds[0]}D")
    pts = np.stack([out[n] for n in LANDMARK_NAMES])
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    scale = max(float(np.abs(pts).max()), 1.0)
    if sv[0] <= 1e-12 * scale:
        raise LandmarkError(f"{source}: all landmarks are at the same point")
    if sv[1] <= 1e-3 * sv[0]:
        raise LandmarkError(f"{source}: landmarks are collinear (they must span a face)")
    return out


def read_landmarks(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a SPEC §12 landmarks JSON file (`{"nose_tip": [x, y, z] or [u, v], ...}`).

    All 8 names must be present with the same dimension (2 for UV, 3 for xyz), finite and
    not collinear; otherwise one `LandmarkError` naming the file and the problem.
    """
    path = Path(path)
    name = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LandmarkError(f"{name}: cannot read landmarks ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LandmarkError(f"{name}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise LandmarkError(f"{name}: landmarks must be a JSON object {{name: [x, y, z]}}")
    return validate_landmarks(data, source=name)


def write_landmarks(path: str | os.PathLike, landmarks: Mapping[str, Any]) -> None:
    """Write the 8 landmarks as a SPEC §12 JSON file (`{name: [u, v]}` or `[x, y, z]`), atomically.

    They are validated first, so a file this writes always reads back with `read_landmarks`.
    """
    marks = validate_landmarks(landmarks, source=Path(path).name)
    doc = {name: [float(x) for x in marks[name]] for name in LANDMARK_NAMES}
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")


# --------------------------------------------------------------------------------------
# Placement
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(eq=False)
class Placement:
    """The template's vertices on one face, `(rows+1, cols+1, 2)` float64 UV.

    `fit_info` says how the placement was made (e.g. the thin-plate spline's regularization);
    it is informative only and not saved.
    """

    template: Template
    vertices: np.ndarray
    fit_info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        v = np.array(self.vertices, dtype=np.float64)
        t = self.template
        if v.shape != (t.rows + 1, t.cols + 1, 2):
            raise PlacementError(
                f"placement of template {t.id} needs {(t.rows + 1, t.cols + 1, 2)} vertices, "
                f"got shape {v.shape}"
            )
        if not np.all(np.isfinite(v)):
            raise PlacementError(f"placement of template {t.id} holds non-finite vertices")
        v.setflags(write=False)
        self.vertices = v

    @property
    def template_id(self) -> str:
        return self.template.id

    @property
    def template_sha256(self) -> str:
        return self.template.sha256

    def with_vertex(self, i: int, j: int, uv: tuple[float, float] | np.ndarray) -> Placement:
        """A new placement with vertex `(i, j)` moved to `uv` (the user dragged it)."""
        t = self.template
        if not (0 <= i <= t.rows and 0 <= j <= t.cols):
            raise IndexError(f"vertex ({i}, {j}) outside the {t.rows + 1} × {t.cols + 1} grid")
        v = np.array(self.vertices, copy=True)
        v[i, j] = np.asarray(uv, dtype=np.float64)
        return Placement(t, v, {**self.fit_info, "edited": True})

    def cell_centres(self) -> np.ndarray:
        """Mean of each cell's four corners, `(rows, cols, 2)`."""
        v = self.vertices
        return 0.25 * (v[:-1, :-1] + v[:-1, 1:] + v[1:, :-1] + v[1:, 1:])

    def non_convex_cells(self) -> np.ndarray:
        """Ids of cells that are folded or not strictly convex (the user may need to fix them)."""
        return _non_convex_cells(self.vertices)


def identity_placement(template: Template) -> Placement:
    """The template placed as it is (its canonical frame)."""
    return Placement(template, np.array(template.vertices), {"method": "identity"})


def nearest_vertex(placement: Placement, uv: tuple[float, float] | np.ndarray,
                   radius: float) -> tuple[int, int] | None:
    """The grid vertex `(i, j)` nearest to `uv` if it lies within `radius` (UV units), else None
    (what a click on the template grid grabs)."""
    d2 = ((placement.vertices - np.asarray(uv, dtype=np.float64)) ** 2).sum(-1)
    i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
    return (int(i), int(j)) if d2[i, j] <= radius * radius else None


def _quad_turns(vertices: np.ndarray) -> np.ndarray:
    """Cross products at the four corners of every cell, walking TL→TR→BR→BL, `(R, C, 4)`."""
    tl, tr = vertices[:-1, :-1], vertices[:-1, 1:]
    bl, br = vertices[1:, :-1], vertices[1:, 1:]
    ring = [tl, tr, br, bl]
    out = []
    for k in range(4):
        p0, p1, p2 = ring[k - 1], ring[k], ring[(k + 1) % 4]
        d1, d2 = p1 - p0, p2 - p1
        out.append(d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0])
    return np.stack(out, axis=-1)


def _non_convex_cells(vertices: np.ndarray) -> np.ndarray:
    """Cell ids whose corners do not all turn clockwise (v up) — folded or concave cells."""
    turns = _quad_turns(np.asarray(vertices, dtype=np.float64))
    bad = ~np.all(turns < 0.0, axis=-1)
    return np.flatnonzero(bad.ravel())


def _cell_areas(vertices: np.ndarray) -> np.ndarray:
    """Signed (positive for a proper cell) shoelace area of each cell, `(R, C)`."""
    tl, tr = vertices[:-1, :-1], vertices[:-1, 1:]
    bl, br = vertices[1:, :-1], vertices[1:, 1:]
    ring = [tl, tr, br, bl]
    s = np.zeros(tl.shape[:-1])
    for k in range(4):
        p, q = ring[k], ring[(k + 1) % 4]
        s += p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]
    return -0.5 * s


def _tps_kernel(r2: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        k = r2 * np.log(r2)
    return np.where(r2 > 0.0, k, 0.0)


def _tps_fit(src: np.ndarray, dst: np.ndarray, lam: float):
    """Thin-plate spline `src → dst` (2D) with regularization `lam` (in normalized units)."""
    n = src.shape[0]
    d2 = ((src[:, None, :] - src[None, :, :]) ** 2).sum(-1)
    k = _tps_kernel(d2) + lam * np.eye(n)
    p = np.hstack([np.ones((n, 1)), src])
    a = np.zeros((n + 3, n + 3))
    a[:n, :n], a[:n, n:], a[n:, :n] = k, p, p.T
    rhs = np.zeros((n + 3, 2))
    rhs[:n] = dst
    sol = np.linalg.solve(a, rhs)
    return sol[:n], sol[n:]


def _affine_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    p = np.hstack([np.ones((src.shape[0], 1)), src])
    return np.linalg.lstsq(p, dst, rcond=None)[0]


@dataclasses.dataclass(frozen=True, eq=False)
class AnchorWarp:
    """A 2D warp fitted to anchor → landmark pairs: TPS (`weights` set) or affine.

    Works in normalized coordinates `(x - centre) / scale` of the anchors for conditioning.
    `affine` is `(3, 2)`: row 0 the offset, rows 1–2 the linear part.
    """

    centre: np.ndarray
    scale: float
    anchors_n: np.ndarray
    affine: np.ndarray
    weights: np.ndarray | None
    method: str
    regularization: float | None

    def __call__(self, uv: np.ndarray) -> np.ndarray:
        """Warp points `(..., 2)`."""
        pts = np.asarray(uv, dtype=np.float64)
        flat = (pts.reshape(-1, 2) - self.centre) / self.scale
        out = self.affine[0] + flat @ self.affine[1:]
        if self.weights is not None:
            d2 = ((flat[:, None, :] - self.anchors_n[None, :, :]) ** 2).sum(-1)
            out = out + _tps_kernel(d2) @ self.weights
        return out.reshape(pts.shape)


_TPS_LAMBDAS = (0.0, 1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0, 3.0, 10.0, 100.0)
_MAX_AREA_CHANGE = 4.0


def fit_anchor_warp(template: Template, landmarks_uv: Mapping[str, Any]) -> AnchorWarp:
    """The warp of `place_template`: exact TPS when sane, else regularized, else affine.

    A thin-plate spline (with its affine part) interpolates the 8 anchor → landmark pairs
    exactly. Eight points can ask for a wild warp far from them (forehead, neck), so the fit
    is accepted only if every template cell stays convex and no cell's area changes by more
    than 4× relative to the least-squares affine map. Otherwise the spline is regularized
    step by step (anchors then land near, not exactly on, the landmarks) and at the end it
    falls back to that affine map. Mirrored landmarks (L/R swapped) raise `LandmarkError`.
    """
    lms = validate_landmarks(landmarks_uv, source="landmarks", dim=2)
    dst = np.stack([lms[n] for n in LANDMARK_NAMES])
    src = template.anchor_array()
    centre = src.mean(axis=0)
    scale = float(np.sqrt(((src - centre) ** 2).sum(-1).mean()))
    src_n = (src - centre) / scale
    aff = _affine_fit(src_n, dst)
    if np.linalg.det(aff[1:]) <= 0.0:
        raise LandmarkError(
            "landmarks: they are mirrored relative to the template (are L and R swapped? "
            "L/R are the subject's left/right; the subject's left has the larger u)"
        )
    affine = AnchorWarp(centre, scale, src_n, aff, None, "affine", None)
    aff_area = _cell_areas(affine(template.vertices))
    for lam in _TPS_LAMBDAS:
        w, a = _tps_fit(src_n, dst, lam)
        warp = AnchorWarp(centre, scale, src_n, a, w, "tps", lam)
        placed = warp(template.vertices)
        if not np.all(np.isfinite(placed)) or _non_convex_cells(placed).size:
            continue
        ratio = _cell_areas(placed) / aff_area
        if np.all((ratio > 1.0 / _MAX_AREA_CHANGE) & (ratio < _MAX_AREA_CHANGE)):
            return warp
    return affine


def place_template(template: Template, landmarks_uv: Mapping[str, Any]) -> Placement:
    """Place the template on a face by warping its anchors onto the face's UV landmarks.

    See `fit_anchor_warp` for the warp; `fit_info` records the method, the regularization
    and the largest anchor-to-landmark distance (0 up to rounding for the exact spline).
    """
    warp = fit_anchor_warp(template, landmarks_uv)
    lms = validate_landmarks(landmarks_uv, source="landmarks", dim=2)
    dst = np.stack([lms[n] for n in LANDMARK_NAMES])
    err = float(np.abs(warp(template.anchor_array()) - dst).max())
    info = {"method": warp.method, "regularization": warp.regularization, "max_anchor_error": err}
    return Placement(template, warp(template.vertices), info)


def placement_to_dict(placement: Placement) -> dict[str, Any]:
    """JSON-able `{"id", "sha256", "vertices": [[u, v], ...]}` (vertices flattened row-major)."""
    return {
        "id": placement.template.id,
        "sha256": placement.template.sha256,
        "vertices": [[float(u), float(v)] for u, v in placement.vertices.reshape(-1, 2)],
    }


def placement_from_dict(
    data: Mapping[str, Any], template: Template | None = None, source: str = "placement"
) -> Placement:
    """Rebuild a placement; `template` defaults to the packaged one with the dict's id.

    Errors (`PlacementError`, naming `source`): template id mismatch or unknown, wrong vertex
    count, non-numeric or non-finite vertices. A different `sha256` under the same id only
    warns (the template file was edited; the cells may mean other regions now).
    """
    if not isinstance(data, Mapping):
        raise PlacementError(f"{source}: a placement must be a JSON object")
    tid = data.get("id")
    if not isinstance(tid, str):
        raise PlacementError(f"{source}: placement has no template \"id\"")
    if template is None:
        if tid != DEFAULT_TEMPLATE_ID:
            raise PlacementError(
                f"{source}: template '{tid}' is not built in; load it and pass it explicitly"
            )
        template = default_template()
    if tid != template.id:
        raise PlacementError(f"{source}: placement is for template '{tid}', not '{template.id}'")
    sha = data.get("sha256")
    if sha is not None and sha != template.sha256:
        warnings.warn(
            f"{source}: template '{tid}' differs from the one this placement was made with "
            "(sha256 mismatch)",
            stacklevel=2,
        )
    raw = data.get("vertices")
    expected = (template.rows + 1) * (template.cols + 1)
    if not isinstance(raw, list):
        raise PlacementError(f"{source}: \"vertices\" must be a list of [u, v]")
    if len(raw) != expected:
        raise PlacementError(
            f"{source}: {len(raw)} vertices, template '{tid}' needs {expected} "
            f"({template.rows + 1} × {template.cols + 1})"
        )
    if any(
        not isinstance(p, (list, tuple))
        or len(p) != 2
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in p)
        for p in raw
    ):
        raise PlacementError(f"{source}: every vertex must be a [u, v] pair of numbers")
    v = np.array(raw, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        k = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
        raise PlacementError(f"{source}: vertex {k} is not finite ({raw[k]})")
    return Placement(template, v.reshape(template.rows + 1, template.cols + 1, 2),
                     {"method": "loaded"})


def save_placement(placement: Placement, path: str | os.PathLike) -> None:
    """Write a placement JSON file atomically."""
    doc = {"format": PLACEMENT_FORMAT, "version": PLACEMENT_VERSION, **placement_to_dict(placement)}
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")


def load_placement(path: str | os.PathLike, template: Template | None = None) -> Placement:
    """Read a placement file written by `save_placement` (errors name the file)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise PlacementError(f"{path}: cannot read placement ({exc})") from None
    except json.JSONDecodeError as exc:
        raise PlacementError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise PlacementError(f"{path}: a placement must be a JSON object")
    fmt = data.get("format", PLACEMENT_FORMAT)
    if fmt != PLACEMENT_FORMAT:
        raise PlacementError(f"{path}: not a placement file (format '{fmt}')")
    version = data.get("version", PLACEMENT_VERSION)
    if not isinstance(version, int) or version > PLACEMENT_VERSION:
        raise PlacementError(
            f"{path}: placement version {version} is newer than this program reads "
            f"({PLACEMENT_VERSION})"
        )
    return placement_from_dict(data, template, source=str(path))


# --------------------------------------------------------------------------------------
# Bilinear inversion and the per-pixel kernels
# --------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11):
    """(a, b, ok) with `P(a, b) = p`; analytic root then Newton polish.

    `P(a,b) = p00 + a e + b f + a b g`. Crossing `h = p - p00` with `e + b g` gives the
    quadratic `k2 b² + k1 b + k0 = 0`; of its roots the one nearest `[0, 1]` is kept, `a`
    follows by projection on `e + b g`; two Newton steps polish it. `ok` is False when
    there is no real root (the point is outside the quad, beyond where its map folds).
    """
    ex, ey = x01 - x00, y01 - y00
    fx, fy = x10 - x00, y10 - y00
    gx, gy = x00 - x01 - x10 + x11, y00 - y01 - y10 + y11
    hx, hy = px - x00, py - y00
    k2 = fx * gy - fy * gx
    k1 = (fx * ey - fy * ex) - (hx * gy - hy * gx)
    k0 = -(hx * ey - hy * ex)
    scale = abs(k1) + abs(k0) + 1e-300
    ok = True
    if abs(k2) <= 1e-12 * scale:
        if k1 == 0.0:
            ok = False
            b = 0.5
        else:
            b = -k0 / k1
    else:
        disc = k1 * k1 - 4.0 * k2 * k0
        if disc < 0.0:
            if disc > -1e-12 * k1 * k1:
                disc = 0.0
            else:
                ok = False
                disc = 0.0
        sq = math.sqrt(disc)
        q = -0.5 * (k1 + sq) if k1 >= 0.0 else -0.5 * (k1 - sq)
        b1 = q / k2
        if q != 0.0:
            b2 = k0 / q
        else:
            b2 = b1
        d1 = max(0.0, -b1, b1 - 1.0)
        d2 = max(0.0, -b2, b2 - 1.0)
        b = b1 if d1 <= d2 else b2
    dx, dy = ex + b * gx, ey + b * gy
    dd = dx * dx + dy * dy
    if dd > 0.0:
        a = ((hx - b * fx) * dx + (hy - b * fy) * dy) / dd
    else:
        a = 0.5
        ok = False
    if not ok:
        return a, b, False
    for _ in range(2):
        rx = x00 + a * ex + b * fx + a * b * gx - px
        ry = y00 + a * ey + b * fy + a * b * gy - py
        j11, j12 = ex + b * gx, fx + a * gx
        j21, j22 = ey + b * gy, fy + a * gy
        det = j11 * j22 - j12 * j21
        if det == 0.0:
            break
        a -= (j22 * rx - j12 * ry) / det
        b -= (-j21 * rx + j11 * ry) / det
    rx = x00 + a * ex + b * fx + a * b * gx - px
    ry = y00 + a * ey + b * fy + a * b * gy - py
    size2 = ex * ex + ey * ey + fx * fx + fy * fy
    ok = (rx * rx + ry * ry) <= 1e-18 * (size2 + 1e-300) and math.isfinite(a) and math.isfinite(b)
    return a, b, ok


@numba.njit(cache=True)
def _pixel_range(lo, hi, size):
    """Pixel indices whose centres `(k + 0.5) / size` lie within `[lo, hi]` (clipped)."""
    k0 = int(math.ceil(lo * size - 0.5 - 1e-9))
    k1 = int(math.floor(hi * size - 0.5 + 1e-9))
    return max(k0, 0), min(k1, size - 1)


@numba.njit(cache=True)
def _quad_pixels(nodes, q, s, size):
    """Corners of quad `(q, s)` of a node grid and the pixel box around it."""
    x00, y00 = nodes[q, s, 0], nodes[q, s, 1]
    x01, y01 = nodes[q, s + 1, 0], nodes[q, s + 1, 1]
    x10, y10 = nodes[q + 1, s, 0], nodes[q + 1, s, 1]
    x11, y11 = nodes[q + 1, s + 1, 0], nodes[q + 1, s + 1, 1]
    c0, c1 = _pixel_range(min(min(x00, x01), min(x10, x11)), max(max(x00, x01), max(x10, x11)), size)
    vmin = min(min(y00, y01), min(y10, y11))
    vmax = max(max(y00, y01), max(y10, y11))
    r0, r1 = _pixel_range(1.0 - vmax, 1.0 - vmin, size)
    return x00, y00, x01, y01, x10, y10, x11, y11, r0, r1, c0, c1


@numba.njit(cache=True)
def _cell_scan_kernel(verts, size, tol, out):
    """`out[r, c]` = id of the first cell (quad of `verts`) containing pixel centre (r, c)."""
    nr, nc = verts.shape[0] - 1, verts.shape[1] - 1
    for q in range(nr):
        for s in range(nc):
            x00, y00, x01, y01, x10, y10, x11, y11, r0, r1, c0, c1 = _quad_pixels(verts, q, s, size)
            for r in range(r0, r1 + 1):
                py = 1.0 - (r + 0.5) / size
                for c in range(c0, c1 + 1):
                    if out[r, c] >= 0:
                        continue
                    px = (c + 0.5) / size
                    a, b, ok = _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11)
                    if ok and -tol <= a <= 1.0 + tol and -tol <= b <= 1.0 + tol:
                        out[r, c] = q * nc + s


@numba.njit(cache=True)
def _dual_scan_kernel(nodes, node_ids, size, tol, out_ids, out_w, out_quad):
    """Fill each pixel with the four node ids and bilinear weights of its dual quad.

    `nodes (R, C, 2)` are the extended dual graph's positions, `node_ids (R, C)` their cell
    ids. The first quad containing a pixel centre wins; `(a, b)` are clamped to `[0, 1]`
    so the weights are ≥ 0 and sum to 1. `out_quad` gets the quad index `q * (C-1) + s`.
    """
    nr, nc = nodes.shape[0] - 1, nodes.shape[1] - 1
    for q in range(nr):
        for s in range(nc):
            x00, y00, x01, y01, x10, y10, x11, y11, r0, r1, c0, c1 = _quad_pixels(nodes, q, s, size)
            i00, i01 = node_ids[q, s], node_ids[q, s + 1]
            i10, i11 = node_ids[q + 1, s], node_ids[q + 1, s + 1]
            for r in range(r0, r1 + 1):
                py = 1.0 - (r + 0.5) / size
                for c in range(c0, c1 + 1):
                    if out_quad[r, c] >= 0:
                        continue
                    px = (c + 0.5) / size
                    a, b, ok = _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11)
                    if not ok or a < -tol or a > 1.0 + tol or b < -tol or b > 1.0 + tol:
                        continue
                    a = min(max(a, 0.0), 1.0)
                    b = min(max(b, 0.0), 1.0)
                    out_quad[r, c] = q * nc + s
                    out_ids[r, c, 0] = i00
                    out_ids[r, c, 1] = i01
                    out_ids[r, c, 2] = i10
                    out_ids[r, c, 3] = i11
                    out_w[r, c, 0] = (1.0 - a) * (1.0 - b)
                    out_w[r, c, 1] = a * (1.0 - b)
                    out_w[r, c, 2] = (1.0 - a) * b
                    out_w[r, c, 3] = a * b


@numba.njit(cache=True)
def _seg_dist2(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    dd = dx * dx + dy * dy
    t = 0.0 if dd == 0.0 else ((px - ax) * dx + (py - ay) * dy) / dd
    t = min(max(t, 0.0), 1.0)
    qx, qy = ax + t * dx - px, ay + t * dy - py
    return qx * qx + qy * qy


@numba.njit(cache=True)
def _p_ext(a, b, x00, y00, x01, y01, x10, y10, x11, y11):
    """The cell map continued outside `[0, 1]²`: bilinear where at most one of `a`, `b` is
    outside (the edge strips), linear from the corner beyond the corners (see
    `cell_coords_to_uv`); continuous and one-to-one unless the cell's sides cross far out."""
    ca = min(max(a, 0.0), 1.0)
    cb = min(max(b, 0.0), 1.0)
    ex, ey = x01 - x00, y01 - y00
    fx, fy = x10 - x00, y10 - y00
    gx, gy = x00 - x01 - x10 + x11, y00 - y01 - y10 + y11
    bx = x00 + ca * ex + cb * fx + ca * cb * gx
    by = y00 + ca * ey + cb * fy + ca * cb * gy
    da, db = a - ca, b - cb
    return (bx + (ex + cb * gx) * da + (fx + ca * gx) * db,
            by + (ey + cb * gy) * da + (fy + ca * gy) * db)


@numba.njit(cache=True)
def _inv_extended(px, py, x00, y00, x01, y01, x10, y10, x11, y11, tol):
    """Inverse of `_p_ext` for a point outside the cell: edge strips by the bilinear inverse,
    corner regions by the corner's linear map; a Newton walk on `_p_ext` if neither fits."""
    a, b, ok = _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11)
    if ok and ((-tol <= a <= 1.0 + tol) or (-tol <= b <= 1.0 + tol)):
        return a, b
    ex, ey = x01 - x00, y01 - y00
    fx, fy = x10 - x00, y10 - y00
    gx, gy = x00 - x01 - x10 + x11, y00 - y01 - y10 + y11
    for corner in range(4):
        ca, cb = float(corner % 2), float(corner // 2)
        bx = x00 + ca * ex + cb * fx + ca * cb * gx
        by = y00 + ca * ey + cb * fy + ca * cb * gy
        j11, j12 = ex + cb * gx, fx + ca * gx
        j21, j22 = ey + cb * gy, fy + ca * gy
        det = j11 * j22 - j12 * j21
        if det == 0.0:
            continue
        da = (j22 * (px - bx) - j12 * (py - by)) / det
        db = (-j21 * (px - bx) + j11 * (py - by)) / det
        if (da <= tol if ca == 0.0 else da >= -tol) and (db <= tol if cb == 0.0 else db >= -tol):
            return ca + da, cb + db
    a, b = 0.5, 0.5
    h = 1e-7
    for _ in range(50):
        qx, qy = _p_ext(a, b, x00, y00, x01, y01, x10, y10, x11, y11)
        ax, ay = _p_ext(a + h, b, x00, y00, x01, y01, x10, y10, x11, y11)
        bx, by = _p_ext(a, b + h, x00, y00, x01, y01, x10, y10, x11, y11)
        j11, j21 = (ax - qx) / h, (ay - qy) / h
        j12, j22 = (bx - qx) / h, (by - qy) / h
        det = j11 * j22 - j12 * j21
        if det == 0.0:
            break
        rx, ry = qx - px, qy - py
        a -= (j22 * rx - j12 * ry) / det
        b -= (-j21 * rx + j11 * ry) / det
    return a, b


@numba.njit(cache=True)
def _uv_to_cell_kernel(verts, pts, tol, out_cell, out_a, out_b):
    """Containing cell (or, outside all cells, the nearest by boundary distance) and (a, b)."""
    nr, nc = verts.shape[0] - 1, verts.shape[1] - 1
    for k in range(pts.shape[0]):
        px, py = pts[k, 0], pts[k, 1]
        best, best_d = -1, np.inf
        found = False
        for r in range(nr):
            for c in range(nc):
                x00, y00 = verts[r, c, 0], verts[r, c, 1]
                x01, y01 = verts[r, c + 1, 0], verts[r, c + 1, 1]
                x10, y10 = verts[r + 1, c, 0], verts[r + 1, c, 1]
                x11, y11 = verts[r + 1, c + 1, 0], verts[r + 1, c + 1, 1]
                a, b, ok = _inv_bilinear(px, py, x00, y00, x01, y01, x10, y10, x11, y11)
                if ok and -tol <= a <= 1.0 + tol and -tol <= b <= 1.0 + tol:
                    out_cell[k], out_a[k], out_b[k] = r * nc + c, a, b
                    found = True
                    break
                d = min(
                    min(_seg_dist2(px, py, x00, y00, x01, y01), _seg_dist2(px, py, x01, y01, x11, y11)),
                    min(_seg_dist2(px, py, x11, y11, x10, y10), _seg_dist2(px, py, x10, y10, x00, y00)),
                )
                if d < best_d:
                    best_d, best = d, r * nc + c
            if found:
                break
        if not found:
            r, c = best // nc, best % nc
            a, b = _inv_extended(
                px, py, verts[r, c, 0], verts[r, c, 1], verts[r, c + 1, 0], verts[r, c + 1, 1],
                verts[r + 1, c, 0], verts[r + 1, c, 1], verts[r + 1, c + 1, 0],
                verts[r + 1, c + 1, 1], tol,
            )
            out_cell[k], out_a[k], out_b[k] = best, a, b


@numba.njit(cache=True)
def _dual_points_kernel(nodes, node_ids, pts, tol, out_ids, out_w):
    """`_dual_scan_kernel` for arbitrary UV points instead of pixel centres."""
    nr, nc = nodes.shape[0] - 1, nodes.shape[1] - 1
    for k in range(pts.shape[0]):
        px, py = pts[k, 0], pts[k, 1]
        done = False
        for q in range(nr):
            for s in range(nc):
                a, b, ok = _inv_bilinear(
                    px, py, nodes[q, s, 0], nodes[q, s, 1], nodes[q, s + 1, 0],
                    nodes[q, s + 1, 1], nodes[q + 1, s, 0], nodes[q + 1, s, 1],
                    nodes[q + 1, s + 1, 0], nodes[q + 1, s + 1, 1],
                )
                if not ok or a < -tol or a > 1.0 + tol or b < -tol or b > 1.0 + tol:
                    continue
                a = min(max(a, 0.0), 1.0)
                b = min(max(b, 0.0), 1.0)
                out_ids[k, 0], out_ids[k, 1] = node_ids[q, s], node_ids[q, s + 1]
                out_ids[k, 2], out_ids[k, 3] = node_ids[q + 1, s], node_ids[q + 1, s + 1]
                out_w[k, 0] = (1.0 - a) * (1.0 - b)
                out_w[k, 1] = a * (1.0 - b)
                out_w[k, 2] = (1.0 - a) * b
                out_w[k, 3] = a * b
                done = True
                break
            if done:
                break


# --------------------------------------------------------------------------------------
# Maps from a placement
# --------------------------------------------------------------------------------------


def cell_index_map(placement: Placement, size: int) -> np.ndarray:
    """`(N, N) int32`: id of the template cell holding each pixel centre, -1 outside all.

    Masked cells keep their ids; the caller decides what to do with them. A pixel on an
    edge shared by two cells goes to the one with the lower id.
    """
    out = np.full((size, size), -1, dtype=np.int32)
    verts = np.ascontiguousarray(placement.vertices, dtype=np.float64)
    _cell_scan_kernel(verts, int(size), _INSIDE_TOL, out)
    return out


def extended_dual_graph(placement: Placement) -> tuple[np.ndarray, np.ndarray]:
    """Nodes of the extended dual graph: `(rows+2, cols+2, 2)` UV and their cell ids.

    Inner nodes are the cell centres (mean of the four corners). The ghost ring is
    extrapolated linearly, `2 * edge - inner` (corners by the same rule applied twice,
    i.e. bilinear extrapolation), and each ghost takes the id of the nearest real cell.
    """
    t = placement.template
    centres = placement.cell_centres()
    rows_ext = np.concatenate(
        [2 * centres[:1] - centres[1:2], centres, 2 * centres[-1:] - centres[-2:-1]], axis=0
    )
    nodes = np.concatenate(
        [2 * rows_ext[:, :1] - rows_ext[:, 1:2], rows_ext, 2 * rows_ext[:, -1:] - rows_ext[:, -2:-1]],
        axis=1,
    )
    r = np.clip(np.arange(t.rows + 2) - 1, 0, t.rows - 1)
    c = np.clip(np.arange(t.cols + 2) - 1, 0, t.cols - 1)
    ids = (r[:, None] * t.cols + c[None, :]).astype(np.int16)
    return np.ascontiguousarray(nodes), ids


def dual_graph_weights(
    placement: Placement, size: int, return_quad: bool = False
) -> tuple[np.ndarray, ...]:
    """SPEC §3 per-pixel interpolation weights on the extended dual graph.

    Returns `cell_ids (N, N, 4) int16` and `weights (N, N, 4) float32`: the cells at the
    corners (TL, TR, BL, BR) of the dual quad holding each pixel centre and the bilinear
    weights there (≥ 0, summing to 1). Ghost nodes repeat the id of their nearest real cell,
    so one id may appear in several slots. Pixels outside the extended graph get ids -1 and
    weights 0. Masked cells are NOT dropped here: the statistics lookup drops masked or
    empty cells per scale and renormalizes the remaining weights. With `return_quad`, also
    the `(N, N) int32` index `q * (cols+1) + s` of each pixel's dual quad (-1 outside).
    """
    nodes, node_ids = extended_dual_graph(placement)
    ids = np.full((size, size, 4), -1, dtype=np.int16)
    w = np.zeros((size, size, 4), dtype=np.float32)
    quad = np.full((size, size), -1, dtype=np.int32)
    _dual_scan_kernel(nodes, node_ids, int(size), _INSIDE_TOL, ids, w, quad)
    return (ids, w, quad) if return_quad else (ids, w)


def dual_weights_at(placement: Placement, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`dual_graph_weights` at arbitrary UV points `(K, 2)`: ids `(K, 4)`, weights `(K, 4)`."""
    pts = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 2))
    nodes, node_ids = extended_dual_graph(placement)
    ids = np.full((pts.shape[0], 4), -1, dtype=np.int16)
    w = np.zeros((pts.shape[0], 4), dtype=np.float32)
    _dual_points_kernel(nodes, node_ids, pts, _INSIDE_TOL, ids, w)
    return ids, w


def uv_to_cell_coords(
    placement: Placement, uv: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell id and bilinear `(a, b)` of each UV point, `(K,)` each (for re-targeting strokes).

    A point outside every cell gets the cell whose boundary is nearest, with `(a, b)`
    extrapolated outside `[0, 1]` by the continued cell map of `cell_coords_to_uv`, so the
    round trip gives the point back (exactly, unless the point is so far out that the
    continued map folds; then approximately).
    """
    pts = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 2))
    if not np.all(np.isfinite(pts)):
        raise ValueError("uv_to_cell_coords: points must be finite")
    k = pts.shape[0]
    cell = np.zeros(k, dtype=np.int64)
    a = np.zeros(k, dtype=np.float64)
    b = np.zeros(k, dtype=np.float64)
    verts = np.ascontiguousarray(placement.vertices, dtype=np.float64)
    _uv_to_cell_kernel(verts, pts, _INSIDE_TOL, cell, a, b)
    return cell, a, b


def cell_coords_to_uv(
    placement: Placement, cell: np.ndarray, a: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """UV `(K, 2)` of bilinear coordinates `(a, b)` in the given cells of `placement`.

    Inside `[0, 1]²` this is the bilinear cell map. Outside it is continued: with one of
    `a`, `b` outside, the same bilinear formula (the cell's column/row lines extended);
    with both outside, linearly from the nearest corner along the cell's two edge
    directions there (the bilinear formula would fold back beyond the corners).
    """
    t = placement.template
    cell = np.asarray(cell, dtype=np.int64).ravel()
    if cell.size and (cell.min() < 0 or cell.max() >= t.n_cells):
        raise ValueError(f"cell ids must be in [0, {t.n_cells})")
    a = np.asarray(a, dtype=np.float64).ravel()[:, None]
    b = np.asarray(b, dtype=np.float64).ravel()[:, None]
    ca, cb = np.clip(a, 0.0, 1.0), np.clip(b, 0.0, 1.0)
    r, c = np.divmod(cell, t.cols)
    v = placement.vertices
    p00, p01, p10, p11 = v[r, c], v[r, c + 1], v[r + 1, c], v[r + 1, c + 1]
    e, f, g = p01 - p00, p10 - p00, p00 - p01 - p10 + p11
    base = p00 + ca * e + cb * f + ca * cb * g
    return base + (e + cb * g) * (a - ca) + (f + ca * g) * (b - cb)


def region_at(placement: Placement, uv: tuple[float, float] | np.ndarray) -> str | None:
    """Region label of the cell of `placement` holding the UV point (`MASKED_CELL` for a
    masked cell), or None when the point is outside every cell."""
    cell, a, b = uv_to_cell_coords(placement, np.asarray(uv, dtype=np.float64).reshape(1, 2))
    tol = 1e-6
    if not (-tol <= a[0] <= 1.0 + tol and -tol <= b[0] <= 1.0 + tol):
        return None
    return placement.template.cell_regions()[int(cell[0])]
