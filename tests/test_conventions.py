"""SPEC §1 conventions: pixels ↔ UV, direction bins and their 8-neighbour steps."""

import numpy as np
import pytest

from app.engine import conventions


def test_uv_grid_u_right_v_up():
    u, v = conventions.uv_grid(4)
    assert u[0, 0] == pytest.approx(0.125) and u[0, 3] == pytest.approx(0.875)
    assert v[0, 0] == pytest.approx(0.875) and v[3, 0] == pytest.approx(0.125)
    assert np.all(np.diff(u, axis=1) > 0) and np.all(np.diff(v, axis=0) < 0)


def test_pixel_uv_round_trip():
    rows, cols = np.mgrid[:7, :7]
    u, v = conventions.pixel_to_uv(rows, cols, 7)
    r2, c2 = conventions.uv_to_pixel(u, v, 7)
    np.testing.assert_allclose(r2, rows, atol=1e-12)
    np.testing.assert_allclose(c2, cols, atol=1e-12)


def test_direction_bins_and_neighbour_steps_agree():
    for k, (dx, dy) in enumerate(conventions.bin_vectors()):
        assert conventions.direction_bin(dx, dy) == k
        drow, dcol = conventions.map_vector_to_pixel_delta(np.round(dx), np.round(dy))
        assert (conventions.NEIGHBOUR_DROW[k], conventions.NEIGHBOUR_DCOL[k]) == (int(drow), int(dcol))
    assert conventions.direction_bin(1.0, 0.3) == 0 and conventions.direction_bin(-0.1, 1.0) == 2


def test_scales_and_lengths_follow_the_map_size():
    assert conventions.sigmas_px(2048).tolist() == [4, 8, 12, 20, 36, 64]
    assert conventions.max_length_px(1024) == 100 and conventions.max_length_px(512) == 50


def test_flip_green_only_flips_y():
    n = np.array([[0.1, 0.2, 0.97]])
    assert conventions.flip_green(n).tolist() == [[0.1, -0.2, 0.97]]
