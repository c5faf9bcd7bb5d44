"""Center-lines, boundaries, tracing and patch statistics (SPEC §4.3–4.6).

The Numba kernels are checked against a plainly written Python reference that follows the
spec's words pixel by pixel, and against synthetic furrows of known shape.
"""

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from app.engine import detail, profiles
from tests.conftest import gaussian_furrow, normals_from_height

EPS = 1e-6


def _step(vx, vy):
    """(d_row, d_col) of the 8-neighbour nearest the map direction (x right, y up)."""
    k = int(math.floor(math.atan2(vy, vx) / (math.pi / 4) + 0.5)) % 8
    angle = k * math.pi / 4
    return -int(round(math.sin(angle))), int(round(math.cos(angle)))


def ref_walk_to_stop(theta, v, mask, r0, c0, sign, max_steps):
    h, w = theta.shape
    r, c = r0, c0
    for _ in range(max_steps):
        dr, dc = _step(sign * v[r, c, 0], sign * v[r, c, 1])
        r, c = r + dr, c + dc
        if not (0 <= r < h and 0 <= c < w) or not mask[r, c]:
            return None
        if theta[r, c] < EPS or v[r, c] @ v[r0, c0] < EPS:
            return r, c
    return None


def ref_marks(theta, v, mask, max_steps):
    centre = np.zeros(theta.shape, bool)
    boundary = np.zeros(theta.shape, bool)
    for r0 in range(theta.shape[0]):
        for c0 in range(theta.shape[1]):
            if not mask[r0, c0] or theta[r0, c0] <= EPS:
                continue
            hit = ref_walk_to_stop(theta, v, mask, r0, c0, 1, max_steps)
            if hit:
                centre[hit] = True
            hit = ref_walk_to_stop(theta, v, mask, r0, c0, -1, max_steps)
            if hit:
                boundary[hit] = True
    return centre, boundary


def ref_walk_to_marked(v, mask, marked, r, c, sign, max_steps):
    h, w = mask.shape
    if marked[r, c]:
        return r, c
    for _ in range(max_steps):
        dr, dc = _step(sign * v[r, c, 0], sign * v[r, c, 1])
        r, c = r + dr, c + dc
        if not (0 <= r < h and 0 <= c < w) or not mask[r, c]:
            return None
        if marked[r, c]:
            return r, c
    return None


def ref_bilinear(img, row, col):
    h, w = img.shape
    row = min(max(row, 0.0), h - 1.0)
    col = min(max(col, 0.0), w - 1.0)
    r0, c0 = min(int(row), h - 2), min(int(col), w - 2)
    fr, fc = row - r0, col - c0
    return ((1 - fr) * ((1 - fc) * img[r0, c0] + fc * img[r0, c0 + 1])
            + fr * ((1 - fc) * img[r0 + 1, c0] + fc * img[r0 + 1, c0 + 1]))


def ref_trace(theta, v, mask, centre, boundary, cells, n_cells, max_len, floor=None, power=0.0):
    """Every pixel's line, sampled plainly; with a per-cell `floor`, samples reduced in quadrature
    and each line weighted by its reduced peak to the `power` (lines without weight not counted)."""
    sums = np.zeros((n_cells, 8, max_len + 1))
    weights = np.zeros((n_cells, 8))
    lines = np.zeros((n_cells, 8), int)
    for r in range(theta.shape[0]):
        for c in range(theta.shape[1]):
            if not mask[r, c] or theta[r, c] <= EPS:
                continue
            x0 = ref_walk_to_marked(v, mask, centre, r, c, 1, max_len)
            x1 = ref_walk_to_marked(v, mask, boundary, r, c, -1, max_len)
            if x0 is None or x1 is None or cells[x0] < 0:
                continue
            dx, dy = x1[1] - x0[1], -(x1[0] - x0[0])
            length = math.hypot(dx, dy)
            if length == 0 or length > max_len:
                continue
            dx, dy = dx / length, dy / length
            k = int(math.floor(math.atan2(dy, dx) / (math.pi / 4) + 0.5)) % 8
            cell = cells[x0]
            f = 0.0 if floor is None else float(floor[cell])
            samples = [math.sqrt(max(ref_bilinear(theta, x0[0] - t * dy, x0[1] + t * dx) ** 2 - f * f, 0.0))
                       for t in range(int(math.floor(length)) + 1)]
            weight = 1.0 if power == 0 else max(samples) ** power
            if weight <= 0:
                continue
            for t, value in enumerate(samples):
                sums[cell, k, t] += weight * value
            weights[cell, k] += weight
            lines[cell, k] += 1
    return sums, weights, lines


def _random_face(size, seed, smooth=2.0, amp=6.0):
    rng = np.random.default_rng(seed)
    return normals_from_height(gaussian_filter(rng.standard_normal((size, size)), smooth) * amp)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernels_agree_with_plain_reference(seed):
    size, max_len = 40, 12
    normals = _random_face(size, seed)
    mask = np.ones((size, size), bool)
    mask[:3, :] = False
    mask[20:24, 10:18] = False
    cells = (np.arange(size)[:, None] // 10) * 4 + np.arange(size)[None, :] // 10
    cells[30:, 30:] = -1
    maps = detail.detail_maps(normals, mask, np.array([1.0, 2.0, 4.0]))
    for v, theta in zip(maps.v, maps.theta):
        centre, boundary = profiles.centerlines_and_boundaries(theta, v, mask, max_len)
        ref_c, ref_b = ref_marks(theta, v, mask, max_len)
        assert np.array_equal(centre, ref_c) and np.array_equal(boundary, ref_b)
        assert centre.any() and boundary.any()
        sums, weights, lines = profiles.trace_cross_sections(theta, v, mask, centre, boundary, cells, 16, max_len)
        ref_sums, ref_weights, ref_lines = ref_trace(theta, v, mask, centre, boundary, cells, 16, max_len)
        assert np.array_equal(lines, ref_lines) and lines.sum() > 50
        assert np.array_equal(weights, lines), "the plain mean weighs every line by one"
        np.testing.assert_allclose(sums, ref_sums, rtol=1e-6, atol=1e-9)
        floor = np.random.default_rng(seed).uniform(0.0, np.median(theta[mask]), 16)
        sums, weights, lines = profiles.trace_cross_sections(theta, v, mask, centre, boundary, cells, 16, max_len,
                                                             floor=floor, power=4.0)
        ref_sums, ref_weights, ref_lines = ref_trace(theta, v, mask, centre, boundary, cells, 16, max_len, floor, 4.0)
        assert np.array_equal(lines, ref_lines) and 0 < lines.sum() < ref_lines.size * 1000
        np.testing.assert_allclose(weights, ref_weights, rtol=1e-5, atol=1e-6 * ref_weights.max())
        np.testing.assert_allclose(sums, ref_sums, rtol=1e-5, atol=1e-6 * ref_sums.max())


@pytest.mark.parametrize("factor, power", [(0.0, 0.0), (0.75, 3.0)])
def test_patch_statistics_is_the_weighted_mean_over_lines_with_zero_past_the_end(factor, power):
    """Eq. 2 (`0, 0`: the paper's plain mean) and the robust default (noise floor per cell read
    from the lower quartile of Θ_s, strength-weighted lines), against the plain reference."""
    size, max_len = 40, 12
    normals = _random_face(size, 5)
    mask = np.ones((size, size), bool)
    cells = (np.arange(size)[:, None] // 20) * 2 + np.arange(size)[None, :] // 20
    params = profiles.ExtractionParams(sigmas_at_1024=(25.6, 51.2), max_length_at_1024=max_len * 1024 / size,
                                       noise_floor_factor=factor, strength_power=power)
    stats = profiles.patch_statistics(normals, mask, cells, ["a", "b", "c", "d"], "t", "x", params)
    maps = detail.detail_maps(normals, mask, params.sigmas_px(size))
    for s in range(2):
        floor = np.array([np.quantile(maps.theta[s][cells == c], 0.25) for c in range(4)]) * math.sqrt(2) \
            / math.sqrt(2 * math.log(4 / 3))
        np.testing.assert_allclose(stats.noise_floor[s], floor, rtol=1e-5)
        centre, boundary = ref_marks(maps.theta[s], maps.v[s], mask, max_len)
        sums, weights, lines = ref_trace(maps.theta[s], maps.v[s], mask, centre, boundary, cells, 4, max_len,
                                         factor * floor, power)
        expect = np.where(weights[..., None] > 0, sums / np.where(weights > 0, weights, 1)[..., None], 0)
        np.testing.assert_allclose(stats.theta[s], expect, rtol=1e-4, atol=1e-6 * expect.max())
        assert np.array_equal(stats.lines[s], lines)
        assert np.array_equal(stats.lines[s], lines)
    assert stats.theta.shape == (2, 4, 8, max_len + 1)


def _marked_distances(marked, distance_to_truth):
    return distance_to_truth[marked]


@pytest.mark.parametrize("width", [3.0, 5.0, 8.0])
def test_straight_furrow_centerline_within_one_pixel(width):
    size = 200
    angle = 0.3
    rr, cc = np.mgrid[:size, :size].astype(float)
    normal = np.array([math.cos(angle), math.sin(angle)])
    signed = (cc - 100.4) * normal[0] - (rr - 99.7) * normal[1]
    normals = normals_from_height(gaussian_furrow(signed, 3.0, width))
    mask = np.ones((size, size), bool)
    sigma = width / 2.0
    maps = detail.detail_maps(normals, mask, np.array([sigma, 2 * sigma]))
    inner = (np.abs(rr - 100) < 60) & (np.abs(cc - 100) < 60)
    for v, theta in zip(maps.v, maps.theta):
        centre, boundary = profiles.centerlines_and_boundaries(theta, v, mask, 100)
        band = inner & (np.abs(signed) < width)
        assert centre[band].any()
        assert np.abs(signed[centre & band]).max() <= 1.0
        along = np.round((cc - 100.4) * -normal[1] - (rr - 99.7) * normal[0]).astype(int)
        found = {a for a in np.unique(along[centre & band])}
        wanted = set(range(-40, 41))
        assert wanted <= found, "a center-line pixel within 1 px at every position along the furrow"
        assert not (boundary & (np.abs(signed) < 0.5 * width) & inner).any()


def test_curved_and_crossing_furrows_centerlines_within_one_pixel():
    """Every point of a circular and a crossing straight furrow has a center-line pixel within
    1 px; marked pixels near a furrow lie within about one 8-neighbour step (√2 px) of it
    (plus the slight inward shift that smoothing gives a curved valley)."""
    size, cy, cx, radius = 220, 110.2, 109.6, 60.0
    rr, cc = np.mgrid[:size, :size].astype(float)
    radial = np.hypot(rr - cy, cc - cx) - radius
    a = 1.1
    line = (cc - 110.3) * math.cos(a) - (rr - 110.0) * math.sin(a)
    height = np.minimum(gaussian_furrow(radial, 3.0, 4.0), gaussian_furrow(line, 2.0, 3.0))
    normals = normals_from_height(height)
    mask = np.ones((size, size), bool)
    maps = detail.detail_maps(normals, mask, np.array([2.0]))
    centre, _ = profiles.centerlines_and_boundaries(maps.theta[0], maps.v[0], mask, 100)
    marked = np.argwhere(centre).astype(float)
    interior = (rr > 20) & (rr < size - 20) & (cc > 20) & (cc < size - 20)

    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    circle = np.stack([cy - radius * np.sin(t), cx + radius * np.cos(t)], 1)
    s = np.linspace(-100, 100, 400)
    straight = np.stack([110.0 + s * math.cos(a), 110.3 + s * math.sin(a)], 1)
    for points, own, other, w in ((circle, radial, line, 4.0), (straight, line, radial, 3.0)):
        inside = np.all((points > 12) & (points < size - 12), axis=1)
        r_i, c_i = np.round(points[:, 0]).astype(int).clip(0, size - 1), np.round(points[:, 1]).astype(int).clip(0, size - 1)
        away = np.abs(other[r_i, c_i]) > 4 * w
        points = points[inside & away]
        assert len(points) > 100
        nearest = np.sqrt(((points[:, None, :] - marked[None, :, :]) ** 2).sum(-1)).min(axis=1)
        assert nearest.max() <= 1.0
        band = centre & (np.abs(own) < w) & (np.abs(other) > 4 * w) & interior
        assert np.abs(own[band]).max() <= 1.5
        assert np.median(np.abs(own[band])) <= 0.75


def test_straight_furrow_profile_matches_one_dimensional_angle_profile():
    """The traced profile of a straight furrow is Θ_s along its cross-section, computed in 1D.

    Only lines starting on the furrow's own center-line count (the cell covers it alone):
    the outer zero crossings of Θ_s's band-pass are center-lines of the method too.
    """
    size, width, depth = 128, 5.0, 3.0
    x = np.arange(size) - 64.0
    height_1d = gaussian_furrow(x, depth, width)
    normals = normals_from_height(np.repeat(height_1d[None, :], size, axis=0))
    mask = np.ones((size, size), bool)
    rows, cols = np.mgrid[:size, :size]
    cells = np.where((rows > 20) & (rows < 108) & (np.abs(cols - 64) <= 3), 0, -1)
    params = profiles.ExtractionParams(sigmas_at_1024=(16.0, 32.0), max_length_at_1024=400, noise_floor_factor=0.0,
                                       strength_power=0.0)
    stats = profiles.patch_statistics(normals, mask, cells, ["flat"], "t", "x", params)

    n1 = normals[0].astype(np.float64)
    prev = n1
    for s, sigma in enumerate(params.sigmas_px(size)):
        smooth = np.stack([gaussian_filter(n1[:, c], sigma, mode="constant") for c in range(3)], -1)
        smooth /= np.linalg.norm(smooth, axis=-1, keepdims=True)
        theta_1d = np.arccos(np.clip((smooth * prev).sum(-1), -1, 1))
        prev = smooth
        assert stats.lines[s, 0, 0] > 0 and stats.lines[s, 0, 4] > 0
        assert stats.lines[s, 0, [1, 2, 3, 5, 6, 7]].sum() == 0, "cross-sections of a vertical furrow are horizontal"
        shortest = 4
        right = stats.theta[s, 0, 0, :shortest + 1]
        left = stats.theta[s, 0, 4, :shortest + 1]
        np.testing.assert_allclose(right, theta_1d[64:64 + shortest + 1], rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(left, theta_1d[64 - shortest:65][::-1], rtol=1e-4, atol=1e-7)
        assert stats.theta[s, 0, 0, shortest + 12:].max() == 0.0, "zero past the boundary"


def test_profile_lookup_polar_and_radial_interpolation():
    theta = np.zeros((1, 2, 8, 11), np.float32)
    theta[0, 0, 0] = np.linspace(0, 1, 11)
    theta[0, 0, 1] = 2 * np.linspace(0, 1, 11)
    theta[0, 1, :] = 0.5
    extent = 8.0
    f = profiles.profile_value
    assert f(theta, 0, 0, 1.0, 0.0, 5.0, extent) == pytest.approx(0.5)
    assert f(theta, 0, 0, 1.0, 1.0, 5.0, extent) == pytest.approx(1.0)
    half = (math.cos(math.pi / 8), math.sin(math.pi / 8))
    assert f(theta, 0, 0, *half, 5.0, extent) == pytest.approx(0.75)
    assert f(theta, 0, 0, 1.0, 0.0, 5.25, extent) == pytest.approx(0.525)
    assert f(theta, 0, 0, 1.0, 0.0, 8.5, extent) == 0.0
    valid = np.array([[True, True]])
    ids = np.array([0, 1, -1, 1], np.int16)
    w = np.array([0.25, 0.5, 0.1, 0.15], np.float32)
    value = profiles.blended_profile_value(theta, valid, 0, ids, w, 1.0, 0.0, 5.0, extent)
    assert value == pytest.approx((0.25 * 0.5 + 0.65 * 0.5) / 0.9)
    valid[0, 1] = False
    assert profiles.blended_profile_value(theta, valid, 0, ids, w, 1.0, 0.0, 5.0, extent) == pytest.approx(0.5)


def test_empty_direction_bins_are_filled_from_neighbours():
    theta = np.zeros((1, 1, 8, 3), np.float32)
    lines = np.zeros((1, 1, 8), np.int32)
    theta[0, 0, 2] = 1.0
    theta[0, 0, 6] = 3.0
    lines[0, 0, [2, 6]] = 5
    filled = profiles.filled_profiles(theta, lines)
    assert filled[0, 0, 2, 1] == 1.0 and filled[0, 0, 6, 1] == 3.0
    assert filled[0, 0, 4, 1] == pytest.approx(2.0)
    assert filled[0, 0, 3, 1] == pytest.approx(1.5)
    assert filled[0, 0, 0, 1] == pytest.approx(2.0)
    assert np.all(filled[..., 0] == 0), "no tilt on the stroke itself, where its direction is undefined"


def test_demo_face_forehead_lines_are_traced_vertically():
    """Horizontal forehead furrows give cross-sections along ±y: bins 2 and 6 dominate."""
    from app.engine import demo, template
    from app.engine.placement import identity_placement

    normals, mask = demo.demo_normals(512)
    stats = profiles.extract_statistics(normals, mask, identity_placement(template.default_template()))
    forehead = [i for i, r in enumerate(stats.cell_regions) if r == "forehead"]
    per_bin = stats.lines[1, forehead].sum(axis=0)
    assert per_bin[[2, 6]].sum() > 2 * per_bin[[0, 4]].sum()
    masked = stats.masked_cells
    assert masked.any() and stats.lines[:, masked].sum() == 0


def test_polar_profile_samples_the_synthesis_lookup_around_the_circle():
    from tests.test_synthesis import make_stats

    stats = make_stats(per_bin=[1, 2, 3, 4, 5, 6, 7, 8], seed=3)
    s, cell = 2, int(np.nonzero(~stats.masked_cells)[0][0])
    angles, radii, values = profiles.polar_profile(stats, s, cell, n_angles=16)
    assert angles.shape == (16,) and radii.shape == (stats.max_radius + 1,)
    assert values.shape == (16, stats.max_radius + 1)
    filled = profiles.filled_profiles(stats.theta, stats.lines)
    inside = radii[(radii <= stats.extent[s]) & (radii < stats.max_radius)].astype(int)
    for k in range(8):
        assert np.allclose(values[2 * k, inside], filled[s, cell, k, inside], atol=1e-6), f"bin {k} at its angle"
    between = 0.5 * (filled[s, cell, 0, inside] + filled[s, cell, 1, inside])
    assert np.allclose(values[1, inside], between, atol=1e-6), "angles between bins interpolate"
    assert np.all(values[:, radii > stats.extent[s]] == 0)
    with pytest.raises(ValueError, match="outside"):
        profiles.polar_profile(stats, stats.n_scales, cell)


def test_polar_image_is_the_polar_profile_on_a_cartesian_grid():
    from tests.test_synthesis import make_stats

    stats = make_stats(per_bin=[1, 2, 3, 4, 5, 6, 7, 8], seed=4)
    s, cell = 3, int(np.nonzero(~stats.masked_cells)[0][0])
    coords, image = profiles.polar_image(stats, s, cell, n=41)
    assert image.shape == (41, 41) and coords[0] == -stats.extent[s] and coords[-1] == stats.extent[s]
    filled = profiles.filled_profiles(stats.theta, stats.lines)
    extent = float(stats.extent[s])
    centre = 20
    for j in range(21, 41):
        r = float(coords[j])
        want = profiles.profile_value(filled, s, cell, 1.0, 0.0, r, extent, True)
        assert image[centre, j] == pytest.approx(want, abs=1e-6), "the +x ray is bin 0"
        up = profiles.profile_value(filled, s, cell, 0.0, 1.0, r, extent, True)
        assert image[j, centre] == pytest.approx(up, abs=1e-6), "up is bin 2 (y up)"
        assert up != pytest.approx(want, abs=1e-6)
