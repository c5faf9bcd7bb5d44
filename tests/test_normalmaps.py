"""Normal and height maps: decoding conventions, resampling, height → normals, bad maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from app.engine.imagefiles import ImageFileError, write_exr, write_png16
from app.engine.normalmaps import (
    decode_normal_map,
    encode_normal_map,
    height_to_normals,
    load_height_map,
    load_normal_map,
    resample,
)

RNG = np.random.default_rng(7)
DATA = Path("/work/shared/data/leeperrysmith")


def _random_normals(n: int) -> np.ndarray:
    v = RNG.normal(size=(n, n, 3))
    v[..., 2] = np.abs(v[..., 2]) + 0.3
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


# ----------------------------------------------------------------------------- decode / encode


def test_decode_encode_round_trip():
    n = _random_normals(32)
    back, mask = decode_normal_map(encode_normal_map(n))
    assert mask.all() and back.dtype == np.float32
    np.testing.assert_allclose(back, n, atol=2e-6)


def test_round_trip_through_png16_and_exr(tmp_path):
    n = _random_normals(48)
    write_png16(tmp_path / "n.png", encode_normal_map(n))
    back, mask = load_normal_map(tmp_path / "n.png")
    assert mask.all()
    np.testing.assert_allclose(back, n, atol=5e-5)
    write_exr(tmp_path / "n.exr", n)
    back, mask = load_normal_map(tmp_path / "n.exr")
    np.testing.assert_allclose(back, n, atol=1e-6)


def test_integer_arrays_decode_as_unorm():
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[...] = (255, 128, 128)
    n, mask = decode_normal_map(rgb)
    np.testing.assert_allclose(n[0, 0], _unit([1, 1 / 255, 1 / 255]), atol=1e-6)
    assert mask.all()


def test_flip_green_flips_y():
    n = _random_normals(16)
    rgb = encode_normal_map(n)
    gl, _ = decode_normal_map(rgb)
    dx, _ = decode_normal_map(rgb, flip_green=True)
    np.testing.assert_allclose(dx[..., 1], -gl[..., 1], atol=1e-7)
    np.testing.assert_allclose(dx[..., [0, 2]], gl[..., [0, 2]], atol=1e-7)
    back, _ = decode_normal_map(encode_normal_map(n, flip_green=True), flip_green=True)
    np.testing.assert_allclose(back, n, atol=2e-6)


def test_black_padding_and_alpha_are_outside_the_mask():
    n = _random_normals(16)
    mask = np.ones((16, 16), bool)
    mask[:, :5] = False
    rgb = encode_normal_map(n, mask=mask)
    assert (rgb[:, :5] == 0).all()
    back, got = decode_normal_map(rgb)
    np.testing.assert_array_equal(got, mask)
    np.testing.assert_allclose(back[mask], n[mask], atol=2e-6)
    np.testing.assert_array_equal(back[~mask], [[0, 0, 1]] * int((~mask).sum()))
    rgba = np.concatenate([encode_normal_map(n), np.ones((16, 16, 1), np.float32)], axis=-1)
    rgba[3:6, :, 3] = 0.0
    _, got = decode_normal_map(rgba)
    assert not got[3:6].any() and got[6:].all()


# ----------------------------------------------------------------------------- bad maps


def _assert_names(excinfo, path: Path, fragment: str) -> None:
    message = str(excinfo.value)
    assert path.name in message and fragment in message and "\n" not in message


def test_nan_exr_normal_map(tmp_path):
    n = _random_normals(16)
    n[3, 4, 0] = np.nan
    path = tmp_path / "nan_normals.exr"
    write_exr(path, n)
    with pytest.raises(ImageFileError) as excinfo:
        load_normal_map(path)
    _assert_names(excinfo, path, "NaN")
    assert "row 3, column 4" in str(excinfo.value)


def test_inf_exr_normal_map(tmp_path):
    n = _random_normals(8)
    n[0, 0, 2] = np.inf
    path = tmp_path / "inf.exr"
    write_exr(path, n)
    with pytest.raises(ImageFileError, match="infinite"):
        load_normal_map(path)


def test_zero_length_normals(tmp_path):
    rgb = encode_normal_map(_random_normals(16))
    rgb[5, 6] = 0.5
    path = tmp_path / "grey_texel.png"
    write_png16(path, rgb)
    with pytest.raises(ImageFileError) as excinfo:
        load_normal_map(path)
    _assert_names(excinfo, path, "zero-length")
    tiny = _random_normals(8)
    tiny[1, 1] = (1e-4, 0.0, 0.0)
    exr = tmp_path / "tiny.exr"
    write_exr(exr, tiny)
    with pytest.raises(ImageFileError, match="zero-length"):
        load_normal_map(exr)


def test_non_square_and_single_channel(tmp_path):
    path = tmp_path / "wide.png"
    write_png16(path, np.full((16, 32, 3), 0.5) + [0, 0, 0.5])
    with pytest.raises(ImageFileError) as excinfo:
        load_normal_map(path)
    _assert_names(excinfo, path, "square")
    gray = tmp_path / "gray.png"
    write_png16(gray, np.full((16, 16), 0.5))
    with pytest.raises(ImageFileError) as excinfo:
        load_normal_map(gray)
    _assert_names(excinfo, gray, "channel")
    with pytest.raises(ImageFileError, match="square"):
        load_height_map(path)


def test_exr_out_of_range_and_all_black(tmp_path):
    path = tmp_path / "range.exr"
    write_exr(path, np.full((8, 8, 3), 3.0, np.float32))
    with pytest.raises(ImageFileError, match=r"\[-1, 1\]"):
        load_normal_map(path)
    black = tmp_path / "black.png"
    write_png16(black, np.zeros((8, 8, 3)))
    with pytest.raises(ImageFileError, match="no valid texels"):
        load_normal_map(black)


def test_missing_normal_map(tmp_path):
    with pytest.raises(ImageFileError, match="not found"):
        load_normal_map(tmp_path / "absent.png")


# ----------------------------------------------------------------------------- resampling


def test_resample_constant_tilt_and_mask(tmp_path):
    tilt = _unit([0.3, -0.2, 1.0]).astype(np.float32)
    n = np.broadcast_to(tilt, (64, 64, 3)).copy()
    mask = np.ones((64, 64), bool)
    mask[:, 40:] = False
    path = tmp_path / "tilt.png"
    write_png16(path, encode_normal_map(n, mask=mask))
    for size in (32, 48, 100, 128):
        got, got_mask = load_normal_map(path, size=size)
        assert got.shape == (size, size, 3) and got_mask.shape == (size, size)
        np.testing.assert_allclose(got[got_mask], np.broadcast_to(tilt, got[got_mask].shape), atol=1e-4)
        np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=1e-5)
        assert abs(got_mask.mean() - 40 / 64) <= 1.5 / size


def test_resample_matches_zoom_when_growing_and_keeps_mean_when_shrinking():
    a = RNG.random((30, 30, 2)).astype(np.float32)
    grown = resample(a, 47)
    ref = ndimage.zoom(a, (47 / 30, 47 / 30, 1), order=1, mode="nearest", grid_mode=True)
    np.testing.assert_allclose(grown, ref, atol=1e-6)
    shrunk = resample(a, 20)
    np.testing.assert_allclose(shrunk.mean(axis=(0, 1)), a.mean(axis=(0, 1)), atol=1e-6)
    blocks = resample(a, 10)
    np.testing.assert_allclose(blocks[2, 3], a[6:9, 9:12].mean(axis=(0, 1)), atol=1e-6)


# ----------------------------------------------------------------------------- heights


def test_height_plane_towards_plus_u():
    a, strength, n = 0.3, 8.0, 32
    col = np.arange(n, dtype=np.float64)[None, :].repeat(n, axis=0)
    normals = height_to_normals(a * col / strength, strength)
    np.testing.assert_allclose(normals, np.broadcast_to(_unit([-a, 0, 1]), normals.shape), atol=1e-6)


def test_height_plane_towards_plus_v():
    b, n = 0.4, 32
    y_up = (n - 1 - np.arange(n, dtype=np.float64))[:, None].repeat(n, axis=1)
    normals = height_to_normals(b * y_up, 1.0)
    np.testing.assert_allclose(normals, np.broadcast_to(_unit([0, -b, 1]), normals.shape), atol=1e-6)
    assert normals[0, 0, 1] < 0  # the top rows (high v) are higher: normals lean down (−y)


def test_height_gaussian_bump():
    n, amp, s = 96, 6.0, 9.0
    rows, cols = np.mgrid[0:n, 0:n].astype(np.float64)
    x, y = cols - 47.3, -(rows - 51.8)
    h = amp * np.exp(-(x * x + y * y) / (2 * s * s))
    dh_dx = -x / (s * s) * h
    dh_dy = -y / (s * s) * h
    expected = np.stack([-dh_dx, -dh_dy, np.ones_like(h)], axis=-1)
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    got = height_to_normals(h / 2.0, 2.0)
    assert np.abs(got - expected).max() < 5e-3
    centre = (slice(40, 60), slice(40, 60))
    assert np.abs(got[centre] - expected[centre]).max() < 3e-3


def test_height_mask_stops_differences_at_the_edge():
    a, n = 0.5, 24
    h = a * np.arange(n, dtype=np.float64)[None, :].repeat(n, axis=0)
    mask = np.ones((n, n), bool)
    mask[:, 12:] = False
    h[:, 12:] = 1000.0
    normals = height_to_normals(h, 1.0, mask=mask)
    np.testing.assert_allclose(normals[mask], np.broadcast_to(_unit([-a, 0, 1]), normals[mask].shape), atol=1e-6)
    np.testing.assert_array_equal(normals[~mask], [[0, 0, 1]] * int((~mask).sum()))


def test_load_height_map(tmp_path):
    h = RNG.random((32, 32))
    write_png16(tmp_path / "h.png", h)
    np.testing.assert_allclose(load_height_map(tmp_path / "h.png"), h, atol=0.5 / 65535 + 1e-7)
    half = load_height_map(tmp_path / "h.png", size=16)
    np.testing.assert_allclose(half[1, 2], h[2:4, 4:6].mean(), atol=1e-5)
    rgb = np.stack([h, h, h], axis=-1)
    Image.fromarray(np.rint(rgb * 255).astype(np.uint8)).save(tmp_path / "h_rgb.png")
    np.testing.assert_allclose(load_height_map(tmp_path / "h_rgb.png"), np.rint(h * 255) / 255, atol=1e-6)
    write_exr(tmp_path / "h.exr", (h * 5 - 2).astype(np.float32))
    np.testing.assert_array_equal(load_height_map(tmp_path / "h.exr"), (h * 5 - 2).astype(np.float32))


@pytest.mark.skipif(not DATA.is_dir(), reason="Lee Perry-Smith sample maps not present")
def test_real_maps_load():
    height = load_height_map(DATA / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg", size=256)
    assert height.shape == (256, 256) and height.dtype == np.float32
    assert 0.0 <= height.min() < height.max() <= 1.0
    normals, mask = load_normal_map(DATA / "Infinite-Level_02_Tangent_SmoothUV.jpg", size=256)
    assert normals.shape == (256, 256, 3) and mask.mean() > 0.99
    assert np.median(normals[..., 2]) > 0.9
