"""Multi-scale detail maps (SPEC §4.1–4.2) against SciPy and a plain NumPy Eq. 1."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from app.engine import detail
from tests.conftest import gaussian_furrow, normals_from_height


@pytest.mark.parametrize("sigma", [0.8, 2.0, 5.0, 11.0])
def test_fft_smoothing_equals_direct_convolution(sigma):
    rng = np.random.default_rng(1)
    image = rng.standard_normal((37, 53, 2)).astype(np.float32)
    ours = detail.GaussianStack(image, max_sigma=11.0).smooth(sigma)
    for c in range(2):
        ref = gaussian_filter(image[..., c].astype(np.float64), sigma, mode="constant", truncate=4.0)
        np.testing.assert_allclose(ours[..., c], ref, atol=2e-6)


def test_mask_aware_smoothing_matches_normalized_convolution():
    rng = np.random.default_rng(2)
    n = rng.normal([0, 0, 3], 1.0, size=(40, 40, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    mask = np.zeros((40, 40), bool)
    mask[5:33, 8:36] = True
    mask[15:20, 15:25] = False
    sigma = 3.0
    (ours,) = list(detail.smoothed_normals(n.astype(np.float32), mask, np.array([sigma])))
    weight = gaussian_filter(mask.astype(float), sigma, mode="constant")
    ref = np.stack([gaussian_filter(n[..., c] * mask, sigma, mode="constant") for c in range(3)], -1)
    ref = ref / weight[..., None]
    ref /= np.linalg.norm(ref, axis=-1, keepdims=True)
    np.testing.assert_allclose(ours[mask], ref[mask], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(ours[mask], axis=-1), 1.0, atol=1e-6)
    assert np.all(ours[~mask] == (0, 0, 1))


def _rotation_to_z(n):
    """Plain Rodrigues matrix of the minimal rotation taking unit `n` to z."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(n, z)
    s = np.linalg.norm(axis)
    if s < 1e-15:
        return np.eye(3)
    axis /= s
    angle = np.arccos(np.clip(n @ z, -1, 1))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_eq1_against_plain_numpy_reference():
    rng = np.random.default_rng(3)
    prev = rng.normal([0, 0, 2], 0.6, size=(12, 14, 3))
    cur = rng.normal([0, 0, 2], 0.6, size=(12, 14, 3))
    prev /= np.linalg.norm(prev, axis=-1, keepdims=True)
    cur /= np.linalg.norm(cur, axis=-1, keepdims=True)
    mask = np.ones((12, 14), bool)
    mask[0, 0] = False
    v, theta = detail.detail_at_scale(prev.astype(np.float32), cur.astype(np.float32), mask)
    for i in range(12):
        for j in range(14):
            if not mask[i, j]:
                assert theta[i, j] == 0 and np.all(v[i, j] == 0)
                continue
            dn = _rotation_to_z(cur[i, j].astype(np.float64)) @ (prev[i, j] - cur[i, j])
            xy = dn[:2] / np.linalg.norm(dn[:2])
            np.testing.assert_allclose(v[i, j], xy, atol=2e-5)
            ref_theta = np.arccos(np.clip(prev[i, j] @ cur[i, j], -1, 1))
            assert abs(theta[i, j] - ref_theta) < 2e-5


def test_rotation_takes_smooth_normal_to_z():
    """R_s n_s = z, so Δn_s = R_s n_{s-1} - z and |xy| = sin Θ."""
    rng = np.random.default_rng(4)
    prev = rng.normal([0, 0, 2], 0.5, size=(6, 6, 3))
    prev /= np.linalg.norm(prev, axis=-1, keepdims=True)
    v, theta = detail.detail_at_scale(prev.astype(np.float32), prev.astype(np.float32), np.ones((6, 6), bool))
    assert np.all(theta < 1e-6)
    assert np.all(v == 0)


@pytest.mark.parametrize("width", [2.0, 4.0, 7.0])
def test_v_points_towards_the_furrow_from_both_sides(width):
    size = 160
    centre = 80.3
    cols = np.arange(size, dtype=float)[None, :].repeat(size, 0)
    normals = normals_from_height(gaussian_furrow(cols - centre, 3.0, width))
    sigmas = np.array([0.5, 1.0, 1.5, 2.5, 4.5, 8.0]) * width / 2.0
    maps = detail.detail_maps(normals, np.ones((size, size), bool), sigmas)
    for s in range(len(sigmas)):
        row_v = maps.v[s][size // 2, :, 0]
        row_theta = maps.theta[s][size // 2]
        near = np.arange(int(centre - 0.8 * width), int(centre + 0.8 * width) + 1)
        near = near[np.abs(near - centre) > 0.5]
        assert np.all(np.sign(row_v[near]) == np.sign(centre - near)), f"scale {s + 1}"
        assert np.all(np.abs(maps.v[s][size // 2, near, 1]) < 1e-4)
        band = row_theta[int(centre) - int(3 * width):int(centre) + int(3 * width)]
        if width < 3:
            continue  # a 2-px valley off the pixel grid is not resolved at σ = 0.5 px
        on_line = row_theta[int(np.floor(centre)):int(np.floor(centre)) + 2].min()
        assert on_line < 0.35 * band.max(), "Θ is small on the center-line"
