"""Face maps: the maps the engine works on (paper §4.1, Fig. 4 c–d) — tangent-space normals,
mask, base frame, texel size, landmarks and the placed template — and their HDF5 file.

`FaceMaps` is made by `faces.load_face` from a mesh, a normal-map image or a photo;
`save_facemaps` / `load_facemaps` write and read it ("wrinkle-facemaps", version 1).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from app.engine import conventions, normalmaps
from app.engine.frames import orthonormal_frame
from app.engine.landmarks import LANDMARK_NAMES, LandmarkError, validate_landmarks
from app.engine.placement import (
    Placement,
    PlacementError,
    identity_placement,
    place_template,
    placement_from_dict,
    placement_to_dict,
)
from app.engine.template import default_template
from stats_library.atomic import atomic_path

FORMAT = "wrinkle-facemaps"
VERSION = 1


class FaceMapsError(ValueError):
    """A face-maps file or face argument that cannot be used; the message names the file."""


@dataclasses.dataclass(eq=False)
class MeshData:
    """The mesh behind face maps: vertices in its own (file) frame, the UVs the maps use."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    uv: np.ndarray  # (V, 2) float64, SPEC UV of the maps (may lie outside [0, 1] on the back)
    vertex_normals: np.ndarray  # (V, 3) float64


@dataclasses.dataclass(eq=False)
class FaceMaps:
    """Everything the engine needs of one face (SPEC §2 output).

    `normals (N, N, 3)` tangent-space unit normals, `mask (N, N)`, `frame (N, N, 3, 3)` rows
    T̂, B̂, N̂b in object space, `texel_size (N, N)` world length per pixel (1 for images:
    pixels), `landmarks_uv` {name: (u, v)} or None, `placement` of the template, optional
    `positions (N, N, 3)`, `mesh`. `kind` is "mesh-own-uv", "mesh-ellipsoid", "normal-map",
    "displacement" or "photo"; `approximate` is True for photos. `source` and `params` are
    JSON-able notes of where the maps came from and how.
    """

    normals: np.ndarray
    mask: np.ndarray
    frame: np.ndarray
    texel_size: np.ndarray
    landmarks_uv: dict[str, np.ndarray] | None
    placement: Placement
    positions: np.ndarray | None = None
    mesh: MeshData | None = None
    kind: str = "normal-map"
    approximate: bool = False
    source: dict = dataclasses.field(default_factory=dict)
    params: dict = dataclasses.field(default_factory=dict)

    @property
    def size(self) -> int:
        return int(self.normals.shape[0])


def flat_facemaps(normals: np.ndarray, mask: np.ndarray, landmarks_uv: Mapping[str, Any] | None = None,
                  **fields: Any) -> FaceMaps:
    """FaceMaps of a bare tangent-space map: identity frame, texel size 1 (pixels), template
    placed from the UV landmarks (else the identity placement of the default template)."""
    size = normals.shape[0]
    frame = np.broadcast_to(np.eye(3, dtype=np.float32), (size, size, 3, 3)).copy()
    marks = None if landmarks_uv is None else validate_landmarks(landmarks_uv, dim=2)
    return FaceMaps(normals, mask, frame, np.ones((size, size), dtype=np.float32), marks,
                    placement_for(marks), **fields)


def placement_for(landmarks_uv: Mapping[str, np.ndarray] | None) -> Placement:
    """The default template placed on UV landmarks, or its identity placement without them."""
    template = default_template()
    if landmarks_uv is None:
        return identity_placement(template)
    return place_template(template, landmarks_uv)


def with_landmarks(maps: FaceMaps, landmarks_uv: Mapping[str, Any]) -> FaceMaps:
    """The same maps with new UV landmarks and the template placed on them afresh (the user
    picked or moved landmarks). Maps over the ellipsoid depend on the landmarks: re-load
    those with `surface_landmarks` instead."""
    if maps.kind == "mesh-ellipsoid":
        raise FaceMapsError("maps over the fitted ellipsoid depend on the landmarks; re-load the mesh "
                            "with 3D landmarks (facemaps.surface_landmarks)")
    marks = validate_landmarks(landmarks_uv, dim=2)
    return dataclasses.replace(maps, landmarks_uv=marks, placement=place_template(default_template(), marks))


def surface_points(maps: FaceMaps, uv: np.ndarray) -> np.ndarray:
    """Surface positions `(K, 3)` (the mesh's own frame) under UV points `(K, 2)`: each the position
    of the nearest covered texel, NaN where none lies within two pixels."""
    if maps.positions is None:
        raise FaceMapsError("these face maps have no surface positions (not made from a mesh)")
    size = maps.size
    out = np.full((len(uv), 3), np.nan)
    for k, (u, v) in enumerate(np.asarray(uv, dtype=np.float64).reshape(-1, 2)):
        r, c = conventions.uv_to_pixel(u, v, size)
        r0, r1 = max(int(np.floor(r)) - 2, 0), min(int(np.ceil(r)) + 3, size)
        c0, c1 = max(int(np.floor(c)) - 2, 0), min(int(np.ceil(c)) + 3, size)
        rows, cols = np.nonzero(maps.mask[r0:r1, c0:c1])  # only texels within two pixels can qualify
        if rows.size == 0:
            continue
        d2 = (rows + r0 - r) ** 2 + (cols + c0 - c) ** 2
        i = int(np.argmin(d2))
        if d2[i] <= 4.0:
            out[k] = maps.positions[rows[i] + r0, cols[i] + c0]
    return out


def surface_landmarks(maps: FaceMaps, landmarks_uv: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The 3D points (the mesh's own frame) under UV landmarks of mesh face maps: each is the
    surface position of the nearest covered texel. Raises `LandmarkError` off the face."""
    marks = validate_landmarks(landmarks_uv, dim=2)
    points = surface_points(maps, np.stack([marks[n] for n in LANDMARK_NAMES]))
    for name, point, (u, v) in zip(LANDMARK_NAMES, points, (marks[n] for n in LANDMARK_NAMES)):
        if np.isnan(point).any():
            raise LandmarkError(f"landmarks: '{name}' at ({u:.3f}, {v:.3f}) is not on the face")
    return dict(zip(LANDMARK_NAMES, points))


_ARRAYS = ("normals", "mask", "frame", "texel_size")
_MESH_ARRAYS = ("vertices", "faces", "uv", "vertex_normals")


def save_facemaps(maps: FaceMaps, path: str | os.PathLike) -> None:
    """Write `maps` to an HDF5 file (format "wrinkle-facemaps", version 1), atomically."""
    import h5py

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["version"] = VERSION
            f.attrs["kind"] = maps.kind
            f.attrs["approximate"] = bool(maps.approximate)
            f.attrs["source"] = json.dumps(maps.source)
            f.attrs["params"] = json.dumps(maps.params)
            f.attrs["placement"] = json.dumps(placement_to_dict(maps.placement))
            if maps.landmarks_uv is not None:
                f.attrs["landmarks_uv"] = json.dumps({k: [float(x) for x in v] for k, v in maps.landmarks_uv.items()})
            for name in _ARRAYS:
                f.create_dataset(name, data=getattr(maps, name), compression="gzip", compression_opts=1, shuffle=True)
            if maps.positions is not None:
                f.create_dataset("positions", data=maps.positions, compression="gzip", compression_opts=1, shuffle=True)
            if maps.mesh is not None:
                group = f.create_group("mesh")
                for name in _MESH_ARRAYS:
                    group.create_dataset(name, data=getattr(maps.mesh, name), compression="gzip", compression_opts=1)


def load_facemaps(path: str | os.PathLike) -> FaceMaps:
    """Read a face-maps HDF5 file; `FaceMapsError` names the file for foreign, truncated,
    newer or inconsistent files."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FaceMapsError(f"{path}: file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise FaceMapsError(f"{path}: not a readable HDF5 file (truncated or corrupt? {exc})") from None
    try:
        with f:
            return _read_facemaps(f, path)
    except (KeyError, OSError, TypeError, json.JSONDecodeError, PlacementError) as exc:
        raise FaceMapsError(f"{path}: damaged face-maps file ({type(exc).__name__}: {exc})") from None


def _read_facemaps(f, path: Path) -> FaceMaps:
    fmt = f.attrs.get("format")
    if fmt != FORMAT:
        raise FaceMapsError(f"{path}: not a face-maps file (format {fmt!r}, expected {FORMAT!r})")
    version = int(f.attrs.get("version", -1))
    if version > VERSION:
        raise FaceMapsError(f"{path}: face-maps version {version} is newer than this program reads ({VERSION})")
    if version < 1:
        raise FaceMapsError(f"{path}: face-maps file has no valid version")
    for name in _ARRAYS:
        if name not in f:
            raise FaceMapsError(f"{path}: face-maps file lacks the '{name}' array")
    arrays = {name: f[name][()] for name in _ARRAYS}
    n = arrays["normals"].shape[0]
    expect = {"normals": (n, n, 3), "mask": (n, n), "frame": (n, n, 3, 3), "texel_size": (n, n)}
    for name, shape in expect.items():
        if arrays[name].shape != shape:
            raise FaceMapsError(f"{path}: '{name}' has shape {arrays[name].shape}, expected {shape}")
    positions = f["positions"][()] if "positions" in f else None
    mesh = MeshData(**{name: f["mesh"][name][()] for name in _MESH_ARRAYS}) if "mesh" in f else None
    marks = f.attrs.get("landmarks_uv")
    landmarks = None if marks is None else {k: np.array(v, dtype=np.float64) for k, v in json.loads(marks).items()}
    placement = placement_from_dict(json.loads(f.attrs["placement"]), source=str(path))
    return FaceMaps(arrays["normals"], arrays["mask"].astype(bool), arrays["frame"], arrays["texel_size"],
                    landmarks, placement, positions, mesh, str(f.attrs.get("kind", "")),
                    bool(f.attrs.get("approximate", False)), json.loads(f.attrs.get("source", "{}")),
                    json.loads(f.attrs.get("params", "{}")))


def resize_facemaps(maps: FaceMaps, size: int) -> FaceMaps:
    """The same face maps at another size N (area-averaged down, linear up; texel size rescaled)."""
    if size == maps.size:
        return maps
    normals, mask = normalmaps.resample_normals(maps.normals, maps.mask, size)
    m = maps.mask.astype(np.float32)[..., None]
    rest = [maps.frame.reshape(maps.size, maps.size, 9), maps.texel_size[..., None]]
    if maps.positions is not None:
        rest.append(maps.positions)
    stack = normalmaps.resample(np.concatenate([np.concatenate(rest, axis=-1) * m, m], axis=-1), size)
    values = stack[..., :-1] / np.maximum(stack[..., -1:], 1e-6)
    frame9 = values[..., :9].reshape(size, size, 3, 3)
    frame = orthonormal_frame(frame9[..., 0, :], frame9[..., 1, :], frame9[..., 2, :])
    frame[~mask] = np.eye(3, dtype=np.float32)
    texel = (values[..., 9] * (maps.size / size)).astype(np.float32)
    texel[~mask] = np.median(texel[mask]) if mask.any() else 1.0
    positions = values[..., 10:13].astype(np.float32) if maps.positions is not None else None
    return dataclasses.replace(maps, normals=normals, mask=mask, frame=frame, texel_size=texel,
                               positions=positions, params={**maps.params, "resized_from": maps.size})
