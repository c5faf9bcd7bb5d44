"""Multi-scale detail maps (paper §4.2, Eq. 1; SPEC §4.1–4.2).

`n_0 = n`, `n_s = normalize(G_σs * n)` by mask-aware normalized convolution, then per scale
`Δn_s = R_s (n_{s-1} − n_s)` with `R_s` the minimal rotation taking `n_s` to `z`; `v_s` is
the normalized xy part of `Δn_s` (zero where it vanishes) and `Θ_s` the angle between
`n_s` and `n_{s-1}`. `v_s` points towards the center-line of a furrow from both sides.
"""

from __future__ import annotations

import dataclasses
from typing import Iterator

import numba
import numpy as np
import scipy.fft

TRUNCATE = 4.0
"""Gaussian kernels are cut at `TRUNCATE·σ` (rounded like SciPy's `gaussian_filter`)."""


def kernel_radius(sigma: float) -> int:
    """Half-width of the sampled Gaussian of standard deviation `sigma` (SciPy's rule)."""
    return int(TRUNCATE * float(sigma) + 0.5)


def _kernel_spectrum(length: int, sigma: float, half: bool) -> np.ndarray:
    """Real DFT of a normalized, truncated, sampled Gaussian laid circularly on `length`."""
    radius = kernel_radius(sigma)
    k = np.zeros(length, dtype=np.float64)
    x = np.arange(-radius, radius + 1)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    k[x % length] = g / g.sum()
    spectrum = np.fft.rfft(k) if half else np.fft.fft(k)
    return spectrum.real.astype(np.float32)


class GaussianStack:
    """Gaussian smoothing of one multi-channel image at many σ, by FFT.

    The image is zero-padded by the largest kernel radius, so the result equals a direct
    convolution with zero outside the image (SciPy's `mode="constant"`), and the cost does
    not grow with σ. The forward transform is computed once and shared by every σ.
    """

    def __init__(self, image: np.ndarray, max_sigma: float, workers: int = -1) -> None:
        image = np.asarray(image, dtype=np.float32)
        if image.ndim == 2:
            image = image[..., None]
        self.shape = image.shape
        h, w, _ = image.shape
        pad = kernel_radius(max_sigma)
        self.ph = scipy.fft.next_fast_len(h + pad, real=True)
        self.pw = scipy.fft.next_fast_len(w + pad, real=True)
        self.workers = workers
        padded = np.zeros((image.shape[2], self.ph, self.pw), dtype=np.float32)
        padded[:, :h, :w] = np.moveaxis(image, 2, 0)
        self.spectra = scipy.fft.rfft2(padded, workers=workers)

    def smooth(self, sigma: float) -> np.ndarray:
        """The image convolved with G_σ, same shape and channels as given."""
        h, w, c = self.shape
        ky = _kernel_spectrum(self.ph, sigma, half=False)
        kx = _kernel_spectrum(self.pw, sigma, half=True)
        out = scipy.fft.irfft2(self.spectra * (ky[:, None] * kx[None, :]), s=(self.ph, self.pw),
                               workers=self.workers)
        return np.ascontiguousarray(np.moveaxis(out[:, :h, :w], 0, 2).astype(np.float32))


def gaussian_smooth(image: np.ndarray, sigma: float) -> np.ndarray:
    """One image convolved with G_σ, zero outside (see `GaussianStack`)."""
    result = GaussianStack(image, sigma).smooth(sigma)
    return result[..., 0] if np.asarray(image).ndim == 2 else result


@numba.njit(cache=True, parallel=True)
def _normalize_kernel(vectors, mask):
    h, w = mask.shape
    out = np.empty((h, w, 3), dtype=np.float32)
    for i in numba.prange(h):
        for j in range(w):
            x, y, z = vectors[i, j, 0], vectors[i, j, 1], vectors[i, j, 2]
            n = np.sqrt(x * x + y * y + z * z)
            if mask[i, j] and n > 1e-20:
                out[i, j, 0] = x / n
                out[i, j, 1] = y / n
                out[i, j, 2] = z / n
            else:
                out[i, j, 0] = 0.0
                out[i, j, 1] = 0.0
                out[i, j, 2] = 1.0
    return out


def smoothed_normals(normals: np.ndarray, mask: np.ndarray, sigmas: np.ndarray) -> Iterator[np.ndarray]:
    """Yield `n_1 … n_m`: `normalize(G_σs * (n·mask))` inside the mask, `z` outside.

    Dividing by `G_σs * mask` (the normalized convolution) does not change a direction, so
    after normalization only the masked normals need smoothing; borders do not darken.
    """
    mask = np.asarray(mask, dtype=bool)
    stack = GaussianStack(np.where(mask[..., None], normals, 0.0), float(np.max(sigmas)))
    for sigma in sigmas:
        yield _normalize_kernel(stack.smooth(float(sigma)), mask)


@numba.njit(cache=True, parallel=True)
def _eq1_kernel(n_prev, n_cur, mask, v_out, theta_out):
    h, w = mask.shape
    for i in numba.prange(h):
        for j in range(w):
            if not mask[i, j]:
                v_out[i, j, 0] = 0.0
                v_out[i, j, 1] = 0.0
                theta_out[i, j] = 0.0
                continue
            a = np.float64(n_cur[i, j, 0])
            b = np.float64(n_cur[i, j, 1])
            c = np.float64(n_cur[i, j, 2])
            w0 = np.float64(n_prev[i, j, 0])
            w1 = np.float64(n_prev[i, j, 1])
            w2 = np.float64(n_prev[i, j, 2])
            # R w = w + u×w + u×(u×w)/(1+c), u = n_cur × z = (b, −a, 0): Rodrigues' minimal
            # rotation taking n_cur to z, written without trigonometry.
            p0 = -a * w2
            p1 = -b * w2
            p2 = b * w1 + a * w0
            inv = 1.0 / max(1.0 + c, 1e-9)
            rx = w0 + p0 + (-a * p2) * inv
            ry = w1 + p1 + (-b * p2) * inv
            length = np.sqrt(rx * rx + ry * ry)
            if length > 1e-7:
                v_out[i, j, 0] = rx / length
                v_out[i, j, 1] = ry / length
            else:
                v_out[i, j, 0] = 0.0
                v_out[i, j, 1] = 0.0
            dot = a * w0 + b * w1 + c * w2
            cx = b * w2 - c * w1
            cy = c * w0 - a * w2
            cz = a * w1 - b * w0
            theta_out[i, j] = np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), dot)


def detail_at_scale(n_prev: np.ndarray, n_cur: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 1 for one scale: `(v_s (N,N,2), Θ_s (N,N))`, zero outside the mask.

    Θ is computed as `atan2(|n_s × n_{s-1}|, n_s · n_{s-1})`, equal to the arccos of the
    clamped dot product but accurate for the milliradian angles of real wrinkles. `v` is
    zero where `|xy(Δn_s)| ≤ 1e-7`, the float32 noise floor (far below ε).
    """
    h, w = mask.shape
    v = np.empty((h, w, 2), dtype=np.float32)
    theta = np.empty((h, w), dtype=np.float32)
    _eq1_kernel(np.ascontiguousarray(n_prev, dtype=np.float32),
                np.ascontiguousarray(n_cur, dtype=np.float32),
                np.ascontiguousarray(mask, dtype=np.bool_), v, theta)
    return v, theta


@dataclasses.dataclass
class DetailMaps:
    """Per scale s = 1..m (index s−1): direction field `v (N,N,2)` and angle map `Θ (N,N)`."""

    sigmas: np.ndarray
    v: list[np.ndarray]
    theta: list[np.ndarray]


def iter_detail_maps(normals: np.ndarray, mask: np.ndarray, sigmas: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield `(v_s, Θ_s)` for s = 1..m, holding only two normal maps in memory at a time."""
    mask = np.asarray(mask, dtype=bool)
    n_prev = np.where(mask[..., None], normals, np.float32(0.0)).astype(np.float32)
    n_prev[~mask] = (0.0, 0.0, 1.0)
    for n_cur in smoothed_normals(normals, mask, sigmas):
        yield detail_at_scale(n_prev, n_cur, mask)
        n_prev = n_cur


def detail_maps(normals: np.ndarray, mask: np.ndarray, sigmas: np.ndarray) -> DetailMaps:
    """All scales' `v_s` and `Θ_s` at once (for inspection views and tests)."""
    vs, thetas = [], []
    for v, theta in iter_detail_maps(normals, mask, sigmas):
        vs.append(v)
        thetas.append(theta)
    return DetailMaps(np.asarray(sigmas, dtype=np.float64), vs, thetas)
