"""Pictures of intermediate maps as RGB arrays (paper Fig. 5/7 views), for the CLI, docs and UI."""

from __future__ import annotations

import numpy as np


def contrast_enhanced(values: np.ndarray, mask: np.ndarray | None = None, percentile: float = 99.0) -> np.ndarray:
    """Values mapped to [0, 1] by a square-root stretch up to a high percentile."""
    values = np.asarray(values, dtype=np.float64)
    sel = values[mask] if mask is not None else values.ravel()
    top = float(np.percentile(sel, percentile)) if sel.size else 0.0
    if top <= 0.0:
        return np.zeros(values.shape, dtype=np.float32)
    return np.sqrt(np.clip(values / top, 0.0, 1.0)).astype(np.float32)


def centerline_view(theta: np.ndarray, centre: np.ndarray, boundary: np.ndarray,
                    mask: np.ndarray | None = None) -> np.ndarray:
    """Fig. 7 right: contrast-enhanced Θ_s in grey, center-lines red, boundaries blue (uint8 RGB)."""
    grey = contrast_enhanced(theta, mask)
    rgb = np.repeat((grey * 200.0)[..., None], 3, axis=2)
    rgb[boundary] = (40, 90, 255)
    rgb[centre] = (255, 40, 40)
    return rgb.astype(np.uint8)


def normal_map_view(normals: np.ndarray) -> np.ndarray:
    """Tangent-space normals as the usual purple-blue picture (uint8 RGB)."""
    return np.clip((np.asarray(normals) * 0.5 + 0.5) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def shaded_view(normals: np.ndarray, light: tuple[float, float, float] = (-0.55, 0.55, 0.63)) -> np.ndarray:
    """Normals lit by a grazing directional light (Lambert), where wrinkles read best (uint8 grey RGB)."""
    direction = np.asarray(light, dtype=np.float64)
    direction /= np.linalg.norm(direction)
    shade = np.clip(np.asarray(normals, dtype=np.float64) @ direction, 0.0, 1.0)
    return np.repeat((shade * 255.0 + 0.5).astype(np.uint8)[..., None], 3, axis=2)


def tile(images: list[np.ndarray], columns: int, gap: int = 4) -> np.ndarray:
    """Equal-sized RGB images laid out in a grid on white."""
    h, w = images[0].shape[:2]
    rows = (len(images) + columns - 1) // columns
    out = np.full((rows * h + (rows - 1) * gap, columns * w + (columns - 1) * gap, 3), 255, dtype=np.uint8)
    for i, img in enumerate(images):
        r, c = divmod(i, columns)
        out[r * (h + gap):r * (h + gap) + h, c * (w + gap):c * (w + gap) + w] = img
    return out


def figure7(normals: np.ndarray, mask: np.ndarray, sigmas: np.ndarray, max_len: int,
            window: tuple[slice, slice] | None = None) -> np.ndarray:
    """Fig. 7: per scale (one row each), Θ_s and Θ_s with center-lines (red) and boundaries (blue)."""
    from app.engine.detail import iter_detail_maps
    from app.engine.profiles import centerlines_and_boundaries

    window = window or (slice(None), slice(None))
    panels = []
    for v, theta in iter_detail_maps(normals, mask, sigmas):
        centre, boundary = centerlines_and_boundaries(theta, v, mask, max_len)
        sub = theta[window]
        grey = np.repeat((contrast_enhanced(sub, mask[window]) * 255.0).astype(np.uint8)[..., None], 3, axis=2)
        panels += [grey, centerline_view(sub, centre[window], boundary[window], mask[window])]
    return tile(panels, columns=2)


def scale_inspection(normals: np.ndarray, mask: np.ndarray, sigmas: np.ndarray, max_len: int,
                     scale: int) -> np.ndarray:
    """Fig. 7 right for one scale (0-based): Θ_s with center-lines (red) and boundaries (blue), uint8 RGB."""
    from app.engine.detail import iter_detail_maps
    from app.engine.profiles import centerlines_and_boundaries

    if not 0 <= scale < len(sigmas):
        raise ValueError(f"scale {scale + 1} is not one of 1..{len(sigmas)}")
    for s, (v, theta) in enumerate(iter_detail_maps(normals, mask, sigmas)):
        if s == scale:
            centre, boundary = centerlines_and_boundaries(theta, v, mask, max_len)
            return centerline_view(theta, centre, boundary, mask)
    raise AssertionError("unreachable")


def _bilinear_map(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """`image (N, N, ...)` sampled bilinearly at UV points `(K, 2)` (clamped to the map)."""
    from app.engine import conventions

    size = image.shape[0]
    row, col = conventions.uv_to_pixel(uv[:, 0], uv[:, 1], size)
    row = np.clip(row, 0.0, size - 1.0)
    col = np.clip(col, 0.0, size - 1.0)
    r0 = np.minimum(row.astype(np.int64), size - 2)
    c0 = np.minimum(col.astype(np.int64), size - 2)
    fr = (row - r0).reshape(-1, *([1] * (image.ndim - 2)))
    fc = (col - c0).reshape(-1, *([1] * (image.ndim - 2)))
    top = image[r0, c0] * (1 - fc) + image[r0, c0 + 1] * fc
    bottom = image[r0 + 1, c0] * (1 - fc) + image[r0 + 1, c0 + 1] * fc
    return top * (1 - fr) + bottom * fr


def render_face(maps, normals: np.ndarray, size: int = 768, zoom: float = 1.0, pan: tuple[float, float] = (0.0, 0.0),
                light: tuple[float, float, float] = (-0.25, 0.85, 0.45), albedo: float = 0.82,
                target: np.ndarray | None = None, mesh=None) -> np.ndarray:
    """The mesh of face maps rendered headless with a tangent-space normal map (uint8 RGB).

    Orthographic, looking at the face (`views.face_view`) with the eyes-to-chin direction
    down; `zoom` > 1 magnifies, `pan` moves the view centre by fractions of the face height
    (right, up), or `target` (a point on the mesh) is put in the middle. `light` is a
    direction in the view's frame (x right, y up, z towards the viewer): the default comes from
    above at a grazing angle, where wrinkles read. Texels the maps do not hold are shaded with
    the mesh's own normals. With `mesh` (a `facemaps.MeshData`, e.g. an exported displaced
    mesh read back) that mesh is drawn instead, in the same view, shaded with its own vertex
    normals alone (`normals` unused).
    """
    from app.engine import facemaps
    from app.engine.raster import rasterize
    from app.engine.views import face_view

    own_only = mesh is not None
    mesh = maps.mesh if mesh is None else mesh
    centre, forward, height, _ = face_view(maps)
    up = np.array([0.0, 1.0, 0.0])
    if maps.landmarks_uv is not None and maps.positions is not None:
        from app.engine.landmarks import LANDMARK_NAMES

        points = facemaps.surface_points(maps, np.stack([maps.landmarks_uv[n] for n in LANDMARK_NAMES]))
        marks = dict(zip(LANDMARK_NAMES, points))
        eyes = 0.25 * (marks["eye_outer_L"] + marks["eye_inner_L"] + marks["eye_inner_R"] + marks["eye_outer_R"])
        if not np.isnan(eyes).any():
            up = eyes - marks["chin"]
    up = up - forward * np.dot(up, forward)
    up /= np.linalg.norm(up)
    right = np.cross(up, forward)
    half = 0.5 * height / zoom
    origin = centre + (pan[0] * right + pan[1] * up) * height
    if target is not None:
        offset = np.asarray(target, dtype=np.float64) - centre
        origin = centre + np.dot(offset, right) * right + np.dot(offset, up) * up
    rel = mesh.vertices - origin
    screen = np.column_stack([0.5 + (rel @ right) / (2 * half), 0.5 + (rel @ up) / (2 * half)])
    attributes = np.column_stack([mesh.uv, mesh.vertex_normals])
    values, covered = rasterize(screen, mesh.faces, attributes, size, depth=rel @ forward)
    uv = values[covered][:, :2].astype(np.float64)
    own = values[covered][:, 2:5].astype(np.float64)
    inside = np.all((uv >= 0.0) & (uv <= 1.0), axis=1)
    held = np.zeros(len(uv), dtype=bool)
    if not own_only:
        held[inside] = _bilinear_map(maps.mask.astype(np.float64), uv[inside]) > 0.999
    world = own.copy()
    if held.any():
        frame = _bilinear_map(maps.frame.astype(np.float64), uv[held])
        tangent = _bilinear_map(np.asarray(normals, dtype=np.float64), uv[held])
        world[held] = np.einsum("ki,kij->kj", tangent, frame)
    world /= np.maximum(np.linalg.norm(world, axis=1, keepdims=True), 1e-12)
    lit = np.asarray(light, dtype=np.float64)
    lit = lit[0] * right + lit[1] * up + lit[2] * forward
    lit /= np.linalg.norm(lit)
    shade = albedo * (0.12 + 0.88 * np.clip(world @ lit, 0.0, 1.0))
    image = np.full((size, size), 0.16)
    image[covered] = shade
    return np.repeat((np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)[..., None], 3, axis=2)
