"""Reading and writing image files: the one place in the engine that touches pixels on disk.

`read_image` returns float32 arrays, `(H, W)` for one channel and `(H, W, C)` otherwise:
integer formats scaled to [0, 1] (÷255 or ÷65535), EXR values as stored. PNG goes through
libpng (the `imagecodecs` package; Pillow truncates 16-bit colour PNGs to 8 bits), JPEG and
other raster formats through Pillow, EXR through the OpenEXR 3.x bindings. The PNG chunks
around libpng's pixels (the tEXt metadata, the IHDR checked before decoding) are read and
written here. Every reader takes the image size from the file's header and refuses an image
of more than `DEFAULT_MAX_PIXELS` (16384² by default, see `set_max_pixels`) before decoding
it, so a small file declaring a huge image (a decompression bomb) cannot exhaust memory.
Writers are atomic (write beside the target, then rename) so a failed write never leaves a
half-written file or clobbers the old one. Every read failure raises one `ImageFileError`
whose message names the file and the problem.
"""

from __future__ import annotations

import contextlib
import logging
import math
import operator
import os
import re
import struct
import warnings
import zlib
from pathlib import Path
from typing import Any, Iterator, Mapping, NamedTuple, Sequence

import imagecodecs
import numpy as np

from stats_library.atomic import atomic_path

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
EXR_MAGIC = b"\x76\x2f\x31\x01"
JPEG_MAGIC = b"\xff\xd8\xff"

DEFAULT_MAX_PIXELS = 16384 * 16384
"""The largest image (width × height) a reader decodes unless `set_max_pixels` says otherwise:
a 16384² float32 RGBA array is 4 GiB."""
_max_pixels = DEFAULT_MAX_PIXELS

_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}
"""Colour type → channels decoded (grey, RGB, palette → RGB or RGBA with tRNS, grey+α, RGBA)."""
_VALID_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
_KNOWN_CRITICAL = (b"IHDR", b"PLTE", b"IDAT", b"IEND")

_EXR_RESERVED = {
    "channels", "compression", "dataWindow", "displayWindow", "lineOrder",
    "pixelAspectRatio", "screenWindowCenter", "screenWindowWidth", "type",
    "tiles", "chunkCount", "name", "version",
}


class _DropSpuriousInterlaceWarning(logging.Filter):
    """imagecodecs logs libpng's "Interlace handling should be turned on" for every interlaced
    PNG although libpng then de-interlaces it correctly (a known false alarm): drop that one."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "Interlace handling should be turned on" not in record.getMessage()


logging.getLogger("imagecodecs").addFilter(_DropSpuriousInterlaceWarning())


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


def set_max_pixels(limit: int | None) -> None:
    """Set the largest image (width × height) the readers decode; None restores the default.

    For a whole run (e.g. a command-line option); one call can pass `max_pixels` instead.
    """
    global _max_pixels
    _max_pixels = DEFAULT_MAX_PIXELS if limit is None else _checked_limit(limit)


def max_pixels() -> int:
    """The largest image (width × height) the readers decode now."""
    return _max_pixels


def _checked_limit(limit: int) -> int:
    try:
        value = operator.index(limit)
    except TypeError:
        raise ValueError(f"the pixel limit must be a whole number, not {limit!r}") from None
    if value < 1:
        raise ValueError(f"the pixel limit must be at least 1, not {value}")
    return value


def _limit_text(limit: int) -> str:
    side = math.isqrt(limit)
    return f"{side}×{side} ({limit:,} pixels)" if side * side == limit else f"{limit:,} pixels"


def _check_size(path: Path, width: int, height: int, limit: int) -> None:
    """Refuse an image of more than `limit` pixels, from its declared size."""
    if width * height > limit:
        raise ImageFileError(path, f"image is {width}×{height} pixels, more than the limit of "
                                   f"{_limit_text(limit)}; not decoded")


def image_size(path: str | os.PathLike, max_pixels: int | None = None) -> tuple[int, int]:
    """(width, height) of an image from its header, without decoding; refused like `read_image`
    when over the pixel limit, so a header-only look at a file is as safe as reading it."""
    path = Path(path)
    limit = _max_pixels if max_pixels is None else _checked_limit(max_pixels)
    fmt = image_format(path)
    if fmt == "png":
        header = _png_header(path, _read_bytes(path, 33))
        width, height = header.width, header.height
    elif fmt == "exr":
        (x0, y0), (x1, y1) = read_exr_header(path)["dataWindow"]
        width, height = int(x1) - int(x0) + 1, int(y1) - int(y0) + 1
    else:
        return _pillow_size(path, fmt, limit)
    _check_size(path, width, height, limit)
    return width, height


def read_image(path: str | os.PathLike, max_pixels: int | None = None) -> np.ndarray:
    """Read a PNG (8/16-bit), JPEG, EXR or other Pillow-readable raster as float32.

    Integer formats come back in [0, 1]; EXR values as stored. Shape `(H, W)` for a single
    channel, `(H, W, C)` otherwise (gray+alpha is `C = 2`). An image of more than
    `max_pixels` pixels (default: the limit of `set_max_pixels`) is refused from its header,
    before decoding.
    """
    limit = _max_pixels if max_pixels is None else _checked_limit(max_pixels)
    fmt = image_format(path)
    if fmt == "png":
        return _read_png(Path(path), limit)
    if fmt == "exr":
        return _read_exr(Path(path), limit)
    return _read_with_pillow(Path(path), fmt, limit)


def read_png_text(path: str | os.PathLike) -> dict[str, str]:
    """The text key/value pairs of a PNG: tEXt (as written by `write_png16(text=...)`), iTXt and zTXt.

    Compressed text that inflates past 1 MiB is refused (metadata, not a payload).
    """
    path = Path(path)
    if image_format(path) != "png":
        raise ImageFileError(path, "not a PNG file")
    text: dict[str, str] = {}
    for ctype, data in _png_chunks(path, _read_bytes(path)):
        if ctype in (b"tEXt", b"zTXt", b"iTXt") and b"\x00" in data:
            key, value = _parse_text_chunk(path, ctype, data)
            text[key] = value
    return text


_MAX_TEXT = 1 << 20


def _parse_text_chunk(path: Path, ctype: bytes, data: bytes) -> tuple[str, str]:
    key, rest = data.split(b"\x00", 1)
    if ctype == b"tEXt":
        return key.decode("latin-1"), rest.decode("latin-1")
    if ctype == b"zTXt":
        return key.decode("latin-1"), _inflate_text(path, key, rest[1:]).decode("latin-1")
    if len(rest) < 2 or rest[2:].count(b"\x00") < 2:
        raise ImageFileError(path, f"corrupt PNG (iTXt chunk {key.decode('latin-1')!r} is malformed)")
    compressed = rest[0] == 1
    _language, _translated, value = rest[2:].split(b"\x00", 2)
    raw = _inflate_text(path, key, value) if compressed else value
    try:
        return key.decode("latin-1"), raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ImageFileError(path, f"corrupt PNG (iTXt {key.decode('latin-1')!r} is not UTF-8)") from exc


def _inflate_text(path: Path, key: bytes, data: bytes) -> bytes:
    """Decompress a zTXt/iTXt value, refusing more than `_MAX_TEXT` bytes."""
    name = key.decode("latin-1")
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(data, _MAX_TEXT + 1)
    except zlib.error as exc:
        raise ImageFileError(path, f"corrupt PNG (text {name!r} does not decompress: {exc})") from exc
    if len(raw) > _MAX_TEXT:
        raise ImageFileError(path, f"PNG text {name!r} is larger than {_MAX_TEXT:,} bytes; not read")
    return raw


def _read_bytes(path: Path, size: int = -1) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(size)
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
            raise ImageFileError(path, f"truncated PNG (chunk {_chunk_name(ctype)} cut short)")
        body = data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[end - 4:end])
        if zlib.crc32(ctype + body) != crc:
            raise ImageFileError(path, f"corrupt PNG (CRC mismatch in chunk {_chunk_name(ctype)})")
        chunks.append((ctype, body))
        pos = end
        if ctype == b"IEND":
            return chunks


def _chunk_name(ctype: bytes) -> str:
    return ctype.decode("latin-1", "replace")


class _PngHeader(NamedTuple):
    width: int
    height: int
    depth: int
    color_type: int


def _png_header(path: Path, head: bytes) -> _PngHeader:
    """The IHDR chunk (the first, at byte 8), checked: size, colour type, bit depth, methods."""
    if not head.startswith(PNG_SIGNATURE):
        raise ImageFileError(path, "not a PNG file (bad signature)")
    if len(head) < 33:
        raise ImageFileError(path, "truncated PNG (ends inside the IHDR chunk)")
    length, ctype = struct.unpack(">I4s", head[8:16])
    if ctype != b"IHDR" or length != 13:
        raise ImageFileError(path, "corrupt PNG (first chunk is not a valid IHDR)")
    if zlib.crc32(head[12:29]) != struct.unpack(">I", head[29:33])[0]:
        raise ImageFileError(path, "corrupt PNG (CRC mismatch in chunk IHDR)")
    width, height, depth, color, comp, filt, interlace = struct.unpack(">IIBBBBB", head[16:29])
    if width == 0 or height == 0:
        raise ImageFileError(path, "PNG has zero width or height")
    if width > 2**31 - 1 or height > 2**31 - 1:
        raise ImageFileError(path, f"corrupt PNG (impossible size {width}×{height})")
    if color not in _VALID_DEPTHS:
        raise ImageFileError(path, f"unsupported PNG colour type {color}")
    if depth not in _VALID_DEPTHS[color]:
        raise ImageFileError(path, f"unsupported PNG bit depth {depth} for colour type {color}")
    if comp != 0 or filt != 0 or interlace not in (0, 1):
        raise ImageFileError(path, "unsupported PNG compression, filter or interlace method")
    return _PngHeader(width, height, depth, color)


def _read_png(path: Path, limit: int) -> np.ndarray:
    """Check the IHDR against `limit` (reading 33 bytes), then the chunks, then decode with libpng.

    tRNS of a grey or RGB image is dropped (a mask or a normal map has no transparent colour;
    libpng would add an alpha channel), palettes become RGB (RGBA with tRNS), 1/2/4-bit grey
    is scaled to 8 bits, Adam7 interlacing is undone.
    """
    header = _png_header(path, _read_bytes(path, 33))
    _check_size(path, header.width, header.height, limit)
    data = _read_bytes(path)
    chunks = _png_chunks(path, data)
    for ctype, _ in chunks[1:]:
        if ctype[0:1].isupper() and ctype not in _KNOWN_CRITICAL:
            raise ImageFileError(path, f"PNG has unknown critical chunk {_chunk_name(ctype)}")
    if not any(ctype == b"IDAT" for ctype, _ in chunks):
        raise ImageFileError(path, "corrupt PNG (no image data)")
    if header.color_type in (0, 2) and any(ctype == b"tRNS" for ctype, _ in chunks):
        data = PNG_SIGNATURE + b"".join(_chunk(ctype, body) for ctype, body in chunks if ctype != b"tRNS")
    try:
        samples = imagecodecs.png_decode(data)
    except (RuntimeError, ValueError) as exc:  # imagecodecs.PngError is a RuntimeError
        raise ImageFileError(path, f"truncated or corrupt PNG ({_first_line(exc)})") from exc
    channels = _PNG_CHANNELS[header.color_type]
    if header.color_type == 3 and any(ctype == b"tRNS" for ctype, _ in chunks):
        channels = 4
    expected = (header.height, header.width) + ((channels,) if channels > 1 else ())
    if samples.shape != expected:
        raise ImageFileError(path, f"corrupt PNG (decoded {samples.shape}, the header says {expected})")
    top = np.float32(65535.0 if samples.dtype == np.uint16 else 255.0)
    return samples.astype(np.float32) / top


def _read_with_pillow(path: Path, fmt: str, limit: int) -> np.ndarray:
    """JPEG and other raster formats Pillow knows, as float32; the size is checked before loading."""
    with _pillow_open(path, fmt, limit) as im:
        try:
            im.load()
        except (OSError, SyntaxError, ValueError, EOFError) as exc:
            raise _pillow_error(path, fmt, exc) from exc
        return _pillow_to_array(path, im)


def _pillow_size(path: Path, fmt: str, limit: int) -> tuple[int, int]:
    with _pillow_open(path, fmt, limit) as im:
        return im.width, im.height


@contextlib.contextmanager
def _pillow_open(path: Path, fmt: str, limit: int) -> Iterator[Any]:
    """The image opened by Pillow (header only) once its size is within `limit`.

    Pillow refuses images of more than twice its own `MAX_IMAGE_PIXELS` when opening them, so
    the limit here is the smaller of the two, and both refusals read the same.
    """
    from PIL import Image

    if Image.MAX_IMAGE_PIXELS:
        limit = min(limit, 2 * int(Image.MAX_IMAGE_PIXELS))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            im = Image.open(path)
    except Image.DecompressionBombError as exc:
        size = re.search(r"\((\d+) pixels\)", str(exc))
        declared = f"{int(size.group(1)):,} pixels" if size else "too many pixels"
        raise ImageFileError(path, f"image is {declared}, more than the limit of {_limit_text(limit)}; "
                                   "not decoded") from exc
    except (OSError, SyntaxError, ValueError, EOFError) as exc:
        raise _pillow_error(path, fmt, exc) from exc
    with im:
        _check_size(path, im.width, im.height, limit)
        yield im


def _pillow_error(path: Path, fmt: str, exc: BaseException) -> ImageFileError:
    from PIL import UnidentifiedImageError

    if isinstance(exc, ImageFileError):
        return exc
    if isinstance(exc, UnidentifiedImageError):
        return ImageFileError(path, "a JPEG image Pillow cannot read" if fmt == "jpeg"
                              else "not an image (unrecognised format; expected PNG, JPEG or EXR)")
    kind = {"jpeg": "JPEG", "png": "PNG"}.get(fmt, "image")
    return ImageFileError(path, f"truncated or corrupt {kind} ({exc})")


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


def _read_exr(path: Path, limit: int) -> np.ndarray:
    """The header first (its data window against `limit`), then the pixels."""
    import OpenEXR

    image_size(path, limit)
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

    libpng encodes the pixels (its adaptive row filters, zlib level 6); `text` becomes tEXt
    chunks (iTXt for values that are not Latin-1) right after the IHDR.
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
    top = 65535 if depth == 16 else 255
    samples = np.rint(np.clip(a, 0.0, 1.0) * top).astype(np.uint16 if depth == 16 else np.uint8)
    chunks = b"".join(_text_chunk(name, key, value) for key, value in (text or {}).items())
    png = bytes(imagecodecs.png_encode(samples, level=6))
    ihdr_end = len(PNG_SIGNATURE) + 8 + 13 + 4
    return png[:ihdr_end] + chunks + png[ihdr_end:]


def _text_chunk(name: str, key: object, value: object) -> bytes:
    """tEXt for a Latin-1 value, else iTXt (UTF-8); the keyword is Latin-1, 1-79 characters."""
    key, value = str(key), str(value)
    try:
        keyword = key.encode("latin-1")
    except UnicodeEncodeError:
        keyword = b""
    if not 1 <= len(keyword) <= 79 or b"\x00" in keyword or "\x00" in value:
        raise ValueError(f"{name}: PNG text key {key!r} must be 1-79 Latin-1 characters, and neither it "
                         "nor its value may hold NUL")
    try:
        return _chunk(b"tEXt", keyword + b"\x00" + value.encode("latin-1"))
    except UnicodeEncodeError:
        return _chunk(b"iTXt", keyword + b"\x00\x00\x00\x00\x00" + value.encode("utf-8"))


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
        grouped = channels or {3: "RGB", 4: "RGBA"}.get(a.shape[2])
        if grouped is None or len(grouped) != a.shape[2]:
            raise ValueError(f"{path}: give {a.shape[2]} channel names to write a {a.shape} EXR")
        pixels = {grouped: a}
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
