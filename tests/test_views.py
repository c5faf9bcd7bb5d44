"""Display helpers of face maps: which mesh vertices the maps hold, against a plain loop."""

import numpy as np

from app.engine.facemaps import MeshData, flat_facemaps
from app.engine.views import vertex_coverage


def test_vertex_coverage_marks_the_layer_the_maps_hold():
    """Two sheets share one UV square (a fold); the position map holds the front one: only its
    vertices are covered. A vertex off the map is not covered either. Checked against a loop."""
    n = 32
    u, v = np.meshgrid(np.linspace(0.1, 0.9, 6), np.linspace(0.1, 0.9, 6))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    front = np.stack([uv[:, 0], uv[:, 1], np.zeros(len(uv))], axis=1)
    back = front - [0.0, 0.0, 0.5]
    vertices = np.concatenate([front, back, [[0.5, 0.5, 0.0]]])
    uvs = np.concatenate([uv, uv, [[1.4, 0.5]]])
    normals, mask = np.tile(np.float32([0, 0, 1]), (n, n, 1)), np.ones((n, n), dtype=bool)
    maps = flat_facemaps(normals, mask)
    cu, cv = np.meshgrid((np.arange(n) + 0.5) / n, 1.0 - (np.arange(n) + 0.5) / n)
    maps.positions = np.stack([cu, cv, np.zeros_like(cu)], axis=-1).astype(np.float32)
    maps.texel_size = np.full((n, n), 1.0 / n, dtype=np.float32)
    maps.mesh = MeshData(vertices, np.zeros((0, 3), dtype=np.int64), uvs, np.tile([0.0, 0.0, 1.0], (len(uvs), 1)))
    got = vertex_coverage(maps)
    expected = []
    for p, (a, b) in zip(vertices, uvs):  # plain reference: the nearest texel's position is close enough
        col, row = a * n - 0.5, (1 - b) * n - 0.5
        ok = False
        for r in (int(np.floor(row)), int(np.ceil(row))):
            for c in (int(np.floor(col)), int(np.ceil(col))):
                if 0 <= r < n and 0 <= c < n and np.linalg.norm(maps.positions[r, c] - p) <= 4.0 / n:
                    ok = True
        expected.append(ok)
    assert np.array_equal(got > 0.5, np.array(expected))
    assert got[: len(uv)].all() and not got[len(uv):].any()
