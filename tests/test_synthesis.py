"""Synthesis (SPEC §6): kernels against a plain reference, Fig. 13/10-style behaviour,
seams, incremental = full, masks, gain and resolution."""

import math

import numpy as np
import pytest

from app.engine import conventions as cv
from app.engine import synthesis, template
from app.engine.strokes import Stroke, scale_weights
from stats_library.statistics import WrinkleStatistics, profile_extent

M = 6


def _profile(t, peak=0.1, at=5.0, end=30):
    t = np.asarray(t, dtype=np.float64)
    return np.where(t <= end, peak * (t / at) * np.exp(1 - t / at), 0.0)


def make_stats(resolution=128, radius=40, per_bin=None, seed=None):
    """Hand-made statistics: the same profile in every cell (times a factor per direction bin)."""
    tpl = template.default_template()
    regions = tpl.cell_regions()
    masked = np.array([r == "masked" for r in regions])
    t = np.arange(radius + 1)
    factors = np.ones(8) if per_bin is None else np.asarray(per_bin, float)
    theta = np.zeros((M, tpl.n_cells, 8, radius + 1), np.float32)
    for s in range(M):
        theta[s] = (factors[:, None] * _profile(t, peak=0.05 + 0.01 * s, at=3 + 2 * s))[None]
    if seed is not None:
        theta *= np.random.default_rng(seed).uniform(0.5, 1.5, size=(M, tpl.n_cells, 1, 1)).astype(np.float32)
    lines = np.ones((M, tpl.n_cells, 8), np.int32)
    theta[:, masked] = 0
    lines[:, masked] = 0
    return WrinkleStatistics(theta=theta, lines=lines, extent=profile_extent(theta), sigmas_px=np.arange(1, M + 1),
                             resolution=resolution, template_id=tpl.id, template_sha256=tpl.sha256,
                             cell_regions=regions)


def flat(size):
    n = np.zeros((size, size, 3), np.float32)
    n[..., 2] = 1
    return n, np.ones((size, size), bool)


def line_stroke(u0, v0, u1, v1, p0, p1=None, n=40, sid=None, **brush):
    p1 = p0 if p1 is None else p1
    s = np.linspace(0, 1, n)
    pts = np.column_stack([u0 + s * (u1 - u0), v0 + s * (v1 - v0), p0 + s * (p1 - p0)])
    return Stroke(pts, **({"id": sid} if sid else {}), brush=brush)


PLACEMENT = template.identity_placement(template.default_template())


# ---- plain reference --------------------------------------------------------------


def ref_profile_value(profiles, s, cell, dx, dy, r, extent):
    if r < 0 or r > extent or r >= profiles.shape[3] - 1:
        return 0.0
    a = math.atan2(dy, dx) / (math.pi / 4)
    a = a + 8 if a < 0 else a
    k0 = int(math.floor(a)) % 8
    k1 = (k0 + 1) % 8
    fa = a - math.floor(a)
    i0 = int(math.floor(r))
    fr = r - i0
    at = lambda k: profiles[s, cell, k, i0] * (1 - fr) + profiles[s, cell, k, i0 + 1] * fr  # noqa: E731
    return at(k0) * (1 - fa) + at(k1) * fa


def reference(normals, mask, stats, strokes, mode="sum", gain=1.0):
    """SPEC §6 written plainly: every pixel against every segment of every stroke."""
    from app.engine.profiles import filled_profiles, valid_cells

    size = normals.shape[0]
    ids, weights = template.dual_graph_weights(PLACEMENT, size)
    profiles = filled_profiles(stats.theta, stats.lines)
    valid = valid_cells(stats.lines, stats.masked_cells)
    ratio = stats.resolution / size
    segs = [np.concatenate([synthesis.stroke_geometry(st, size, M, mode=mode)[s] for st in strokes])
            for s in range(M)]
    out = normals.astype(np.float64).copy()
    for r in range(size):
        for c in range(size):
            if not mask[r, c]:
                continue
            omegas = []
            for s in range(M):
                omega = np.zeros(2)
                if len(segs[s]):
                    a, b = segs[s][:, :2], segs[s][:, 2:4]
                    ab = b - a
                    l2 = (ab ** 2).sum(1)
                    t = np.where(l2 > 0, np.clip(((np.array([c, r]) - a) * ab).sum(1) / np.where(l2 > 0, l2, 1), 0, 1), 0)
                    q = a + t[:, None] * ab
                    diff = np.array([c, r]) - q
                    ri = np.hypot(diff[:, 0], diff[:, 1])
                    rmin = ri.min()
                    if rmin <= stats.extent[s] / ratio + 1.5:
                        use = ri <= rmin + 1.5
                        w = np.exp(-(ri[use] ** 2 - rmin ** 2) / 0.25)
                        rr = (w * ri[use]).sum() / w.sum()
                        dvec = (w[:, None] * np.where(ri[use, None] > 0, diff[use] / np.maximum(ri[use, None], 1e-300), 0)).sum(0)
                        mu = (w * (segs[s][use, 4] + t[use] * (segs[s][use, 5] - segs[s][use, 4]))).sum() / w.sum()
                        dn = np.hypot(*dvec)
                        dx, dy = (dvec[0] / dn, -dvec[1] / dn) if dn > 0 else (1.0, 0.0)
                        tot = norm = 0.0
                        for j in range(4):
                            cell, wj = ids[r, c, j], weights[r, c, j]
                            if cell < 0 or wj <= 0 or not valid[s, cell]:
                                continue
                            tot += wj * ref_profile_value(profiles, s, cell, dx, dy, rr * ratio, stats.extent[s])
                            norm += wj
                        theta = mu * (tot / norm if norm > 0 else 0.0)
                        omega = theta * np.array([dy, -dx])
                omegas.append(omega)
            n = out[r, c]
            if mode == "sum":
                w = gain * np.sum(omegas, axis=0)
                rot = _rotation(w)
            else:
                q = np.zeros(4)
                for om in omegas:
                    ang = gain * np.hypot(*om)
                    axis = om / np.hypot(*om) if ang > 0 else np.zeros(2)
                    q += [math.cos(ang / 2), *(math.sin(ang / 2) * axis), 0]
                vl = np.hypot(q[1], q[2])
                rot = _rotation(np.array([q[1], q[2]]) / vl * 2 * math.atan2(vl, q[0])) if vl > 0 else np.eye(3)
            out[r, c] = rot @ n
    return out


def _rotation(w):
    angle = np.hypot(*w)
    if angle == 0:
        return np.eye(3)
    k = np.array([w[0] / angle, w[1] / angle, 0.0])
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def angles_between(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1))


@pytest.mark.parametrize("mode", ["sum", "paper"])
def test_kernels_agree_with_plain_reference(mode):
    size = 48
    rng = np.random.default_rng(4)
    normals = rng.normal([0, 0, 4], 1, (size, size, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    mask = np.ones((size, size), bool)
    mask[:6, :10] = False
    stats = make_stats(resolution=96, radius=40, seed=3)
    strokes = [line_stroke(0.35, 0.80, 0.65, 0.86, 0.1, 0.9, n=25),
               line_stroke(0.45, 0.70, 0.55, 0.95, 0.6, n=9),
               Stroke(np.array([[0.62, 0.6, 0.3]]))]
    ours = synthesis.synthesize(normals.astype(np.float32), mask, stats, PLACEMENT, strokes, mode=mode, gain=1.7)
    ref = reference(normals.astype(np.float32), mask, stats, strokes, mode=mode, gain=1.7)
    diff = angles_between(ours.astype(np.float64), ref)
    assert diff.max() < 2e-5
    assert angles_between(ours.astype(np.float64), normals).max() > 0.02, "the strokes change the map"
    assert np.array_equal(ours[~mask], normals.astype(np.float32)[~mask])


def _stored_profile(r, peak, at):
    """The profile as the statistics store it: samples at whole pixels, linear between."""
    t = np.arange(41)
    return np.interp(r, t, _profile(t, peak=peak, at=at))


def _cross_section(out, v, u=0.5):
    """Signed tilt angle about x (atan2(n_y, n_z)) down the column through u, with distances."""
    size = out.shape[0]
    row_line, col = cv.uv_to_pixel(u, v, size)
    rows = np.arange(size)
    return rows - row_line, np.arctan2(out[:, int(round(col)), 1], out[:, int(round(col)), 2])


def test_single_stroke_reproduces_the_profile_and_tilts_towards_it():
    """Fig. 13: a straight stroke at one scale gives the statistics' profile across it."""
    size = 256
    stats = make_stats(resolution=size)
    normals, mask = flat(size)
    pressure = 2 / (M - 1)
    out = synthesis.synthesize(normals, mask, stats, PLACEMENT, [line_stroke(0.30, 0.84, 0.70, 0.84, pressure, n=30)])
    offset, tilt = _cross_section(out, 0.84)
    near = np.abs(offset) <= 15
    expect = _stored_profile(np.abs(offset[near]), peak=0.07, at=7.0)
    np.testing.assert_allclose(np.abs(tilt[near]), expect, rtol=0.02, atol=1e-6)
    strong = expect > 1e-3
    assert np.all((tilt[near][strong] < 0) == (offset[near][strong] < 0)), "normals tilt towards the stroke"
    assert np.abs(out[near, size // 2, 0]).max() < 1e-6


def test_anisotropic_statistics_give_an_anisotropic_furrow():
    size = 256
    per_bin = [0.2, 0.6, 1.0, 0.6, 0.2, 0.6, 1.0, 0.6]
    stats = make_stats(resolution=size, per_bin=per_bin)
    normals, mask = flat(size)
    horizontal = synthesis.synthesize(normals, mask, stats, PLACEMENT, [line_stroke(0.35, 0.84, 0.65, 0.84, 0.4)])
    vertical = synthesis.synthesize(normals, mask, stats, PLACEMENT, [line_stroke(0.45, 0.78, 0.45, 0.90, 0.4)])
    across_h = np.abs(_cross_section(horizontal, 0.84)[1]).max()
    row = int(round(cv.uv_to_pixel(0.45, 0.84, size)[0]))
    across_v = angles_between(vertical[row], normals[row]).max()
    assert across_h / across_v == pytest.approx(5.0, rel=0.02)


def test_two_close_parallel_strokes_form_a_bulge_between_them():
    """Fig. 10: each side tilts towards its nearest stroke, so the height peaks between them."""
    size = 128
    stats = make_stats(resolution=size)
    normals, mask = flat(size)
    lower, upper = 0.80, 0.86
    out = synthesis.synthesize(normals, mask, stats, PLACEMENT,
                               [line_stroke(0.3, lower, 0.7, lower, 0.4), line_stroke(0.3, upper, 0.7, upper, 0.4)])
    col = size // 2
    r_low, _ = cv.uv_to_pixel(0.5, lower, size)
    r_up, _ = cv.uv_to_pixel(0.5, upper, size)
    rows = np.arange(int(np.ceil(r_up)) + 1, int(np.floor(r_low)))
    slope_up = -out[rows, col, 1] / out[rows, col, 2]
    mid = 0.5 * (r_low + r_up)
    assert np.all(slope_up[rows > mid + 0.5] > 0), "height rises from the lower stroke"
    assert np.all(slope_up[rows < mid - 0.5] < 0), "and falls towards the upper one"


def _max_neighbour_jump(out):
    return max(angles_between(out[1:], out[:-1]).max(), angles_between(out[:, 1:], out[:, :-1]).max())


def test_no_seams_where_pressure_changes():
    size = 160
    stats = make_stats(resolution=size)
    normals, mask = flat(size)
    ramp = synthesis.synthesize(normals, mask, stats, PLACEMENT, [line_stroke(0.32, 0.82, 0.68, 0.82, 0.0, 1.0, n=60)])
    worst_constant = max(
        _max_neighbour_jump(synthesis.synthesize(normals, mask, stats, PLACEMENT,
                                                 [line_stroke(0.32, 0.82, 0.68, 0.82, p, n=60)]))
        for p in np.linspace(0, 1, 11))
    assert _max_neighbour_jump(ramp) <= 1.1 * worst_constant


def test_incremental_equals_full_synthesis():
    size = 96
    rng = np.random.default_rng(11)
    stats = make_stats(resolution=128, seed=1)
    normals = rng.normal([0, 0, 5], 1, (size, size, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    mask = np.ones((size, size), bool)
    engine = synthesis.Synthesizer(normals, mask, stats, PLACEMENT)
    alive = {}
    for step in range(40):
        action = rng.choice(["add", "add", "edit", "remove", "grow"]) if alive else "add"
        if action == "add":
            u, v = rng.uniform(0.3, 0.7), rng.uniform(0.4, 0.9)
            stroke = line_stroke(u, v, u + rng.uniform(-0.2, 0.2), v + rng.uniform(-0.1, 0.1),
                                 rng.uniform(0, 1), rng.uniform(0, 1), n=int(rng.integers(2, 30)),
                                 sid=f"s{step}", gain=float(rng.uniform(0.5, 2)), mirror=bool(rng.random() < 0.3))
            engine.add(stroke)
            alive[stroke.id] = stroke
        elif action == "edit":
            sid = rng.choice(list(alive))
            pts = alive[sid].points.copy()
            pts[:, :2] = np.clip(pts[:, :2] + rng.normal(0, 0.01, (len(pts), 2)), 0, 1)
            pts[:, 2] = np.clip(pts[:, 2] + rng.normal(0, 0.2), 0, 1)
            alive[sid] = alive[sid].copy(points=pts)
            engine.replace(alive[sid])
        elif action == "grow":
            sid = rng.choice(list(alive))
            pts = alive[sid].points
            extra = np.clip(pts[-1] + rng.normal(0, 0.01, 3) * [1, 1, 10], 0, 1)
            alive[sid] = alive[sid].copy(points=np.vstack([pts, extra]))
            engine.replace(alive[sid])
        else:
            sid = rng.choice(list(alive))
            engine.remove(sid)
            del alive[sid]
    full = synthesis.synthesize(normals, mask, stats, PLACEMENT, list(alive.values()))
    assert len(alive) > 5
    assert angles_between(engine.output.astype(np.float64), full.astype(np.float64)).max() < 1e-4


def test_masked_texels_untouched_and_gain_scales_the_tilt():
    size = 128
    stats = make_stats(resolution=size)
    normals, mask = flat(size)
    mask[40:60, :] = False
    stroke = line_stroke(0.3, 0.62, 0.7, 0.62, 0.4)
    one = synthesis.synthesize(normals, mask, stats, PLACEMENT, [stroke], gain=1.0)
    two = synthesis.synthesize(normals, mask, stats, PLACEMENT, [stroke], gain=2.0)
    assert np.array_equal(one[~mask], normals[~mask])
    a1, a2 = angles_between(one, normals), angles_between(two, normals)
    np.testing.assert_allclose(a2[mask], 2 * a1[mask], atol=1e-6)
    assert a1.max() > 0.05


def test_statistics_of_another_resolution_are_rescaled():
    """Statistics measured at N = 256 drawn on maps of 256 and 512: radii scale by N_stats/N."""
    stats = make_stats(resolution=256)
    stroke = line_stroke(0.3, 0.84, 0.7, 0.84, 0.4)
    for size in (256, 512):
        out = synthesis.synthesize(*flat(size), stats, PLACEMENT, [stroke])
        offset, tilt = _cross_section(out, 0.84)
        near = np.abs(offset) <= 12 * size / 256
        expect = _stored_profile(np.abs(offset[near]) * 256 / size, peak=0.07, at=7.0)
        np.testing.assert_allclose(np.abs(tilt[near]), expect, rtol=0.02, atol=1e-6)


def test_soft_scale_weights_partition_unity_and_paper_mode_is_hard():
    p = np.linspace(0, 1, 101)
    soft = scale_weights(p, M)
    np.testing.assert_allclose(soft.sum(axis=1), 1.0)
    assert (soft > 0).sum(axis=1).max() == 2
    hard = scale_weights(p, M, mode="paper")
    assert np.all(hard.sum(axis=1) == 1) and set(np.unique(hard)) == {0.0, 1.0}
    assert hard[0, 0] == 1 and hard[-1, -1] == 1


def test_set_statistics_equals_a_new_synthesizer_with_the_same_strokes():
    size = 64
    normals, mask = flat(size)
    strokes = [line_stroke(0.35, 0.6, 0.65, 0.62, 0.3, 0.9, sid="a"), line_stroke(0.5, 0.4, 0.55, 0.8, 0.6, sid="b")]
    engine = synthesis.Synthesizer(normals, mask, make_stats(seed=1), PLACEMENT)
    engine.set_strokes(strokes)
    other = make_stats(seed=2, radius=30)
    change = engine.set_statistics(other)
    assert engine.stats is other and change.box == (0, size, 0, size)
    fresh = synthesis.synthesize(normals, mask, other, PLACEMENT, strokes)
    assert np.array_equal(engine.output, fresh)
    engine.add(line_stroke(0.4, 0.5, 0.6, 0.5, 0.5, sid="c"))
    assert np.array_equal(engine.output, synthesis.synthesize(normals, mask, other, PLACEMENT, strokes + [
        line_stroke(0.4, 0.5, 0.6, 0.5, 0.5, sid="c")])), "later edits use the new statistics"
