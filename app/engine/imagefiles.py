"""Reading and writing image files: the one place in the engine that touches pixels on disk.

`read_image` returns float32 arrays, `(H, W)` for one channel and `(H, W, C)` otherwise:
integer formats scaled to [0, 1] (÷255 or ÷65535), EXR values as stored. PNG is decoded
here (Pillow truncates 16-bit colour PNGs to 8 bits), JPEG and other raster formats go
through Pillow, EXR through the OpenEXR 3.x bindings. Writers are atomic (write beside the
target, then rename) so a failed write never leaves a half-written file or clobbers the old
one. Every read failure raises one `ImageFileError` whose message names the file and the
problem.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import Mapping, Sequence

import numba
import numpy as np

from stats_library.atomic import atomic_path

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
EXR_MAGIC = b"\x76\x2f\x31\x01"
JPEG_MAGIC = b"\xff\xd8\xff"

_PNG_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}
"""Colour type → samples per pixel for the types decoded here (gray, RGB, gray+α, RGBA)."""
_PNG_COLOR_TYPE = {1: 0, 2: 4, 3: 2, 4: 6}
"""Channel count → colour type written."""
_VALID_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
_IDAT_CHUNK = 1 << 20

_EXR_RESERVED = {
    "channels", "compression", "dataWindow", "displayWindow", "lineOrder",
    "pixelAspectRatio", "screenWindowCenter", "screenWindowWidth", "type",
    "tiles", "chunkCount", "name", "version",
}


class ImageFileError(ValueError):
    """An image file that cannot be read or written; the message names the file."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


# ----------------------------------------------------------------------------- sniffing


def image_format(path: str | os.PathLike) -> str:
    """The file's format from its first bytes: "png", "jpeg", "exr" or "other".

    Raises `ImageFileError` if the file is missing or unreadable.
    """
    path = Path(path)
    if not path.exists():
        raise ImageFileError(path, "file not found")
    if path.is_dir():
        raise ImageFileError(path, "is a folder, not an image file")
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as exc:
        raise ImageFileError(path, f"cannot be read ({exc.strerror or exc})") from exc
    if head.startswith(PNG_SIGNATURE):
        return "png"
    if head.startswith(EXR_MAGIC):
        return "exr"
    if head.startswith(JPEG_MAGIC):
        return "jpeg"
    return "other"


# ----------------------------------------------------------------------------- reading


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read a PNG (8/16-bit), JPEG, EXR or other Pillow-readable raster as float32.

    Integer formats come back in [0, 1]; EXR values as stored. Shape `(H, W)` for a single
    channel, `(H, W, C)` otherwise (gray+alpha is `C = 2`).
    """
    fmt = image_format(path)
    if fmt == "png":
        return _read_png(Path(path))
    if fmt == "exr":
        return _read_exr(Path(path))
    return _read_with_pillow(Path(path), fmt)


def read_png_text(path: str | os.PathLike) -> dict[str, str]:
    """The tEXt key/value pairs of a PNG (as written by `write_png16(text=...)`)."""
    path = Path(path)
    if image_format(path) != "png":
        raise ImageFileError(path, "not a PNG file")
    chunks = _png_chunks(path, _read_bytes(path))
    text: dict[str, str] = {}
    for ctype, data in chunks:
        if ctype == b"tEXt" and b"\x00" in data:
            key, value = data.split(b"\x00", 1)
            text[key.decode("latin-1")] = value.decode("latin-1")
    return text


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ImageFileError(path, f"cannot be read ({exc.strerror or exc})") from exc


def _png_chunks(path: Path, data: bytes) -> list[tuple[bytes, bytes]]:
    """Split a PNG into (type, data) chunks up to IEND, checking lengths and CRCs."""
    if not data.startswith(PNG_SIGNATURE):
        raise ImageFileError(path, "not a PNG file (bad signature)")
    chunks = []
    pos = len(PNG_SIGNATURE)
    while True:
        if pos + 8 > len(data):
            raise ImageFileError(path, "truncated PNG (ends before the IEND chunk)")
        length, ctype = struct.unpack(">I4s", data[pos:pos + 8])
        end = pos + 8 + length + 4
        if end > len(data):
            name = ctype.decode("latin-1", "replace")
            raise ImageFileError(path, f"truncated PNG (chunk {name} cut short)")
        body = data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[end - 4:end])
        if zlib.crc32(ctype + body) != crc:
            name = ctype.decode("latin-1", "replace")
            raise ImageFileError(path, f"corrupt PNG (CRC mismatch in chunk {name})")
        chunks.append((ctype, body))
        pos = end
        if ctype == b"IEND":
            return chunks


def _read_png(path: Path) -> np.ndarray:
    chunks = _png_chunks(path, _read_bytes(path))
    if chunks[0][0] != b"IHDR" or len(chunks[0][1]) != 13:
        raise ImageFileError(path, "corrupt PNG (first chunk is not a valid IHDR)")
    width, height, depth, ctype, comp, filt, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    if width == 0 or height == 0:
        raise ImageFileError(path, "PNG has zero width or height")
    if ctype not in _VALID_DEPTHS:
        raise ImageFileError(path, f"unsupported PNG colour type {ctype}")
    if depth not in _VALID_DEPTHS[ctype]:
        raise ImageFileError(path, f"unsupported PNG bit depth {depth} for colour type {ctype}")
    if comp != 0 or filt != 0:
        raise ImageFileError(path, "unsupported PNG compression or filter method")
    if interlace != 0:
        raise ImageFileError(path, "interlaced (Adam7) PNG is not supported; save it without interlacing")
    for ctype_name, _ in chunks[1:]:
        if ctype_name[0:1].isupper() and ctype_name not in (b"IDAT", b"IEND", b"PLTE"):
            raise ImageFileError(path, f"PNG has unknown critical chunk {ctype_name.decode('latin-1', 'replace')}")
    if ctype == 3 or depth < 8:
        return _read_with_pillow(path, "png")

    idat = b"".join(body for name, body in chunks if name == b"IDAT")
    if not idat:
        raise ImageFileError(path, "corrupt PNG (no image data)")
    channels = _PNG_CHANNELS[ctype]
    bpp = channels * depth // 8
    stride = width * bpp
    expected = height * (stride + 1)
    decomp = zlib.decompressobj()
    try:
        raw = decomp.decompress(idat, expected)
    except zlib.error as exc:
        raise ImageFileError(path, f"corrupt PNG (bad compressed data: {exc})") from exc
    if len(raw) < expected:
        raise ImageFileError(path, "truncated PNG (image data is incomplete)")
    rows = np.empty((height, stride), dtype=np.uint8)
    bad_row = _png_unfilter(np.frombuffer(raw, dtype=np.uint8), height, stride, bpp, rows)
    if bad_row >= 0:
        raise ImageFileError(path, f"corrupt PNG (invalid filter type in row {bad_row})")
    if depth == 16:
        values = rows.view(">u2").astype(np.float32) / np.float32(65535.0)
    else:
        values = rows.astype(np.float32) / np.float32(255.0)
    values = values.reshape(height, width, channels)
    return values[:, :, 0] if channels == 1 else values


@numba.njit(cache=True)
def _png_unfilter(data, height, stride, bpp, out):
    """Undo the PNG row filters (None/Sub/Up/Average/Paeth) into `out` (H, stride) uint8.

    Returns -1 on success, else the index of the first row with an invalid filter type.
    """
    pos = 0
    for r in range(height):
        ftype = data[pos]
        pos += 1
        if ftype > 4:
            return r
        for i in range(stride):
            x = np.int32(data[pos + i])
            a = np.int32(out[r, i - bpp]) if i >= bpp else np.int32(0)
            b = np.int32(out[r - 1, i]) if r > 0 else np.int32(0)
            if ftype == 0:
                v = x
            elif ftype == 1:
                v = x + a
            elif ftype == 2:
                v = x + b
            elif ftype == 3:
                v = x + ((a + b) >> 1)
            else:
                c = np.int32(out[r - 1, i - bpp]) if (r > 0 and i >= bpp) else np.int32(0)
                p = a + b - c
                pa = abs(p - a)
                pb = abs(p - b)
                pc = abs(p - c)
                if pa <= pb and pa <= pc:
                    v = x + a
                elif pb <= pc:
                    v = x + b
                else:
                    v = x + c
            out[r, i] = np.uint8(v & 0xFF)
        pos += stride
    return -1


def _read_with_pillow(path: Path, fmt: str) -> np.ndarray:
    """JPEG, palette/low-depth PNG and other raster formats Pillow knows, as float32."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im.load()
            return _pillow_to_array(path, im)
    except UnidentifiedImageError as exc:
        what = "a JPEG image Pillow cannot read" if fmt == "jpeg" else "not an image (unrecognised format; expected PNG, JPEG or EXR)"
        raise ImageFileError(path, what) from exc
    except Image.DecompressionBombError as exc:
        raise ImageFileError(path, f"image is too large ({exc})") from exc
    except (OSError, SyntaxError, ValueError, EOFError) as exc:
        if isinstance(exc, ImageFileError):
            raise
        kind = {"jpeg": "JPEG", "png": "PNG"}.get(fmt, "image")
        raise ImageFileError(path, f"truncated or corrupt {kind} ({exc})") from exc


def _pillow_to_array(path: Path, im) -> np.ndarray:
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I;16N"):
        return np.asarray(im, dtype=np.uint16).astype(np.float32) / np.float32(65535.0)
    if mode == "F":
        return np.asarray(im, dtype=np.float32).copy()
    if mode == "I":
        raise ImageFileError(path, "unsupported bit depth (32-bit integer image)")
    if mode == "1":
        im = im.convert("L")
    elif mode == "P":
        im = im.convert("RGBA" if "transparency" in im.info else "RGB")
    elif mode == "PA":
        im = im.convert("RGBA")
    elif mode not in ("L", "LA", "RGB", "RGBA"):
        try:
            im = im.convert("RGB")
        except (ValueError, OSError) as exc:
            raise ImageFileError(path, f"unsupported image mode {mode}") from exc
    return np.asarray(im, dtype=np.uint8).astype(np.float32) / np.float32(255.0)


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as f:
            channels = {name: np.asarray(ch.pixels) for name, ch in f.channels().items()}
    except (RuntimeError, OSError, ValueError) as exc:
        raise ImageFileError(path, f"truncated or corrupt EXR ({_first_line(exc)})") from exc
    if not channels:
        raise ImageFileError(path, "EXR has no channels")
    return _exr_channels_to_array(path, channels)


def _first_line(exc: BaseException) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


def _exr_channels_to_array(path: Path, channels: Mapping[str, np.ndarray]) -> np.ndarray:
    """Pick the image out of an EXR's channels: grouped RGB(A), separate R/G/B(/A),
    X/Y/Z vectors (optionally in a layer such as "N.X"), or a single channel."""

    def as_f32(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=np.float32)

    for grouped in ("RGBA", "RGB"):
        if grouped in channels and channels[grouped].ndim == 3:
            return as_f32(channels[grouped])
    names = set(channels)
    if {"R", "G", "B"} <= names:
        order = ["R", "G", "B"] + (["A"] if "A" in names else [])
        return as_f32(np.stack([channels[n] for n in order], axis=-1))
    for prefix in sorted({n.rsplit(".", 1)[0] + "." if "." in n else "" for n in names}):
        xyz = [prefix + c for c in ("X", "Y", "Z")]
        if all(n in names for n in xyz):
            return as_f32(np.stack([channels[n] for n in xyz], axis=-1))
    if len(channels) == 1:
        (only,) = channels.values()
        return as_f32(only)
    if "Y" in names and "A" in names and len(names) == 2:
        return as_f32(np.stack([channels["Y"], channels["A"]], axis=-1))
    for single in ("Y", "Z", "R", "G", "B"):
        if single in names:
            return as_f32(channels[single])
    listed = ", ".join(sorted(names))
    raise ImageFileError(path, f"EXR channels ({listed}) are not RGB(A), XYZ or a single channel")


def read_exr_header(path: str | os.PathLike) -> dict:
    """The header of an EXR file as a dict (standard attributes plus extras such as units)."""
    import OpenEXR

    path = Path(path)
    if image_format(path) != "exr":
        raise ImageFileError(path, "not an EXR file")
    try:
        with OpenEXR.File(str(path), header_only=True) as f:
            return dict(f.header())
    except (RuntimeError, OSError, ValueError) as exc:
        raise ImageFileError(path, f"truncated or corrupt EXR ({_first_line(exc)})") from exc


# ----------------------------------------------------------------------------- writing


def write_png16(path: str | os.PathLike, array: np.ndarray, text: Mapping[str, str] | None = None) -> None:
    """Write floats in [0, 1], `(H, W)` or `(H, W, C)` with C = 1..4, as a 16-bit PNG.

    Values are clipped to [0, 1] and rounded to k/65535; NaN/inf is refused. `text` adds
    tEXt chunks (e.g. the scale and midpoint of a height map). Written atomically.
    """
    _write_png(path, array, 16, text)


def write_png8(path: str | os.PathLike, array: np.ndarray, text: Mapping[str, str] | None = None) -> None:
    """Write floats in [0, 1] as an 8-bit PNG (previews); otherwise like `write_png16`."""
    _write_png(path, array, 8, text)


def _write_png(path, array, depth: int, text: Mapping[str, str] | None) -> None:
    data = encode_png(array, depth, text=text, name=str(path))
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def encode_png(array: np.ndarray, depth: int = 16, text: Mapping[str, str] | None = None,
               name: str = "<array>") -> bytes:
    """The bytes of a PNG of `array` (floats in [0, 1], or uint8/uint16 samples) at depth 8 or 16.

    Each row uses the None, Sub or Up filter, whichever has the smallest sum of absolute
    (signed) bytes — the usual heuristic; compressed with zlib level 6.
    """
    a = np.asarray(array)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (2, 3, 4)) or a.size == 0:
        raise ValueError(f"{name}: cannot write an array of shape {a.shape} as PNG "
                         "(need (H, W) or (H, W, C) with C = 1..4)")
    if depth not in (8, 16):
        raise ValueError(f"{name}: PNG bit depth must be 8 or 16, not {depth}")
    if a.dtype in (np.uint8, np.uint16):
        a = a / float(np.iinfo(a.dtype).max)
    a = a.astype(np.float64, copy=False)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: cannot write NaN or infinite values as PNG")
    height, width = a.shape[:2]
    channels = 1 if a.ndim == 2 else a.shape[2]
    top = 65535 if depth == 16 else 255
    ints = np.rint(np.clip(a, 0.0, 1.0) * top)
    samples = ints.astype(">u2" if depth == 16 else np.uint8)
    rows = np.ascontiguousarray(samples).view(np.uint8).reshape(height, -1)
    bpp = channels * depth // 8

    sub = rows.copy()
    sub[:, bpp:] -= rows[:, :-bpp]
    up = rows.copy()
    up[1:] -= rows[:-1]
    candidates = (rows, sub, up)
    scores = np.stack([_filter_score(c) for c in candidates])
    choice = np.argmin(scores, axis=0)
    filtered = np.empty((height, rows.shape[1] + 1), dtype=np.uint8)
    filtered[:, 0] = choice
    filtered[:, 1:] = rows
    for ftype in (1, 2):
        chosen = choice == ftype
        filtered[chosen, 1:] = candidates[ftype][chosen]
    compressed = zlib.compress(filtered.tobytes(), 6)

    out = [PNG_SIGNATURE, _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, depth,
                                                      _PNG_COLOR_TYPE[channels], 0, 0, 0))]
    for key, value in (text or {}).items():
        out.append(_chunk(b"tEXt", str(key).encode("latin-1") + b"\x00" + str(value).encode("latin-1")))
    for start in range(0, len(compressed), _IDAT_CHUNK):
        out.append(_chunk(b"IDAT", compressed[start:start + _IDAT_CHUNK]))
    out.append(_chunk(b"IEND", b""))
    return b"".join(out)


def _filter_score(filtered_rows: np.ndarray) -> np.ndarray:
    """Per-row sum of |byte as signed int8|: smaller usually compresses better."""
    signed = filtered_rows.view(np.int8).astype(np.int16)
    return np.abs(signed).sum(axis=1, dtype=np.int64)


def _chunk(ctype: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + ctype + body + struct.pack(">I", zlib.crc32(ctype + body))


def write_exr(path: str | os.PathLike, array: np.ndarray, channels: str | Sequence[str] | None = None,
              header_extra: Mapping[str, object] | None = None) -> None:
    """Write a float32 EXR (ZIP compression), atomically.

    `(H, W)` → one channel, "Y" unless `channels` names it; `(H, W, 3)` → "RGB",
    `(H, W, 4)` → "RGBA", or the separate channels named in `channels` (e.g. ("X", "Y", "Z")).
    `header_extra` values are stored as string attributes (e.g. {"units": "mm"}).
    """
    import OpenEXR

    a = np.asarray(array)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim not in (2, 3) or a.size == 0:
        raise ValueError(f"{path}: cannot write an array of shape {a.shape} as EXR")
    a = np.ascontiguousarray(a, dtype=np.float32)
    if a.ndim == 2:
        name = channels if isinstance(channels, str) else (channels[0] if channels else "Y")
        pixels = {name: a}
    elif channels is None or isinstance(channels, str):
        name = channels or {3: "RGB", 4: "RGBA"}.get(a.shape[2])
        if name is None or len(name) != a.shape[2]:
            raise ValueError(f"{path}: give {a.shape[2]} channel names to write a {a.shape} EXR")
        pixels = {name: a}
    else:
        if len(channels) != a.shape[2]:
            raise ValueError(f"{path}: {len(channels)} channel names for {a.shape[2]} channels")
        pixels = {str(n): np.ascontiguousarray(a[:, :, i]) for i, n in enumerate(channels)}
    header: dict[str, object] = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (header_extra or {}).items():
        if key in _EXR_RESERVED:
            raise ValueError(f"{path}: header attribute {key!r} is reserved by OpenEXR")
        header[str(key)] = str(value)
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, pixels) as f:
            f.write(str(tmp))
