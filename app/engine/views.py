"""Looking at face maps on their mesh: where a camera should look (`face_view`,
`surface_view`), the per-vertex frames that render the tangent-space maps on the mesh, and
which vertices the maps hold. Display helpers for the viewport; no Qt.
"""

from __future__ import annotations

import numpy as np

from app.engine import conventions
from app.engine.facemaps import FaceMaps, FaceMapsError, MeshData, surface_points
from app.engine.frames import unit_vectors
from app.engine.landmarks import LANDMARK_NAMES
from app.engine.meshes import vertex_areas, vertex_normals, vertex_tangents

COVERAGE_TEXELS = 4.0
"""How far (in texels) a vertex may lie from its texel's surface position and still be covered."""


def vertex_coverage(maps: FaceMaps) -> np.ndarray:
    """Per vertex, 1 where the face maps hold the surface at that vertex, else 0 `(V,)` float32.

    A vertex is covered when its UV falls on a masked texel whose position lies within a few
    texels of the vertex. Where the parametrization folds (over the ellipsoid the shoulders and
    the neck share UVs) the maps hold only one layer; the others must not be shaded, drawn on or
    picked through maps that describe another part of the surface."""
    mesh = maps.mesh
    size = maps.size
    row, col = conventions.uv_to_pixel(mesh.uv[:, 0], mesh.uv[:, 1], size)
    covered = np.zeros(len(mesh.vertices), dtype=bool)
    for r, c in ((np.floor(row), np.floor(col)), (np.floor(row), np.ceil(col)),
                 (np.ceil(row), np.floor(col)), (np.ceil(row), np.ceil(col))):  # the 2 × 2 texels around
        r, c = r.astype(np.int64), c.astype(np.int64)
        on_map = (r >= 0) & (r < size) & (c >= 0) & (c < size)
        rc, cc = np.clip(r, 0, size - 1), np.clip(c, 0, size - 1)
        near = on_map & maps.mask[rc, cc]
        if maps.positions is not None:
            gap = np.linalg.norm(maps.positions[rc, cc].astype(np.float64) - mesh.vertices, axis=1)
            near &= gap <= COVERAGE_TEXELS * np.maximum(maps.texel_size[rc, cc].astype(np.float64), 1e-12)
        covered |= near
    return covered.astype(np.float32)


def vertex_frames(maps: FaceMaps, coverage: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-vertex (N̂b, T̂, B̂) of the smooth base frame, for rendering the tangent-space maps
    (vertices the maps do not cover, `vertex_coverage` — pass it if already computed — keep the
    mesh's own frame).

    The maps' normals are relative to the smooth base frame (SPEC §2.6), not to the mesh's own
    shading frame: rendering them on the mesh's vertex normals would apply the nose, eyes and
    mouth twice. The frame map is sampled (bilinear) at each vertex UV; vertices off the mask
    keep the mesh's normal and UV tangents.
    """
    mesh = maps.mesh
    tu, tv = vertex_tangents(mesh.vertices, mesh.faces, mesh.uv)
    normal = unit_vectors(np.asarray(mesh.vertex_normals, dtype=np.float64))
    size = maps.size
    row, col = conventions.uv_to_pixel(mesh.uv[:, 0], mesh.uv[:, 1], size)
    r0 = np.clip(np.floor(row).astype(int), 0, size - 2)
    c0 = np.clip(np.floor(col).astype(int), 0, size - 2)
    fr = np.clip(row - r0, 0.0, 1.0)[:, None, None]
    fc = np.clip(col - c0, 0.0, 1.0)[:, None, None]
    f = maps.frame.astype(np.float64)
    frame = ((f[r0, c0] * (1 - fc) + f[r0, c0 + 1] * fc) * (1 - fr)
             + (f[r0 + 1, c0] * (1 - fc) + f[r0 + 1, c0 + 1] * fc) * fr)
    inside = maps.mask[r0, c0] & maps.mask[r0, c0 + 1] & maps.mask[r0 + 1, c0] & maps.mask[r0 + 1, c0 + 1]
    inside &= (vertex_coverage(maps) if coverage is None else coverage) > 0.5
    tu = np.where(inside[:, None], frame[:, 0], tu)
    tv = np.where(inside[:, None], frame[:, 1], tv)
    normal = np.where(inside[:, None], unit_vectors(frame[:, 2]), normal)
    return normal, tu, tv


def surface_mesh(mesh) -> MeshData:
    """A mesh as it is, before any face maps: to look at and pick landmarks on in 3D (a scan
    without UVs needs its landmarks before it can be parametrized). `uv` is zero."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    return MeshData(vertices, np.asarray(mesh.faces, dtype=np.int64), np.zeros((len(vertices), 2)),
                    vertex_normals(mesh))


def surface_frames(mesh: MeshData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-vertex (N̂, T̂, B̂) for shading a mesh without UVs: its normals and any tangents
    perpendicular to them (with a flat detail map, shading follows the normals alone)."""
    normal = unit_vectors(np.asarray(mesh.vertex_normals, dtype=np.float64))
    helper = np.where(np.abs(normal[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    tangent = unit_vectors(np.cross(helper, normal))
    return normal, tangent, np.cross(normal, tangent)


def surface_view(mesh: MeshData) -> tuple[np.ndarray, np.ndarray, float, float]:
    """`face_view` of a bare mesh, which faces +z (glTF's front) by assumption: centred on its
    most forward point (a nose, on a frontal scan), as tall as 1.6 × the mesh's width at that
    height (a head's width; a bust's shoulders lie lower), the centre half a face behind."""
    vertices = mesh.vertices
    lo, hi = vertices.min(0), vertices.max(0)
    tip = vertices[int(np.argmax(vertices[:, 2]))]
    band = np.abs(vertices[:, 1] - tip[1]) <= 0.05 * (hi[1] - lo[1])
    width = float(np.ptp(vertices[band, 0])) if band.sum() >= 2 else float(hi[0] - lo[0])
    size = max(1.6 * width, 1e-6)
    centre = np.array([0.5 * (vertices[band, 0].min() + vertices[band, 0].max()) if band.sum() >= 2 else tip[0],
                       tip[1], tip[2] - 0.5 * size])
    return centre, np.array([0.0, 0.0, 1.0]), size, 0.5 * size


def face_view(maps: FaceMaps) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Where a camera should look at the face of mesh face maps: a centre, the face's outward
    normal, its size (largest extent) and how far its front lies before the centre.

    With landmarks the face is measured on them: centred between the eyes, as tall as twice the
    eyes-to-chin distance, facing along (chin − eyes) × (left − right eye corner), the centre half
    a face behind the nose tip. Otherwise: the mesh vertices whose UV lies in the template's
    bounding box, with their mean normal."""
    if maps.mesh is None:
        raise FaceMapsError("these face maps have no mesh to look at")
    if maps.landmarks_uv is not None and maps.positions is not None:
        points = surface_points(maps, np.stack([maps.landmarks_uv[n] for n in LANDMARK_NAMES]))
        if not np.isnan(points).any():
            p = dict(zip(LANDMARK_NAMES, points))
            eyes = 0.25 * (p["eye_outer_L"] + p["eye_inner_L"] + p["eye_inner_R"] + p["eye_outer_R"])
            down, right = p["chin"] - eyes, p["eye_outer_L"] - p["eye_outer_R"]
            normal = np.cross(down, right)
            length = float(np.linalg.norm(normal))
            height = 2.0 * float(np.linalg.norm(down))
            if length > 1e-12 and height > 1e-12:
                normal /= length
                centre = eyes - 0.5 * height * normal
                depth = float(np.dot(p["nose_tip"] - centre, normal))
                return centre, normal, height, max(depth, 0.0)
    vertices, uv = maps.mesh.vertices, maps.mesh.uv
    corners = maps.placement.vertices.reshape(-1, 2)
    inside = np.all((uv >= corners.min(0)) & (uv <= corners.max(0)), axis=1)
    if inside.sum() < 3:
        inside = np.ones(len(vertices), dtype=bool)
    face = vertices[inside]
    lo, hi = face.min(0), face.max(0)
    centre = 0.5 * (lo + hi)
    centre[2] = 0.5 * (vertices[:, 2].min() + vertices[:, 2].max())
    normal = np.average(maps.mesh.vertex_normals[inside], axis=0, weights=vertex_areas(vertices, maps.mesh.faces)[inside])
    length = float(np.linalg.norm(normal))
    normal = normal / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    return centre, normal, float(max(hi[0] - lo[0], hi[1] - lo[1], 1e-6)), float(hi[2] - centre[2])
