"""Normal-to-height (SPEC §7): ground truth height → normals → height per method, the masked
solver against a sparse direct solve, texel-size scaling, delta heights, and `wrinkles height`."""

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


def test_delta_height(truth256):
    mask = face_mask(256)
    base = height_to_normals(truth256, 1.0, mask)
    assert np.max(np.abs(height.delta_height(base, base, mask))) < 1e-6
    u, v = texel_uv(256)
    added = truth256 - 3.0 * np.exp(-(((u - 0.5) * 256) ** 2 + ((v - 0.4) * 256) ** 2) / 50.0)
    output = height_to_normals(added, 1.0, mask)
    delta = height.delta_height(output, base, mask)
    expected = height.integrate(output, mask) - height.integrate(base, mask)
    assert np.allclose(delta, expected, atol=1e-4)
    assert delta[int(0.6 * 256), 128] < -2.0     # the added dimple (v = 0.4 is row ≈ 153)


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
                         "--mask", str(tmp_path / "m.png")]) == 0
        hm = export.read_height(out)[0]
        assert np.all(hm[~mask] == 0.0) and np.std(hm[mask]) > 0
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
