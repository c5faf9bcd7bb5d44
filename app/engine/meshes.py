"""Meshes: reading a mesh file, refusing unusable ones, and the per-vertex geometry the face maps
need (paper §4.1 parametrizes a face mesh).

- `load_mesh`: OBJ, PLY, STL, OFF, GLB/GLTF through trimesh (scenes flattened, UVs kept),
  refusing empty meshes, meshes without faces, with NaN/inf vertices or only degenerate
  triangles (`MeshError`). Holes and several pieces are fine: real scans have them.
- Mesh UVs are taken as trimesh reports them: v up, image row 0 at v = 1 (trimesh flips glTF's
  t so that glTF textures line up). Textures authored the other way round (e.g. the three.js
  LeePerrySmith textures, used with flipY) need `flip_v=True` (`mesh_uv`).
- Triangle and vertex areas, vertex normals and UV tangents; points looked up between a UV
  layout and the surface (`uv_to_surface`, `surface_to_uv`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")


class MeshError(ValueError):
    """A mesh file that cannot be used; the message names the file and the problem."""


def load_mesh(path: str | os.PathLike):
    """Read a mesh file into one `trimesh.Trimesh` (scenes flattened with their transforms).

    UVs are kept when every piece has them (`mesh.visual.uv`, trimesh's v-up convention);
    vertex normals are the file's where given. Raises `MeshError` for unknown or unreadable
    files, empty meshes, no faces, NaN/inf vertices and meshes of degenerate triangles only.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: file not found")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path}: unknown mesh format '{path.suffix}' (expected OBJ, PLY, STL, OFF, GLB or GLTF)")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:  # trimesh raises anything from its many parsers
        raise MeshError(f"{path}: cannot be read as a mesh ({type(exc).__name__}: {exc})") from None
    pieces = _mesh_pieces(loaded)
    if not pieces:
        if isinstance(loaded, trimesh.PointCloud) or getattr(loaded, "vertices", np.empty(0)).size:
            raise MeshError(f"{path}: mesh has no faces (a point cloud?)")
        raise MeshError(f"{path}: mesh is empty (no vertices)")
    mesh = _concatenate(pieces)
    _check_mesh(mesh, path)
    return mesh


def _mesh_pieces(loaded) -> list:
    """(transformed) Trimesh pieces of whatever `trimesh.load` returned."""
    import trimesh

    if isinstance(loaded, trimesh.Trimesh):
        return [loaded] if loaded.faces.size and loaded.vertices.size else []
    if not isinstance(loaded, trimesh.Scene):
        return []
    pieces = []
    for node in loaded.graph.nodes_geometry:
        transform, name = loaded.graph[node]
        geom = loaded.geometry.get(name)
        if isinstance(geom, trimesh.Trimesh) and geom.faces.size and geom.vertices.size:
            piece = geom.copy()
            piece.apply_transform(transform)
            pieces.append(piece)
    return pieces


def _concatenate(pieces: list):
    """One Trimesh of all pieces, keeping UVs when every piece has them."""
    import trimesh

    uvs = [getattr(p.visual, "uv", None) for p in pieces]
    have_uv = all(uv is not None and len(uv) == len(p.vertices) for uv, p in zip(uvs, pieces))
    offsets = np.cumsum([0] + [len(p.vertices) for p in pieces])
    vertices = np.concatenate([np.asarray(p.vertices, dtype=np.float64) for p in pieces])
    faces = np.concatenate([np.asarray(p.faces, dtype=np.int64) + o for p, o in zip(pieces, offsets)])
    with np.errstate(all="ignore"):
        normals = np.concatenate([np.asarray(p.vertex_normals, dtype=np.float64) for p in pieces])
    visual = trimesh.visual.TextureVisuals(uv=np.concatenate(uvs).astype(np.float64)) if have_uv else None
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_normals=normals, visual=visual, process=False)
    return mesh


def _check_mesh(mesh, path: Path) -> None:
    v = np.asarray(mesh.vertices)
    f = np.asarray(mesh.faces)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MeshError(f"{path}: mesh has {int(bad.sum())} vertices with NaN or infinite coordinates "
                        f"(first: vertex {int(np.flatnonzero(bad)[0])})")
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(f"{path}: mesh has faces that refer to missing vertices")
    if not np.any(triangle_areas(v, f) > 1e-12 * max(float(np.ptp(v, axis=0).max()), 1e-300) ** 2):
        raise MeshError(f"{path}: all {len(f)} triangles are degenerate (zero area)")


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each triangle, `(F,)`."""
    p = np.asarray(vertices, dtype=np.float64)[faces]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """A third of the area of the triangles around each vertex, `(V,)`."""
    out = np.zeros(len(vertices))
    third = triangle_areas(vertices, faces) / 3.0
    for corner in range(3):
        np.add.at(out, faces[:, corner], third)
    return out


def mesh_uv(mesh, flip_v: bool = False) -> np.ndarray | None:
    """The mesh's own UVs `(V, 2)` in SPEC UV (v up), or None; `flip_v` turns v into 1 − v."""
    uv = getattr(mesh.visual, "uv", None)
    if uv is None or len(uv) != len(mesh.vertices):
        return None
    uv = np.array(uv, dtype=np.float64)
    if flip_v:
        uv[:, 1] = 1.0 - uv[:, 1]
    return uv


def vertex_normals(mesh) -> np.ndarray:
    """Unit vertex normals `(V, 3)` (the file's, else area-weighted face normals)."""
    n = np.asarray(mesh.vertex_normals, dtype=np.float64)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0)


def vertex_tangents(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex ∂P/∂u and ∂P/∂v of a UV layout (area-weighted over incident triangles)."""
    p = vertices[faces]
    t = uv[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    area = np.abs(det)[:, None]
    with np.errstate(all="ignore"):
        inv = np.where(np.abs(det) > 1e-20, 1.0 / det, 0.0)[:, None]
    dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv * area
    dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv * area
    tu = np.zeros_like(vertices)
    tv = np.zeros_like(vertices)
    for corner in range(3):
        np.add.at(tu, faces[:, corner], dpdu)
        np.add.at(tv, faces[:, corner], dpdv)
    return tu, tv


def uv_to_surface(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, points_uv: np.ndarray) -> np.ndarray:
    """3D surface points `(K, 3)` at UV points `(K, 2)` by barycentric lookup; NaN where no
    triangle covers the point (the first covering triangle wins)."""
    tri_uv = uv[faces]
    a, b, c = tri_uv[:, 0], tri_uv[:, 1], tri_uv[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-20
    out = np.full((len(points_uv), 3), np.nan)
    for k, p in enumerate(np.asarray(points_uv, dtype=np.float64)):
        with np.errstate(all="ignore"):
            w1 = ((p[0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[1] - a[:, 1])) / det
            w2 = ((b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (p[0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
            inside = ok & (w1 >= -1e-9) & (w2 >= -1e-9) & (w1 + w2 <= 1 + 1e-9)
        hits = np.flatnonzero(inside)
        if hits.size:
            t = hits[0]
            w = np.array([1.0 - w1[t] - w2[t], w1[t], w2[t]])
            out[k] = w @ vertices[faces[t]]
    return out


def surface_to_uv(mesh, uv: np.ndarray, points: np.ndarray, candidates: int = 48) -> np.ndarray:
    """UV `(K, 2)` of the closest surface point to each 3D point (triangles around the nearest
    vertices are searched; exact for points on or near the surface)."""
    import trimesh
    from scipy.spatial import cKDTree

    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    _, near = cKDTree(vertices).query(points, k=min(candidates, len(vertices)))
    near = np.atleast_2d(near)
    out = np.empty((len(points), 2))
    for k, p in enumerate(np.asarray(points, dtype=np.float64)):
        tris = np.flatnonzero(np.isin(faces, near[k]).any(axis=1))
        corners = vertices[faces[tris]]
        closest = trimesh.triangles.closest_point(corners, np.repeat(p[None], len(tris), axis=0))
        best = int(np.argmin(((closest - p) ** 2).sum(axis=1)))
        bary = trimesh.triangles.points_to_barycentric(corners[best:best + 1], closest[best:best + 1])[0]
        out[k] = bary @ uv[faces[tris[best]]]
    return out
