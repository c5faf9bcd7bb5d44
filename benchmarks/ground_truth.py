"""Synthetic example faces whose wrinkles are known: parallel Gaussian furrows with or without
pore-like noise, for the realism benchmark and the tests of the statistics."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class FurrowFace:
    """Vertical furrows `−depth·exp(−x²/width²)` every `spacing` px across a square height map,
    plus Gaussian-smoothed noise of `pore_std` px (standard deviation after smoothing) and
    `pore_sigma` px correlation, all in pixels of a map of side `size`."""

    size: int = 1024
    depth: float = 6.0
    width: float = 10.0
    spacing: float = 96.0
    pore_std: float = 0.0
    pore_sigma: float = 1.5
    seed: int = 0

    @property
    def centres(self) -> np.ndarray:
        """Columns of the furrows' centre-lines."""
        return np.arange(self.spacing / 2, self.size, self.spacing)

    def furrows(self) -> np.ndarray:
        """The furrows' height `(N, N)` alone."""
        col = np.arange(self.size, dtype=np.float64)
        row = np.zeros(self.size)
        for c0 in self.centres:
            row -= self.depth * np.exp(-((col - c0) / self.width) ** 2)
        return np.repeat(row[None, :], self.size, axis=0)

    def pores(self) -> np.ndarray:
        """The pore-like noise `(N, N)` alone (zeros without `pore_std`)."""
        if self.pore_std <= 0:
            return np.zeros((self.size, self.size))
        from scipy.ndimage import gaussian_filter

        noise = gaussian_filter(np.random.default_rng(self.seed).standard_normal((self.size, self.size)),
                                self.pore_sigma, mode="wrap")
        return noise / noise.std() * self.pore_std

    def height(self) -> np.ndarray:
        return self.furrows() + self.pores()


def normals_of(height: np.ndarray) -> np.ndarray:
    """Tangent-space normals of a height field in pixels (the engine's central differences)."""
    from app.engine.normalmaps import height_to_normals

    return height_to_normals(height, 1.0)


SIGMAS_AT_1024 = (2.0, 4.0, 6.0, 10.0, 18.0, 32.0)


def uniform_statistics(resolution: int, radius: int = 60):
    """Statistics with the same profile in every template cell and direction: per scale s the
    angle profile of a band-passed Gaussian furrow, `peak·(t/a)·exp(½ − ½(t/a)²)` with `a = σ_s`
    (at least 2 px) and peak 0.05 + 0.01·s, at the paper's σ scaled to `resolution`."""
    from app.engine import template
    from stats_library.statistics import MASKED_REGION, WrinkleStatistics, profile_extent

    tpl = template.default_template()
    regions = tpl.cell_regions()
    masked = np.array([r == MASKED_REGION for r in regions])
    sigmas = np.array(SIGMAS_AT_1024) * resolution / 1024
    t = np.arange(radius + 1, dtype=np.float64)
    theta = np.zeros((len(sigmas), tpl.n_cells, 8, radius + 1), np.float32)
    for s, sigma in enumerate(sigmas):
        a = max(2.0, sigma)
        theta[s] = (0.05 + 0.01 * s) * (t / a) * np.exp(0.5 - 0.5 * (t / a) ** 2)
    lines = np.ones(theta.shape[:3], np.int32)
    theta[:, masked] = 0
    lines[:, masked] = 0
    return WrinkleStatistics(theta=theta, lines=lines, extent=profile_extent(theta), sigmas_px=sigmas,
                             resolution=resolution, template_id=tpl.id, template_sha256=tpl.sha256, cell_regions=regions)


def flat_face(size: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat face: normals (0, 0, 1) and a full mask."""
    normals = np.zeros((size, size, 3), np.float32)
    normals[..., 2] = 1.0
    return normals, np.ones((size, size), bool)


def line_stroke(u0: float, v0: float, u1: float, v1: float, p0: float, p1: float | None = None, n: int = 40,
                sid: str | None = None, **brush):
    """A straight stroke from (u0, v0) to (u1, v1) with `n` points, pressure p0 → p1."""
    from app.engine.strokes import Stroke

    p1 = p0 if p1 is None else p1
    s = np.linspace(0, 1, n)
    pts = np.column_stack([u0 + s * (u1 - u0), v0 + s * (v1 - v0), p0 + s * (p1 - p0)])
    return Stroke(pts, **({"id": sid} if sid else {}), brush=brush)


def pressure_for(scale: float, n_scales: int = 6) -> float:
    """The pressure whose soft scale weights are 1 at `scale` (1-based) alone."""
    return (scale - 1) / (n_scales - 1)


def slopes(normals: np.ndarray) -> np.ndarray:
    """Height slopes (−n_x/n_z, −n_y/n_z) of a normal map."""
    return -normals[..., :2] / normals[..., 2:3]
