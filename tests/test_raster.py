"""Rasterization against a plainly written NumPy reference (coverage, interpolated attributes, the
front triangle winning where two overlap)."""

import numpy as np

from app.engine.raster import rasterize, rasterize_coverage
from benchmarks.bench_facemaps import rasterize_reference


def test_rasterization_agrees_with_a_numpy_reference():
    rng = np.random.default_rng(7)
    g = 9
    x, y = np.meshgrid(np.linspace(0.05, 0.95, g), np.linspace(0.05, 0.95, g))
    uv = np.stack([x.ravel(), y.ravel()], 1) + rng.uniform(-0.02, 0.02, (g * g, 2))
    idx = np.arange(g * g).reshape(g, g)
    a, b, c, e = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, c], 1)])
    extra = len(uv) + np.arange(3)  # one triangle overlapping the grid, in front of it
    uv = np.concatenate([uv, [[0.2, 0.2], [0.7, 0.3], [0.4, 0.8]]])
    faces = np.concatenate([faces, extra[None]])
    attrs = rng.normal(size=(len(uv), 4))
    depth = np.concatenate([np.zeros(g * g), np.ones(3)])
    ours, mask = rasterize(uv, faces, attrs, 64, depth)
    ref, ref_mask, ref_tri = rasterize_reference(uv, faces, attrs, 64, depth)
    assert np.array_equal(mask, ref_mask) and mask.mean() > 0.7
    np.testing.assert_allclose(ours, ref, atol=1e-5)
    tri, _ = rasterize_coverage(uv, faces, 64, depth)
    assert np.array_equal(tri, ref_tri) and (tri == len(faces) - 1).sum() > 200
