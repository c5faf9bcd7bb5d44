"""Image file reading and writing: round trips, Pillow cross-checks, bad inputs, atomicity."""

from __future__ import annotations

import io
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


def test_unknown_interlace_method(tmp_path):
    path = _rewrite_ihdr(tmp_path, "method2.png", 16, 2, interlace=2)
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "interlace method")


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


# ----------------------------------------------------------------------------- PNG layout and kinds


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    pos, out = 8, []
    while pos < len(data):
        length, ctype = struct.unpack(">I4s", data[pos:pos + 8])
        out.append((ctype, data[pos + 8:pos + 8 + length]))
        pos += 12 + length
    return out


def _reference_decode(data: bytes) -> np.ndarray:
    """Samples of a non-interlaced 8/16-bit grey/GA/RGB/RGBA PNG, unfiltered in plain Python."""
    chunks = _chunks(data)
    w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    assert interlace == 0
    channels = {0: 1, 4: 2, 2: 3, 6: 4}[ctype]
    bpp = channels * depth // 8
    raw = zlib.decompress(b"".join(body for name, body in chunks if name == b"IDAT"))
    stride = w * bpp
    prev = [0] * stride
    rows = []
    for r in range(h):
        line = raw[r * (stride + 1):(r + 1) * (stride + 1)]
        ftype, cur = line[0], list(line[1:])
        for i in range(stride):
            a = cur[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if ftype == 1:
                cur[i] = (cur[i] + a) & 0xFF
            elif ftype == 2:
                cur[i] = (cur[i] + b) & 0xFF
            elif ftype == 3:
                cur[i] = (cur[i] + (a + b) // 2) & 0xFF
            elif ftype == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                cur[i] = (cur[i] + (a if (pa <= pb and pa <= pc) else (b if pb <= pc else c))) & 0xFF
        rows.append(cur)
        prev = cur
    samples = np.frombuffer(bytes(sum(rows, [])), dtype=">u2" if depth == 16 else np.uint8)
    return samples.reshape((h, w) if channels == 1 else (h, w, channels)).astype(np.int64)


@pytest.mark.parametrize("channels,color_type", [(1, 0), (2, 4), (3, 2), (4, 6)])
@pytest.mark.parametrize("depth", [8, 16])
def test_written_png_kinds(channels, color_type, depth):
    """Grey, grey+alpha, RGB, RGBA at 8 and 16 bits: the IHDR says so and a plain decoder of the
    file's bytes finds the exact samples (big-endian 16-bit), whatever filters libpng chose."""
    top = 65535 if depth == 16 else 255
    shape = (29, 31) if channels == 1 else (29, 31, channels)
    ints = np.rint(_noisy_gradient(29, 31, channels, noise=0.2) * top).astype(np.int64)
    assert ints.shape == shape
    data = imagefiles.encode_png(ints / top, depth)
    ihdr = _chunks(data)[0]
    assert ihdr[0] == b"IHDR"
    assert struct.unpack(">IIBBBBB", ihdr[1]) == (31, 29, depth, color_type, 0, 0, 0)
    np.testing.assert_array_equal(_reference_decode(data), ints)
    if channels in (3, 4):
        with Image.open(io.BytesIO(data)) as im:  # Pillow keeps the high byte of 16-bit colour
            np.testing.assert_array_equal(np.asarray(im), ints >> 8 if depth == 16 else ints)


def test_png16_rgb_normal_map_round_trip(tmp_path):
    """A 16-bit RGB map (the normal-map export) comes back bit-exact, not Pillow's 8 bits."""
    ints = RNG.integers(0, 65536, size=(64, 48, 3))
    path = tmp_path / "normal.png"
    write_png16(path, ints.astype(np.uint16))
    back = read_image(path)
    np.testing.assert_array_equal(np.rint(back.astype(np.float64) * 65535), ints)
    assert len({int(v) & 0xFF for v in ints.ravel()[:1000]}) > 1  # low bytes matter here


def test_png_text_chunks_layout_and_pillow(tmp_path):
    path = tmp_path / "height.png"
    text = {"height:scale": "0.0123", "height:midpoint": "-1.5", "Source": "Lee Perry-Smith, CC BY 3.0 ©",
            "source": "лицо — normal.png"}
    write_png16(path, _noisy_gradient(16, 16, 1), text=text)
    names = [name for name, _ in _chunks(path.read_bytes())]
    assert names[0] == b"IHDR" and names[1:5] == [b"tEXt"] * 3 + [b"iTXt"] and names[-1] == b"IEND"
    assert names.index(b"IDAT") > 4
    assert read_png_text(path) == text
    with Image.open(path) as im:
        assert im.text == text


def test_reads_text_written_by_pillow(tmp_path):
    from PIL.PngImagePlugin import PngInfo

    info = PngInfo()
    info.add_text("Source", "Grace Hopper, public domain")
    info.add_text("scale", "0.25")
    info.add_text("packed", "0.5 " * 100, zip=True)
    info.add_itxt("note", "ﬁnal — ok", lang="en", tkey="Note")
    info.add_itxt("zipped", "😀 " * 50, zip=True)
    path = tmp_path / "pillow_text.png"
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(path, pnginfo=info)
    assert {name for name, _ in _chunks(path.read_bytes())} >= {b"tEXt", b"zTXt", b"iTXt"}
    assert read_png_text(path) == {"Source": "Grace Hopper, public domain", "scale": "0.25",
                                   "packed": "0.5 " * 100, "note": "ﬁnal — ok", "zipped": "😀 " * 50}


def test_huge_compressed_text_refused(tmp_path):
    data = imagefiles.encode_png(np.zeros((4, 4)), 8)
    bomb = _chunk(b"zTXt", b"bomb\x00\x00" + zlib.compress(b" " * (4 << 20), 9))
    path = tmp_path / "text_bomb.png"
    path.write_bytes(data[:33] + bomb + data[33:])
    with pytest.raises(ImageFileError) as excinfo:
        read_png_text(path)
    _assert_one_clear_message(excinfo, path, "larger than")
    assert read_image(path).shape == (4, 4)


@pytest.mark.parametrize("key,value", [("", "x"), ("k" * 80, "x"), ("a\x00b", "x"), ("key", "a\x00b"),
                                       ("ключ", "x")])
def test_bad_png_text_refused(tmp_path, key, value):
    path = tmp_path / "bad_text.png"
    with pytest.raises(ValueError, match="PNG text"):
        write_png16(path, np.zeros((4, 4)), text={key: value})
    assert not path.exists()


PASSES = [(0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2)]
"""Adam7: (x0, y0, dx, dy) of each pass."""


def _png_interlaced(samples: np.ndarray, depth: int) -> bytes:
    """An Adam7-interlaced PNG of integer samples (filter None), written in plain Python."""
    h, w = samples.shape[:2]
    channels = 1 if samples.ndim == 2 else samples.shape[2]
    raw = bytearray()
    for x0, y0, dx, dy in PASSES:
        sub = samples[y0::dy, x0::dx]
        if sub.size == 0:
            continue
        rows = np.ascontiguousarray(sub.astype(">u2" if depth == 16 else np.uint8)).view(np.uint8)
        for row in rows.reshape(sub.shape[0], -1):
            raw += b"\x00" + row.tobytes()
    ihdr = struct.pack(">IIBBBBB", w, h, depth, {1: 0, 2: 4, 3: 2, 4: 6}[channels], 0, 0, 1)
    return (imagefiles.PNG_SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(bytes(raw)))
            + _chunk(b"IEND", b""))


@pytest.mark.parametrize("shape,depth", [((13, 11, 3), 16), ((13, 11), 16), ((20, 17), 8),
                                         ((9, 5, 4), 8), ((7, 3, 2), 16), ((1, 1, 3), 8), ((3, 2), 8)])
def test_reads_interlaced_png(tmp_path, shape, depth, capfd):
    top = 65535 if depth == 16 else 255
    ints = RNG.integers(0, top + 1, size=shape)
    path = tmp_path / "adam7.png"
    path.write_bytes(_png_interlaced(ints, depth))
    back = read_image(path)
    assert back.shape == shape
    np.testing.assert_array_equal(np.rint(back.astype(np.float64) * top), ints)
    if depth == 8:
        with Image.open(path) as im:
            np.testing.assert_array_equal(np.asarray(im), ints)
    assert capfd.readouterr().err == ""  # libpng's false "Interlace handling" warning is dropped


def test_low_depth_and_transparency_pngs_written_by_pillow(tmp_path):
    """1-bit grey → 0/1; palette + tRNS → RGBA; a grey/RGB tRNS is ignored (no alpha added)."""
    bits = RNG.integers(0, 2, size=(9, 21)).astype(bool)
    Image.fromarray(bits).save(tmp_path / "bits.png")
    np.testing.assert_array_equal(read_image(tmp_path / "bits.png"), bits.astype(np.float32))

    ints = RNG.integers(0, 256, size=(12, 10, 3)).astype(np.uint8)
    palette = Image.fromarray(ints).quantize(8)
    palette.save(tmp_path / "palette_trns.png", transparency=2)
    with Image.open(tmp_path / "palette_trns.png") as im:
        ref = np.asarray(im.convert("RGBA")) / 255.0
    back = read_image(tmp_path / "palette_trns.png")
    assert back.shape == (12, 10, 4)
    np.testing.assert_allclose(back, ref, atol=1e-7)

    grey = ints[..., 0]
    Image.fromarray(grey).save(tmp_path / "grey_trns.png", transparency=int(grey[0, 0]))
    Image.fromarray(ints).save(tmp_path / "rgb_trns.png", transparency=tuple(int(v) for v in ints[0, 0]))
    assert b"tRNS" in (tmp_path / "grey_trns.png").read_bytes()
    np.testing.assert_array_equal(read_image(tmp_path / "grey_trns.png"), grey / np.float32(255))
    np.testing.assert_array_equal(read_image(tmp_path / "rgb_trns.png"), ints / np.float32(255))


# ----------------------------------------------------------------------------- pixel limits


def _grey_png_stream(width: int, height: int, rows_per_block: int = 1000) -> bytes:
    """The zlib stream of a black 8-bit grey image, compressed once per block of rows: each block
    ends in a full flush (no back-references across it), so the same bytes repeat validly."""
    assert height % rows_per_block == 0
    block = bytes(width + 1) * rows_per_block  # filter None + zeros, row after row
    deflate = zlib.compressobj(9, zlib.DEFLATED, -15)
    body = deflate.compress(block) + deflate.flush(zlib.Z_FULL_FLUSH)
    adler = 1
    for _ in range(height // rows_per_block):
        adler = zlib.adler32(block, adler)
    final = zlib.compressobj(9, zlib.DEFLATED, -15).flush()
    return b"\x78\xda" + body * (height // rows_per_block) + final + struct.pack(">I", adler)


@pytest.fixture(scope="session")
def bomb_png(tmp_path_factory) -> Path:
    """A real, valid 30000² PNG (900 M pixels, < 1 MB on disk)."""
    path = tmp_path_factory.mktemp("bomb") / "bomb.png"
    ihdr = struct.pack(">IIBBBBB", 30000, 30000, 8, 0, 0, 0, 0)
    path.write_bytes(imagefiles.PNG_SIGNATURE + _chunk(b"IHDR", ihdr)
                     + _chunk(b"IDAT", _grey_png_stream(30000, 30000)) + _chunk(b"IEND", b""))
    return path


def test_bomb_fixture_is_a_valid_png(bomb_png):
    assert bomb_png.stat().st_size < 2_000_000
    assert struct.unpack(">II", bomb_png.read_bytes()[16:24]) == (30000, 30000)
    stream = b"".join(body for name, body in _chunks(bomb_png.read_bytes()) if name == b"IDAT")
    inflater = zlib.decompressobj()
    head = inflater.decompress(stream, 3 * 30001)
    assert head == bytes(3 * 30001)  # rows of filter 0 and black pixels


def _assert_refused_small(path: Path, read, monkeypatch) -> str:
    """`read(path)` refuses with the limit message, never calls a decoder, allocates little."""
    import tracemalloc

    def no_decoding(*args, **kwargs):
        raise AssertionError("the decoder ran")

    with monkeypatch.context() as patch:
        patch.setattr(imagefiles.imagecodecs, "png_decode", no_decoding)
        patch.setattr(Image.Image, "load", no_decoding)
        tracemalloc.start()
        try:
            with pytest.raises(ImageFileError) as excinfo:
                read(path)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    assert peak < 16 << 20
    _assert_one_clear_message(excinfo, path, "more than the limit of")
    return str(excinfo.value)


def test_png_bomb_refused_from_its_header(bomb_png, monkeypatch):
    message = _assert_refused_small(bomb_png, read_image, monkeypatch)
    assert "30000×30000 pixels" in message and "16384×16384 (268,435,456 pixels)" in message


def test_png_limit_boundary_and_override(tmp_path):
    path = tmp_path / "small.png"
    write_png8(path, np.zeros((10, 30)))
    assert read_image(path, max_pixels=300).shape == (10, 30)
    with pytest.raises(ImageFileError, match=r"10 pixels, more than the limit of 299 pixels"):
        read_image(path, max_pixels=299)
    imagefiles.set_max_pixels(17 * 17)
    try:
        assert imagefiles.max_pixels() == 289
        with pytest.raises(ImageFileError, match=r"30×10 pixels, more than the limit of 17×17 \(289 pixels\)"):
            read_image(path)
    finally:
        imagefiles.set_max_pixels(None)
    assert imagefiles.max_pixels() == imagefiles.DEFAULT_MAX_PIXELS == 16384 ** 2
    for bad in (0, -5, 2.5, "many"):
        with pytest.raises(ValueError, match="pixel limit"):
            imagefiles.set_max_pixels(bad)


def _jpeg_declaring(tmp_path: Path, width: int, height: int) -> Path:
    """A small real JPEG whose SOF0 header is patched to declare width × height."""
    src = io.BytesIO()
    Image.fromarray(np.zeros((16, 16, 3), np.uint8)).save(src, format="JPEG")
    data = bytearray(src.getvalue())
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = struct.pack(">HH", height, width)
    path = tmp_path / f"declares_{width}x{height}.jpg"
    path.write_bytes(bytes(data))
    return path


def test_jpeg_bomb_refused(tmp_path, monkeypatch):
    """Pillow's own DecompressionBombError (30000² > twice its 89 M limit) reads like ours."""
    path = _jpeg_declaring(tmp_path, 30000, 30000)
    message = _assert_refused_small(path, read_image, monkeypatch)
    pillow_limit = 2 * Image.MAX_IMAGE_PIXELS
    assert "900,000,000 pixels" in message and f"limit of {pillow_limit:,} pixels" in message


def test_jpeg_limit_checked_before_loading(tmp_path, monkeypatch):
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", None)  # only the project's own check is left
    path = _jpeg_declaring(tmp_path, 30000, 30000)
    message = _assert_refused_small(path, read_image, monkeypatch)
    assert "30000×30000 pixels" in message and "16384×16384" in message
    small = tmp_path / "small.jpg"
    Image.fromarray(np.zeros((20, 20), np.uint8)).save(small)
    with pytest.raises(ImageFileError, match=r"20×20 pixels, more than the limit of 399 pixels"):
        read_image(small, max_pixels=399)
    assert read_image(small, max_pixels=400).shape == (20, 20)


def test_exr_bomb_refused_from_its_header(tmp_path, monkeypatch):
    write_exr(tmp_path / "small.exr", np.zeros((16, 16), np.float32))
    box = struct.pack("<iiii", 0, 0, 15, 15)
    data = (tmp_path / "small.exr").read_bytes()
    assert data.count(box) == 2  # dataWindow and displayWindow
    path = tmp_path / "bomb.exr"
    path.write_bytes(data.replace(box, struct.pack("<iiii", 0, 0, 29999, 29999)))

    def no_pixels(name, *args, **kwargs):
        if not kwargs.get("header_only"):
            raise AssertionError("the pixels were read")
        return real_file(name, *args, **kwargs)

    real_file = OpenEXR.File
    monkeypatch.setattr(OpenEXR, "File", no_pixels)
    with pytest.raises(ImageFileError) as excinfo:
        read_image(path)
    _assert_one_clear_message(excinfo, path, "30000×30000 pixels, more than the limit of 16384×16384")
    monkeypatch.undo()
    with pytest.raises(ImageFileError, match="more than the limit of 255 pixels"):
        read_image(tmp_path / "small.exr", max_pixels=255)
    assert read_image(tmp_path / "small.exr", max_pixels=256).shape == (16, 16)


def test_image_size_from_headers(tmp_path, bomb_png, monkeypatch):
    write_png16(tmp_path / "a.png", np.zeros((7, 9, 3)))
    write_exr(tmp_path / "a.exr", np.zeros((5, 4), np.float32))
    Image.fromarray(np.zeros((3, 8), np.uint8)).save(tmp_path / "a.jpg")
    Image.fromarray(np.zeros((2, 6), np.uint8)).save(tmp_path / "a.tif")
    sizes = {name: imagefiles.image_size(tmp_path / name) for name in ("a.png", "a.exr", "a.jpg", "a.tif")}
    assert sizes == {"a.png": (9, 7), "a.exr": (4, 5), "a.jpg": (8, 3), "a.tif": (6, 2)}
    _assert_refused_small(bomb_png, imagefiles.image_size, monkeypatch)
    _assert_refused_small(_jpeg_declaring(tmp_path, 30000, 30000), imagefiles.image_size, monkeypatch)
    with pytest.raises(ImageFileError, match="more than the limit of 62 pixels"):
        imagefiles.image_size(tmp_path / "a.png", max_pixels=62)


def test_face_image_kind_refuses_a_bomb_in_one_line(bomb_png):
    from app.engine import faces

    with pytest.raises(ImageFileError) as excinfo:
        faces.is_grey_image(bomb_png)
    _assert_one_clear_message(excinfo, bomb_png, "more than the limit of 16384×16384")
