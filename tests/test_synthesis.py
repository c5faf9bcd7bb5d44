"""Synthesis (paper §5.2): kernels against a plain reference, strokes that superpose like
surfaces (Fig. 10), sketchy strokes counted once, ends that fade, no streaks, sub-texel
centre-lines, the interpolated lattices, incremental = full, masks, gain and resolution."""

import math

import numpy as np
import pytest

from app.engine import conventions, synthesis, template
from app.engine.cells import dual_graph_weights
from app.engine.placement import identity_placement
from app.engine.strokes import Stroke, scale_weights
from benchmarks.ground_truth import flat_face as flat, line_stroke, pressure_for, slopes, uniform_statistics
from stats_library.statistics import WrinkleStatistics, profile_extent

M = 6


def _profile(t, peak=0.1, at=5.0, end=30):
    """A furrow's angle profile peaking at `at` px, cut at `end`."""
    t = np.asarray(t, dtype=np.float64)
    return np.where(t <= end, peak * (t / at) * np.exp(1 - t / at), 0.0)


def make_stats(resolution=128, radius=40, per_bin=None, seed=None, sigmas=None, end=30):
    """Hand-made statistics: the same profile in every cell (times a factor per direction bin);
    `sigmas` (px at `resolution`) set the lattices and fades (default 1…6: every lattice 1 px)."""
    tpl = template.default_template()
    regions = tpl.cell_regions()
    masked = np.array([r == "masked" for r in regions])
    t = np.arange(radius + 1)
    factors = np.ones(8) if per_bin is None else np.asarray(per_bin, float)
    theta = np.zeros((M, tpl.n_cells, 8, radius + 1), np.float32)
    for s in range(M):
        theta[s] = (factors[:, None] * _profile(t, peak=0.05 + 0.01 * s, at=3 + 2 * s, end=end))[None]
    if seed is not None:
        theta *= np.random.default_rng(seed).uniform(0.5, 1.5, size=(M, tpl.n_cells, 1, 1)).astype(np.float32)
    lines = np.ones((M, tpl.n_cells, 8), np.int32)
    theta[:, masked] = 0
    lines[:, masked] = 0
    sigmas = np.arange(1, M + 1) if sigmas is None else np.asarray(sigmas, float)
    return WrinkleStatistics(theta=theta, lines=lines, extent=profile_extent(theta), sigmas_px=sigmas,
                             resolution=resolution, template_id=tpl.id, template_sha256=tpl.sha256,
                             cell_regions=regions)


PLACEMENT = identity_placement(template.default_template())


# ---- plain reference --------------------------------------------------------------


def ref_radial(row, r, cubic):
    """One bin's profile at radius r: linear, or Catmull-Rom continued oddly through 0."""
    i0 = int(math.floor(r))
    fr = r - i0
    if not cubic:
        return row[i0] * (1 - fr) + row[i0 + 1] * fr
    p0 = row[i0 - 1] if i0 >= 1 else -row[1]
    p1, p2 = row[i0], row[i0 + 1]
    p3 = row[i0 + 2] if i0 + 2 < len(row) else 0.0
    value = 0.5 * (2 * p1 + (p2 - p0) * fr + (2 * p0 - 5 * p1 + 4 * p2 - p3) * fr ** 2
                   + (3 * p1 - p0 - 3 * p2 + p3) * fr ** 3)
    return max(value, 0.0)


def ref_profile_value(profiles, s, cell, dx, dy, r, extent, cubic=False):
    if r < 0 or r > extent or r >= profiles.shape[3] - 1:
        return 0.0
    a = math.atan2(dy, dx) / (math.pi / 4)
    a = a + 8 if a < 0 else a
    k0 = int(math.floor(a)) % 8
    k1 = (k0 + 1) % 8
    fa = a - math.floor(a)
    return (ref_radial(profiles[s, cell, k0], r, cubic) * (1 - fa)
            + ref_radial(profiles[s, cell, k1], r, cubic) * fa)


def ref_blended(profiles, valid, s, ids, weights, dx, dy, r, extent, cubic):
    tot = norm = 0.0
    for cell, wj in zip(ids, weights):
        if cell < 0 or wj <= 0 or not valid[s, cell]:
            continue
        tot += wj * ref_profile_value(profiles, s, cell, dx, dy, r, extent, cubic)
        norm += wj
    return tot / norm if norm > 0 else 0.0


def ref_wrinkle(y, segs, reach, paper, lookup):
    """One wrinkle's rotation vector at pixel y (soft-nearest over its rows, written plainly;
    d from the smoothed tangent unless the rows have none or in paper mode) and its distance."""
    a, b = segs[:, 0:2], segs[:, 2:4]
    ab = b - a
    l2 = (ab ** 2).sum(1)
    t = np.where(l2 > 0, np.clip(((y - a) * ab).sum(1) / np.where(l2 > 0, l2, 1), 0, 1), 0)
    diff = y - (a + t[:, None] * ab)
    ri = np.hypot(diff[:, 0], diff[:, 1])
    rmin = ri.min()
    if rmin > reach:
        return np.zeros(2), rmin
    use = ri <= rmin + synthesis.CUTOFF
    w = np.exp(-(ri[use] ** 2 - rmin ** 2) / synthesis.SIGMA_W ** 2)
    geo = np.where(ri[use, None] > 0, diff[use] / np.maximum(ri[use, None], 1e-300), 0)
    tang = segs[use, 6:8] + t[use, None] * (segs[use, 8:10] - segs[use, 6:8])
    tl = np.hypot(tang[:, 0], tang[:, 1])
    normal = np.stack([-tang[:, 1], tang[:, 0]], 1) / np.maximum(tl, 1e-300)[:, None]
    normal *= np.where((normal * geo).sum(1) < 0, -1.0, 1.0)[:, None]
    dirs = geo if paper else np.where((tl > 1e-9)[:, None], normal, geo)
    mu = (w * (segs[use, 4] + t[use] * (segs[use, 5] - segs[use, 4])) * segs[use, 10]).sum() / w.sum()
    dvec = (w[:, None] * dirs).sum(0)
    dn = np.hypot(*dvec)
    d = (dvec[0] / dn, -dvec[1] / dn) if dn > 0 else (1.0, 0.0)
    theta = mu * lookup(d, (w * ri[use]).sum() / w.sum())
    return theta * np.array([d[1], -d[0]]), rmin


def reference(normals, mask, stats, strokes, mode="sum", gain=1.0):
    """The synthesis written plainly from the engine's segment rows (the stroke geometry is
    tested on its own): every node of every scale's lattice against every segment of every
    wrinkle, the lattice interpolated bilinearly, then the scales combined."""
    from app.engine.profiles import filled_profiles, valid_cells

    size = normals.shape[0]
    paper = mode == "paper"
    engine = synthesis.Synthesizer(normals, mask, stats, PLACEMENT, mode=mode)
    engine.set_strokes(strokes)
    wrinkles = [w for i, st in enumerate(strokes)
                for w in synthesis.stroke_wrinkles(st, size, M, mode=mode, placement=PLACEMENT, fades=engine.fades,
                                                   group=2 * i)]
    assert len(wrinkles) == len(strokes) + sum(st.mirror for st in strokes)
    own = [synthesis.wrinkle_rows(w) if paper else
           synthesis.wrinkle_rows(w, synthesis.duplicate_coverage(w, wrinkles, engine.duplicate_radius))
           for w in wrinkles]
    for s in range(M):
        expect = np.concatenate([rows[s] for rows in own])
        np.testing.assert_allclose(engine.segment_table(s)[:, :synthesis.GROUP], expect[:, :synthesis.GROUP],
                                   rtol=0, atol=1e-12)
    ids, weights = dual_graph_weights(PLACEMENT, size)
    profiles = filled_profiles(stats.theta, stats.lines)
    valid = valid_cells(stats.lines, stats.masked_cells)
    ratio = stats.resolution / size
    steps = synthesis.lattice_steps(stats.sigmas_px / ratio, mode)
    fields = []
    for s in range(M):
        rows, h = engine.segment_table(s), int(steps[s])
        n = (size - 1) // h + 2
        nodes = np.zeros((n, n, 2))
        for i in range(n):
            for j in range(n):
                r, c = min(i * h, size - 1), min(j * h, size - 1)

                def lookup(d, radius):
                    return ref_blended(profiles, valid, s, ids[r, c], weights[r, c], d[0], d[1], radius * ratio,
                                       stats.extent[s], not paper)

                near = mask[max(i * h - h, 0):i * h + h + 1, max(j * h - h, 0):j * h + h + 1].any()
                if len(rows) and near:
                    y = np.array([j * h, i * h], float)
                    omega = np.zeros(2)
                    groups = np.zeros(len(rows)) if paper else rows[:, synthesis.GROUP]
                    for g in np.unique(groups):
                        segs = rows[groups == g]
                        one, nearest = ref_wrinkle(y, segs, engine.reach[s], paper, lookup)
                        if not paper and h == 1 and nearest < synthesis.ANTIALIAS_RADIUS:
                            one = sum(ref_wrinkle(y + np.array([ox, oy]), segs, engine.reach[s], paper, lookup)[0]
                                      for oy in (-0.25, 0.25) for ox in (-0.25, 0.25)) / 4
                        omega += one
                    nodes[i, j] = omega
        at = np.arange(size)
        i0, f = at // h, (at % h) / h
        rows_i = nodes[i0] * (1 - f)[:, None, None] + nodes[i0 + 1] * f[:, None, None]
        fields.append(rows_i[:, i0] * (1 - f)[None, :, None] + rows_i[:, i0 + 1] * f[None, :, None])
    out = normals.astype(np.float64).copy()
    for r in range(size):
        for c in range(size):
            if not mask[r, c]:
                continue
            omegas = [field[r, c] for field in fields]
            n = out[r, c]
            if mode == "sum":
                rot = _rotation(gain * np.sum(omegas, axis=0))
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
    """Crossing, near-duplicate, tapered, mirrored and single-point strokes on lattices of
    1, 2 and 3 px, on a random face with a mask."""
    size = 48
    rng = np.random.default_rng(4)
    normals = rng.normal([0, 0, 4], 1, (size, size, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    mask = np.ones((size, size), bool)
    mask[:6, :10] = False
    stats = make_stats(resolution=size, radius=20, seed=3, sigmas=[1, 2, 3, 6, 9, 15])
    assert list(synthesis.lattice_steps(stats.sigmas_px, mode)) == ([1] * 6 if mode == "paper" else [1, 1, 1, 1, 2, 3])
    strokes = [line_stroke(0.35, 0.80, 0.65, 0.86, 0.1, 0.9, n=25),
               line_stroke(0.35, 0.80 + 0.7 / size, 0.65, 0.86 + 0.7 / size, 0.1, 0.9, n=18),
               line_stroke(0.45, 0.70, 0.55, 0.95, 0.6, n=9, taper=[0.1, 0.05]),
               line_stroke(0.40, 0.62, 0.45, 0.75, 0.5, n=7, mirror=True),
               Stroke(np.array([[0.62, 0.6, 0.3]]))]
    ours = synthesis.synthesize(normals.astype(np.float32), mask, stats, PLACEMENT, strokes, mode=mode, gain=1.7)
    ref = reference(normals.astype(np.float32), mask, stats, strokes, mode=mode, gain=1.7)
    diff = angles_between(ours.astype(np.float64), ref)
    assert diff.max() < 2e-5
    assert angles_between(ours.astype(np.float64), normals).max() > 0.02, "the strokes change the map"
    assert np.array_equal(ours[~mask], normals.astype(np.float32)[~mask])


def _plain_duplicate_coverage(wrinkle, others, rho):
    """`synthesis.duplicate_coverage` written plainly: every point against every point."""
    total = wrinkle.coverage.copy()
    for other in others:
        if other.group == wrinkle.group:
            continue
        both = (wrinkle.coverage.max(0) > 0) & (other.coverage.max(0) > 0)
        if not both.any():
            continue
        radius = synthesis.DUPLICATE_CUTOFF * rho[both].max()
        for i, p in enumerate(wrinkle.xy):
            d = np.hypot(*(other.xy - p).T)
            j = int(np.argmin(d))
            if d[j] > radius:
                continue
            cos = abs(float(wrinkle.tangents[i] @ other.tangents[j]))
            x = min(max((cos - math.cos(math.radians(30))) / (1 - math.cos(math.radians(30))), 0.0), 1.0)
            align = x * x * (3 - 2 * x)
            floor = math.exp(-synthesis.DUPLICATE_CUTOFF ** 2)
            for s in range(len(rho)):
                if d[j] < synthesis.DUPLICATE_CUTOFF * rho[s]:
                    near = (math.exp(-(d[j] / rho[s]) ** 2) - floor) / (1 - floor)
                    total[i, s] += near * align * other.coverage[j, s]
    knee = synthesis.COVERAGE_KNEE
    divisor = np.where(total <= 1, 1.0, np.where(total < 1 + knee, 1 + (total - 1) ** 2 / (2 * knee), total - knee / 2))
    return wrinkle.coverage / divisor


def test_duplicate_coverage_agrees_with_plain_reference():
    size = 128
    rho = np.array([1.0, 2.0, 3.0, 5.0, 9.0, 16.0])
    fades = np.full(M, 8.0)
    strokes = [line_stroke(0.3, 0.5, 0.7, 0.52, 0.3, 0.7, n=30), line_stroke(0.32, 0.51, 0.6, 0.53, 0.5, n=20),
               line_stroke(0.5, 0.3, 0.52, 0.7, 0.4, n=25), line_stroke(0.6, 0.505, 0.8, 0.6, 0.9, n=12)]
    wrinkles = [w for i, s in enumerate(strokes)
                for w in synthesis.stroke_wrinkles(s, size, M, fades=fades, group=2 * i)]
    for w in wrinkles:
        ours = synthesis.duplicate_coverage(w, wrinkles, rho)
        np.testing.assert_allclose(ours, _plain_duplicate_coverage(w, wrinkles, rho), rtol=1e-12, atol=1e-12)
    assert not np.allclose(synthesis.duplicate_coverage(wrinkles[1], wrinkles, rho), wrinkles[1].coverage)


def test_parallel_strokes_superpose_like_surfaces():
    """Two strokes 8 px apart at scale 2 (N = 512) give what each gives alone, added, in slope:
    no crease where one would take over. `paper` mode keeps the nearest-takes-over of §5.2."""
    size = 512
    stats = uniform_statistics(size)
    v, dv = 0.84, 8 / size
    a = line_stroke(0.3, v, 0.7, v, pressure_for(2), n=50, sid="a")
    b = line_stroke(0.3, v + dv, 0.7, v + dv, pressure_for(2), n=50, sid="b")
    for mode, bound in (("sum", 0.10), ("paper", None)):
        alone_a, alone_b, both = (slopes(synthesis.synthesize(*flat(size), stats, PLACEMENT, st, mode=mode))
                                  for st in ([a], [b], [a, b]))
        off = np.abs(both - (alone_a + alone_b)).max() / np.abs(alone_a).max()
        if bound is not None:
            assert off <= bound
        else:
            assert off > 0.3, "paper mode: the nearest stroke takes over between them"


def test_fig10_two_strokes_form_a_bulge_between_them():
    """Profiles end at the bulge peak (§4.3), so two strokes further apart than that form a bulge
    between them: each side tilts towards its own stroke and the height peaks between (Fig. 10)."""
    size = 128
    stats = make_stats(resolution=size)
    t = np.arange(stats.max_radius + 1)
    bump = np.where(t <= 10, 0.08 * np.sin(np.pi * t / 10), 0.0)
    stats = stats.with_theta(np.broadcast_to(bump, stats.theta.shape) * (stats.lines[..., None] > 0), {"op": "test"})
    lower, upper = 0.74, 0.86
    out = synthesis.synthesize(*flat(size), stats, PLACEMENT,
                               [line_stroke(0.3, lower, 0.7, lower, 0.4), line_stroke(0.3, upper, 0.7, upper, 0.4)])
    col = size // 2
    r_low, _ = conventions.uv_to_pixel(0.5, lower, size)
    r_up, _ = conventions.uv_to_pixel(0.5, upper, size)
    rows = np.arange(int(np.ceil(r_up)) + 1, int(np.floor(r_low)))
    slope_up = -out[rows, col, 1] / out[rows, col, 2]
    mid = 0.5 * (r_low + r_up)
    assert np.all(slope_up[rows > mid + 0.5] > 0), "height rises from the lower stroke"
    assert np.all(slope_up[rows < mid - 0.5] < 0), "and falls towards the upper one"


def _peak_along(out, v, u0=0.4, u1=0.6):
    """Largest tilt across a horizontal stroke at v, over the columns between u0 and u1."""
    size = out.shape[0]
    row = int(round(conventions.uv_to_pixel(0.5, v, size)[0]))
    c0, c1 = (int(conventions.uv_to_pixel(u, v, size)[1]) for u in (u0, u1))
    return np.abs(slopes(out)[row - 30:row + 31, c0:c1, 1]).max()


def test_sketchy_strokes_read_as_one_wrinkle():
    """Overdrawn strokes (the paper's Fig. 1 style) give one wrinkle, not a doubled one."""
    size = 512
    stats = uniform_statistics(size)
    p = pressure_for(3)
    whole = line_stroke(0.3, 0.84, 0.7, 0.84, p, n=60, sid="w")
    single = _peak_along(synthesis.synthesize(*flat(size), stats, PLACEMENT, [whole]), 0.84)
    twice = _peak_along(synthesis.synthesize(*flat(size), stats, PLACEMENT, [whole, whole.copy(id="w2")]), 0.84)
    assert 1.0 <= twice / single <= 1.2, "the same stroke drawn twice"
    beside = whole.copy(id="w3", points=whole.points + [0, 1.5 / size, 0])
    near = _peak_along(synthesis.synthesize(*flat(size), stats, PLACEMENT, [whole, beside]), 0.84)
    assert near / single <= 1.35, "two strokes 1.5 px apart"
    halves = [line_stroke(0.3, 0.84, 0.53, 0.84, p, n=40, sid="h1"), line_stroke(0.47, 0.84, 0.7, 0.84, p, n=40, sid="h2")]
    joined = synthesis.synthesize(*flat(size), stats, PLACEMENT, halves)
    one = synthesis.synthesize(*flat(size), stats, PLACEMENT, [whole])
    assert _peak_along(joined, 0.84, 0.45, 0.55) <= 1.2 * _peak_along(one, 0.84, 0.45, 0.55), "overlapping halves"


def test_crossing_strokes_add():
    size = 256
    stats = uniform_statistics(size)
    a = line_stroke(0.3, 0.8, 0.7, 0.8, pressure_for(3), n=40, sid="a")
    b = line_stroke(0.5, 0.65, 0.5, 0.95, pressure_for(3), n=40, sid="b")
    sa, sb, both = (slopes(synthesis.synthesize(*flat(size), stats, PLACEMENT, st)) for st in ([a], [b], [a, b]))
    assert np.abs(both - (sa + sb)).max() <= 0.05 * np.abs(sa).max()


def test_ends_fade_without_jumps_or_pits():
    """Along the stroke, no texel-to-texel jump above 25 % of the peak at the ends, and nothing
    at a tip stronger than the middle; a brush taper lengthens the fade."""
    size = 512
    stats = uniform_statistics(size)
    for scale in (1, 2, 3, 4, 5):
        out = synthesis.synthesize(*flat(size), stats, PLACEMENT, [line_stroke(0.3, 0.84, 0.7, 0.84, pressure_for(scale))])
        row = int(round(conventions.uv_to_pixel(0.5, 0.84, size)[0]))
        band = slopes(out)[row - 40:row + 41]
        magnitude = np.hypot(band[..., 0], band[..., 1])
        peak = magnitude.max()
        jump = np.abs(np.diff(band, axis=1)).max()
        assert jump <= 0.25 * peak, f"scale {scale}"
        along = magnitude.max(axis=0)
        middle = along[size // 2 - 5:size // 2 + 5].max()
        assert along.max() <= 1.1 * middle, f"scale {scale}: tip stronger than the middle"
    plain = line_stroke(0.3, 0.84, 0.7, 0.84, pressure_for(3))
    tapered = line_stroke(0.3, 0.84, 0.7, 0.84, pressure_for(3), taper=[0.1, 0.1])
    at = int(conventions.uv_to_pixel(0.34, 0.84, size)[1])
    tilt = [np.abs(slopes(synthesis.synthesize(*flat(size), stats, PLACEMENT, [s]))[:, at, 1]).max() for s in (plain, tapered)]
    assert tilt[1] < 0.7 * tilt[0]


@pytest.mark.parametrize("angle", [0.0, 7.0, 20.0, 45.0])
def test_no_streaks_along_a_straight_stroke(angle):
    """On uniform statistics the cross-section of a constant-pressure stroke varies ≤ 2 % along
    it: the depth of the furrow on either side (its slope across the stroke, integrated on a
    0.25-px line from the centre-line out), measured every pixel along the stroke."""
    from scipy.ndimage import map_coordinates

    size = 512
    stats = uniform_statistics(size)
    t = np.deg2rad(angle)
    stroke = line_stroke(0.5 - 0.2 * np.cos(t), 0.8 - 0.2 * np.sin(t), 0.5 + 0.2 * np.cos(t), 0.8 + 0.2 * np.sin(t),
                         pressure_for(2.5), n=80)
    slope = slopes(synthesis.synthesize(*flat(size), stats, PLACEMENT, [stroke]))
    row, col = conventions.uv_to_pixel(0.5, 0.8, size)
    normal_col, normal_row = np.sin(t), np.cos(t)
    across = slope[..., 0] * normal_col - slope[..., 1] * normal_row
    cross = np.arange(0.0, 25.0, 0.25)
    for side in (1.0, -1.0):
        depths = []
        for k in np.arange(-40, 41, 1.0):
            cx, cy = col + k * np.cos(t), row - k * np.sin(t)
            rr, cc = cy + side * cross * normal_row, cx + side * cross * normal_col
            depths.append(map_coordinates(across, [rr, cc], order=1).sum() * 0.25)
        depths = np.abs(depths)
        assert np.ptp(depths) <= 0.02 * depths.mean()


def test_real_statistics_change_smoothly_along_a_stroke():
    """Demo statistics (extracted): along a constant-pressure stroke across several template
    cells, no step larger than 10 % of the peak between neighbouring texels."""
    from app.engine import demo, profiles

    size = 512
    normals, mask = demo.demo_normals(size)
    stats = profiles.extract_statistics(normals, mask, PLACEMENT)
    for scale in (2, 3, 4):
        out = synthesis.synthesize(*flat(size), stats, PLACEMENT, [line_stroke(0.3, 0.83, 0.7, 0.83, pressure_for(scale))])
        row = int(round(conventions.uv_to_pixel(0.5, 0.83, size)[0]))
        band = slopes(out)[row - 40:row + 41]
        peak = np.hypot(band[..., 0], band[..., 1]).max()
        assert peak > 0.01
        assert np.abs(np.diff(band, axis=1)).max() <= 0.10 * peak, f"scale {scale}"


def test_subtexel_centre_lines_are_antialiased():
    """Wherever the stroke passes between two texel rows, the tilt flips across it by no more than
    the profile's own change between ±0.5 px, and the cross-section has no V at the bottom."""
    from app.engine.profiles import filled_profiles, profile_value

    size = 512
    stats = uniform_statistics(size)
    profile = filled_profiles(stats.theta, stats.lines)
    own = 2 * profile_value(profile, 1, 0, 0.0, 1.0, 0.5, float(stats.extent[1]), True)
    for offset in np.linspace(0.0, 0.95, 12):
        v = 0.84 + offset / size
        out = synthesis.synthesize(*flat(size), stats, PLACEMENT, [line_stroke(0.3, v, 0.7, v, pressure_for(2))])
        tilt = np.arctan2(out[:, size // 2, 1], out[:, size // 2, 2])
        line = conventions.uv_to_pixel(0.5, v, size)[0]
        below = int(np.floor(line))
        flip = abs(tilt[below + 1] - tilt[below])
        assert flip <= 1.15 * own
        steps = np.diff(tilt[below - 3:below + 5])
        assert np.all(np.abs(steps) <= 1.15 * own), "no V-kink at the bottom"


def test_lattices_match_an_every_pixel_evaluation(monkeypatch):
    """Coarse scales evaluated every few pixels and interpolated stay within 4 % of the peak of
    the same synthesis evaluated at every pixel, and within 2 % on 99 % of the texels (away from
    where the template's statistics stop: the interpolation softens that step over a node
    spacing; the largest differences are where the coverage along a stroke bends, at the
    vertices of its simplified polyline)."""
    from scipy.ndimage import minimum_filter

    size = 1024
    stats = uniform_statistics(size, 200)
    strokes = [line_stroke(0.35, 0.8, 0.65, 0.83, 0.3, 1.0, n=50), line_stroke(0.42, 0.75, 0.58, 0.88, 0.9, n=30)]
    coarse = synthesis.Synthesizer(*flat(size), stats, PLACEMENT)
    assert [lattice.step for lattice in coarse.lattices] == [1, 1, 1, 2, 3, 6]
    coarse.set_strokes(strokes)
    monkeypatch.setattr(synthesis, "LATTICE_PER_SIGMA", 0.0)
    fine = synthesis.Synthesizer(*flat(size), stats, PLACEMENT)
    fine.set_strokes(strokes)
    for s in range(M):
        step = coarse.lattices[s].step
        reached = np.abs(fine.rotation(s)).max(axis=-1) > 0
        inside = minimum_filter(reached, size=2 * step + 3)
        if not inside.any():
            continue
        error = np.abs(coarse.rotation(s) - fine.rotation(s)).max(axis=-1)[inside]
        peak = max(np.abs(fine.rotation(s)).max(), 1e-12)
        assert error.max() <= 0.04 * peak, f"scale {s + 1}, {step} px"
        assert np.percentile(error, 99) <= 0.02 * peak, f"scale {s + 1}, {step} px"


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
    """Random adds, edits, growth (open-ended, then committed), removals, near-duplicates and
    mirrored strokes: the incremental state equals a synthesis from scratch."""
    size = 96
    rng = np.random.default_rng(11)
    stats = make_stats(resolution=128, seed=1, sigmas=[2, 4, 6, 10, 18, 32])
    normals = rng.normal([0, 0, 5], 1, (size, size, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    mask = np.ones((size, size), bool)
    engine = synthesis.Synthesizer(normals, mask, stats, PLACEMENT)
    alive = {}
    for step in range(50):
        action = rng.choice(["add", "add", "edit", "remove", "grow", "copy"]) if alive else "add"
        if action == "add":
            u, v = rng.uniform(0.3, 0.7), rng.uniform(0.4, 0.9)
            stroke = line_stroke(u, v, u + rng.uniform(-0.2, 0.2), v + rng.uniform(-0.1, 0.1),
                                 rng.uniform(0, 1), rng.uniform(0, 1), n=int(rng.integers(2, 30)),
                                 sid=f"s{step}", gain=float(rng.uniform(0.5, 2)), mirror=bool(rng.random() < 0.3))
            engine.add(stroke)
            alive[stroke.id] = stroke
        elif action == "copy":
            source = alive[rng.choice(list(alive))]
            shift = np.array([rng.normal(0, 1.0 / size), rng.normal(0, 1.0 / size), 0.0])
            stroke = source.copy(id=f"s{step}", points=np.clip(source.points + shift, 0, 1))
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
            for _ in range(int(rng.integers(1, 6))):
                pts = alive[sid].points
                extra = np.clip(pts[-1] + rng.normal(0, 0.01, 3) * [1, 1, 10], 0, 1)
                alive[sid] = alive[sid].copy(points=np.vstack([pts, extra]))
                engine.replace(alive[sid], open_end=True)
            engine.replace(alive[sid])
        else:
            sid = rng.choice(list(alive))
            engine.remove(sid)
            del alive[sid]
    full = synthesis.synthesize(normals, mask, stats, PLACEMENT, list(alive.values()))
    assert len(alive) > 5
    assert angles_between(engine.output.astype(np.float64), full.astype(np.float64)).max() < 1e-4


def test_incremental_equals_full_when_scales_or_mirrors_change():
    """Edits that change which scales a stroke has beside a near-duplicate, or switch its mirror
    off on the midline (its own duplicate), keep the coverage sums equal to fresh ones."""
    size = 256
    stats = uniform_statistics(size)
    engine = synthesis.Synthesizer(*flat(size), stats, PLACEMENT)
    u = np.linspace(0.3, 0.7, 60)
    partner = Stroke(np.column_stack([u, np.full_like(u, 0.5), np.where(u < 0.55, 0.0, 1.0)]), id="partner")
    engine.add(partner)
    points = [[x, 0.5 + 1.0 / size, 0.0] for x in np.linspace(0.3, 0.5, 30)]
    grower = Stroke(np.array(points), id="grower")
    engine.add(grower)
    for k in range(1, 4):
        points.append([0.5 + 0.004 * k, 0.5 + 1.0 / size, 1.0])
        grower = grower.copy(points=np.array(points))
        engine.replace(grower, open_end=True)
    engine.replace(grower)
    midline = line_stroke(0.5 + 0.5 / size, 0.3, 0.5 + 0.5 / size, 0.7, 0.4, sid="midline", mirror=True)
    engine.add(midline)
    engine.replace(midline.copy(brush={"mirror": False}))
    fresh = synthesis.synthesize(*flat(size), stats, PLACEMENT, [partner, grower, midline.copy(brush={"mirror": False})])
    assert angles_between(engine.output.astype(np.float64), fresh.astype(np.float64)).max() < 1e-6
    index = synthesis.WrinkleIndex(engine._wrinkles.values(), engine.duplicate_radius)
    for group, wrinkle in engine._wrinkles.items():
        total = synthesis.coverage_sum(wrinkle, index.neighbours(wrinkle), engine.duplicate_radius)
        np.testing.assert_allclose(engine._totals[group], total, atol=1e-9)


def test_open_end_leaves_the_tip_unfaded_until_committed():
    size = 256
    stats = uniform_statistics(size)
    engine = synthesis.Synthesizer(*flat(size), stats, PLACEMENT)
    stroke = line_stroke(0.3, 0.8, 0.6, 0.8, pressure_for(3), n=40, sid="live")
    engine.replace(stroke, open_end=True)
    tip = int(conventions.uv_to_pixel(0.598, 0.8, size)[1])
    drawing = np.abs(slopes(engine.output)[:, tip, 1]).max()
    engine.replace(stroke)
    committed = np.abs(slopes(engine.output)[:, tip, 1]).max()
    assert committed < 0.2 * drawing
    fresh = synthesis.synthesize(*flat(size), stats, PLACEMENT, [stroke])
    assert angles_between(engine.output.astype(np.float64), fresh.astype(np.float64)).max() < 1e-6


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


def _cross_section(out, v, u=0.5):
    """Signed tilt angle about x (atan2(n_y, n_z)) down the column through u, with distances."""
    size = out.shape[0]
    row_line, col = conventions.uv_to_pixel(u, v, size)
    rows = np.arange(size)
    return rows - row_line, np.arctan2(out[:, int(round(col)), 1], out[:, int(round(col)), 2])


def _lookup_profile(stats, s, r):
    """The stored profile read as synthesis reads it (C¹ in r)."""
    from app.engine.profiles import filled_profiles, profile_value

    profile = filled_profiles(stats.theta, stats.lines)
    return np.array([profile_value(profile, s, 0, 0.0, 1.0, float(x), float(stats.extent[s]), True) for x in r])


def test_single_stroke_reproduces_the_profile_and_tilts_towards_it():
    """Fig. 13: a straight stroke at one scale gives the statistics' profile across it."""
    size = 256
    stats = make_stats(resolution=size)
    normals, mask = flat(size)
    out = synthesis.synthesize(normals, mask, stats, PLACEMENT, [line_stroke(0.30, 0.84, 0.70, 0.84, pressure_for(3), n=30)])
    offset, tilt = _cross_section(out, 0.84)
    near = (np.abs(offset) <= 15) & (np.abs(offset) >= 1.5)
    expect = _lookup_profile(stats, 2, np.abs(offset[near]))
    np.testing.assert_allclose(np.abs(tilt[near]), expect, rtol=0.02, atol=1e-6)
    strong = expect > 1e-3
    assert np.all((tilt[near][strong] < 0) == (offset[near][strong] < 0)), "normals tilt towards the stroke"
    assert np.abs(out[np.abs(offset) <= 15, size // 2, 0]).max() < 1e-6


def test_anisotropic_statistics_give_an_anisotropic_furrow():
    size = 256
    per_bin = [0.2, 0.6, 1.0, 0.6, 0.2, 0.6, 1.0, 0.6]
    stats = make_stats(resolution=size, per_bin=per_bin)
    normals, mask = flat(size)
    horizontal = synthesis.synthesize(normals, mask, stats, PLACEMENT, [line_stroke(0.35, 0.84, 0.65, 0.84, 0.4)])
    vertical = synthesis.synthesize(normals, mask, stats, PLACEMENT, [line_stroke(0.45, 0.78, 0.45, 0.90, 0.4)])
    across_h = np.abs(_cross_section(horizontal, 0.84)[1]).max()
    row = int(round(conventions.uv_to_pixel(0.45, 0.84, size)[0]))
    across_v = angles_between(vertical[row], normals[row]).max()
    assert across_h / across_v == pytest.approx(5.0, rel=0.02)


def test_statistics_of_another_resolution_are_rescaled():
    """Statistics measured at N = 256 drawn on maps of 256 and 512: radii scale by N_stats/N."""
    stats = make_stats(resolution=256)
    stroke = line_stroke(0.3, 0.84, 0.7, 0.84, pressure_for(3))
    for size in (256, 512):
        out = synthesis.synthesize(*flat(size), stats, PLACEMENT, [stroke])
        offset, tilt = _cross_section(out, 0.84)
        near = (np.abs(offset) <= 12 * size / 256) & (np.abs(offset) >= 1.5)
        expect = _lookup_profile(stats, 2, np.abs(offset[near]) * 256 / size)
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
    later = synthesis.synthesize(normals, mask, other, PLACEMENT, strokes + [line_stroke(0.4, 0.5, 0.6, 0.5, 0.5, sid="c")])
    assert angles_between(engine.output.astype(np.float64), later.astype(np.float64)).max() < 1e-6, \
        "later edits use the new statistics"
