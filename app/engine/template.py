"""The face grid template (paper §4.1, Fig. 4 d): a grid of UV vertices with one anatomical region
label per cell, a `masked` flag and landmark anchors, and its JSON file.

A template is a `(rows+1) × (cols+1)` grid of UV vertices with one anatomical region label
per cell, a `masked` flag (eyes, nose, mouth opening take no statistics) and landmark
anchors, all in a canonical frontal face frame (u right = the subject's LEFT side, v up).
Vertex `(i, j)` is row `i` from the top, column `j` from the left; cell `(r, c)` has id
`r * cols + c` and corners `(r, c)`, `(r, c+1)`, `(r+1, c)`, `(r+1, c+1)`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from app.engine.landmarks import LANDMARK_NAMES, LandmarkError, validate_landmarks

TEMPLATE_FORMAT = "wrinkle-template"
TEMPLATE_VERSION = 1
DEFAULT_TEMPLATE_ID = "default-v1"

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


class TemplateError(ValueError):
    """A template file is malformed or of an unknown format/version."""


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

    bad = non_convex_cells(vertices)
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


def non_convex_cells(vertices: np.ndarray) -> np.ndarray:
    """Cell ids whose corners do not all turn clockwise (v up) — folded or concave cells."""
    turns = _quad_turns(np.asarray(vertices, dtype=np.float64))
    bad = ~np.all(turns < 0.0, axis=-1)
    return np.flatnonzero(bad.ravel())
