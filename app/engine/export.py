"""Exports (SPEC §7): normal maps, height maps and displaced meshes — the one place that writes them.

- Normal maps: 16-bit PNG (`(n + 1) / 2`) or float32 EXR (the vector components), in the
  OpenGL (+Y) or DirectX (−Y) green convention. Outside the mask, each UV island is padded
  outwards by a margin (the nearest island texel's normal, `pad_islands`; default
  `conventions.margin_px(N)`, 16 texels at N = 1024) and the rest holds the flat normal
  (0, 0, 1), the way bakers write them, so mipmaps and bilinear lookups at seams do not
  bleed and nothing decodes as (−1, −1, −1). The mask itself is stored in the file
  (`normalmaps.mask_to_text`), and `normalmaps.load_normal_map` reads it back exactly (with
  `flip_green` for DirectX).
- Heights: single-channel ("Y") float32 EXR holding the heights themselves, with `units` and
  `scale = 1` in the header; or a 16-bit grey PNG holding `v = (h − midpoint) / scale + 0.5`
  (v = sample / 65535), so `h = (v − 0.5) · scale + midpoint`, with `scale` = the height
  range and `midpoint` its centre: the map uses the full 16 bits and rounds to ≤ scale / 131070.
  Scale, midpoint and units are written both as tEXt chunks and as a `<name>.json` sidecar.
  Islands are padded by the same margin (nearest edge value); beyond it 0 (EXR) or the
  midpoint (PNG).
- Displaced meshes: each vertex moved along its (base) unit normal by the height sampled
  bilinearly at its UV (SPEC §1: `u = (col + 0.5) / N`, `v = 1 − (row + 0.5) / N`), by
  default after subdividing the triangles where the height varies to texel density
  (`subdivide_mesh`); vertices that share a position (UV seams) move together, so the mesh
  does not crack open. OBJ (with a `<name>.mtl` beside it), PLY or GLB via trimesh.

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
from scipy import ndimage

from app.engine import conventions, imagefiles
from app.engine.normalmaps import MASK_EXR_ATTRIBUTE, MASK_TEXT_KEY, encode_normal_map, mask_to_text
from stats_library.atomic import atomic_path

CONVENTIONS = ("opengl", "directx")
MESH_FORMATS = ("obj", "ply", "glb")
SUBDIVIDE_MODES = ("none", "texel")
"""`subdivide` of `displaced_mesh`: none, to texel density, or a whole number of levels."""
HEIGHT_PNG_FORMULA = "h = (png / 65535 - 0.5) * scale + midpoint"
MAX_SUBDIVIDED_TRIANGLES = 1 << 21
"""Subdivision stops before the mesh would have more triangles than this."""
MAX_SUBDIVISION_LEVELS = 16
TEXEL_EDGE = 2.0 ** 0.5
"""Longest UV edge (in texels) of a triangle at texel density: a texel's diagonal, about one
vertex per texel, as a grid mesh of the map would have."""
PHONG_SHAPE = 0.75
"""Shape factor of the Phong-style midpoints (Boubekeur & Alexa 2008): 0 is flat, 1 the full
projection onto the corners' tangent planes."""
VARY_FRACTION = 1e-3
"""A texel's height varies when its 3×3 neighbourhood spans more than this part of the map's range."""
MESH_PAD_TEXELS = 2
"""Texels of padding a displaced mesh samples beyond the mask (what bilinear lookups reach)."""
_FLAT = np.array([0.0, 0.0, 1.0], dtype=np.float32)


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
                     convention: str = "opengl", margin: int | None = None) -> Path:
    """Write unit normals as a 16-bit PNG or float32 EXR (chosen by the extension).

    With a `mask`, islands are padded by `margin` texels (default `conventions.margin_px(N)`),
    the flat normal fills the rest and the mask is stored in the file (see the module notes).
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"normal-map convention must be 'opengl' or 'directx', not {convention!r}")
    ext = _extension(path, ("png", "exr"), "normal map")
    n = np.asarray(normals, dtype=np.float32)
    if n.ndim != 3 or n.shape[2] != 3 or n.shape[0] == 0:
        raise ValueError(f"normals must be (N, N, 3), not {n.shape}")
    meta: dict[str, str] = {}
    if mask is not None:
        m = _check_mask(mask, n.shape[:2])
        n = pad_islands(n, m, margin_texels(margin, max(n.shape[:2])), fill=_FLAT)
        meta[MASK_TEXT_KEY if ext == "png" else MASK_EXR_ATTRIBUTE] = mask_to_text(m)
    flip = convention == "directx"
    label = "DirectX (-Y)" if flip else "OpenGL (+Y)"
    with _writing(path):
        if ext == "png":
            imagefiles.write_png16(path, encode_normal_map(n, flip_green=flip),
                                   text={"normal:convention": label, "normal:space": "tangent", **meta})
        else:
            vectors = conventions.flip_green(n) if flip else n
            imagefiles.write_exr(path, vectors, header_extra={"normalConvention": label, "normalSpace": "tangent",
                                                              **meta})
    return Path(path)


def pad_islands(values: np.ndarray, mask: np.ndarray, margin: float, fill=0.0) -> np.ndarray:
    """`values` (`(N, N)` or `(N, N, C)`) with every texel outside `mask` within `margin` texels
    of it set to the nearest mask texel's value (a baker's dilation: each island grows
    outwards from its own border) and `fill` further out."""
    a = np.asarray(values)
    m = _check_mask(mask, a.shape[:2])
    if m.all():
        return a.copy()
    if not m.any():
        raise ValueError("the mask selects no texel to pad from")
    distance, (rows, cols) = ndimage.distance_transform_edt(~m, return_indices=True)
    out = a[rows, cols]
    out[distance > float(margin)] = fill
    return out


def margin_texels(margin: float | None, size: int) -> int:
    """The island margin in texels of a size-N map: `margin`, or the default for N (16 at 1024)."""
    if margin is None:
        return conventions.margin_px(size)
    if isinstance(margin, bool) or not (np.isfinite(margin) and margin >= 0 and float(margin).is_integer()):
        raise ValueError(f"margin must be a whole number of texels ≥ 0, not {margin}")
    return int(margin)


def _check_mask(mask: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    m = np.asarray(mask, dtype=bool)
    if m.shape != tuple(shape[:2]):
        raise ValueError(f"the mask is {m.shape[-1]}×{m.shape[0]} but the map is {shape[1]}×{shape[0]}")
    return m


# ----------------------------------------------------------------------------- heights


def write_height(path: str | os.PathLike, height: np.ndarray, units: str = "px",
                 mask: np.ndarray | None = None, header: dict | None = None, margin: int | None = None) -> list[Path]:
    """Write a height map as float32 EXR or 16-bit PNG + sidecar (by extension); returns the
    files written. With a `mask`, islands are padded by `margin` texels (default
    `conventions.margin_px(N)`) with their nearest edge value. `header` adds string attributes
    (EXR header / PNG tEXt and sidecar)."""
    ext = _extension(path, ("exr", "png"), "height map")
    h = _check_height(height)
    if ext == "exr":
        if mask is not None:
            inside = _check_mask(mask, h.shape)
            h = pad_islands(np.where(inside, h, 0.0), inside, margin_texels(margin, max(h.shape)), fill=0.0)
        return [write_height_exr(path, h, units, header)]
    return write_height_png(path, h, units, mask, header, margin)


def write_height_exr(path: str | os.PathLike, height: np.ndarray, units: str = "px",
                     header: dict | None = None) -> Path:
    """Single-channel float32 EXR of the heights, `units` and `scale = 1` in the header."""
    h = _check_height(height)
    extra = {"units": units, "scale": "1", "content": "height", **(header or {})}
    with _writing(path):
        imagefiles.write_exr(path, h, channels="Y", header_extra=extra)
    return Path(path)


def write_height_png(path: str | os.PathLike, height: np.ndarray, units: str = "px",
                     mask: np.ndarray | None = None, header: dict | None = None,
                     margin: int | None = None) -> list[Path]:
    """16-bit grey PNG of the heights plus its `<name>.json` sidecar (see the module notes).

    Scale and midpoint come from the heights inside `mask` (all texels without one); texels
    outside it hold their island's nearest edge value up to `margin` texels out, then the
    midpoint.
    """
    h = _check_height(height).astype(np.float64)
    inside = np.ones(h.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if inside.shape != h.shape or not inside.any():
        raise ValueError(f"{path}: the mask must be {h.shape[1]}×{h.shape[0]} and select some texels")
    lo, hi = float(h[inside].min()), float(h[inside].max())
    scale = hi - lo if hi > lo else 1.0
    midpoint = 0.5 * (lo + hi)
    padded = pad_islands(np.where(inside, h, midpoint), inside, margin_texels(margin, max(h.shape)), fill=midpoint)
    grey = (padded - midpoint) / scale + 0.5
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
                   height_map: np.ndarray, subdivide: str | int = "texel", size: int | None = None,
                   mask: np.ndarray | None = None, max_triangles: int = MAX_SUBDIVIDED_TRIANGLES):
    """A `trimesh.Trimesh` with every vertex moved by `h(uv) · n̂` (heights in mesh units).

    `subdivide` (see `subdivide_mesh`): "texel" splits the triangles where the height varies
    until their UV edges are at most a texel's diagonal of a `size` map (default: the height map's
    side), a whole number k splits them k times, "none" keeps the source's triangles; never
    beyond `max_triangles`. With a `mask`, heights are read with the islands padded
    (`MESH_PAD_TEXELS`), so vertices on an island's border are not pulled towards 0. The
    original vertices keep their order (the new ones follow), UVs are in `mesh.visual.uv`, and
    `mesh.metadata["subdivision"]` says what was done.
    """
    import trimesh

    v, f, t, n = _check_mesh(vertices, faces, uv, vertex_normals)
    h = _check_height(height_map)
    if mask is not None:
        h = pad_islands(np.where(_check_mask(mask, h.shape), h, 0.0), mask, MESH_PAD_TEXELS, fill=0.0)
    levels = subdivision_levels(subdivide)
    info = {"mode": str(subdivide), "levels": 0, "capped": False, "source_triangles": int(len(f))}
    if levels != 0:
        v, f, t, n, pid, info["levels"], info["capped"] = subdivide_mesh(
            v, f, t, n, varying_texels(h), int(size or max(h.shape)), levels, max_triangles)
    else:
        pid, _ = _weld(v)
    shared = _per_position_mean(n, pid)[pid]
    length = np.linalg.norm(shared, axis=1, keepdims=True)
    direction = np.where(length > 0.5, shared / np.maximum(length, 1e-12), n)
    lift = _strongest_per_position(sample_height(h, t), pid)[pid]
    moved = v + lift[:, None] * direction
    info["triangles"] = int(len(f))
    material = trimesh.visual.material.SimpleMaterial(name="wrinkles")
    mesh = trimesh.Trimesh(vertices=moved, faces=f, visual=trimesh.visual.TextureVisuals(uv=t, material=material),
                           process=False, metadata={"subdivision": info})
    mesh.vertex_normals = displaced_normals(v, moved, f, n, pid)
    return mesh


def displaced_normals(before: np.ndarray, after: np.ndarray, faces: np.ndarray, normals: np.ndarray,
                      pid: np.ndarray) -> np.ndarray:
    """Shading normals of a displaced mesh: each vertex's own (interpolated) normal turned by
    the rotation that takes the surface's normal there before displacement to the one after.

    Written into the file (OBJ `vn`), they shade the mesh as smoothly as the source with the
    wrinkles added, instead of showing the source's facets that subdivision makes visible.
    Surface normals are area-weighted over the faces around each position (so across seams).
    """
    s0, s1 = _surface_normals(before, faces, pid)[pid], _surface_normals(after, faces, pid)[pid]
    g0, g1 = _unit(s0), _unit(s1)
    axis = np.cross(g0, g1)
    cos = np.einsum("ij,ij->i", g0, g1)
    turned = (normals * cos[:, None] + np.cross(axis, normals)
              + axis * (np.einsum("ij,ij->i", axis, normals) / np.maximum(1.0 + cos, 1e-9))[:, None])
    usable = (cos > -0.5) & (np.linalg.norm(s0, axis=1) > 0) & (np.linalg.norm(s1, axis=1) > 0)
    return _unit(np.where(usable[:, None], turned, normals))


def _surface_normals(vertices: np.ndarray, faces: np.ndarray, pid: np.ndarray) -> np.ndarray:
    """Area-weighted face normals summed per position id → `(positions, 3)`."""
    corners = vertices[faces]
    area = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    count = int(pid.max()) + 1
    ids = pid[faces].ravel()
    weights = np.repeat(area, 3, axis=0)
    return np.column_stack([np.bincount(ids, weights=weights[:, k], minlength=count) for k in range(3)])


def subdivision_levels(subdivide: str | int) -> int | None:
    """`subdivide` → levels to split: None for "texel" (as many as texel density needs), 0 for
    "none", else the whole number given (a string of digits too, as the CLI passes it)."""
    if isinstance(subdivide, str):
        text = subdivide.strip().lower()
        if text in SUBDIVIDE_MODES:
            return None if text == "texel" else 0
        if not text.isdigit():
            raise ValueError(f"subdivide must be none, texel or a number of levels, not {subdivide!r}")
        subdivide = int(text)
    whole = isinstance(subdivide, (int, np.integer)) and not isinstance(subdivide, bool)
    if not whole or not 0 <= subdivide <= MAX_SUBDIVISION_LEVELS:
        raise ValueError(f"subdivide levels must be a whole number 0..{MAX_SUBDIVISION_LEVELS}, not {subdivide!r}")
    return int(subdivide)


def varying_texels(height_map: np.ndarray) -> np.ndarray:
    """Texels whose 3×3 neighbourhood spans more than `VARY_FRACTION` of the map's height range."""
    h = np.asarray(height_map, dtype=np.float64)
    spread = ndimage.maximum_filter(h, 3, mode="nearest") - ndimage.minimum_filter(h, 3, mode="nearest")
    span = float(h.max() - h.min())
    return spread > VARY_FRACTION * span if span > 0 else np.zeros(h.shape, dtype=bool)


def subdivide_mesh(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, normals: np.ndarray,
                   varying: np.ndarray, size: int, levels: int | None = None,
                   max_triangles: int = MAX_SUBDIVIDED_TRIANGLES):
    """Split the triangles whose UV box touches a `varying` texel, level by level.

    Each level marks the edges to split — with `levels` None those longer than `TEXEL_EDGE`
    texels of a size-`size` map, else all of them — on the triangles that touch varying texels; every
    triangle with a marked edge also gets its longest edge marked (longest-edge bisection, so
    triangles stay well shaped), and is split into 2, 3 or 4 so no edge is left with a vertex
    in its middle (no T-junctions, no cracks). Edges are matched by their end positions, so
    both sides of a UV seam split alike. A new vertex takes the mean UV and normal of its edge
    and a Phong-style position (`PHONG_SHAPE`), so curved surfaces stay curved. Stops when
    nothing is marked, after `levels` (at most `MAX_SUBDIVISION_LEVELS`), or before the next
    level would exceed `max_triangles`.

    Returns (vertices, faces, uv, normals, position ids (see `_weld`), levels done, whether
    the cap stopped it).
    """
    v, f, t, n = vertices, faces, uv, normals
    pid, count = _weld(v)
    table = np.pad(np.cumsum(np.cumsum(np.asarray(varying, dtype=np.int64), axis=0), axis=1), ((1, 0), (1, 0)))
    done, capped = 0, False
    while done < (MAX_SUBDIVISION_LEVELS if levels is None else levels):
        starts, ends = f, np.roll(f, -1, axis=1)
        edges, edge_of = np.unique(_pair_keys(pid[starts], pid[ends], count), return_inverse=True)
        edge_of = edge_of.reshape(-1, 3)
        want = np.repeat(_touches(table, t, f, size)[:, None], 3, axis=1)
        if levels is None:
            want &= np.linalg.norm(t[ends] - t[starts], axis=-1) * size > TEXEL_EDGE
        marked = np.zeros(len(edges), dtype=bool)
        marked[edge_of[want]] = True
        if not marked.any():
            break
        longest = np.argmax(np.linalg.norm(v[ends] - v[starts], axis=-1), axis=1)
        _close_on_longest_edges(marked, edge_of, edge_of[np.arange(len(f)), longest])
        split = marked[edge_of]
        if len(f) + int(split.sum()) > max_triangles:
            capped = True
            break
        v, f, t, n, pid, count = _split(v, f, t, n, pid, count, split, longest)
        done += 1
    return v, f, t, n, pid, done, capped


def _close_on_longest_edges(marked: np.ndarray, edge_of: np.ndarray, longest_edge: np.ndarray) -> None:
    """Mark (in place) the longest edge of every face that has a marked edge, until no face is
    left with a marked edge but an unmarked longest one; only faces next to newly marked edges
    are looked at again."""
    flat = edge_of.ravel()
    order = np.argsort(flat, kind="stable")
    bounds = np.searchsorted(flat[order], np.arange(len(marked) + 1))
    fresh = np.flatnonzero(marked)
    while len(fresh):
        counts = bounds[fresh + 1] - bounds[fresh]
        offsets = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        faces = np.unique(order[np.repeat(bounds[fresh], counts) + offsets] // 3)
        grow = longest_edge[faces][~marked[longest_edge[faces]]]
        fresh = np.unique(grow)
        marked[fresh] = True


def _touches(table: np.ndarray, uv: np.ndarray, faces: np.ndarray, size: int) -> np.ndarray:
    """Whether each face's UV bounding box (one texel wider) holds a marked texel of the
    summed-area `table`."""
    rows, cols = conventions.uv_to_pixel(uv[faces, 0], uv[faces, 1], size)
    last = table.shape[0] - 2
    r0 = np.clip(np.floor(rows.min(axis=1)).astype(np.int64) - 1, 0, last)
    r1 = np.clip(np.ceil(rows.max(axis=1)).astype(np.int64) + 1, 0, last)
    c0 = np.clip(np.floor(cols.min(axis=1)).astype(np.int64) - 1, 0, last)
    c1 = np.clip(np.ceil(cols.max(axis=1)).astype(np.int64) + 1, 0, last)
    return table[r1 + 1, c1 + 1] - table[r0, c1 + 1] - table[r1 + 1, c0] + table[r0, c0] > 0


def _split(v, f, t, n, pid, count, split, longest):
    """One level of `subdivide_mesh`: a midpoint on every marked face edge, faces split 1→2/3/4."""
    starts, ends = f, np.roll(f, -1, axis=1)
    pairs, which = np.unique(_pair_keys(starts[split], ends[split], len(v)), return_inverse=True)
    i, j = np.divmod(pairs, len(v))
    mid = np.full(f.shape, -1, dtype=np.int64)
    mid[split] = len(v) + which.ravel()

    position_of = np.zeros((count, 3))
    position_of[pid] = v
    normal_of = _unit(_per_position_mean(n, pid, count))
    a, b = np.minimum(pid[i], pid[j]), np.maximum(pid[i], pid[j])
    pa, pb, na, nb = position_of[a], position_of[b], normal_of[a], normal_of[b]
    q = (pa + pb) * 0.5
    phong = q - 0.5 * (np.einsum("ij,ij->i", q - pa, na)[:, None] * na
                       + np.einsum("ij,ij->i", q - pb, nb)[:, None] * nb)
    new_v = q + PHONG_SHAPE * (phong - q)
    summed = n[i] + n[j]
    length = np.linalg.norm(summed, axis=1, keepdims=True)
    new_n = np.where(length > 1e-12, summed / np.maximum(length, 1e-12), n[i])
    geometric, new_pid = np.unique(a * count + b, return_inverse=True)

    rows = np.arange(len(f))
    order = (longest[:, None] + np.arange(3)[None, :]) % 3
    fa, fb, fc = (f[rows, order[:, k]] for k in range(3))
    m0, m1, m2 = (mid[rows, order[:, k]] for k in range(3))
    marks = split.sum(axis=1)
    keep = f[marks == 0]
    one = marks == 1
    two_b = (marks == 2) & (m1 >= 0)
    two_c = (marks == 2) & (m2 >= 0)
    red = marks == 3
    pieces = [keep,
              np.column_stack([fa, m0, fc])[one], np.column_stack([m0, fb, fc])[one],
              np.column_stack([fa, m0, fc])[two_b], np.column_stack([m0, fb, m1])[two_b],
              np.column_stack([m0, m1, fc])[two_b],
              np.column_stack([fa, m0, m2])[two_c], np.column_stack([m2, m0, fc])[two_c],
              np.column_stack([m0, fb, fc])[two_c],
              np.column_stack([fa, m0, m2])[red], np.column_stack([m0, fb, m1])[red],
              np.column_stack([m2, m1, fc])[red], np.column_stack([m0, m1, m2])[red]]
    return (np.concatenate([v, new_v]), np.concatenate(pieces), np.concatenate([t, 0.5 * (t[i] + t[j])]),
            np.concatenate([n, new_n]), np.concatenate([pid, count + new_pid.ravel()]), count + len(geometric))


def _pair_keys(i: np.ndarray, j: np.ndarray, count: int) -> np.ndarray:
    """One int64 per unordered pair of ids below `count`: `min · count + max`."""
    i, j = np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
    return np.minimum(i, j) * count + np.maximum(i, j)


def _weld(vertices: np.ndarray) -> tuple[np.ndarray, int]:
    """Position id of every vertex (vertices at exactly the same place share one) and their count."""
    _, pid = np.unique(vertices, axis=0, return_inverse=True)
    pid = pid.ravel()
    return pid, int(pid.max()) + 1 if len(pid) else 0


def _strongest_per_position(values: np.ndarray, pid: np.ndarray) -> np.ndarray:
    """Per position id, the value of largest magnitude among its vertices: on a UV seam the side
    whose map holds the detail (the other island's texels may not know of a stroke)."""
    order = np.lexsort((-np.abs(values), pid))
    first = np.ones(len(order), dtype=bool)
    first[1:] = pid[order[1:]] != pid[order[:-1]]
    out = np.zeros(int(pid.max()) + 1)
    out[pid[order[first]]] = values[order[first]]
    return out


def _per_position_mean(values: np.ndarray, pid: np.ndarray, count: int | None = None) -> np.ndarray:
    """Mean of `values (V, C)` over the vertices of each position id → `(count, C)`."""
    count = int(pid.max()) + 1 if count is None else count
    sums = np.column_stack([np.bincount(pid, weights=values[:, k], minlength=count) for k in range(values.shape[1])])
    return sums / np.maximum(np.bincount(pid, minlength=count), 1)[:, None]


def _unit(n: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero)."""
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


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

