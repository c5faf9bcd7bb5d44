"""Landmarks: the eight named points of a face (eye corners, nose tip, mouth corners, chin) that
align it with the ellipsoid and place the template on it (paper §4.1), and their JSON file.

Points are [u, v] in the face maps or [x, y, z] on a mesh; L/R are the subject's left and right.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from stats_library.atomic import atomic_write_text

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


class LandmarkError(ValueError):
    """Landmarks are missing, malformed or degenerate."""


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
