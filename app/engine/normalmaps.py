"""Tangent-space normal maps and height (displacement) maps in the SPEC §1 conventions.

Normals are `(N, N, 3)` float32 unit vectors with `x = +u` (image right), `y = +v` (image
up), `z` outward — "OpenGL" maps; DirectX (−Y) maps are converted with `flip_green`. Each
map comes with an `(N, N)` bool mask of valid texels; texels outside the mask hold (0, 0, 1).

Decisions:
- Integer files (PNG, JPEG) store `c = (n + 1) / 2` and are decoded as `n = 2c − 1`. EXR
  (float) files are assumed to store the vector components directly, in [−1, 1]; values
  outside that range are refused rather than guessed at.
- A map written by Wrinkle Studio carries its mask (`MASK_TEXT_KEY` text chunk of a PNG,
  `MASK_EXR_ATTRIBUTE` of an EXR, see `mask_to_text`): its texels outside the mask hold
  padding and the flat normal, which a reader cannot tell from the surface, so the stored
  mask is the mask.
- Other maps: texels whose three stored channels are exactly zero (black, or the zero vector
  in an EXR) are the padding that some bakers leave around UV islands: they are outside the
  mask, not an error. Black can never encode a unit normal, so the rule is unambiguous. With
  a fourth (alpha) channel, alpha = 0 is outside the mask too.
- NaN or infinite values anywhere, and texels inside the mask whose vector is shorter than
  `MIN_LENGTH` (no usable direction, e.g. mid-grey), refuse the whole map (SPEC §10).
  Other lengths are renormalized: JPEG and 8-bit quantization leave many a little off 1.
- Texels with z ≤ 0 are kept as they are (a few occur in real baked maps); consumers that
  divide by n_z clamp it.
"""

from __future__ import annotations

import base64
import binascii
import math
import os
import zlib

import numpy as np
from scipy import sparse

from app.engine import conventions
from app.engine.imagefiles import ImageFileError, image_format, read_exr_header, read_image, read_png_text

MIN_LENGTH = 0.01
"""Decoded vectors shorter than this (inside the mask) have no reliable direction."""

DIRECT_TOLERANCE = 0.01
"""Slack on the [−1, 1] range of EXR components (half-float rounding of unit vectors)."""

UNIT_TOLERANCE = 0.25
FACING_Z = 0.25
MIN_NORMAL_FRACTION = 0.5
"""A normal-map file is refused when fewer than this fraction of its texels (inside its mask)
decode to vectors of length 1 ± `UNIT_TOLERANCE` facing out (z > `FACING_Z`): real maps, JPEG
ones included, have all of them (Lee Perry-Smith's: 100 %); an albedo, a photo or a grey image
in RGB have a few percent (its albedo: 1 %)."""
COLOUR_TOLERANCE = 0.08
MAX_COLOURED_FRACTION = 0.2
"""A height-map file is refused when more than this fraction of its pixels have channels
further apart than `COLOUR_TOLERANCE`: a colour image, not a grey height saved as RGB."""

MASK_TEXT_KEY = "normal:mask"
MASK_EXR_ATTRIBUTE = "normalMask"
"""Where a written normal map keeps its mask (a PNG text chunk, an EXR string attribute)."""

_FLAT = np.array([0.0, 0.0, 1.0], dtype=np.float32)


# ----------------------------------------------------------------------------- decoding


def decode_normal_map(rgb: np.ndarray, flip_green: bool = False, source: str = "<array>",
                      encoding: str = "unorm") -> tuple[np.ndarray, np.ndarray]:
    """Stored texels → (unit normals `(N, N, 3)` float32, valid mask `(N, N)` bool).

    `rgb` is `(N, N, C)` with C ≥ 3 (a 4th channel is alpha). `encoding` is "unorm" (values
    in [0, 1] holding `(n + 1) / 2`; integer dtypes are always this, scaled by their maximum)
    or "direct" (float components in [−1, 1], as EXR files store them). `flip_green`
    converts a DirectX (−Y) map to OpenGL (+Y). `source` names the file in error messages.
    """
    a = np.asarray(rgb)
    _check_normal_shape(a, source)
    if np.issubdtype(a.dtype, np.integer):
        a = a.astype(np.float32) / np.float32(np.iinfo(a.dtype).max)
        encoding = "unorm"
    if encoding not in ("unorm", "direct"):
        raise ValueError(f"encoding must be 'unorm' or 'direct', not {encoding!r}")
    stored = np.asarray(a[..., :3], dtype=np.float32)
    alpha = np.asarray(a[..., 3], dtype=np.float32) if a.shape[2] >= 4 else None

    finite = np.isfinite(stored).all(axis=-1)
    if alpha is not None:
        finite &= np.isfinite(alpha)
    if not finite.all():
        raise ImageFileError(source, f"normal map has NaN or infinite values in "
                                     f"{_count_where(~finite)}")

    lo, hi = float(stored.min()), float(stored.max())
    if encoding == "unorm":
        if lo < 0.0 or hi > 1.0:
            raise ImageFileError(source, f"normal map values span [{lo:.4g}, {hi:.4g}]; "
                                         "expected [0, 1] for an encoded map")
        vectors = 2.0 * stored - 1.0
    else:
        if lo < -1.0 - DIRECT_TOLERANCE or hi > 1.0 + DIRECT_TOLERANCE:
            raise ImageFileError(source, f"normal map components span [{lo:.4g}, {hi:.4g}]; "
                                         "expected vector components in [-1, 1]")
        vectors = stored

    mask = np.any(stored != 0.0, axis=-1)
    if alpha is not None:
        mask &= alpha > 0.0
    length = np.sqrt(np.einsum("ijk,ijk->ij", vectors, vectors))
    short = mask & (length < MIN_LENGTH)
    if short.any():
        raise ImageFileError(source, f"normal map has zero-length normals (shorter than "
                                     f"{MIN_LENGTH}) in {_count_where(short)}")
    if not mask.any():
        raise ImageFileError(source, "normal map has no valid texels (all black or transparent)")

    normals = np.where(mask[..., None], vectors / np.where(mask, length, 1.0)[..., None], _FLAT)
    normals = normals.astype(np.float32, copy=False)
    if flip_green:
        normals = conventions.flip_green(normals)
    return normals, mask


def encode_normal_map(normals: np.ndarray, mask: np.ndarray | None = None,
                      flip_green: bool = False) -> np.ndarray:
    """Unit normals → stored values `(N, N, 3)` float32 in [0, 1] (inverse of decode).

    Texels outside `mask` are written black, which `decode_normal_map` reads back as outside
    the mask. `flip_green` writes a DirectX (−Y) map.
    """
    n = np.asarray(normals, dtype=np.float32)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"normals must be (N, N, 3), not {n.shape}")
    if flip_green:
        n = conventions.flip_green(n)
    rgb = np.clip((n + 1.0) * 0.5, 0.0, 1.0).astype(np.float32)
    if mask is not None:
        rgb[~np.asarray(mask, dtype=bool)] = 0.0
    return rgb


def load_normal_map(path: str | os.PathLike, size: int | None = None, flip_green: bool = False,
                    encoding: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a normal-map image (PNG/JPEG/EXR) → (normals, mask), resampled to `size`.

    `encoding` defaults to "direct" for EXR and "unorm" otherwise (see the module notes). The
    mask is the one stored in the file when it has one, else black (or transparent) texels. A
    file most of whose texels are not unit vectors facing out (`normal_like_fraction` below
    `MIN_NORMAL_FRACTION`: an albedo, a photo) is refused.
    Shrinking averages areas, growing interpolates linearly (see `resample`). Only valid
    texels contribute; a resampled texel is valid when at least half of its footprint is,
    and is renormalized.
    """
    fmt = image_format(path)
    values = read_image(path)
    if encoding is None:
        encoding = "direct" if fmt == "exr" else "unorm"
    stored = stored_mask(path, values.shape[:2])
    if _checkable(values, encoding) and (stored is None or stored.any()):  # else decoding says what is wrong
        fraction = normal_like_fraction(values, encoding, stored)
        if fraction < MIN_NORMAL_FRACTION:  # (False for NaN: an all-black map is refused below)
            raise ImageFileError(path, f"not a tangent-space normal map: {fraction:.0%} of its texels decode to unit "
                                       "vectors facing out (+z), not most (a colour texture or a photo? a grey "
                                       "height map is read as a displacement map)")
    normals, mask = decode_normal_map(values, flip_green=flip_green, source=str(path),
                                      encoding=encoding)
    if stored is not None:
        mask = mask & stored
        if not mask.any():
            raise ImageFileError(path, "normal map's stored mask selects no texel")
        normals[~mask] = _FLAT
    if size is None or int(size) == normals.shape[0]:
        return normals, mask
    return resample_normals(normals, mask, _check_size(size))


def _checkable(values: np.ndarray, encoding: str) -> bool:
    """Whether an image is finite RGB(A) within its encoding's range (what `decode_normal_map` checks)."""
    if values.ndim != 3 or values.shape[2] < 3:
        return False
    rgb = values[..., :3]
    if not np.isfinite(rgb).all():
        return False
    low, high = (0.0, 1.0) if encoding == "unorm" else (-1.0 - DIRECT_TOLERANCE, 1.0 + DIRECT_TOLERANCE)
    return bool(rgb.min() >= low and rgb.max() <= high)


def _sample(values: np.ndarray, limit: int = 1 << 20) -> tuple[np.ndarray, tuple[slice, slice]]:
    """Every k-th row and column of an image, k chosen so that at most about `limit` texels remain."""
    step = max(1, int(math.ceil(math.sqrt(values.shape[0] * values.shape[1] / limit))))
    window = (slice(None, None, step), slice(None, None, step))
    return values[window], window


def normal_like_fraction(values: np.ndarray, encoding: str = "unorm", mask: np.ndarray | None = None) -> float:
    """The fraction of an image's texels (inside `mask`; else those not black) that decode to
    vectors of length 1 ± `UNIT_TOLERANCE` facing out (z > `FACING_Z`): about 1 for a normal
    map, a few percent for a colour texture or a photo; 0 for fewer than three channels, NaN
    when no texel is inside (nothing to judge)."""
    a = np.asarray(values)
    if a.ndim != 3 or a.shape[2] < 3:
        return 0.0
    sample, window = _sample(a[..., :3])
    sample = sample.astype(np.float32)
    vectors = 2.0 * sample - 1.0 if encoding == "unorm" else sample
    inside = np.any(sample != 0.0, axis=-1) if mask is None else np.asarray(mask, dtype=bool)[window]
    if not inside.any():
        return float("nan")
    length = np.linalg.norm(vectors[inside], axis=-1)
    good = (np.abs(length - 1.0) <= UNIT_TOLERANCE) & (vectors[inside][:, 2] > FACING_Z)
    return float(good.mean())


def coloured_fraction(values: np.ndarray) -> float:
    """The fraction of an image's pixels whose R, G, B lie further apart than `COLOUR_TOLERANCE`
    (0 for a grey image, however it is stored)."""
    a = np.asarray(values)
    if a.ndim != 3 or a.shape[2] < 3:
        return 0.0
    sample, _ = _sample(a[..., :3])
    return float(((sample.max(axis=-1) - sample.min(axis=-1)) > COLOUR_TOLERANCE).mean())


def mask_to_text(mask: np.ndarray) -> str:
    """A mask as text for a file's metadata: `"<rows>x<cols>:zlib-base64:<packed bits>"`."""
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"a mask must be (N, N), not {m.shape}")
    packed = zlib.compress(np.packbits(m, axis=None).tobytes(), 9)
    return f"{m.shape[0]}x{m.shape[1]}:zlib-base64:{base64.b64encode(packed).decode('ascii')}"


def mask_from_text(text: str, shape: tuple[int, int], source: str = "<text>") -> np.ndarray:
    """Inverse of `mask_to_text`, checked against the image's `shape`."""
    try:
        size, encoding, data = str(text).split(":", 2)
        rows, cols = (int(x) for x in size.split("x"))
        if encoding != "zlib-base64":
            raise ValueError(encoding)
        bits = np.frombuffer(zlib.decompress(base64.b64decode(data, validate=True)), dtype=np.uint8)
        mask = np.unpackbits(bits, count=rows * cols).reshape(rows, cols).astype(bool)
    except (ValueError, TypeError, zlib.error, binascii.Error) as exc:
        raise ImageFileError(source, f"unreadable stored mask ({type(exc).__name__})") from exc
    if mask.shape != tuple(shape):
        raise ImageFileError(source, f"stored mask is {cols}×{rows} but the image is {shape[1]}×{shape[0]}")
    return mask


def stored_mask(path: str | os.PathLike, shape: tuple[int, int]) -> np.ndarray | None:
    """The mask a written normal map keeps in its metadata (see the module notes), or None."""
    fmt = image_format(path)
    if fmt == "png":
        text = read_png_text(path).get(MASK_TEXT_KEY)
    elif fmt == "exr":
        text = read_exr_header(path).get(MASK_EXR_ATTRIBUTE)
    else:
        return None
    return None if text is None else mask_from_text(text, shape, str(path))


def resample_normals(normals: np.ndarray, mask: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Resample unit normals and their mask to `size`, averaging valid texels only."""
    weight = np.asarray(mask, dtype=np.float32)
    stack = np.concatenate([normals * weight[..., None], weight[..., None]], axis=-1)
    out = resample(stack, size)
    coverage = out[..., 3]
    vectors = out[..., :3]
    length = np.sqrt(np.einsum("ijk,ijk->ij", vectors, vectors))
    new_mask = (coverage >= 0.5) & (length > 1e-6)
    safe = np.where(new_mask, length, 1.0)[..., None]
    result = np.where(new_mask[..., None], vectors / safe, _FLAT).astype(np.float32)
    return result, new_mask


# ----------------------------------------------------------------------------- heights


def load_height_map(path: str | os.PathLike, size: int | None = None) -> np.ndarray:
    """Read a height/displacement image → `(N, N)` float32 in grey units, resampled to `size`.

    Integer images give [0, 1]; EXR values are kept as stored. RGB images are turned into
    grey by the plain mean of R, G, B (height maps saved as RGB repeat the value in each
    channel; perceptual luminance weights have no meaning for heights); alpha is ignored. A
    colour image (`coloured_fraction` above `MAX_COLOURED_FRACTION`) or a normal map is refused.
    """
    values = read_image(path)
    if values.ndim == 3 and values.shape[2] >= 3:
        if normal_like_fraction(values) >= 0.9:
            raise ImageFileError(path, "looks like a tangent-space normal map (its texels decode to unit vectors "
                                       "facing out), not a grey height map: read it as a normal map")
        coloured = coloured_fraction(values)
        if coloured > MAX_COLOURED_FRACTION:
            raise ImageFileError(path, f"a colour image ({coloured:.0%} of its pixels coloured), not a grey "
                                       "height map")
    if values.ndim == 3:
        values = values[..., 0] if values.shape[2] < 3 else values[..., :3].mean(axis=-1)
    if values.shape[0] != values.shape[1]:
        raise ImageFileError(path, f"height map is {values.shape[1]}×{values.shape[0]}; maps must be square")
    if not np.isfinite(values).all():
        raise ImageFileError(path, f"height map has NaN or infinite values in {_count_where(~np.isfinite(values))}")
    height = values.astype(np.float32, copy=False)
    if size is None or int(size) == height.shape[0]:
        return height
    return resample(height[..., None], _check_size(size))[..., 0]


def height_to_normals(height: np.ndarray, strength_px: float, mask: np.ndarray | None = None) -> np.ndarray:
    """Heights (grey units) × `strength_px` (pixels of this map) → unit normals `(N, N, 3)`.

    `n = normalize(−∂h/∂x, −∂h/∂y, 1)` with x = +u (column) and y = +v (up, so
    ∂h/∂y = −∂h/∂row). Central differences, one-sided at borders and where a neighbour is
    outside `mask` (no difference reaches across the mask edge); texels outside `mask`, or
    with no valid neighbour along an axis, get 0 slope along it (outside: (0, 0, 1)).
    """
    h = np.asarray(height, dtype=np.float64)
    if h.ndim != 2:
        raise ValueError(f"height must be (N, N), not {h.shape}")
    if not np.isfinite(h).all():
        raise ValueError("height has NaN or infinite values")
    h = h * float(strength_px)
    valid = np.ones(h.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    dh_dcol = _masked_derivative(h, valid)
    dh_drow = _masked_derivative(h.T, valid.T).T
    dh_dx, dh_dy = dh_dcol, -dh_drow
    n = np.stack([-dh_dx, -dh_dy, np.ones_like(h)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[~valid] = _FLAT
    return n.astype(np.float32)


def _masked_derivative(h: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """∂h/∂col: central where both neighbours are valid, else one-sided, else 0."""
    step = h[:, 1:] - h[:, :-1]
    step_ok = valid[:, 1:] & valid[:, :-1]
    fwd = np.zeros_like(h)
    bwd = np.zeros_like(h)
    fwd_ok = np.zeros(h.shape, dtype=bool)
    bwd_ok = np.zeros(h.shape, dtype=bool)
    fwd[:, :-1], fwd_ok[:, :-1] = step, step_ok
    bwd[:, 1:], bwd_ok[:, 1:] = step, step_ok
    both = fwd_ok & bwd_ok
    return np.where(both, 0.5 * (fwd + bwd), np.where(fwd_ok, fwd, np.where(bwd_ok, bwd, 0.0)))


# ----------------------------------------------------------------------------- helpers


def resample(stack: np.ndarray, size: int) -> np.ndarray:
    """Resample a square `(S, S, C)` float array to `(size, size, C)` float32.

    Shrinking averages areas: each output texel is the mean of the source area it covers
    (k×k blocks for an integer factor k, fractional overlaps otherwise), so nothing aliases.
    Growing interpolates linearly between texel centres, the same as
    `scipy.ndimage.zoom(order=1, grid_mode=True, mode="nearest")` (pixel-area-aligned grids,
    matching u = (col + 0.5) / N) but separable and several times faster.
    """
    a = np.asarray(stack, dtype=np.float32)
    src = a.shape[0]
    if size == src:
        return a
    if src % size == 0:
        k = src // size
        return a.reshape(size, k, size, k, a.shape[2]).mean(axis=(1, 3), dtype=np.float32)
    weights = _resample_matrix(src, size)
    rows_done = (weights @ a.reshape(src, -1)).reshape(size, src, a.shape[2])
    cols_done = (weights @ rows_done.transpose(1, 0, 2).reshape(src, -1)).reshape(size, size, a.shape[2])
    return np.ascontiguousarray(cols_done.transpose(1, 0, 2), dtype=np.float32)


def _resample_matrix(src: int, size: int) -> sparse.csr_matrix:
    """`(size, src)` weights of the 1D resampling used by `resample` (rows sum to 1)."""
    factor = src / size
    rows, cols, vals = [], [], []
    if factor > 1.0:
        for j in range(size):
            lo, hi = j * factor, (j + 1) * factor
            for i in range(int(math.floor(lo)), min(int(math.ceil(hi)), src)):
                overlap = min(i + 1.0, hi) - max(float(i), lo)
                if overlap > 0.0:
                    rows.append(j)
                    cols.append(i)
                    vals.append(overlap / factor)
    else:
        x = np.clip((np.arange(size) + 0.5) * factor - 0.5, 0.0, src - 1.0)
        i0 = np.floor(x).astype(np.int64)
        i1 = np.minimum(i0 + 1, src - 1)
        w1 = x - i0
        rows = np.concatenate([np.arange(size), np.arange(size)])
        cols = np.concatenate([i0, i1])
        vals = np.concatenate([1.0 - w1, w1])
    matrix = sparse.csr_matrix((np.asarray(vals, dtype=np.float64), (rows, cols)), shape=(size, src))
    return matrix.astype(np.float32)


def _check_normal_shape(a: np.ndarray, source: str) -> None:
    if a.ndim == 2 or (a.ndim == 3 and a.shape[2] < 3):
        raise ImageFileError(source, f"image has {1 if a.ndim == 2 else a.shape[2]} channel(s); "
                                     "a normal map needs 3 (RGB)")
    if a.ndim != 3:
        raise ImageFileError(source, f"array of shape {a.shape} is not an image")
    if a.shape[0] != a.shape[1]:
        raise ImageFileError(source, f"normal map is {a.shape[1]}×{a.shape[0]}; maps must be square")
    if a.shape[0] == 0:
        raise ImageFileError(source, "normal map is empty")


def _check_size(size: int) -> int:
    n = int(size)
    if n <= 0 or n != size:
        raise ValueError(f"map size must be a positive integer, not {size!r}")
    return n


def _count_where(bad: np.ndarray) -> str:
    rows, cols = np.nonzero(bad)
    count = rows.size
    return f"{count} texel{'s' if count != 1 else ''} (first at row {rows[0]}, column {cols[0]})"
