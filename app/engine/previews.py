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
