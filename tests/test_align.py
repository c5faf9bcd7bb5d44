"""Alignment: Umeyama recovers a known similarity; landmarks with L and R swapped are refused."""

import numpy as np
import pytest
import trimesh

from app.engine.align import CANONICAL_LANDMARKS, align_mesh, umeyama
from app.engine.landmarks import LANDMARK_NAMES, LandmarkError


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(8, 3))
    rot = trimesh.transformations.rotation_matrix(0.7, [0.3, 1.0, -0.2])[:3, :3]
    dst = 2.5 * src @ rot.T + np.array([1.0, -2.0, 0.5])
    sim = umeyama(src, dst)
    assert sim.scale == pytest.approx(2.5)
    np.testing.assert_allclose(sim.rotation, rot, atol=1e-10)
    np.testing.assert_allclose(sim(src), dst, atol=1e-10)


def test_alignment_refuses_swapped_left_and_right():
    marks = {n: p for n, p in zip(LANDMARK_NAMES, CANONICAL_LANDMARKS * 3.0 + 1.0)}
    align_mesh(np.zeros((1, 3)), marks)
    swapped = {n.replace("_L", "_X").replace("_R", "_L").replace("_X", "_R"): p for n, p in marks.items()}
    with pytest.raises(LandmarkError, match="swapped"):
        align_mesh(np.zeros((1, 3)), swapped)
