"""SPEC §1 conventions, owned here and nowhere else.

Maps are square `(N, N)` arrays indexed `[row, col]`, row 0 at the top. UV has `u` to the
right and `v` up: `u = (col + 0.5) / N`, `v = 1 - (row + 0.5) / N`. Directions in a map are
2D vectors in the same `(x right, y up)` frame, angles counter-clockwise from `+x`. Normal
maps are tangent-space with `x = +u`, `y = +v`, `z` outward ("OpenGL", +Y up).
"""

from __future__ import annotations

import math

import numpy as np

REFERENCE_SIZE = 1024
"""Parameters in pixels are given at this map size and scaled by `N / REFERENCE_SIZE`."""

# The defaults the CLI, the dialogs and the guides share (one place, so they cannot disagree).

DEFAULT_SIZE = 1024
"""Map size N that meshes, photos and images are resampled to unless told otherwise."""

DEFAULT_STRENGTH_PX = 4.0
"""Height of a displacement image's full grey range, px at N = 1024."""

DEFAULT_MARGIN_PX = 16
"""Padding of exported maps around each UV island, px at N = 1024 (what bakers call the margin)."""

SIGMAS_AT_1024 = (2.0, 4.0, 6.0, 10.0, 18.0, 32.0)
"""Gaussian standard deviations of the m = 6 scales (paper §6.1)."""

EPSILON = 1e-6
"""The ε of the center-line and boundary walks (paper §4.3)."""

MAX_LENGTH_AT_1024 = 100
"""Longest cross-section traced, in pixels at N = 1024 (paper §4.3)."""

N_DIRECTIONS = 8
"""Direction bins of the patch statistics (paper §4.4, Fig. 9)."""

BIN_ANGLE = 2.0 * math.pi / N_DIRECTIONS

# Offsets (d_row, d_col) of the 8-neighbour nearest each direction bin k (angle k·45°,
# counter-clockwise from +x, y up: a step "up" is a step to the previous row).
NEIGHBOUR_DROW = np.array([0, -1, -1, -1, 0, 1, 1, 1], dtype=np.int64)
NEIGHBOUR_DCOL = np.array([1, 1, 0, -1, -1, -1, 0, 1], dtype=np.int64)


def scale_px(value_at_1024: float, size: int) -> float:
    """A length given in pixels at N = 1024, expressed in pixels of a size-N map."""
    return float(value_at_1024) * size / REFERENCE_SIZE


def margin_px(size: int) -> int:
    """The default export margin in texels of a size-N map (16 at 1024)."""
    return int(round(scale_px(DEFAULT_MARGIN_PX, size)))


def sigmas_px(size: int, sigmas_at_1024: tuple[float, ...] = SIGMAS_AT_1024) -> np.ndarray:
    """The scales' σ in pixels of a size-N map."""
    return np.array([scale_px(s, size) for s in sigmas_at_1024], dtype=np.float64)


def max_length_px(size: int) -> int:
    """Longest cross-section in pixels of a size-N map (100 px at 1024)."""
    return int(round(scale_px(MAX_LENGTH_AT_1024, size)))


def pixel_to_uv(row: np.ndarray | float, col: np.ndarray | float, size: int):
    """Pixel (row, col) centre → (u, v)."""
    u = (np.asarray(col, dtype=np.float64) + 0.5) / size
    v = 1.0 - (np.asarray(row, dtype=np.float64) + 0.5) / size
    return u, v


def uv_to_pixel(u: np.ndarray | float, v: np.ndarray | float, size: int):
    """(u, v) → continuous pixel coordinates (row, col); integer values are pixel centres."""
    col = np.asarray(u, dtype=np.float64) * size - 0.5
    row = (1.0 - np.asarray(v, dtype=np.float64)) * size - 0.5
    return row, col


def uv_grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) of every pixel centre of a size-N map, each `(N, N)` float64."""
    idx = np.arange(size, dtype=np.float64)
    u, v = pixel_to_uv(idx[:, None], idx[None, :], size)
    return np.broadcast_to(u, (size, size)).copy(), np.broadcast_to(v, (size, size)).copy()


def map_vector_to_pixel_delta(dx, dy):
    """A map direction (x right, y up) → (d_row, d_col)."""
    return -np.asarray(dy), np.asarray(dx)


def pixel_delta_to_map_vector(drow, dcol):
    """(d_row, d_col) → map direction (x right, y up)."""
    return np.asarray(dcol), -np.asarray(drow)


def direction_bin(dx, dy):
    """Index 0..7 of the direction bin nearest the map direction (dx, dy)."""
    angle = np.arctan2(dy, dx)
    return (np.round(angle / BIN_ANGLE).astype(np.int64)) % N_DIRECTIONS


def bin_angles() -> np.ndarray:
    """Angle of each direction bin, radians."""
    return np.arange(N_DIRECTIONS) * BIN_ANGLE


def bin_vectors() -> np.ndarray:
    """Unit map direction (x, y) of each bin, `(8, 2)`."""
    a = bin_angles()
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def flip_green(normals: np.ndarray) -> np.ndarray:
    """Convert between OpenGL (+Y up) and DirectX (−Y) tangent-space normals."""
    out = np.array(normals, copy=True)
    out[..., 1] = -out[..., 1]
    return out
