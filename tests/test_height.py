"""Normal-to-height (SPEC §7): ground truth height → normals → height per method, the masked
solver against a sparse direct solve, texel-size scaling, local delta heights (against known
added detail, a sparse Dirichlet solve and synthesized strokes), and `wrinkles height`."""

import numpy as np
import pytest
from scipy import ndimage, sparse
from scipy.sparse.linalg import spsolve

from app import cli
from app.engine import export, height, imagefiles
from app.engine.normalmaps import height_to_normals
from benchmarks.bench_height import face_mask, ground_truth_height, relative_rms, texel_uv


@pytest.fixture(scope="module")
def truth512():
    return ground_truth_height(512)


@pytest.fixture(scope="module")
def truth256():
    return ground_truth_height(256)


def _detail(a: np.ndarray) -> np.ndarray:
    """What is left after removing the low frequencies (a Gaussian blur of σ = 6 px)."""
    return a - ndimage.gaussian_filter(a, 6.0)


# ----------------------------------------------------------------------------- lsq


def test_lsq_recovers_ground_truth_on_rectangle_and_face_mask(truth512):
    full = height.integrate(height_to_normals(truth512, 1.0))
    assert full.dtype == np.float32 and abs(float(full.mean())) < 1e-3
    assert relative_rms(full, truth512) <= 1e-3

    mask = face_mask(512)
    masked = height.integrate(height_to_normals(truth512, 1.0, mask), mask)
    assert relative_rms(masked, truth512, mask) <= 5e-3
    assert np.all(masked[~mask] == 0.0) and abs(float(masked[mask].mean())) < 1e-3


def _sparse_reference(gx, gy, mask):
    """The same normal equations built edge by edge and solved by spsolve (one texel pinned
    per component), then zero mean per component."""
    rows, cols = mask.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    g_col, g_row = gx, -gy
    entries, rhs = [], []
    for a, b, flux in ((index[:, :-1], index[:, 1:], 0.5 * (g_col[:, :-1] + g_col[:, 1:])),
                       (index[:-1, :], index[1:, :], 0.5 * (g_row[:-1, :] + g_row[1:, :]))):
        inside = mask.ravel()[a.ravel()] & mask.ravel()[b.ravel()]
        entries.append((a.ravel()[inside], b.ravel()[inside]))
        rhs.append(flux.ravel()[inside])
    i = np.concatenate([e[0] for e in entries])
    j = np.concatenate([e[1] for e in entries])
    edges = len(i)
    d = sparse.csr_matrix((np.r_[-np.ones(edges), np.ones(edges)], (np.r_[np.arange(edges), np.arange(edges)],
                                                                      np.r_[i, j])), shape=(edges, rows * cols))
    a = (d.T @ d).tolil()
    b = d.T @ np.concatenate(rhs)
    labels, count = ndimage.label(mask)
    pinned = [int(np.flatnonzero(labels.ravel() == k)[0]) for k in range(1, count + 1)]
    pinned += list(np.flatnonzero(~mask.ravel()))
    for p in pinned:
        a.rows[p], a.data[p] = [p], [1.0]
        b[p] = 0.0
    x = spsolve(a.tocsr(), b).reshape(rows, cols)
    for k in range(1, count + 1):
        x[labels == k] -= x[labels == k].mean()
    return np.where(mask, x, 0.0)


def test_masked_and_full_solvers_match_a_sparse_direct_solve():
    rng = np.random.default_rng(3)
    rows, cols = 24, 30
    gx, gy = rng.normal(size=(2, rows, cols))  # not integrable: a genuine least-squares fit
    mask = np.ones((rows, cols), dtype=bool)
    mask[8:12, 5:20] = False                   # a hole
    mask[:, 24] = False                        # a second component on the right
    mask[3, 27] = False
    mask[0, 0] = False
    for m in (mask, np.ones((rows, cols), dtype=bool)):
        ours = height.lsq(gx * m, gy * m, m, tol=1e-12)
        reference = _sparse_reference(gx * m, gy * m, m)
        assert np.max(np.abs(ours - reference)) <= 1e-5 * np.max(np.abs(reference))
        labels, count = ndimage.label(m)
        assert count == (2 if m is mask else 1)
        for k in range(1, count + 1):
            assert abs(float(ours[labels == k].mean())) < 1e-5


def test_sign_conventions_y_up():
    """A surface rising to the right (+x) and up (+v, towards row 0) integrates to exactly that."""
    size = 64
    u, v = texel_uv(size)
    ramp = 3.0 * u * size + 2.0 * v * size
    normals = height_to_normals(ramp, 1.0)
    assert normals[10, 10, 0] < 0 and normals[10, 10, 1] < 0
    h = height.integrate(normals)
    assert h[0, -1] > h[-1, 0]
    assert relative_rms(h, ramp) < 1e-5


def test_texel_size_scales_heights(truth256):
    normals = height_to_normals(truth256, 1.0)
    once = height.integrate(normals)
    assert np.allclose(height.integrate(normals, texel_size=2.0), 2.0 * once, atol=1e-4)
    assert np.allclose(height.integrate(normals, texel_size=np.full(once.shape, 2.0)), 2.0 * once, atol=1e-4)
    with pytest.raises(ValueError, match="texel size"):
        height.integrate(normals, texel_size=-1.0)


def _furrow(size: int, start, end, depth: float, width: float) -> np.ndarray:
    """A straight furrow of known cross-section (a valley with low bulges, as wrinkles have)
    between two points (row, col), fading in and out over 20 px: exactly 0 beyond 6 widths."""
    r, c = np.mgrid[0:size, 0:size].astype(np.float64)
    (r0, c0), (r1, c1) = start, end
    dr, dc = r1 - r0, c1 - c0
    length = np.hypot(dr, dc)
    along = ((r - r0) * dr + (c - c0) * dc) / length
    t = np.clip(along / length, 0.0, 1.0)
    q = (np.hypot(r - r0 - t * dr, c - c0 - t * dc) / width) ** 2
    fade = np.clip(np.minimum(along, length - along) / 20.0, 0.0, 1.0)
    return np.where(q < 36.0, -depth * (1.0 - 0.5 * q) * np.exp(-q), 0.0) * fade * fade * (3.0 - 2.0 * fade)


def test_delta_height_is_the_added_detail_and_exactly_zero_beyond_its_window():
    size = 256
    added = _furrow(size, (50, 40), (110, 160), 3.0, 5.0) + _furrow(size, (190, 30), (160, 220), 2.0, 8.0)
    flat = height_to_normals(np.zeros((size, size)), 1.0)
    output = height_to_normals(added, 1.0)
    assert np.max(np.abs(height.delta_height(flat, flat))) == 0.0
    delta = height.delta_height(output, flat)
    peak = float(np.abs(added).max())
    assert np.max(np.abs(delta - added)) <= 0.03 * peak          # the central differences' own error
    assert np.sqrt(np.mean((delta - added) ** 2)) <= 0.003 * peak
    changed = np.abs(output - flat).max(axis=-1) > height.CHANGE_TOLERANCE
    reach = ndimage.distance_transform_edt(~changed)
    margin = height.DELTA_MARGIN_AT_1024 * size / 1024
    assert np.all(delta[reach > margin] == 0.0) and (reach > margin).mean() > 0.3
    wider = height.delta_height(output, flat, margin=3 * margin)
    assert np.max(np.abs(wider - delta)) <= 0.01 * peak         # the window's size hardly matters
    for method in ("dm11", "fft"):
        other = height.delta_height(output, flat, method=method)
        assert np.corrcoef(_detail(other).ravel(), _detail(added).ravel())[0, 1] > 0.9
    dm11 = height.delta_height(output, flat, method="dm11", length=24)
    assert np.abs(dm11[reach > 24 + 2]).max() <= 1e-6 * peak    # rays that cross no change add nothing
    with pytest.raises(ValueError, match="margin"):
        height.delta_height(output, flat, margin=0.5)
    with pytest.raises(ValueError, match="differ in size"):
        height.delta_height(output, flat[:128, :128])


def _turned_onto(detail: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Detail normals (relative to +z) carried onto the base normals by the smallest rotation
    taking +z to each base normal: how synthesis adds a wrinkle to a tilted surface."""
    a = np.stack([-base[..., 1], base[..., 0], np.zeros(base.shape[:2])], axis=-1)      # z × n
    c = base[..., 2:3]
    return detail * c + np.cross(a, detail) + a * np.sum(a * detail, axis=-1, keepdims=True) / (1.0 + c)


def test_delta_height_on_a_masked_tilted_face(truth256):
    """A dimple added to a tilted, masked face the way strokes add wrinkles (its normals turned
    with the surface's): the delta is the dimple as the flat face has it, and local."""
    mask = face_mask(256)
    base = height_to_normals(truth256, 1.0, mask)
    u, v = texel_uv(256)
    r2 = (((u - 0.5) * 256) ** 2 + ((v - 0.4) * 256) ** 2) / 50.0
    dimple = np.where(r2 < 16.0, -3.0 * np.exp(-r2), 0.0)
    output = _turned_onto(height_to_normals(dimple, 1.0), base)
    output[~mask] = base[~mask]
    assert np.degrees(np.arccos(base[int(0.6 * 256), 128, 2])) > 15.0   # the dimple sits on a slope
    delta = height.delta_height(output, base, mask)
    assert np.all(delta[~mask] == 0.0)
    assert np.max(np.abs(delta - dimple)) <= 0.02 * 3.0
    assert np.all(delta[ndimage.distance_transform_edt(dimple == 0) > 8] == 0.0)
    ox, oy = height.slopes(output, 1.0, mask)
    ix, iy = height.slopes(base, 1.0, mask)
    plain = height.local_lsq(ox - ix, oy - iy, mask, delta != 0, 4.0)
    assert np.max(np.abs(plain - dimple)) > 0.05 * 3.0, "slopes against the frame see the tilt, not the dimple"


def test_relative_normals_measure_against_the_input():
    rng = np.random.default_rng(5)
    base = rng.normal(size=(6, 6, 3))
    base[..., 2] = np.abs(base[..., 2]) + 0.3
    base /= np.linalg.norm(base, axis=-1, keepdims=True)
    out = rng.normal(size=(6, 6, 3))
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    assert np.allclose(height.relative_normals(base, base), [0.0, 0.0, 1.0])
    turned = height.relative_normals(out, base)
    assert np.allclose(np.linalg.norm(turned, axis=-1), 1.0)
    assert np.allclose(turned[..., 2], np.einsum("ijk,ijk->ij", out, base))    # the angle to the input is kept
    flat = np.broadcast_to([0.0, 0.0, 1.0], base.shape)
    assert np.allclose(height.relative_normals(out, flat), out)


def _dirichlet_reference(gx, gy, mask, window):
    """`local_lsq` written out: one unknown per window texel, every 4-neighbour edge inside the
    mask that touches the window, h = 0 on the mask texels outside it; spsolve, and zero mean
    on window pieces that meet no such texel."""
    rows, cols = mask.shape
    unknown = -np.ones((rows, cols), np.int64)
    unknown[window] = np.arange(window.sum())
    g_col, g_row = gx, -gy
    lines, cols_, vals, rhs = [], [], [], []
    edge = 0
    for (r0, c0), (r1, c1), g in (((0, 0), (0, 1), g_col), ((0, 0), (1, 0), g_row)):
        for r in range(rows - r1):
            for c in range(cols - c1):
                a, b = (r, c), (r + r1, c + c1)
                if not (mask[a] and mask[b]) or not (window[a] or window[b]):
                    continue
                for k, sign in ((a, -1.0), (b, 1.0)):
                    if window[k]:
                        lines.append(edge)
                        cols_.append(unknown[k])
                        vals.append(sign)
                rhs.append(0.5 * (g[a] + g[b]))
                edge += 1
    d = sparse.csr_matrix((vals, (lines, cols_)), shape=(edge, int(window.sum())))
    a = (d.T @ d).tolil()
    b = d.T @ np.array(rhs)
    labels, count = ndimage.label(window)
    touching = ndimage.binary_dilation(window) & mask & ~window
    floating = [k for k in range(1, count + 1) if not (ndimage.binary_dilation(labels == k) & touching).any()]
    for k in floating:
        p = unknown[labels == k][0]
        a.rows[p], a.data[p] = [p], [1.0]
        b[p] = 0.0
    x = np.zeros((rows, cols))
    x[window] = spsolve(a.tocsr(), b)
    for k in floating:
        x[labels == k] -= x[labels == k].mean()
    return x


def test_local_lsq_matches_a_sparse_dirichlet_solve():
    rng = np.random.default_rng(11)
    rows, cols = 30, 36
    mask = np.ones((rows, cols), bool)
    mask[12:15, 4:30] = False                                   # a slit the window crosses
    mask[:, 31] = False                                         # an island on the right ...
    mask[7:, 32:] = False
    changed = np.zeros((rows, cols), bool)
    changed[6:10, 8:20] = True
    changed[17:19, 10:13] = True
    changed[2:5, 33:35] = True                                  # ... that the window covers whole
    gx, gy = rng.normal(size=(2, rows, cols)) * changed         # not integrable: a genuine fit
    ours = height.local_lsq(gx, gy, mask, changed & mask, 3.0, tol=1e-12)
    window = mask & (ndimage.distance_transform_edt(~(changed & mask)) <= 3.0)
    reference = _dirichlet_reference(gx, gy, mask, window)
    assert np.max(np.abs(ours - reference)) <= 1e-5 * np.max(np.abs(reference))
    assert np.all(ours[~window] == 0.0)
    island = window & (np.arange(cols) > 31)[None, :]
    assert island.any() and abs(float(ours[island].mean())) < 1e-6


def test_delta_of_synthesized_strokes_is_local():
    """Strokes drawn on a flat face with uniform statistics: beyond twice the statistics'
    largest extent from every stroke the delta height is ≤ 1 % of its peak (here: exactly 0),
    where integrating the same change over the whole face leaves several per cent."""
    from app.engine import synthesis, template
    from app.engine.placement import identity_placement
    from benchmarks.ground_truth import flat_face, line_stroke, pressure_for, uniform_statistics

    size = 256
    normals, mask = flat_face(size)
    stats = uniform_statistics(size, radius=24)
    strokes = [line_stroke(0.35, 0.78, 0.65, 0.8, pressure_for(4), sid="a"),
               line_stroke(0.45, 0.5, 0.55, 0.38, pressure_for(3), pressure_for(5), sid="b")]
    placement = identity_placement(template.default_template())
    output = synthesis.synthesize(normals, mask, stats, placement, strokes)
    delta = height.delta_height(output, normals, mask)
    hit = np.zeros((size, size), bool)
    for stroke in strokes:
        rows, cols = (np.round(x).astype(int) for x in conventions_uv_to_pixel(stroke.points, size))
        hit[rows, cols] = True
    distance = ndimage.distance_transform_edt(~hit)
    far = distance > 2.0 * float(np.max(stats.extent))
    peak = float(np.abs(delta).max())
    assert far.mean() > 0.5 and peak > 0.05
    assert float(np.abs(delta[far]).max()) <= 0.01 * peak
    gx, gy = height.slopes(height.relative_normals(output, normals))
    whole = height.integrate_slopes(gx, gy, mask)
    assert float(np.abs(whole[far]).max()) > 0.01 * float(np.abs(whole).max())


def conventions_uv_to_pixel(points: np.ndarray, size: int):
    """Stroke points (u, v, pressure), densified to ¼ px, → (rows, cols) of a size-N map."""
    from app.engine.conventions import uv_to_pixel

    t = np.linspace(0.0, 1.0, 4 * size)
    u = np.interp(t, np.linspace(0.0, 1.0, len(points)), points[:, 0])
    v = np.interp(t, np.linspace(0.0, 1.0, len(points)), points[:, 1])
    return uv_to_pixel(u, v, size)


def test_bad_arguments():
    normals = height_to_normals(np.zeros((8, 8)), 1.0)
    with pytest.raises(ValueError, match="unknown height method"):
        height.integrate(normals, method="poisson")
    with pytest.raises(ValueError, match="mask"):
        height.integrate(normals, np.ones((4, 4), bool))
    with pytest.raises(ValueError, match="no valid texels"):
        height.integrate(normals, np.zeros((8, 8), bool))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        height.integrate(normals[..., :2])
    with pytest.raises(ValueError, match="rays"):
        height.integrate(normals, method="dm11", rays=12)


# ----------------------------------------------------------------------------- fft and dm11


def test_fft_exact_on_periodic_and_keeps_detail_otherwise(truth256):
    u, v = texel_uv(256)
    periodic = 5.0 * np.sin(2 * np.pi * (2 * u + 3 * v)) + 3.0 * np.cos(2 * np.pi * 5 * u)
    assert relative_rms(height.integrate(height_to_normals(periodic, 1.0), method="fft"), periodic) < 2e-3
    # Non-periodic: the borders go wrong, but the detail away from them is the truth's.
    out = height.integrate(height_to_normals(truth256, 1.0), method="fft")
    inner = ndimage.binary_erosion(np.ones(out.shape, bool), iterations=24)
    assert np.corrcoef(_detail(out)[inner], _detail(truth256)[inner])[0, 1] > 0.99


def test_dm11_is_height_minus_its_ring_mean(truth256):
    length = 24
    out = height.integrate(height_to_normals(truth256, 1.0), method="dm11", length=length)
    steps, weights = height._ray_stencil(16)
    ring = np.zeros_like(truth256)
    for (dc, dr), w in zip(steps, weights):
        n = max(1, round(length / np.hypot(dc, dr)))
        ring += w * (np.roll(truth256, (n * dr, n * dc), axis=(0, 1)) + np.roll(truth256, (-n * dr, -n * dc), axis=(0, 1)))
    inner = np.zeros(out.shape, bool)
    inner[length + 2:-length - 2, length + 2:-length - 2] = True
    assert relative_rms(out, truth256 - ring, inner) < 2e-2
    # A plane is pure low frequency: gone.
    u, v = texel_uv(256)
    plane = height.integrate(height_to_normals(40.0 * u + 25.0 * v, 1.0), method="dm11", length=length)
    assert np.abs(plane[inner] - plane[inner].mean()).max() < 1e-3


def test_dm11_keeps_detail_on_face_mask(truth256):
    mask = face_mask(256)
    out = height.integrate(height_to_normals(truth256, 1.0, mask), mask, method="dm11", length=24)
    assert np.all(out[~mask] == 0.0)
    inner = ndimage.binary_erosion(mask, iterations=24)
    assert np.corrcoef(_detail(out)[inner], _detail(truth256)[inner])[0, 1] > 0.9


# ----------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def normal_png(tmp_path_factory):
    folder = tmp_path_factory.mktemp("height_cli")
    truth = ground_truth_height(128)
    normals = height_to_normals(truth, 1.0)
    export.write_normal_map(folder / "n.png", normals)
    export.write_normal_map(folder / "n_dx.png", normals, convention="directx")
    return folder, truth


def test_cli_height_exr_png_and_options(normal_png, tmp_path, capsys):
    folder, truth = normal_png
    assert cli.main(["height", str(folder / "n.png"), "-o", str(tmp_path / "h.exr")]) == 0
    h, info = export.read_height(tmp_path / "h.exr")
    assert info["units"] == "px" and imagefiles.read_exr_header(tmp_path / "h.exr")["method"] == "lsq"
    assert relative_rms(h, truth) < 5e-3

    assert cli.main(["height", str(folder / "n_dx.png"), "--flip-green", "-o", str(tmp_path / "dx.exr")]) == 0
    assert np.allclose(export.read_height(tmp_path / "dx.exr")[0], h, atol=1e-4)

    assert cli.main(["height", str(folder / "n.png"), "-o", str(tmp_path / "h2.png"), "--texel-size", "2"]) == 0
    h2, info2 = export.read_height(tmp_path / "h2.png")
    assert (tmp_path / "h2.json").is_file() and info2["units"] == "texel-size units"
    assert np.allclose(h2, 2.0 * h, atol=2.0 * info2["scale"] / 65535)

    mask = face_mask(128)
    imagefiles.write_png8(tmp_path / "m.png", mask.astype(np.float32))
    for method in ("dm11", "fft"):
        out = tmp_path / f"{method}.exr"
        assert cli.main(["height", str(folder / "n.png"), "-o", str(out), "--method", method,
                         "--mask", str(tmp_path / "m.png"), "--margin", "0"]) == 0
        hm = export.read_height(out)[0]
        assert np.all(hm[~mask] == 0.0) and np.std(hm[mask]) > 0
    assert cli.main(["height", str(folder / "n.png"), "-o", str(tmp_path / "padded.exr"), "--method", "fft",
                     "--mask", str(tmp_path / "m.png"), "--margin", "5"]) == 0
    padded = export.read_height(tmp_path / "padded.exr")[0]
    assert np.array_equal(padded, export.pad_islands(hm, mask, 5))        # islands padded by the margin
    assert "h.exr" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["missing.png", "-o", "{tmp}/h.exr"], "missing.png"),
    (["{n}", "-o", "{tmp}/nowhere/h.exr"], "nowhere"),
    (["{n}", "-o", "{tmp}/h.tif"], "h.tif"),
    (["{n}", "-o", "{tmp}/h.exr", "--texel-size", "-1"], "--texel-size"),
    (["{n}", "-o", "{tmp}/h.exr", "--mask", "{tmp}/small.png"], "small.png"),
    (["{tmp}/small.png", "-o", "{tmp}/h.exr"], "small.png"),
])
def test_cli_height_bad_input(normal_png, tmp_path, capsys, args, message):
    folder, _ = normal_png
    imagefiles.write_png8(tmp_path / "small.png", np.ones((16, 16), np.float32))
    before = set(tmp_path.iterdir())
    argv = ["height"] + [a.format(tmp=tmp_path, n=folder / "n.png") for a in args]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("wrinkles: error:") and message in err[0]
    assert set(tmp_path.iterdir()) == before


@pytest.mark.parametrize("value", ["-2", "1.5", "many"])
def test_cli_margin_must_be_a_whole_number_of_texels(normal_png, tmp_path, capsys, value):
    folder, _ = normal_png
    with pytest.raises(SystemExit) as stop:
        cli.main(["height", str(folder / "n.png"), "-o", str(tmp_path / "h.exr"), "--margin", value])
    assert stop.value.code == 2 and "--margin" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
