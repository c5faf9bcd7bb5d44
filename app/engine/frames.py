"""The smooth base frame of face maps (T, B, Nb) and the texel size, from the position map, and
tangent-space normals relative to it (the normal maps of paper §4.1).

Frame layout: `frame[..., 0, :] = T̂`, `frame[..., 1, :] = B̂`, `frame[..., 2, :] = N̂b`,
object-space unit rows, so tangent-space normals are `frame @ n_obj`. N̂b is turned to agree
with the (smoothed) mesh normals, so a mirrored UV island gets a left-handed frame rather than
an inward normal. Outside the mask the frame is the identity and the texel size is the median
inside, so no consumer divides by zero.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from app.engine import conventions, normalmaps

FRAME_SIGMA_AT_1024 = 32.0
"""Gaussian σ (px at N = 1024) of the position-map smoothing for the base frame: as smooth as
the coarsest wrinkle scale, so wrinkles live in the normals, not in the frame."""


def masked_smooth(values: np.ndarray, mask: np.ndarray, sigma_px: float) -> tuple[np.ndarray, int]:
    """Mask-aware Gaussian smoothing `G*(x m) / G*m`, computed on a k×-downsampled grid for
    speed (σ ≥ 8 px there); returns the low-resolution `(M, M, C)` result and k."""
    size = mask.shape[0]
    k = max(1, int(sigma_px // 8))
    low = max(size // k, 4)
    m = np.asarray(mask, dtype=np.float32)[..., None]
    stack = normalmaps.resample(np.concatenate([values * m, m], axis=-1), low)
    sig = sigma_px * low / size
    blurred = np.stack([ndimage.gaussian_filter(stack[..., i], sig, mode="nearest")
                        for i in range(stack.shape[-1])], axis=-1)
    weight = blurred[..., -1:]
    return blurred[..., :-1] / np.maximum(weight, 1e-6), size / low


def base_frame(positions: np.ndarray, mask: np.ndarray, normals_obj: np.ndarray,
               sigma_px: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Smooth frame `(N, N, 3, 3)` (rows T̂, B̂, N̂b) and texel size `ℓ = |∂P/∂u| / N` (SPEC §2.6).

    `T = ∂P/∂u`, `B = ∂P/∂v` of the mask-aware smoothed position map, Gram–Schmidt
    orthonormalized, `N̂b = ±T̂×B̂` turned towards the smoothed object normals `normals_obj`.
    """
    size = mask.shape[0]
    sigma = conventions.scale_px(FRAME_SIGMA_AT_1024, size) if sigma_px is None else sigma_px
    smooth, k = masked_smooth(np.concatenate([positions, normals_obj], axis=-1), mask, sigma)
    p_low, n_low = smooth[..., :3], smooth[..., 3:]
    dp_dcol = np.gradient(p_low, axis=1) / k
    dp_drow = np.gradient(p_low, axis=0) / k
    up = normalmaps.resample(np.concatenate([dp_dcol, -dp_drow, n_low], axis=-1), size).astype(np.float64)
    t_vec, b_vec, n_ref = up[..., 0:3] * size, up[..., 3:6] * size, up[..., 6:9]
    texel = (np.linalg.norm(t_vec, axis=-1) / size).astype(np.float32)
    frame = orthonormal_frame(t_vec, b_vec, n_ref)
    frame[~mask] = np.eye(3, dtype=np.float32)
    texel[~mask] = np.median(texel[mask]) if mask.any() else 1.0
    return frame, texel


def orthonormal_frame(t_vec: np.ndarray, b_vec: np.ndarray, n_ref: np.ndarray) -> np.ndarray:
    """Gram–Schmidt rows (T̂, B̂, N̂) with `N̂ = ±T̂×B̂` on the side of `n_ref`, float32."""
    t_hat = unit_vectors(t_vec)
    b_hat = unit_vectors(b_vec - (b_vec * t_hat).sum(-1, keepdims=True) * t_hat)
    n_hat = np.cross(t_hat, b_hat)
    flip = (n_hat * n_ref).sum(-1, keepdims=True) < 0
    n_hat = np.where(flip, -n_hat, n_hat)
    return np.stack([t_hat, b_hat, n_hat], axis=-2).astype(np.float32)


def tangent_normals(frame: np.ndarray, normals_obj: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """`n = (n_obj·T̂, n_obj·B̂, n_obj·N̂b)`, unit, (0, 0, 1) outside `mask`."""
    n = np.einsum("...ij,...j->...i", frame.astype(np.float64), normals_obj)
    n = unit_vectors(n)
    n[~mask] = (0.0, 0.0, 1.0)
    return n.astype(np.float32)


def unit_vectors(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(length > 1e-300, length, 1.0)
