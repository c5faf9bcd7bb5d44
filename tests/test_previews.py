"""Inspection pictures (Fig. 7 views)."""

from __future__ import annotations

import numpy as np
import pytest

from app.engine import demo, previews
from app.engine.profiles import ExtractionParams


def test_scale_inspection_is_the_matching_figure7_panel():
    normals, mask = demo.demo_normals(128)
    params = ExtractionParams()
    sigmas, max_len = params.sigmas_px(128), params.max_length_px(128)
    full = previews.figure7(normals, mask, sigmas, max_len)
    for scale in (0, 2):
        one = previews.scale_inspection(normals, mask, sigmas, max_len, scale)
        assert one.shape == (128, 128, 3) and one.dtype == np.uint8
        row = full[scale * (128 + 4):scale * (128 + 4) + 128, 128 + 4:]
        assert np.array_equal(one, row)
    red = (one[..., 0] == 255) & (one[..., 1] == 40)
    assert red.any()


def test_scale_inspection_rejects_a_missing_scale():
    normals, mask = demo.demo_normals(32)
    with pytest.raises(ValueError, match="scale 9"):
        previews.scale_inspection(normals, mask, np.array([1.0, 2.0]), 8, 8)
