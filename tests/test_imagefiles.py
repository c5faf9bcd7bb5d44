"""Image file reading and writing: round trips, Pillow cross-checks, bad inputs, atomicity."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
from PIL import Image

from app.engine import imagefiles
from app.engine.imagefiles import (
    ImageFileError,
    image_format,
    read_exr_header,
    read_image,
    read_png_text,
    write_exr,
    write_png8,
    write_png16,
)

RNG = np.random.default_rng(1234)


def _noisy_gradient(h: int, w: int, channels: int, noise: float = 0.05) -> np.ndarray:
    """A smooth ramp plus noise in [0, 1]: Pillow's adaptive filtering picks several filters."""
    ramp = np.linspace(0.0, 1.0, w)[None, :] * np.linspace(0.3, 1.0, h)[:, None]
    shape = (h, w) if channels == 1 else (h, w, channels)
    base = ramp if channels == 1 else ramp[..., None] * np.linspace(1.0, 0.4, channels)
    return np.clip(base + RNG.normal(0.0, noise, shape), 0.0, 1.0)


def _png_filter_types(path: Path, bpp: int, width: int) -> set[int]:
    data = path.read_bytes()
    pos, idat = 8, b""
    while pos < len(data):
        length, ctype = struct.unpack(">I4s", data[pos:pos + 8])
        if ctype == b"IDAT":
            idat += data[pos + 8:pos + 8 + length]
        pos += 12 + length
    raw = zlib.decompress(idat)
    stride = width * bpp + 1
    return {raw[i] for i in range(0, len(raw), stride)}


def _chunk(ctype: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + ctype + body + struct.pack(">I", zlib.crc32(ctype + body))


def _png_every_filter(samples: np.ndarray, depth: int) -> bytes:
    """A PNG whose row r uses filter r % 5, filtered in plain Python (reference encoder)."""
    h, w = samples.shape[:2]
    channels = 1 if samples.ndim == 2 else samples.shape[2]
    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[channels]
    dtype = ">u2" if depth == 16 else np.uint8
    rows = np.ascontiguousarray(samples.astype(dtype)).view(np.uint8).reshape(h, -1)
    bpp = channels * depth // 8
    out = bytearray()
    prev = [0] * rows.shape[1]
    for r in range(h):
        cur = [int(v) for v in rows[r]]
        ftype = r % 5
        out.append(ftype)
        for i, x in enumerate(cur):
            a = cur[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if ftype == 0:
                pred = 0
            elif ftype == 1:
                pred = a
            elif ftype == 2:
                pred = b
            elif ftype == 3:
                pred = (a + b) // 2
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
            out.append((x - pred) & 0xFF)
        prev = cur
    ihdr = struct.pack(">IIBBBBB", w, h, depth, ctype, 0, 0, 0)
    return (imagefiles.PNG_SIGNATURE + _chunk(b"IHDR", ihdr)
            + _chunk(b"IDAT", zlib.compress(bytes(out))) + _chunk(b"IEND", b""))


# ----------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_png16_round_trip_exact(tmp_path, channels):
    shape = (37, 53) if channels == 1 else (37, 53, channels)
    ints = RNG.integers(0, 65536, size=shape)
    ints.flat[:2] = [0, 65535]
    path = tmp_path / f"img{channels}.png"
    write_png16(path, ints / 65535.0)
    back = read_image(path)
    assert back.dtype == np.float32 and back.shape == shape
    np.testing.assert_array_equal(np.rint(back.astype(np.float64) * 65535), ints)
    assert np.abs(back - ints / 65535.0).max() <= 0.5 / 65535


def test_png16_gray_matches_pillow(tmp_path):
    a = _noisy_gradient(64, 80, 1)
    path = tmp_path / "gray16.png"
    write_png16(path, a)
    with Image.open(path) as im:
        assert im.mode.startswith("I")
        ref = np.asarray(im).astype(np.float64) / 65535
    np.testing.assert_array_equal(read_image(path), ref.astype(np.float32))


def test_png8_round_trip_and_pillow(tmp_path):
    a = _noisy_gradient(40, 60, 3)
    path = tmp_path / "preview.png"
    write_png8(path, a)
    back = read_image(path)
    np.testing.assert_array_equal(np.rint(back * 255), np.rint(a * 255))
    with Image.open(path) as im:
        np.testing.assert_array_equal(np.asarray(im), np.rint(a * 255).astype(np.uint8))


def test_png_values_are_clipped_and_nan_refused(tmp_path):
    path = tmp_path / "clip.png"
    write_png16(path, np.array([[-0.5, 2.0]]))
    np.testing.assert_array_equal(read_image(path), [[0.0, 1.0]])
    with pytest.raises(ValueError, match="NaN"):
        write_png16(tmp_path / "nan.png", np.array([[np.nan, 0.0]]))
    assert not (tmp_path / "nan.png").exists()


def test_png_text_chunks(tmp_path):
    path = tmp_path / "height.png"
    write_png16(path, np.zeros((4, 4)), text={"scale": "0.25", "midpoint": "0.5"})
    assert read_png_text(path) == {"scale": "0.25", "midpoint": "0.5"}


@pytest.mark.parametrize("mode,channels,depth", [("RGB", 3, 8), ("L", 1, 8), ("RGBA", 4, 8),
                                                 ("LA", 2, 8), ("I;16", 1, 16)])
def test_reads_pillow_written_png(tmp_path, mode, channels, depth):
    a = _noisy_gradient(64, 80, channels, noise=0.2)
    top, dtype = (65535, np.uint16) if depth == 16 else (255, np.uint8)
    im = Image.fromarray(np.rint(a * top).astype(dtype))
    assert im.mode == mode
    path = tmp_path / f"pillow_{mode.replace(';', '')}.png"
    im.save(path)
    assert len(_png_filter_types(path, channels * depth // 8, 80)) >= 3
    with Image.open(path) as ref_im:
        ref = np.asarray(ref_im).astype(np.float64) / (65535 if depth == 16 else 255)
    np.testing.assert_allclose(read_image(path), ref, rtol=0, atol=1e-7)


@pytest.mark.parametrize("channels,depth", [(3, 8), (1, 8), (4, 8), (3, 16), (1, 16), (2, 16)])
def test_every_filter_type(tmp_path, channels, depth):
    h, w = 23, 17
    top = 65535 if depth == 16 else 255
    shape = (h, w) if channels == 1 else (h, w, channels)
    ints = np.rint(_noisy_gradient(h, w, channels, noise=0.3) * top).astype(np.int64)
    path = tmp_path / "filters.png"
    path.write_bytes(_png_every_filter(ints, depth))
    assert _png_filter_types(path, channels * depth // 8, w) == {0, 1, 2, 3, 4}
    back = read_image(path)
    assert back.shape == shape
    np.testing.assert_array_equal(np.rint(back.astype(np.float64) * top), ints)
    if depth == 8:
        with Image.open(path) as im:
            np.testing.assert_array_equal(np.asarray(im), ints.astype(np.uint8))


def test_palette_png_via_pillow(tmp_path):
    ints = RNG.integers(0, 256, size=(20, 30, 3)).astype(np.uint8)
    im = Image.fromarray(ints).quantize(16)
    path = tmp_path / "palette.png"
    im.save(path)
    ref = np.asarray(im.convert("RGB")) / 255.0
    np.testing.assert_allclose(read_image(path), ref, atol=1e-7)


@pytest.mark.parametrize("mode", ["L", "RGB"])
def test_jpeg_matches_pillow(tmp_path, mode):
    a = _noisy_gradient(48, 64, 1 if mode == "L" else 3)
    path = tmp_path / "photo.jpg"
    Image.fromarray(np.rint(a * 255).astype(np.uint8)).save(path, quality=95)
    back = read_image(path)
    with Image.open(path) as im:
        np.testing.assert_array_equal(back, np.asarray(im).astype(np.float32) / 255)
    assert image_format(path) == "jpeg"


def test_exr_round_trips_bit_exact(tmp_path):
    gray = RNG.normal(size=(31, 31)).astype(np.float32)
    rgb = RNG.normal(size=(31, 31, 3)).astype(np.float32)
    write_exr(tmp_path / "y.exr", gray)
    write_exr(tmp_path / "z.exr", gray, channels="Z", header_extra={"units": "mm", "scale": 0.5})
    write_exr(tmp_path / "rgb.exr", rgb)
    write_exr(tmp_path / "xyz.exr", rgb, channels=("X", "Y", "Z"))
    for name, expected in [("y", gray), ("z", gray), ("rgb", rgb), ("xyz", rgb)]:
        back = read_image(tmp_path / f"{name}.exr")
        assert back.dtype == np.float32
        np.testing.assert_array_equal(back, expected)
    header = read_exr_header(tmp_path / "z.exr")
    assert header["units"] == "mm" and header["scale"] == "0.5"
    assert header["compression"] == OpenEXR.ZIP_COMPRESSION
    with pytest.raises(ValueError, match="reserved"):
        write_exr(tmp_path / "bad.exr", gray, header_extra={"compression": "none"})


def test_exr_separate_and_half_channels(tmp_path):
    r, g, b = (RNG.random((8, 8)).astype(np.float32) for _ in range(3))
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(hdr, {"N.X": r, "N.Y": g, "N.Z": b}) as f:
        f.write(str(tmp_path / "layer.exr"))
    np.testing.assert_array_equal(read_image(tmp_path / "layer.exr"), np.stack([r, g, b], -1))
    half = np.stack([r, g, b], -1).astype(np.float16)
    with OpenEXR.File(hdr, {"RGB": half}) as f:
        f.write(str(tmp_path / "half.exr"))
    back = read_image(tmp_path / "half.exr")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, half.astype(np.float32))


# ----------------------------------------------------------------------------- bad inputs


def _assert_one_clear_message(excinfo, path: Path, fragment: str) -> None:
    message = str(excinfo.value)
    assert str(path) in message and path.name in message
    assert fragment.lower() in message.lower()
    assert "\n" not in message


def _good_png(tmp_path: Path) -> Path:
    path = tmp_path / "good.png"
    write_png16(path, _noisy_gradient(64, 64, 3))
    return path


def test_missing_file(tmp_path):
    path = tmp_path / "nothere.png"
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "not found")


def test_text_file_named_png(tmp_path):
    path = tmp_path / "notes.png"
    path.write_text("this is not an image\n")
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "not an image")


@pytest.mark.parametrize("keep", [0.3, 0.9, 0.999])
def test_truncated_png(tmp_path, keep):
    good = _good_png(tmp_path).read_bytes()
    path = tmp_path / "cut.png"
    path.write_bytes(good[:int(len(good) * keep)])
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "truncated")


def test_truncated_image_data(tmp_path):
    ints = RNG.integers(0, 256, size=(16, 48))
    full = zlib.compress(np.concatenate([np.zeros((16, 1)), ints], axis=1).astype(np.uint8).tobytes())
    ihdr = struct.pack(">IIBBBBB", 16, 16, 8, 2, 0, 0, 0)
    path = tmp_path / "short_idat.png"
    path.write_bytes(imagefiles.PNG_SIGNATURE + _chunk(b"IHDR", ihdr)
                     + _chunk(b"IDAT", full[: len(full) // 2]) + _chunk(b"IEND", b""))
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "truncated")


def _rewrite_ihdr(tmp_path: Path, name: str, depth: int, ctype: int, interlace: int = 0) -> Path:
    data = bytearray(_good_png(tmp_path).read_bytes())
    w, h = struct.unpack(">II", data[16:24])
    body = struct.pack(">IIBBBBB", w, h, depth, ctype, 0, 0, interlace)
    data[8:33] = _chunk(b"IHDR", body)
    path = tmp_path / name
    path.write_bytes(bytes(data))
    return path


def test_interlaced_png_refused(tmp_path):
    path = _rewrite_ihdr(tmp_path, "adam7.png", 16, 2, interlace=1)
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "interlaced")


def test_unsupported_bit_depth(tmp_path):
    path = _rewrite_ihdr(tmp_path, "depth.png", 16, 3)
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "bit depth")


def test_crc_mismatch(tmp_path):
    data = bytearray(_good_png(tmp_path).read_bytes())
    data[40] ^= 0xFF
    path = tmp_path / "flipped.png"
    path.write_bytes(bytes(data))
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "CRC")


def test_truncated_jpeg(tmp_path):
    src = tmp_path / "full.jpg"
    Image.fromarray(np.rint(_noisy_gradient(64, 64, 3) * 255).astype(np.uint8)).save(src)
    path = tmp_path / "cut.jpg"
    path.write_bytes(src.read_bytes()[:300])
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "JPEG")


def test_truncated_exr(tmp_path):
    src = tmp_path / "full.exr"
    write_exr(src, RNG.random((64, 64, 3)).astype(np.float32))
    path = tmp_path / "cut.exr"
    path.write_bytes(src.read_bytes()[:200])
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "EXR")


def test_folder_is_not_an_image(tmp_path):
    with pytest.raises(ImageFileError, match="folder"):
        read_image(tmp_path)


# ----------------------------------------------------------------------------- atomicity


def _leftovers(folder: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


def test_writes_leave_no_temp_files(tmp_path):
    write_png16(tmp_path / "a.png", np.zeros((8, 8, 3)))
    write_png8(tmp_path / "b.png", np.zeros((8, 8)))
    write_exr(tmp_path / "c.exr", np.zeros((8, 8), np.float32))
    write_exr(tmp_path / "c.exr", np.ones((8, 8), np.float32))
    assert _leftovers(tmp_path, set()) == ["a.png", "b.png", "c.exr"]
    np.testing.assert_array_equal(read_image(tmp_path / "c.exr"), 1.0)


def test_failed_write_keeps_target(tmp_path, monkeypatch):
    target = tmp_path / "keep.png"
    write_png16(target, np.full((8, 8), 0.25))
    before = target.read_bytes()

    def disk_full(self, data):
        with open(self, "wb") as fh:
            fh.write(data[:10])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", disk_full)
    with pytest.raises(OSError, match="No space"):
        write_png16(target, np.full((8, 8), 0.75))
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert _leftovers(tmp_path, {"keep.png"}) == []


def test_failed_exr_write_keeps_target(tmp_path, monkeypatch):
    target = tmp_path / "keep.exr"
    write_exr(target, np.zeros((4, 4), np.float32))
    before = target.read_bytes()

    class FailingFile:
        def __init__(self, header, channels):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def write(self, name):
            Path(name).write_bytes(b"half an EXR")
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(OpenEXR, "File", FailingFile)
    with pytest.raises(OSError, match="No space"):
        write_exr(target, np.ones((4, 4), np.float32))
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert _leftovers(tmp_path, {"keep.exr"}) == []


def test_write_into_missing_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        write_png16(tmp_path / "nope" / "a.png", np.zeros((4, 4)))
