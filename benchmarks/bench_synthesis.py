"""Synthesis (SPEC §9): stroke commit at N = 1024 / 2048 with 0 and 200 strokes drawn
(≤ 15 / 50 ms, ≤ 1.3×), live in-progress updates (≥ 60/s at 1024), full re-synthesis of 200
strokes at 2048 (≤ 1.5 s). The plain reference is a NumPy version of the same stroke's
augmentation (SPEC §6 formulas, vectorized), run in the same process."""

from __future__ import annotations

import time
from typing import Iterator

import numpy as np

from benchmarks.harness import Figure, median_time, wanted

STROKE_PX = 400
SKETCH_PX = (40.0, 250.0)
"""Lengths of the strokes of a drawn 200-stroke sketch, px at N = 1024 (an aged-face drawing)."""


def _setup(size: int):
    from app.engine import demo, profiles, template
    from app.engine.placement import identity_placement

    normals, mask = demo.demo_normals(size)
    placement = identity_placement(template.default_template())
    stats = profiles.extract_statistics(normals, mask, placement)
    return normals, mask, stats, placement


def _strokes(size: int, count: int, seed: int, length_px: float | tuple[float, float] = STROKE_PX):
    """Gently curved strokes of `length_px` (or lengths drawn from a range, in px at N = 1024)
    with a pressure swell, sampled every 2 px like a tablet."""
    from app.engine.strokes import Stroke

    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        px = rng.uniform(*length_px) * size / 1024 if isinstance(length_px, tuple) else length_px
        n = max(int(px / 2), 2)
        s = np.linspace(0.0, 1.0, n)
        angle = rng.uniform(0, np.pi)
        bend = rng.uniform(-0.15, 0.15)
        length = px / size
        u0, v0 = rng.uniform(0.28, 0.72 - length * abs(np.cos(angle))), rng.uniform(0.35, 0.88)
        du = np.cos(angle + bend * (s - 0.5)) * length / n
        dv = np.sin(angle + bend * (s - 0.5)) * length / n
        uv = np.column_stack([u0 + np.cumsum(du), v0 + np.cumsum(dv)])
        pressure = rng.uniform(0.2, 0.5) + rng.uniform(0.1, 0.4) * np.sin(np.pi * s)
        out.append(Stroke(np.column_stack([np.clip(uv, 0, 1), np.clip(pressure, 0, 1)]), id=f"b{seed}-{i}"))
    return out


def _catmull_rom(table, k, i0, fr):
    """Rows `table[cell, k, :]` read at i0 + fr with the engine's C¹ interpolation (vectorized)."""
    last = table.shape[-1] - 1
    take = lambda i: np.take_along_axis(table[np.arange(len(k)), k], np.clip(i, 0, last)[:, None], 1)[:, 0]  # noqa: E731
    p1, p2 = take(i0), take(i0 + 1)
    p0 = np.where(i0 >= 1, take(i0 - 1), -p2)
    p3 = np.where(i0 + 2 <= last, take(i0 + 2), 0.0)
    value = 0.5 * (2 * p1 + (p2 - p0) * fr + (2 * p0 - 5 * p1 + 4 * p2 - p3) * fr ** 2
                   + (3 * p1 - p0 - 3 * p2 + p3) * fr ** 3)
    return np.maximum(value, 0.0)


def numpy_commit(engine, stroke) -> np.ndarray:
    """The stroke's band augmented in plain NumPy: per scale, soft-nearest over its segments
    with the tangent direction, the C¹ profile lookup over the dual-graph cells, composition
    (no box filter near the centre-line)."""
    from app.engine.synthesis import CUTOFF, SIGMA_W, stroke_wrinkles, wrinkle_rows

    size = engine.size
    (wrinkle,) = stroke_wrinkles(stroke, size, engine.n_scales, engine.curve, engine.mode, engine.placement,
                                 engine.fades)
    omega = {}
    for s, segs in enumerate(wrinkle_rows(wrinkle)):
        if not len(segs):
            continue
        reach = engine.reach[s]
        lo = np.floor(np.minimum(segs[:, [0, 1]], segs[:, [2, 3]]).min(0) - reach).astype(int).clip(0, size - 1)
        hi = np.ceil(np.maximum(segs[:, [0, 1]], segs[:, [2, 3]]).max(0) + reach).astype(int).clip(0, size - 1)
        rows, cols = np.mgrid[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1]
        p = np.stack([cols.ravel(), rows.ravel()], 1).astype(np.float64)
        a, ab = segs[:, :2], segs[:, 2:4] - segs[:, :2]
        l2 = np.maximum((ab ** 2).sum(1), 1e-300)
        t = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(-1) / l2, 0, 1)
        diff = p[:, None, :] - (a[None] + t[..., None] * ab[None])
        d2 = (diff ** 2).sum(-1)
        rmin2 = d2.min(1, keepdims=True)
        w = np.where(d2 <= (np.sqrt(rmin2) + CUTOFF) ** 2, np.exp(-(d2 - rmin2) / SIGMA_W ** 2), 0.0)
        ri = np.sqrt(d2)
        sw = w.sum(1)
        r = (w * ri).sum(1) / sw
        tang = segs[None, :, 6:8] + t[..., None] * (segs[None, :, 8:10] - segs[None, :, 6:8])
        normal = np.stack([-tang[..., 1], tang[..., 0]], -1)
        normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-300)
        normal *= np.where((normal * diff).sum(-1, keepdims=True) < 0, -1.0, 1.0)
        dvec = (w[..., None] * normal).sum(1)
        mu = (w * (segs[:, 4] + t * (segs[:, 5] - segs[:, 4])) * segs[:, 10]).sum(1) / sw
        dlen = np.maximum(np.hypot(dvec[:, 0], dvec[:, 1]), 1e-300)
        dx, dy = dvec[:, 0] / dlen, -dvec[:, 1] / dlen
        rs = r * engine.ratio
        ang = np.mod(np.arctan2(dy, dx) / (np.pi / 4), 8)
        k0 = np.floor(ang).astype(int) % 8
        k1, fa = (k0 + 1) % 8, ang - np.floor(ang)
        i0 = np.clip(np.floor(rs).astype(int), 0, engine.profiles.shape[3] - 2)
        fr = rs - i0
        ids = engine.cell_ids[rows.ravel(), cols.ravel()].astype(int)
        wts = engine.weights[rows.ravel(), cols.ravel()]
        ok = (ids >= 0) & (wts > 0) & engine.valid[s][np.maximum(ids, 0)]
        table = engine.profiles[s]
        cellwise = np.stack([_catmull_rom(table[c], k0, i0, fr) * (1 - fa) + _catmull_rom(table[c], k1, i0, fr) * fa
                             for c in (np.maximum(ids[:, j], 0) for j in range(4))], 1)
        norm = (wts * ok).sum(1)
        blended = np.divide((cellwise * wts * ok).sum(1), norm, out=np.zeros_like(norm, dtype=np.float64),
                            where=norm > 0)
        theta = mu * blended
        theta[(rs > engine.extent_stats[s]) | (rs >= engine.profiles.shape[3] - 1) | (np.sqrt(rmin2[:, 0]) > reach)] = 0
        omega[s] = (rows.ravel(), cols.ravel(), theta * dy, -theta * dx)
    out = engine.input.astype(np.float64).copy()
    for rows, cols, wx, wy in omega.values():
        angle = np.hypot(wx, wy)
        k = np.stack([wx, wy, np.zeros_like(wx)], 1) / np.maximum(angle, 1e-300)[:, None]
        n = out[rows, cols]
        rotated = (n * np.cos(angle)[:, None] + np.cross(k, n) * np.sin(angle)[:, None]
                   + k * (k * n).sum(1, keepdims=True) * (1 - np.cos(angle))[:, None])
        out[rows, cols] = rotated
    return out


def _commit_time(engine, stroke) -> float:
    def once():
        engine.add(stroke)
        engine.remove(stroke.id)
    once()
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        engine.add(stroke)
        times.append(time.perf_counter() - t0)
        engine.remove(stroke.id)
    return float(np.median(times))


def run(select: list[str]) -> Iterator[Figure]:
    from app.engine.synthesis import Synthesizer

    for size, target in ((1024, 0.015), (2048, 0.050)):
        names = [f"commit_{size}", f"commit_{size}_200_strokes", f"live_updates_{size}", f"full_200_strokes_{size}"]
        if not any(wanted(n, select) for n in names):
            continue
        normals, mask, stats, placement = _setup(size)
        engine = Synthesizer(normals, mask, stats, placement)
        probes = _strokes(size, 5, seed=1)
        empty = float(np.median([_commit_time(engine, s) for s in probes]))
        reference = median_time(lambda: numpy_commit(engine, probes[0]), repeat=1)
        if wanted(names[0], select):
            yield Figure(names[0], empty * 1000, "ms", reference * 1000, target * 1000,
                         note="400-px stroke, median of 5 strokes; reference: NumPy augmentation of one")
        drawn = _strokes(size, 200, seed=2, length_px=SKETCH_PX)
        t0 = time.perf_counter()
        engine.set_strokes(drawn)
        full = time.perf_counter() - t0
        if wanted(names[1], select):
            crowded = float(np.median([_commit_time(engine, s) for s in probes]))
            yield Figure(names[1], crowded / empty, "×", None, 1.3,
                         note=f"{crowded * 1000:.1f} ms with a 200-stroke sketch drawn vs {empty * 1000:.1f} ms "
                              f"with none")
        if wanted(names[1] + "_dense", select):
            engine.set_strokes(_strokes(size, 200, seed=2))
            dense = float(np.median([_commit_time(engine, s) for s in probes]))
            yield Figure(names[1] + "_dense", dense / empty, "×", None, None,
                         note=f"{dense * 1000:.1f} ms with 200 overlapping 400-px strokes drawn (worst case)")
        if size == 1024 and wanted(names[2], select):
            live = probes[0]
            times = []
            for k in range(2, len(live.points) + 1):
                t0 = time.perf_counter()
                engine.replace(live.copy(points=live.points[:k], id="live"), open_end=True)
                times.append(time.perf_counter() - t0)
            engine.remove("live")
            rate = 1.0 / float(np.median(times))
            yield Figure(names[2], rate, "1/s", 1.0 / reference, 60.0, better="higher",
                         note="in-progress stroke growing 2 px per update; reference: NumPy commit of the whole stroke")
        if size == 2048 and wanted(names[3], select):
            yield Figure(names[3], full, "s", reference * 200, 1.5,
                         note="the 200-stroke sketch from scratch; reference: 200 × the NumPy commit of a 400-px "
                              "stroke")
