"""Exports (SPEC §7): normal maps, height maps and displaced meshes — the one place that writes them.

- Normal maps: 16-bit PNG (`(n + 1) / 2`, black outside the mask) or float32 EXR (the vector
  components, the zero vector outside the mask), in the OpenGL (+Y) or DirectX (−Y) green
  convention; `normalmaps.load_normal_map` reads both back (with `flip_green` for DirectX).
- Heights: single-channel ("Y") float32 EXR holding the heights themselves, with `units` and
  `scale = 1` in the header; or a 16-bit grey PNG holding `v = (h − midpoint) / scale + 0.5`
  (v = sample / 65535), so `h = (v − 0.5) · scale + midpoint`, with `scale` = the height
  range and `midpoint` its centre: the map uses the full 16 bits and rounds to ≤ scale / 131070.
  Scale, midpoint and units are written both as tEXt chunks and as a `<name>.json` sidecar.
- Displaced meshes: each vertex moved along its (base) unit normal by the height sampled
  bilinearly at its UV (SPEC §1: `u = (col + 0.5) / N`, `v = 1 − (row + 0.5) / N`), optionally
  after midpoint subdivision to texel density; OBJ (with a `<name>.mtl` beside it), PLY or
  GLB via trimesh.

Every write is atomic (write beside, then rename; files written together appear together or
not at all). A failure raises `ExportError` (an OSError) naming the file and the problem.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Iterator

import numpy as np

from app.engine import conventions, imagefiles
from app.engine.normalmaps import encode_normal_map
from stats_library.atomic import atomic_path

CONVENTIONS = ("opengl", "directx")
MESH_FORMATS = ("obj", "ply", "glb")
HEIGHT_PNG_FORMULA = "h = (png / 65535 - 0.5) * scale + midpoint"
MAX_SUBDIVIDED_VERTICES = 1 << 21
"""Subdivision stops before the mesh would have more vertices than this."""


class ExportError(OSError):
    """An output that cannot be written; the message names the file."""


@contextlib.contextmanager
def _writing(path: str | os.PathLike) -> Iterator[None]:
    """Turn any failure while writing `path` into one `ExportError` naming it."""
    try:
        yield
    except ExportError:
        raise
    except FileNotFoundError as exc:
        if exc.strerror is None:
            raise ExportError(str(exc)) from exc
        raise ExportError(f"{path}: cannot write ({exc.strerror})") from exc
    except (OSError, RuntimeError) as exc:
        reason = getattr(exc, "strerror", None) or (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ExportError(f"{path}: cannot write ({reason})") from exc


def _extension(path: str | os.PathLike, allowed: tuple[str, ...], what: str) -> str:
    ext = Path(path).suffix.lower().lstrip(".")
    if ext not in allowed:
        raise ValueError(f"{path}: cannot write a {what} as '.{ext}'; use {', '.join('.' + a for a in allowed)}")
    return ext


# ----------------------------------------------------------------------------- normal maps


def write_normal_map(path: str | os.PathLike, normals: np.ndarray, mask: np.ndarray | None = None,
                     convention: str = "opengl") -> Path:
    """Write unit normals as a 16-bit PNG or float32 EXR (chosen by the extension)."""
    if convention not in CONVENTIONS:
        raise ValueError(f"normal-map convention must be 'opengl' or 'directx', not {convention!r}")
    ext = _extension(path, ("png", "exr"), "normal map")
    flip = convention == "directx"
    label = "DirectX (-Y)" if flip else "OpenGL (+Y)"
    with _writing(path):
        if ext == "png":
            imagefiles.write_png16(path, encode_normal_map(normals, mask, flip_green=flip),
                                   text={"normal:convention": label, "normal:space": "tangent"})
        else:
            vectors = conventions.flip_green(normals) if flip else np.array(normals, dtype=np.float32)
            if mask is not None:
                vectors[~np.asarray(mask, dtype=bool)] = 0.0
            imagefiles.write_exr(path, vectors, header_extra={"normalConvention": label, "normalSpace": "tangent"})
    return Path(path)


# ----------------------------------------------------------------------------- heights


def write_height(path: str | os.PathLike, height: np.ndarray, units: str = "px",
                 mask: np.ndarray | None = None, header: dict | None = None) -> list[Path]:
    """Write a height map as float32 EXR or 16-bit PNG + sidecar (by extension); returns the
    files written. `header` adds string attributes (EXR header / PNG tEXt and sidecar)."""
    ext = _extension(path, ("exr", "png"), "height map")
    h = _check_height(height)
    if ext == "exr":
        return [write_height_exr(path, h, units, header)]
    return write_height_png(path, h, units, mask, header)


def write_height_exr(path: str | os.PathLike, height: np.ndarray, units: str = "px",
                     header: dict | None = None) -> Path:
    """Single-channel float32 EXR of the heights, `units` and `scale = 1` in the header."""
    h = _check_height(height)
    extra = {"units": units, "scale": "1", "content": "height", **(header or {})}
    with _writing(path):
        imagefiles.write_exr(path, h, channels="Y", header_extra=extra)
    return Path(path)


def write_height_png(path: str | os.PathLike, height: np.ndarray, units: str = "px",
                     mask: np.ndarray | None = None, header: dict | None = None) -> list[Path]:
    """16-bit grey PNG of the heights plus its `<name>.json` sidecar (see the module notes).

    Scale and midpoint come from the heights inside `mask` (all texels without one); texels
    outside it are written as the midpoint.
    """
    h = _check_height(height).astype(np.float64)
    inside = np.ones(h.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if inside.shape != h.shape or not inside.any():
        raise ValueError(f"{path}: the mask must be {h.shape[1]}×{h.shape[0]} and select some texels")
    lo, hi = float(h[inside].min()), float(h[inside].max())
    scale = hi - lo if hi > lo else 1.0
    midpoint = 0.5 * (lo + hi)
    grey = np.where(inside, (h - midpoint) / scale + 0.5, 0.5)
    info = {"scale": scale, "midpoint": midpoint, "units": units, "formula": HEIGHT_PNG_FORMULA,
            **(header or {})}
    text = {f"height:{key}": repr(value) if isinstance(value, float) else str(value) for key, value in info.items()}
    sidecar = sidecar_path(path)
    png = imagefiles.encode_png(grey, 16, text=text, name=str(path))
    with _writing(path), atomic_path(path) as tmp_png, atomic_path(sidecar) as tmp_json:
        tmp_png.write_bytes(png)
        tmp_json.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    return [Path(path), sidecar]


def sidecar_path(path: str | os.PathLike) -> Path:
    """The JSON sidecar of a height PNG: `height.png` → `height.json`."""
    return Path(path).with_suffix(".json")


def read_height(path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """Read a height map written by `write_height` → (heights float32/float64, info with units)."""
    path = Path(path)
    fmt = imagefiles.image_format(path)
    if fmt == "exr":
        header = imagefiles.read_exr_header(path)
        values = imagefiles.read_image(path)
        info = {"units": str(header.get("units", "")), "scale": float(header.get("scale", 1.0))}
        return values * np.float32(info["scale"]), info
    if fmt != "png":
        raise imagefiles.ImageFileError(path, "not a height map written by Wrinkle Studio (expected EXR or PNG)")
    info = _height_png_info(path)
    grey = imagefiles.read_image(path).astype(np.float64)
    if grey.ndim != 2:
        raise imagefiles.ImageFileError(path, "height PNG must have a single grey channel")
    return (grey - 0.5) * info["scale"] + info["midpoint"], info


def _height_png_info(path: Path) -> dict:
    """Scale, midpoint and units of a height PNG: the sidecar if present, else its tEXt chunks."""
    sidecar = sidecar_path(path)
    if sidecar.is_file():
        try:
            info = json.loads(sidecar.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise imagefiles.ImageFileError(sidecar, f"unreadable height sidecar ({exc})") from exc
    else:
        info = {key.split(":", 1)[1]: value for key, value in imagefiles.read_png_text(path).items()
                if key.startswith("height:")}
    try:
        return {**info, "scale": float(info["scale"]), "midpoint": float(info["midpoint"]),
                "units": str(info.get("units", ""))}
    except (KeyError, TypeError, ValueError) as exc:
        raise imagefiles.ImageFileError(path, "height PNG has no scale and midpoint (no sidecar or tEXt)") from exc


def _check_height(height: np.ndarray) -> np.ndarray:
    h = np.asarray(height, dtype=np.float32)
    if h.ndim != 2 or h.size == 0:
        raise ValueError(f"a height map must be (N, N), not {h.shape}")
    if not np.isfinite(h).all():
        raise ValueError("height map has NaN or infinite values")
    return h


# ----------------------------------------------------------------------------- meshes


def sample_height(height_map: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear height at UVs `(V, 2)` (SPEC §1 texel centres, clamped at the borders)."""
    h = np.asarray(height_map, dtype=np.float64)
    rows, cols = h.shape
    r, c = conventions.uv_to_pixel(uv[:, 0], uv[:, 1], rows)
    r = np.clip(r, 0.0, rows - 1.0)
    c = np.clip(c, 0.0, cols - 1.0)
    r0 = np.minimum(np.floor(r).astype(np.int64), rows - 2) if rows > 1 else np.zeros(len(r), np.int64)
    c0 = np.minimum(np.floor(c).astype(np.int64), cols - 2) if cols > 1 else np.zeros(len(c), np.int64)
    fr = r - r0
    fc = c - c0
    r1 = np.minimum(r0 + 1, rows - 1)
    c1 = np.minimum(c0 + 1, cols - 1)
    top = h[r0, c0] * (1 - fc) + h[r0, c1] * fc
    bottom = h[r1, c0] * (1 - fc) + h[r1, c1] * fc
    return top * (1 - fr) + bottom * fr


def displaced_mesh(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, vertex_normals: np.ndarray,
                   height_map: np.ndarray, subdivide_to_texels: bool = False, size: int | None = None,
                   max_vertices: int = MAX_SUBDIVIDED_VERTICES):
    """A `trimesh.Trimesh` with every vertex moved by `h(uv) · n̂` (heights in mesh units).

    With `subdivide_to_texels`, all faces are split at their edge midpoints (positions, UVs
    and normals interpolated; no T-junctions) until the longest UV edge is at most one texel
    of a `size` map (default: the height map's side) or the next split would exceed
    `max_vertices`. The result keeps the UVs (`mesh.visual.uv`) and the vertex order.
    """
    import trimesh
    from trimesh.remesh import subdivide

    v, f, t, n = _check_mesh(vertices, faces, uv, vertex_normals)
    h = _check_height(height_map)
    if subdivide_to_texels:
        texel = 1.0 / float(size or max(h.shape))
        while _longest_uv_edge(t, f) > texel and 4 * len(v) <= max_vertices:
            v, f, attrs = subdivide(v, f, vertex_attributes={"uv": t, "normal": n})
            t, n = attrs["uv"], _unit(attrs["normal"])
    moved = v + sample_height(h, t)[:, None] * n
    material = trimesh.visual.material.SimpleMaterial(name="wrinkles")
    return trimesh.Trimesh(vertices=moved, faces=f, visual=trimesh.visual.TextureVisuals(uv=t, material=material),
                           process=False)


def _longest_uv_edge(uv: np.ndarray, faces: np.ndarray) -> float:
    corners = uv[faces]
    return float(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1).max())


def _unit(n: np.ndarray) -> np.ndarray:
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _check_mesh(vertices, faces, uv, normals):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    t = np.asarray(uv, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"mesh vertices must be (V, 3), not {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"mesh faces must be (F, 3) integers, not {f.shape} {f.dtype}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"mesh faces index vertices outside 0..{len(v) - 1}")
    if t.shape != (len(v), 2) or n.shape != (len(v), 3):
        raise ValueError(f"need one UV (V, 2) and one normal (V, 3) per vertex; got {t.shape} and {n.shape}")
    if not (np.isfinite(v).all() and np.isfinite(t).all() and np.isfinite(n).all()):
        raise ValueError("mesh has NaN or infinite vertices, UVs or normals")
    length = np.linalg.norm(n, axis=1)
    if (length < 1e-12).any():
        raise ValueError(f"mesh has {int((length < 1e-12).sum())} zero-length vertex normals")
    return v, f.astype(np.int64), t, n / length[:, None]


def write_mesh(path: str | os.PathLike, mesh, format: str | None = None) -> list[Path]:
    """Write `mesh` as OBJ (+ `<name>.mtl`), PLY or GLB (by `format` or the extension), atomically.

    Returns the files written.
    """
    fmt = (format or "").lower() or _extension(path, MESH_FORMATS, "mesh")
    if fmt not in MESH_FORMATS:
        raise ValueError(f"{path}: mesh format must be one of {', '.join(MESH_FORMATS)}, not {format!r}")
    path = Path(path)
    with _writing(path):
        if fmt != "obj":
            with atomic_path(path) as tmp:
                tmp.write_bytes(mesh.export(file_type=fmt))
            return [path]
        from trimesh.exchange.obj import export_obj

        mtl = path.with_suffix(".mtl")
        text, extras = export_obj(mesh, return_texture=True, mtl_name=mtl.name)
        with atomic_path(path) as tmp_obj, atomic_path(mtl) as tmp_mtl:
            tmp_obj.write_text(text, encoding="utf-8")
            tmp_mtl.write_bytes(extras.get(mtl.name, b""))
    return [path, mtl]

