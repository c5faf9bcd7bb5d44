"""PNG reading and writing through libpng (imagecodecs) at the sizes the exports use, beside
zlib alone on the same bytes as the reference: decompressing the file's image data for a read,
compressing the unfiltered rows at the same level for a write. The ratio is what row filtering,
sample conversion and chunk handling add to the compression itself.

The image is a normal-map-like 16-bit RGB (smooth tilts plus faint noise, as the exports
write) and its first channel as a 16-bit grey height map; `png_*_refuse_bomb` times the
refusal of a 30000² PNG from its IHDR (reference: reading the same 33 bytes).
"""

from __future__ import annotations

import struct
import tempfile
import zlib
from pathlib import Path
from typing import Iterator

import numpy as np

from benchmarks.harness import Figure, median_time, wanted

SIZE = 2048


def normal_map_like(size: int) -> np.ndarray:
    """`(N, N, 3)` floats in [0, 1]: two slow waves, a constant blue and ±0.002 noise."""
    rng = np.random.default_rng(0)
    u = np.linspace(0.0, 1.0, size)
    red = 0.5 + 0.2 * np.sin(8 * u)[None, :] * np.ones((size, 1))
    green = 0.5 + 0.2 * np.cos(6 * u)[:, None] * np.ones((1, size))
    rgb = np.stack([red, green, np.full((size, size), 0.9)], axis=-1)
    return np.clip(rgb + rng.normal(0.0, 0.002, rgb.shape), 0.0, 1.0)


def _idat(data: bytes) -> bytes:
    pos, out = 8, []
    while pos < len(data):
        length, ctype = struct.unpack(">I4s", data[pos:pos + 8])
        if ctype == b"IDAT":
            out.append(data[pos + 8:pos + 8 + length])
        pos += 12 + length
    return b"".join(out)


def run(select: list[str]) -> Iterator[Figure]:
    from app.engine import imagefiles

    rgb = normal_map_like(SIZE)
    with tempfile.TemporaryDirectory() as folder:
        for kind, image in (("rgb16", rgb), ("grey16", rgb[..., 0])):
            name = f"png_{kind}_{SIZE}"
            if not any(wanted(f"{name}_{op}", select) for op in ("write", "read")):
                continue
            path = Path(folder) / f"{kind}.png"
            rows = np.rint(image * 65535).astype(">u2").tobytes()
            write = median_time(lambda: imagefiles.write_png16(path, image), repeat=3)
            compress = median_time(lambda: zlib.compress(rows, 6), repeat=3)
            size_mb = path.stat().st_size / 1e6
            yield Figure(f"{name}_write", write, "s", compress, None,
                         note=f"reference: zlib level 6 of the raw rows; file {size_mb:.1f} MB")
            stream = _idat(path.read_bytes())
            read = median_time(lambda: imagefiles.read_image(path), repeat=5)
            inflate = median_time(lambda: zlib.decompress(stream), repeat=5)
            yield Figure(f"{name}_read", read, "s", inflate, None,
                         note="reference: zlib decompression of the file's image data")
        name = "png_refuse_bomb"
        if wanted(name, select):
            bomb = Path(folder) / "bomb.png"
            ihdr = struct.pack(">IIBBBBB", 30000, 30000, 8, 0, 0, 0, 0)
            chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
            bomb.write_bytes(imagefiles.PNG_SIGNATURE + chunk)

            def refuse() -> None:
                try:
                    imagefiles.read_image(bomb)
                except imagefiles.ImageFileError:
                    return
                raise AssertionError("the 30000² PNG was not refused")

            def read_header() -> bytes:
                with open(bomb, "rb") as fh:
                    return fh.read(33)

            yield Figure(name, median_time(refuse, repeat=20) * 1e3, "ms",
                         median_time(read_header, repeat=20) * 1e3, None,
                         note="30000² declared; reference: opening the file and reading its 33-byte header")
