"""Normal-to-height integration (SPEC §7): displacement maps from tangent-space normal maps.

Slopes are taken in the map's `(x right, y up)` frame (SPEC §1): `g = ℓ · (−n_x/n_z, −n_y/n_z)`
with `n_z` clamped to `MIN_NZ` and `ℓ` the texel size (world length per pixel; 1.0 gives
heights in pixels). Since `y` is up and row 0 is at the top, `∂h/∂row = −g_y`.

Methods (all linear in the slopes, all returning float32 heights with zero mean over each
4-connected component of the mask and 0 outside it — a height is only defined up to a
constant per piece of surface):

- `lsq` (default): least-squares Poisson `min Σ_e (h_j − h_i − f_e)²` over the 4-neighbour
  edges `e = (i, j)` with both texels inside the mask, `f_e` the edge-centred slope (mean of
  the two texels' slopes). No edge leaves the mask: natural (Neumann) boundaries. On the full
  rectangle the normal equations are the graph Laplacian, diagonalised exactly by the DCT-II
  (eigenvalues `4 − 2cos(πk/H) − 2cos(πl/W)`); on a general mask preconditioned CG on the
  masked Laplacian, preconditioned by that full-rectangle DCT solve (float32).
- `dm11` (Dmitriev & Makarov 2011): the depth-difference map (`g`, the height change across a
  texel along x and y) is integrated from every texel along `rays` rays spread over 360°
  (the primitive steps of a small integer stencil, weighted by the angle each covers), each
  `length` px long or stopped at the mask edge, and the estimates are averaged. Each ray
  gives `h(p) − h(end)`, so the result is `h(p)` minus the mean of `h` on a circle of radius
  `length`: detail narrower than about `length` is kept, larger shapes (the face's
  curvature, a tilt) are attenuated and a plane vanishes — a high-pass, as game
  displacement wants.
- `fft`: Frankot–Chellappa, the classical projection onto integrable fields by FFT. It
  assumes a periodic image, so non-periodic heights get errors at the borders; slopes
  outside the mask count as flat. Kept as the reference the benchmark compares with.

The `delta` height (what strokes added) is local: only the texels whose normals changed and a
`margin` around them (`DELTA_MARGIN_AT_1024`) are solved for, and the height is exactly 0
beyond. With `lsq` each connected piece of that window is a least-squares Poisson problem
with the same edges as above and a zero (Dirichlet) border where it meets the rest of the
mask, solved by CG preconditioned with the exact sine-transform (DST-I) solve of its bounding
box (a window the mask fills is solved in one step). A zero border is exact for a change
whose slopes integrate to zero across it, which a wrinkle's odd cross-section does; the
global solve instead spreads every non-integrable residue over the whole face and shifts it
by the change's mean. `dm11` deltas are local by construction (rays of `length`); only the
`fft` reference stays global. The delta's slopes are those of the output normals seen from
the input ones (`relative_normals`): strokes turn the input normals, and a mesh displaced
along its own normals feels the turn, not the difference of slopes against the smooth frame.
"""

from __future__ import annotations

import functools
import os

import numba
import numpy as np
import scipy.fft as sfft
from scipy import ndimage

METHODS = ("lsq", "dm11", "fft")
MIN_NZ = 0.05
"""Smallest `n_z` used as divisor: slopes are at most 1/MIN_NZ = 20 texel sizes per texel."""

DM11_RAYS = 16
DM11_LENGTH_AT_1024 = 64
"""Default ray length of `dm11` in pixels at N = 1024 (scaled with the map size)."""

DELTA_MARGIN_AT_1024 = 16.0
"""How far the local `delta` solve reaches beyond the changed texels, px at N = 1024."""

CHANGE_TOLERANCE = 1e-6
"""Normals that differ by less than this (per component) are unchanged by the strokes."""

_WORKERS = max(1, os.cpu_count() or 1)


# ----------------------------------------------------------------------------- slopes


def slopes(normals: np.ndarray, texel_size: float | np.ndarray = 1.0,
           mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals `(H, W, 3)` → depth-difference map `(g_x, g_y)` in `(x right, y up)`, float64.

    `g = ℓ · (−n_x/n_z, −n_y/n_z)` with `n_z ≥ MIN_NZ`: the height change across one texel
    along +x and along +y, in the units of `texel_size` (a scalar or an `(H, W)` map).
    Texels outside `mask` get zero slope.
    """
    n = np.asarray(normals)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"normals must be (H, W, 3), not {n.shape}")
    if not np.isfinite(n).all():
        raise ValueError("normals have NaN or infinite values")
    ell = _texel_size(texel_size, n.shape[:2])
    nz = np.maximum(n[..., 2].astype(np.float64), MIN_NZ)
    gx = -ell * n[..., 0] / nz
    gy = -ell * n[..., 1] / nz
    if mask is not None:
        outside = ~_mask(mask, n.shape[:2])
        gx[outside] = 0.0
        gy[outside] = 0.0
    return gx, gy


def _texel_size(texel_size, shape) -> np.ndarray | float:
    ell = np.asarray(texel_size, dtype=np.float64)
    if ell.ndim not in (0, 2) or (ell.ndim == 2 and ell.shape != tuple(shape)):
        raise ValueError(f"texel size must be a number or a {shape[0]}×{shape[1]} map, not shape {ell.shape}")
    if not (np.isfinite(ell).all() and (ell > 0).all()):
        raise ValueError("texel size must be positive and finite")
    return float(ell) if ell.ndim == 0 else ell


def _mask(mask, shape) -> np.ndarray:
    if mask is None:
        return np.ones(shape, dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape != tuple(shape):
        raise ValueError(f"mask is {m.shape[1]}×{m.shape[0]} but the map is {shape[1]}×{shape[0]}")
    return m


# ----------------------------------------------------------------------------- entry points


def integrate(normals: np.ndarray, mask: np.ndarray | None = None, texel_size: float | np.ndarray = 1.0,
              method: str = "lsq", **options) -> np.ndarray:
    """Height `(H, W)` float32 of a normal map (the `full` output of SPEC §7).

    Heights are in the units of `texel_size` (pixels for 1.0), zero-mean over each connected
    piece of `mask`, 0 outside it. `options` go to the method (`tol`, `max_iter` for lsq;
    `rays`, `length` for dm11).
    """
    m = None if mask is None else _mask(mask, np.shape(normals)[:2])
    gx, gy = slopes(normals, texel_size, m)
    return integrate_slopes(gx, gy, m, method, **options)


full_height = integrate
"""SPEC §7 `full`: the height of all detail of a normal map (the same as `integrate`)."""


def delta_height(output_normals: np.ndarray, input_normals: np.ndarray, mask: np.ndarray | None = None,
                 texel_size: float | np.ndarray = 1.0, method: str = "lsq", margin: float | None = None,
                 **options) -> np.ndarray:
    """Height of what the strokes added (SPEC §7 `delta`): the slope difference integrated locally.

    Exactly 0 further than `margin` px (default `DELTA_MARGIN_AT_1024`, scaled with the map)
    from every texel whose normal changed, for `lsq` and `dm11` (within `length` for dm11);
    `fft` integrates globally (see the module notes).
    """
    if np.shape(output_normals) != np.shape(input_normals):
        raise ValueError(f"output and input normal maps differ in size: {np.shape(output_normals)} and "
                         f"{np.shape(input_normals)}")
    m = _mask(mask, np.shape(output_normals)[:2])
    if method not in METHODS:
        raise ValueError(f"unknown height method {method!r}; expected one of {', '.join(METHODS)}")
    if not m.any():
        raise ValueError("the mask has no valid texels")
    out, base = np.asarray(output_normals), np.asarray(input_normals)
    if out.ndim != 3 or out.shape[2] != 3:
        raise ValueError(f"normals must be (H, W, 3), not {out.shape}")
    if not (np.isfinite(out).all() and np.isfinite(base).all()):
        raise ValueError("normals have NaN or infinite values")
    changed = m & (np.abs(out - base).max(axis=-1) > CHANGE_TOLERANCE)
    if not changed.any():
        return np.zeros(m.shape, dtype=np.float32)
    ell = _texel_size(texel_size, m.shape)
    turned = relative_normals(out[changed], base[changed])
    nz = np.maximum(turned[:, 2], MIN_NZ)
    gx, gy = np.zeros(m.shape), np.zeros(m.shape)
    scale = ell[changed] if np.ndim(ell) else ell
    gx[changed] = -scale * turned[:, 0] / nz
    gy[changed] = -scale * turned[:, 1] / nz
    if method == "fft":
        return frankot_chellappa(gx, gy, m)
    if method == "dm11":
        return dm11(gx, gy, m, zero_mean=False, **options)
    if margin is None:
        margin = DELTA_MARGIN_AT_1024 * max(m.shape) / 1024.0
    if not float(margin) >= 1.0:
        raise ValueError(f"delta margin must be at least 1 px, not {margin}")
    return local_lsq(gx, gy, m, changed, float(margin), **options)


def relative_normals(output_normals: np.ndarray, input_normals: np.ndarray) -> np.ndarray:
    """The output normals in the frame of the input ones: each turned by the smallest rotation
    that takes its input normal to +z.

    What strokes add, as the surface they were drawn on sees it: a displaced mesh moves along
    its own normal, and a slope measured against a tilted input would make a wrinkle's two
    walls differ by the tilt (`1/n_z²`), leaving a step across it that the height must carry.
    """
    out = np.asarray(output_normals, dtype=np.float64)
    base = np.asarray(input_normals, dtype=np.float64)
    base = base / np.maximum(np.linalg.norm(base, axis=-1, keepdims=True), 1e-12)
    nx, ny, nz = base[..., 0], base[..., 1], base[..., 2]
    k = 1.0 / np.maximum(1.0 + nz, 1e-9)
    x, y, z = out[..., 0], out[..., 1], out[..., 2]
    # Rotation about the axis n × z (Rodrigues with the axis unnormalised, c = n_z).
    return np.stack([x * (1.0 - k * nx * nx) - k * nx * ny * y - nx * z,
                     -k * nx * ny * x + y * (1.0 - k * ny * ny) - ny * z,
                     nx * x + ny * y + nz * z], axis=-1)


def integrate_slopes(gx: np.ndarray, gy: np.ndarray, mask: np.ndarray | None = None, method: str = "lsq",
                     **options) -> np.ndarray:
    """Height `(H, W)` float32 from a depth-difference map `(g_x, g_y)` (x right, y up)."""
    solvers = {"lsq": lsq, "dm11": dm11, "fft": frankot_chellappa}
    if method not in solvers:
        raise ValueError(f"unknown height method {method!r}; expected one of {', '.join(METHODS)}")
    gx = np.asarray(gx, dtype=np.float64)
    gy = np.asarray(gy, dtype=np.float64)
    if gx.ndim != 2 or gx.shape != gy.shape:
        raise ValueError(f"slopes must be two (H, W) arrays, not {gx.shape} and {gy.shape}")
    m = _mask(mask, gx.shape)
    if not m.any():
        raise ValueError("the mask has no valid texels")
    return solvers[method](gx, gy, m, **options)


def _zero_mean_per_component(h: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """float32 copy of `h` with zero mean over each 4-connected piece of `mask`, 0 outside."""
    if mask.all():
        return (h - h.mean()).astype(np.float32)
    labels, count = ndimage.label(mask)
    sums = np.bincount(labels.ravel(), weights=h.ravel(), minlength=count + 1)
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    means = sums / np.maximum(sizes, 1)
    means[0] = 0.0
    out = np.where(mask, h - means[labels], 0.0)
    return out.astype(np.float32)


# ----------------------------------------------------------------------------- lsq


def lsq(gx: np.ndarray, gy: np.ndarray, mask: np.ndarray, tol: float = 1e-5, max_iter: int = 300) -> np.ndarray:
    """Least-squares Poisson integration with natural boundaries (see the module notes).

    Full rectangle: exact DCT solve. Otherwise PCG until the residual is `tol` × the
    right-hand side's norm (1e-5 is well below the discretisation error of smooth data).
    """
    col_flux, row_flux = _edge_fluxes(gx, -gy)
    if mask.all():
        spectrum = sfft.dctn(_divergence(col_flux, row_flux), type=2, norm="ortho", workers=_WORKERS)
        spectrum /= _laplacian_eigenvalues(gx.shape, np.float64)
        spectrum[0, 0] = 0.0
        height = sfft.idctn(spectrum, type=2, norm="ortho", workers=_WORKERS, overwrite_x=True)
        return _zero_mean_per_component(height, mask)
    col_edges = mask[:, :-1] & mask[:, 1:]
    row_edges = mask[:-1, :] & mask[1:, :]
    rhs = _divergence(col_flux * col_edges, row_flux * row_edges)
    height = _pcg(rhs, mask, col_edges, row_edges, tol, max_iter)
    return _zero_mean_per_component(height, mask)


def _edge_fluxes(g_col: np.ndarray, g_row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slopes at the edges between horizontal `(H, W−1)` and vertical `(H−1, W)` neighbours."""
    return 0.5 * (g_col[:, :-1] + g_col[:, 1:]), 0.5 * (g_row[:-1, :] + g_row[1:, :])


def _divergence(col_flux: np.ndarray, row_flux: np.ndarray) -> np.ndarray:
    """Right-hand side `Dᵀ f` of the normal equations `Dᵀ D h = Dᵀ f` (zero flux outside)."""
    b = np.zeros((col_flux.shape[0], row_flux.shape[1]))
    b[:, :-1] -= col_flux
    b[:, 1:] += col_flux
    b[:-1, :] -= row_flux
    b[1:, :] += row_flux
    return b


@functools.lru_cache(maxsize=4)
def _laplacian_eigenvalues(shape: tuple[int, int], dtype) -> np.ndarray:
    """DCT-II eigenvalues of the Neumann graph Laplacian on an `shape` grid (DC set to 1)."""
    rows = 2.0 - 2.0 * np.cos(np.pi * np.arange(shape[0]) / shape[0])
    cols = 2.0 - 2.0 * np.cos(np.pi * np.arange(shape[1]) / shape[1])
    lam = rows[:, None] + cols[None, :]
    lam[0, 0] = 1.0
    lam = lam.astype(dtype)
    lam.setflags(write=False)
    return lam


def _pcg(rhs: np.ndarray, mask: np.ndarray, col_edges: np.ndarray, row_edges: np.ndarray,
         tol: float, max_iter: int) -> np.ndarray:
    """Solve the masked Laplacian system by CG preconditioned with the full-rectangle DCT solve.

    The system is singular (a constant per component) but consistent, which CG handles; the
    caller removes the constants.
    """
    lam = _laplacian_eigenvalues(rhs.shape, np.float32)
    x = np.zeros_like(rhs)
    r = rhs.copy()
    r32 = r.astype(np.float32)
    ap = np.empty_like(rhs)
    p = np.zeros_like(rhs)
    target = tol * float(np.sqrt(np.sum(rhs * rhs)))
    if target == 0.0:
        return x
    rz_old = 0.0
    for _ in range(max_iter):
        z32 = sfft.dctn(r32, type=2, norm="ortho", workers=_WORKERS, overwrite_x=True)
        z32 /= lam
        z32[0, 0] = 0.0
        z32 = sfft.idctn(z32, type=2, norm="ortho", workers=_WORKERS, overwrite_x=True)
        rz = _masked_dot(z32, r, mask)
        _next_direction(p, z32, mask, rz / rz_old if rz_old else 0.0)
        rz_old = rz
        alpha = rz / _laplacian_times(p, col_edges, row_edges, ap)
        if _step(x, r, p, ap, alpha, r32) <= target * target:
            break
    return x


def local_lsq(gx: np.ndarray, gy: np.ndarray, mask: np.ndarray, changed: np.ndarray, margin: float,
              tol: float = 1e-5, max_iter: int = 300) -> np.ndarray:
    """Least squares of the slopes on the texels within `margin` px of `changed`, 0 elsewhere.

    Each 4-connected piece of that window is solved on its own (see the module notes); a
    piece that meets no other mask texel (a whole UV island) has nothing to be zero against
    and gets zero mean instead.
    """
    window = np.zeros(mask.shape, dtype=bool)
    rows, cols = np.nonzero(changed)
    if len(rows) == 0:
        return np.zeros(mask.shape, dtype=np.float32)
    reach = int(np.ceil(margin))
    r0, r1 = max(int(rows.min()) - reach, 0), min(int(rows.max()) + reach + 1, mask.shape[0])
    c0, c1 = max(int(cols.min()) - reach, 0), min(int(cols.max()) + reach + 1, mask.shape[1])
    near = ndimage.distance_transform_edt(~changed[r0:r1, c0:c1]) <= margin
    window[r0:r1, c0:c1] = mask[r0:r1, c0:c1] & near
    labels, count = ndimage.label(window)
    height = np.zeros(mask.shape)
    rows, cols = mask.shape
    for k, box in enumerate(ndimage.find_objects(labels), start=1):
        r0, r1 = max(box[0].start - 1, 0), min(box[0].stop + 1, rows)
        c0, c1 = max(box[1].start - 1, 0), min(box[1].stop + 1, cols)
        frame = (slice(r0, r1), slice(c0, c1))
        inner = (slice(box[0].start - r0, box[0].stop - r0), slice(box[1].start - c0, box[1].stop - c0))
        piece = labels[frame] == k
        solved = _dirichlet_solve(gx[frame], gy[frame], mask[frame], piece, inner, tol, max_iter)
        height[frame][piece] = solved[piece]
    return height.astype(np.float32)


def _dirichlet_solve(gx: np.ndarray, gy: np.ndarray, mask: np.ndarray, piece: np.ndarray,
                     inner: tuple[slice, slice], tol: float, max_iter: int) -> np.ndarray:
    """Heights on `piece` with the masked edges of `lsq` and h = 0 on every other mask texel.

    The arrays are a frame one texel wider than the piece's box `inner` (where the map allows);
    CG is preconditioned by the DST-I solve on `inner` with zero beyond it.
    """
    col_edges = mask[:, :-1] & mask[:, 1:] & (piece[:, :-1] | piece[:, 1:])
    row_edges = mask[:-1, :] & mask[1:, :] & (piece[:-1, :] | piece[1:, :])
    col_flux, row_flux = _edge_fluxes(gx, -gy)
    rhs = _divergence(col_flux * col_edges, row_flux * row_edges) * piece
    x = np.zeros_like(rhs)
    target = tol * float(np.sqrt(np.sum(rhs * rhs)))
    if target == 0.0:
        return x
    lam = _dirichlet_eigenvalues((inner[0].stop - inner[0].start, inner[1].stop - inner[1].start)).astype(np.float32)
    r = rhs.copy()
    p = np.zeros_like(rhs)
    ap = np.empty_like(rhs)
    z = np.zeros_like(rhs)
    rz_old = 0.0
    for _ in range(max_iter):
        spectrum = sfft.dstn(r[inner].astype(np.float32), type=1, norm="ortho", workers=_WORKERS)
        spectrum /= lam
        z[inner] = sfft.idstn(spectrum, type=1, norm="ortho", workers=_WORKERS, overwrite_x=True)
        z *= piece
        rz = float(np.sum(z * r))
        p *= rz / rz_old if rz_old else 0.0
        p += z
        rz_old = rz
        alpha = rz / _dirichlet_times(p, col_edges, row_edges, piece, ap)
        x += alpha * p
        r -= alpha * ap
        if float(np.sum(r * r)) <= target * target:
            break
    touching = ndimage.binary_dilation(piece, structure=ndimage.generate_binary_structure(2, 1))
    if not (touching & mask & ~piece).any():
        x[piece] -= x[piece].mean()
    return x


@functools.lru_cache(maxsize=64)
def _dirichlet_eigenvalues(shape: tuple[int, int]) -> np.ndarray:
    """DST-I eigenvalues of the graph Laplacian on a `shape` grid with zeros beyond it."""
    rows = 2.0 - 2.0 * np.cos(np.pi * np.arange(1, shape[0] + 1) / (shape[0] + 1))
    cols = 2.0 - 2.0 * np.cos(np.pi * np.arange(1, shape[1] + 1) / (shape[1] + 1))
    lam = rows[:, None] + cols[None, :]
    lam.setflags(write=False)
    return lam


@numba.njit(cache=True)
def _dirichlet_times(p, col_edges, row_edges, piece, out):
    """`out = A p` on `piece` (0 elsewhere) for the Laplacian of the given edges with p = 0 off
    the piece; returns `pᵀ A p`."""
    rows, cols = p.shape
    total = 0.0
    for i in range(rows):
        for j in range(cols):
            if not piece[i, j]:
                out[i, j] = 0.0
                continue
            s = 0.0
            v = p[i, j]
            if j > 0 and col_edges[i, j - 1]:
                s += v - p[i, j - 1]
            if j < cols - 1 and col_edges[i, j]:
                s += v - p[i, j + 1]
            if i > 0 and row_edges[i - 1, j]:
                s += v - p[i - 1, j]
            if i < rows - 1 and row_edges[i, j]:
                s += v - p[i + 1, j]
            out[i, j] = s
            total += v * s
    return total


@numba.njit(cache=True, parallel=True)
def _laplacian_times(p, col_edges, row_edges, out):
    """`out = A p` for the masked graph Laplacian; returns `pᵀ A p`."""
    rows, cols = p.shape
    total = 0.0
    for i in numba.prange(rows):
        for j in range(cols):
            s = 0.0
            v = p[i, j]
            if j > 0 and col_edges[i, j - 1]:
                s += v - p[i, j - 1]
            if j < cols - 1 and col_edges[i, j]:
                s += v - p[i, j + 1]
            if i > 0 and row_edges[i - 1, j]:
                s += v - p[i - 1, j]
            if i < rows - 1 and row_edges[i, j]:
                s += v - p[i + 1, j]
            out[i, j] = s
            total += v * s
    return total


@numba.njit(cache=True, parallel=True)
def _masked_dot(z, r, mask):
    """`Σ z·r` over the mask."""
    total = 0.0
    for i in numba.prange(z.shape[0]):
        for j in range(z.shape[1]):
            if mask[i, j]:
                total += z[i, j] * r[i, j]
    return total


@numba.njit(cache=True, parallel=True)
def _next_direction(p, z, mask, beta):
    """`p = z + β p` inside the mask, 0 outside."""
    for i in numba.prange(p.shape[0]):
        for j in range(p.shape[1]):
            p[i, j] = z[i, j] + beta * p[i, j] if mask[i, j] else 0.0


@numba.njit(cache=True, parallel=True)
def _step(x, r, p, ap, alpha, r32):
    """`x += α p`, `r −= α A p` (and its float32 copy); returns `|r|²`."""
    total = 0.0
    for i in numba.prange(x.shape[0]):
        for j in range(x.shape[1]):
            x[i, j] += alpha * p[i, j]
            v = r[i, j] - alpha * ap[i, j]
            r[i, j] = v
            r32[i, j] = v
            total += v * v
    return total


# ----------------------------------------------------------------------------- dm11


def dm11(gx: np.ndarray, gy: np.ndarray, mask: np.ndarray, rays: int = DM11_RAYS,
         length: float | None = None, zero_mean: bool = True) -> np.ndarray:
    """Dmitriev–Makarov ray integration (see the module notes).

    The rays follow the primitive integer steps of a (2r+1)² stencil — 8, 16, 32 or 48
    directions, within 4° of even spacing for 16 — so every ray visits texel centres and its
    integral is a difference of prefix sums along its line: O(rays · N²) for any `length`.
    Each direction is weighted by the angle it covers, so the average approximates the mean
    over a circle. `length` is in pixels (default 64 px at N = 1024, scaled with the map).
    Without `zero_mean` the heights are left as the rays give them: exactly 0 where every
    ray crosses zero slopes only (what `delta_height` wants).
    """
    stencil, weights = _ray_stencil(int(rays))
    if length is None:
        length = DM11_LENGTH_AT_1024 * max(gx.shape) / 1024.0
    if not float(length) >= 1.0:
        raise ValueError(f"dm11 ray length must be at least 1 px, not {length}")
    g_col, g_row = gx, -gy
    total = np.zeros(gx.shape)
    used = np.zeros(gx.shape)
    for (dc, dr), weight in zip(stencil, weights):
        steps = max(1, int(round(float(length) / np.hypot(dc, dr))))
        rise = g_col * dc + g_row * dr
        _ray_rises(rise, mask, dc, dr, steps, weight, total, used)
        backward = np.ascontiguousarray(-rise[::-1, ::-1])
        _ray_rises(backward, np.ascontiguousarray(mask[::-1, ::-1]), dc, dr, steps, weight,
                   total[::-1, ::-1], used[::-1, ::-1])
    height = np.divide(total, used, out=np.zeros_like(total), where=used > 0)
    if not zero_mean:
        return np.where(mask, height, 0.0).astype(np.float32)
    return _zero_mean_per_component(height, mask)


@functools.lru_cache(maxsize=8)
def _ray_stencil(rays: int) -> tuple[tuple[tuple[int, int], ...], tuple[float, ...]]:
    """Half of the ray steps `(d_col, d_row)` (the other half is their negation) and the
    angle each full direction covers, normalised so the weights of all rays sum to 1."""
    for radius in range(1, 5):
        steps = [(a, b) for a in range(-radius, radius + 1) for b in range(-radius, radius + 1)
                 if (a, b) != (0, 0) and np.gcd(a, b) == 1]
        if len(steps) == rays:
            break
    else:
        raise ValueError(f"dm11 rays must be 8, 16, 32 or 48, not {rays}")
    half = sorted((a, b) for a, b in steps if b > 0 or (b == 0 and a > 0))
    angles = np.sort(np.arctan2([b for _, b in steps], [a for a, _ in steps]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
    cover = dict(zip(np.round(angles, 9), 0.5 * (gaps + np.roll(gaps, 1)) / (2 * np.pi)))
    return tuple(half), tuple(float(cover[round(float(np.arctan2(b, a)), 9)]) for a, b in half)


@numba.njit(cache=True, parallel=True)
def _ray_rises(rise, mask, dc, dr, steps, weight, total, used):
    """Add `weight · (h(p) − h(p − n·d))` to `total` for the ray from every texel p back along
    the step d = (dc, dr), n = min(steps, valid texels behind p), and `weight` to `used`.

    `rise` is the height change per step d at each texel; a step's change is the mean of its
    two ends (trapezoid rule). Prefix sums along each line of steps give every ray in O(1).
    Needs dr > 0, or dr == 0 and dc > 0, so that p − d is visited before p.
    """
    rows, cols = rise.shape
    prefix = np.zeros((rows, cols))
    run = np.zeros((rows, cols), dtype=np.int64)
    if dr == 0:
        for i in numba.prange(rows):
            for j in range(cols):
                _ray_texel(rise, mask, prefix, run, i, j, dc, dr, steps, weight, total, used)
    else:
        for i in range(rows):
            for j in numba.prange(cols):
                _ray_texel(rise, mask, prefix, run, i, j, dc, dr, steps, weight, total, used)


@numba.njit(cache=True, inline="always")
def _ray_texel(rise, mask, prefix, run, i, j, dc, dr, steps, weight, total, used):
    """One texel of `_ray_rises`: extend the prefix sum of its line and read off its ray."""
    if not mask[i, j]:
        return
    qi = i - dr
    qj = j - dc
    if 0 <= qi and 0 <= qj < rise.shape[1] and mask[qi, qj]:
        prefix[i, j] = prefix[qi, qj] + 0.5 * (rise[i, j] + rise[qi, qj])
        run[i, j] = run[qi, qj] + 1
    n = min(steps, run[i, j])
    if n > 0:
        total[i, j] += weight * (prefix[i, j] - prefix[i - n * dr, j - n * dc])
        used[i, j] += weight


# ----------------------------------------------------------------------------- fft


def frankot_chellappa(gx: np.ndarray, gy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Frankot–Chellappa: the height whose periodic Fourier gradient best fits `(g_x, g_y)`."""
    rows, cols = gx.shape
    g_col = np.where(mask, gx, 0.0)
    g_row = np.where(mask, -gy, 0.0)
    w_row = 2.0 * np.pi * sfft.fftfreq(rows)[:, None]
    w_col = 2.0 * np.pi * sfft.rfftfreq(cols)[None, :]
    denom = w_row * w_row + w_col * w_col
    denom[0, 0] = 1.0
    spectrum = (-1j * w_col * sfft.rfft2(g_col, workers=_WORKERS)
                - 1j * w_row * sfft.rfft2(g_row, workers=_WORKERS)) / denom
    spectrum[0, 0] = 0.0
    height = sfft.irfft2(spectrum, s=(rows, cols), workers=_WORKERS)
    return _zero_mean_per_component(height, mask)
