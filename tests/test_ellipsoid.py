"""The ellipsoid parametrization (paper §4.1) of an analytic bumped sphere: semi-axes, texel size,
tangent-space normals and base frame against the closed forms."""

import numpy as np

from app.engine.ellipsoid import LAMBDA_MAX, PHI_MAX
from app.engine.faces import mesh_maps
from tests.conftest import SPHERE_RADIUS, sphere_bumps, sphere_direction


def test_ellipsoid_parametrization_matches_the_analytic_sphere(bumped_sphere):
    mesh, marks = bumped_sphere
    size = 256
    maps = mesh_maps(mesh, marks, size, uv_mode="ellipsoid")
    assert maps.kind == "mesh-ellipsoid" and maps.mask.all()
    np.testing.assert_allclose(maps.params["ellipsoid_axes"], [SPHERE_RADIUS / 2] * 3, rtol=0.01)
    u, v = np.meshgrid((np.arange(size) + 0.5) / size, 1 - (np.arange(size) + 0.5) / size)
    lam, phi = (u - 0.5) * 2 * LAMBDA_MAX, (v - 0.5) * 2 * PHI_MAX
    inner = (np.abs(lam) < 1.2) & (np.abs(phi) < 0.9)
    texel = 2 * LAMBDA_MAX * SPHERE_RADIUS * np.cos(phi) / size
    rel = np.abs(maps.texel_size / texel - 1)[inner]
    assert rel.mean() < 0.015 and rel.max() < 0.04  # the smoothing shrinks the curved map by ≈ 1 %
    h, hl, hp = sphere_bumps(lam, phi)
    analytic = np.stack([-hl / ((1 + h) * np.cos(phi)), -hp / (1 + h), np.ones_like(h)], axis=-1)
    analytic /= np.linalg.norm(analytic, axis=-1, keepdims=True)
    err = np.degrees(np.arccos(np.clip((maps.normals * analytic).sum(-1), -1, 1)))[inner]
    tilt = np.degrees(np.arccos(analytic[..., 2]))[inner]
    assert tilt.max() > 5.0, "the bumps tilt the normals visibly"
    assert err.mean() < 0.5 and np.percentile(err, 99) < 2.0
    np.testing.assert_allclose(np.linalg.norm(maps.frame, axis=-1), 1.0, atol=1e-5)
    frame_n = maps.frame[..., 2, :]
    assert np.degrees(np.arccos(np.clip((frame_n * sphere_direction(lam, phi)).sum(-1), -1, 1)))[inner].max() < 1.5
