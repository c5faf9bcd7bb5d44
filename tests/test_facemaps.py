"""SPEC §2 face maps: mesh loading and refusals, alignment, ellipsoid parametrization against an
analytic bumped sphere, rasterization against a NumPy reference, the HDF5 file, and the real
data (Lee Perry-Smith on its own UVs and on the ellipsoid, Grace Hopper through the photo path)."""

import json
import math

import numpy as np
import pytest
import trimesh

from app import cli
from app.engine import facemaps as fm
from app.engine import template as tpl
from benchmarks.bench_facemaps import rasterize_reference
from tests.conftest import REPO

DATA = REPO / "tests" / "data"
LPS_UV = DATA / "leeperrysmith_uv_landmarks.json"
LPS_XYZ = DATA / "leeperrysmith_landmarks_xyz.json"
GH_UV = DATA / "gracehopper_landmarks_uv.json"


# ----------------------------------------------------------------------------- loading


@pytest.mark.parametrize("name, text, fragment", [
    ("empty.obj", "", "empty"),
    ("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 1 3 4\n", "NaN or infinite"),
    ("inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite"),
    ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n", "degenerate"),
    ("junk.ply", "this is not a ply file\n", "cannot be read"),
    ("mesh.xyz", "1 2 3\n", "unknown mesh format"),
])
def test_load_mesh_refuses_bad_meshes_naming_the_file(tmp_path, name, text, fragment):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(fm.MeshError) as info:
        fm.load_mesh(path)
    assert name in str(info.value) and fragment in str(info.value)
    with pytest.raises(fm.MeshError, match="file not found"):
        fm.load_mesh(tmp_path / "missing.obj")


def test_glb_scene_is_flattened_with_transforms_and_uvs(tmp_path):
    scene = trimesh.Scene()
    for k in range(2):
        box = trimesh.creation.box()
        box.visual = trimesh.visual.TextureVisuals(uv=np.random.default_rng(k).random((len(box.vertices), 2)))
        scene.add_geometry(box, node_name=f"box{k}", transform=trimesh.transformations.translation_matrix([3 * k, 0, 0]))
    path = tmp_path / "two.glb"
    scene.export(path)
    mesh = fm.load_mesh(path)
    assert len(mesh.faces) == 24 and len(mesh.vertices) in (16, 48)
    assert mesh.bounds[1, 0] == pytest.approx(3.5) and mesh.bounds[0, 0] == pytest.approx(-0.5)
    assert fm.mesh_uv(mesh) is not None and fm.mesh_uv(mesh).shape == (len(mesh.vertices), 2)


def test_holes_and_several_pieces_are_accepted(tmp_path):
    a = trimesh.creation.icosphere(subdivisions=1)
    a.update_faces(np.arange(len(a.faces)) % 7 != 0)  # holes
    b = trimesh.creation.box()
    b.apply_translation([4, 0, 0])
    path = tmp_path / "pieces.ply"
    trimesh.util.concatenate([a, b]).export(path)
    assert len(fm.load_mesh(path).faces) == len(a.faces) + len(b.faces)


# ----------------------------------------------------------------------------- alignment


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(8, 3))
    rot = trimesh.transformations.rotation_matrix(0.7, [0.3, 1.0, -0.2])[:3, :3]
    dst = 2.5 * src @ rot.T + np.array([1.0, -2.0, 0.5])
    sim = fm.umeyama(src, dst)
    assert sim.scale == pytest.approx(2.5)
    np.testing.assert_allclose(sim.rotation, rot, atol=1e-10)
    np.testing.assert_allclose(sim(src), dst, atol=1e-10)


def test_alignment_refuses_swapped_left_and_right():
    marks = {n: p for n, p in zip(tpl.LANDMARK_NAMES, fm.CANONICAL_LANDMARKS * 3.0 + 1.0)}
    fm.align_mesh(np.zeros((1, 3)), marks)
    swapped = {n.replace("_L", "_X").replace("_R", "_L").replace("_X", "_R"): p for n, p in marks.items()}
    with pytest.raises(tpl.LandmarkError, match="swapped"):
        fm.align_mesh(np.zeros((1, 3)), swapped)


# ----------------------------------------------------------------------------- analytic sphere

R, A, W = 3.0, 0.012, 0.09
BUMPS = [(lc, pc) for lc in (-0.5, 0.0, 0.5) for pc in (-0.45, 0.0, 0.45)]


def _bump(lam, phi):
    """h, ∂h/∂λ, ∂h/∂φ of the radial bump pattern (relative to R)."""
    h = np.zeros_like(lam)
    hl = np.zeros_like(lam)
    hp = np.zeros_like(lam)
    for lc, pc in BUMPS:
        g = A * np.exp(-((lam - lc) ** 2 + (phi - pc) ** 2) / W ** 2)
        h += g
        hl += g * -2 * (lam - lc) / W ** 2
        hp += g * -2 * (phi - pc) / W ** 2
    return h, hl, hp


def _direction(lam, phi):
    return np.stack([np.cos(phi) * np.sin(lam), np.sin(phi), np.cos(phi) * np.cos(lam)], axis=-1)


@pytest.fixture(scope="module")
def bumped_sphere():
    """A lat-long sphere patch of radius R with radial bumps, analytic vertex normals, and
    landmarks that make the alignment a pure scale + translation."""
    scale, shift = 2.0, np.array([0.3, -0.2, 0.1])
    centre = shift + scale * np.array([0.0, 0.0, -1.0])
    m = 420
    lam, phi = np.meshgrid(np.linspace(-1.05, 1.05, m) * fm.LAMBDA_MAX, np.linspace(-1.05, 1.05, m) * fm.PHI_MAX)
    h, hl, hp = _bump(lam, phi)
    d = _direction(lam, phi)
    east = np.stack([np.cos(lam), np.zeros_like(lam), -np.sin(lam)], axis=-1)
    north = np.stack([-np.sin(phi) * np.sin(lam), np.cos(phi), -np.sin(phi) * np.cos(lam)], axis=-1)
    normal = d - (hl / ((1 + h) * np.cos(phi)))[..., None] * east - (hp / (1 + h))[..., None] * north
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    vertices = centre + (R * (1 + h))[..., None] * d
    idx = np.arange(m * m).reshape(m, m)
    a, b, c, e = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, c], 1)])
    mesh = trimesh.Trimesh(vertices.reshape(-1, 3), faces, vertex_normals=normal.reshape(-1, 3), process=False)
    marks = {n: p for n, p in zip(tpl.LANDMARK_NAMES, fm.CANONICAL_LANDMARKS * scale + shift)}
    return mesh, marks


def test_ellipsoid_parametrization_matches_the_analytic_sphere(bumped_sphere):
    mesh, marks = bumped_sphere
    size = 256
    maps = fm.mesh_maps(mesh, marks, size, uv_mode="ellipsoid")
    assert maps.kind == "mesh-ellipsoid" and maps.mask.all()
    np.testing.assert_allclose(maps.params["ellipsoid_axes"], [R / 2] * 3, rtol=0.01)
    u, v = np.meshgrid((np.arange(size) + 0.5) / size, 1 - (np.arange(size) + 0.5) / size)
    lam, phi = (u - 0.5) * 2 * fm.LAMBDA_MAX, (v - 0.5) * 2 * fm.PHI_MAX
    inner = (np.abs(lam) < 1.2) & (np.abs(phi) < 0.9)
    texel = 2 * fm.LAMBDA_MAX * R * np.cos(phi) / size
    rel = np.abs(maps.texel_size / texel - 1)[inner]
    assert rel.mean() < 0.015 and rel.max() < 0.04  # the smoothing shrinks the curved map by ≈ 1 %
    h, hl, hp = _bump(lam, phi)
    analytic = np.stack([-hl / ((1 + h) * np.cos(phi)), -hp / (1 + h), np.ones_like(h)], axis=-1)
    analytic /= np.linalg.norm(analytic, axis=-1, keepdims=True)
    err = np.degrees(np.arccos(np.clip((maps.normals * analytic).sum(-1), -1, 1)))[inner]
    tilt = np.degrees(np.arccos(analytic[..., 2]))[inner]
    assert tilt.max() > 5.0, "the bumps tilt the normals visibly"
    assert err.mean() < 0.5 and np.percentile(err, 99) < 2.0
    np.testing.assert_allclose(np.linalg.norm(maps.frame, axis=-1), 1.0, atol=1e-5)
    frame_n = maps.frame[..., 2, :]
    assert np.degrees(np.arccos(np.clip((frame_n * _direction(lam, phi)).sum(-1), -1, 1)))[inner].max() < 1.5


def test_rasterization_agrees_with_a_numpy_reference():
    rng = np.random.default_rng(7)
    g = 9
    x, y = np.meshgrid(np.linspace(0.05, 0.95, g), np.linspace(0.05, 0.95, g))
    uv = np.stack([x.ravel(), y.ravel()], 1) + rng.uniform(-0.02, 0.02, (g * g, 2))
    idx = np.arange(g * g).reshape(g, g)
    a, b, c, e = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, c], 1)])
    extra = len(uv) + np.arange(3)  # one triangle overlapping the grid, in front of it
    uv = np.concatenate([uv, [[0.2, 0.2], [0.7, 0.3], [0.4, 0.8]]])
    faces = np.concatenate([faces, extra[None]])
    attrs = rng.normal(size=(len(uv), 4))
    depth = np.concatenate([np.zeros(g * g), np.ones(3)])
    ours, mask = fm.rasterize(uv, faces, attrs, 64, depth)
    ref, ref_mask, ref_tri = rasterize_reference(uv, faces, attrs, 64, depth)
    assert np.array_equal(mask, ref_mask) and mask.mean() > 0.7
    np.testing.assert_allclose(ours, ref, atol=1e-5)
    tri, _ = fm.rasterize_coverage(uv, faces, 64, depth)
    assert np.array_equal(tri, ref_tri) and (tri == len(faces) - 1).sum() > 200


# ----------------------------------------------------------------------------- the file


@pytest.fixture(scope="module")
def small_maps(bumped_sphere):
    mesh, marks = bumped_sphere
    maps = fm.mesh_maps(mesh, marks, 64, uv_mode="ellipsoid")
    maps.source = {"file": "sphere", "sha256": "0" * 64}
    return maps


def test_facemaps_round_trip_is_bit_exact(small_maps, tmp_path):
    path = tmp_path / "face.h5"
    fm.save_facemaps(small_maps, path)
    back = fm.load_facemaps(path)
    for name in ("normals", "mask", "frame", "texel_size", "positions"):
        a, b = getattr(small_maps, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    for name in ("vertices", "faces", "uv", "vertex_normals"):
        assert np.array_equal(getattr(small_maps.mesh, name), getattr(back.mesh, name)), name
    assert np.array_equal(back.placement.vertices, small_maps.placement.vertices)
    assert back.placement.template_sha256 == small_maps.placement.template_sha256
    for name, p in small_maps.landmarks_uv.items():
        assert np.array_equal(back.landmarks_uv[name], p)
    assert (back.kind, back.source, back.params) == (small_maps.kind, small_maps.source, small_maps.params)
    assert [p.name for p in tmp_path.iterdir()] == ["face.h5"], "no temporary files left"
    again = fm.load_face(path, size=None)
    assert np.array_equal(again.normals, small_maps.normals)
    half = fm.load_face(path, size=32)
    assert half.size == 32 and np.median(half.texel_size) == pytest.approx(2 * np.median(small_maps.texel_size), rel=0.05)


def test_bad_facemaps_files_are_refused(small_maps, tmp_path):
    import h5py

    good = tmp_path / "good.h5"
    fm.save_facemaps(small_maps, good)
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.zeros(3)
    newer = tmp_path / "newer.h5"
    newer.write_bytes(good.read_bytes())
    with h5py.File(newer, "a") as f:
        f.attrs["version"] = 2
    text = tmp_path / "text.h5"
    text.write_text("hello")
    for path, fragment in [(truncated, "truncated"), (foreign, "not a face-maps file"), (newer, "newer"),
                           (text, "not a readable HDF5")]:
        with pytest.raises(fm.FaceMapsError) as info:
            fm.load_facemaps(path)
        assert path.name in str(info.value) and fragment in str(info.value)
    with pytest.raises(FileNotFoundError):
        fm.save_facemaps(small_maps, tmp_path / "no" / "such" / "face.h5")


def test_bare_normal_map_image_gives_flat_facemaps(tmp_path):
    from app.engine import demo, imagefiles
    from app.engine.normalmaps import encode_normal_map

    normals, _ = demo.demo_normals(64)
    path = tmp_path / "n.png"
    imagefiles.write_png16(path, encode_normal_map(normals))
    maps = fm.load_face(path, size=None)
    assert maps.kind == "normal-map" and maps.size == 64 and np.all(maps.texel_size == 1)
    assert np.array_equal(maps.frame[5, 7], np.eye(3))
    assert maps.placement.fit_info["method"] == "identity"
    placed = fm.load_face(path, LPS_UV, size=32)
    assert placed.size == 32 and placed.placement.fit_info["method"] == "tps"
    with pytest.raises(tpl.LandmarkError, match=r"\[u, v\]"):
        fm.load_face(path, LPS_XYZ)


def test_cli_maps_writes_a_facemaps_file_and_refuses_bad_input(bumped_sphere, tmp_path, capsys):
    mesh, marks = bumped_sphere
    obj = tmp_path / "sphere.ply"
    mesh.export(obj)
    lm = tmp_path / "marks.json"
    lm.write_text(json.dumps({n: [float(x) for x in p] for n, p in marks.items()}))
    out = tmp_path / "face.h5"
    assert cli.main(["maps", str(obj), "--landmarks", str(lm), "--size", "64", "-o", str(out)]) == 0
    assert "mesh-ellipsoid" in capsys.readouterr().out
    assert fm.load_facemaps(out).size == 64
    assert cli.main(["maps", str(obj), "--size", "64", "-o", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs landmarks" in err and "sphere.ply" in err
    assert not (tmp_path / "x.h5").exists()


# ----------------------------------------------------------------------------- real data

EXPECTED_CELLS = {
    "eye_inner_L": ("eye_L", 1), "eye_outer_L": ("eye_L", 1), "eye_inner_R": ("eye_R", 1),
    "eye_outer_R": ("eye_R", 1), "nose_tip": ("nose", 0), "mouth_L": ("mouth", 1),
    "mouth_R": ("mouth", 1), "chin": ("chin", 1),
}
"""Landmark → region it must be in (0) or next to (1, the 8 neighbouring cells)."""


def _check_landmark_cells(maps: fm.FaceMaps) -> None:
    t = maps.placement.template
    names = list(EXPECTED_CELLS)
    cells, a, b = tpl.uv_to_cell_coords(maps.placement, np.array([maps.landmarks_uv[n] for n in names]))
    for name, cell, ca, cb in zip(names, cells, a, b):
        assert -1e-6 <= ca <= 1 + 1e-6 and -1e-6 <= cb <= 1 + 1e-6, f"{name} is inside its cell"
        region, reach = EXPECTED_CELLS[name]
        r, c = t.cell_rc(cell)
        near = {str(t.regions[i, j]) for i in range(max(r - reach, 0), min(r + reach, t.rows - 1) + 1)
                for j in range(max(c - reach, 0), min(c + reach, t.cols - 1) + 1)}
        assert region in near, f"{name} in cell ({r}, {c}) {t.regions[r, c]}, expected {region}"


def _check_nose_is_the_most_forward(maps: fm.FaceMaps) -> None:
    """Geometry, not landmarks: the texel of the face sticking out furthest (+z) is a nose cell."""
    z = np.where(maps.mask, maps.positions[..., 2], -np.inf)
    r, c = np.unravel_index(np.argmax(z), z.shape)
    u, v = (c + 0.5) / maps.size, 1 - (r + 0.5) / maps.size
    cell = tpl.uv_to_cell_coords(maps.placement, np.array([[u, v]]))[0][0]
    assert maps.placement.template.cell_regions()[cell] == "masked"
    rr, cc = maps.placement.template.cell_rc(cell)
    assert maps.placement.template.regions[rr, cc] == "nose"


@pytest.fixture(scope="module")
def lps_ellipsoid(shared_data):
    return fm.load_face(shared_data / "leeperrysmith" / "LeePerrySmith.glb", LPS_XYZ, size=256, uv="ellipsoid")


@pytest.fixture(scope="module")
def gh_photo(shared_data):
    return fm.load_face(shared_data / "photo_gracehopper" / "grace_hopper.jpg", GH_UV, size=256, photo=True)


def test_lps_own_uvs_with_its_displacement_map(shared_data):
    folder = shared_data / "leeperrysmith"
    maps = fm.load_face(folder / "LeePerrySmith.glb", LPS_UV, size=256, flip_v=True,
                        texture=folder / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg")
    assert maps.kind == "mesh-own-uv" and 0.85 < maps.mask.mean() < 0.97
    assert maps.params["displacement_strength_px"] == pytest.approx(1.0)
    marks = tpl.read_landmarks(LPS_UV)
    for name, p in marks.items():
        np.testing.assert_allclose(maps.landmarks_uv[name], p)
    _check_landmark_cells(maps)
    _check_nose_is_the_most_forward(maps)
    assert np.median(maps.normals[maps.mask][:, 2]) > 0.99, "the texture is detail only"
    from_xyz = fm.load_face(folder / "LeePerrySmith.glb", LPS_XYZ, size=64, flip_v=True)
    for name, p in marks.items():
        np.testing.assert_allclose(from_xyz.landmarks_uv[name], p, atol=1e-4)  # xyz stored to 5 decimals


def test_lps_over_the_ellipsoid(lps_ellipsoid):
    maps = lps_ellipsoid
    assert maps.kind == "mesh-ellipsoid"
    _check_landmark_cells(maps)
    _check_nose_is_the_most_forward(maps)
    uv = np.array(list(maps.landmarks_uv.values()))
    assert uv.min() > 0.1 and uv.max() < 0.9, "the face sits inside the map with room for its sides"
    face = maps.mask & (maps.normals[..., 2] > 0)
    assert face.mean() > 0.9 and np.median(maps.normals[maps.mask][:, 2]) > 0.9


def test_gracehopper_through_the_photo_path(gh_photo):
    maps = gh_photo
    assert maps.kind == "photo" and maps.approximate and "approximate" in maps.params["note"]
    _check_landmark_cells(maps)
    w, h = 512, 600
    assert (maps.mask.sum(axis=0) > 0).sum() == pytest.approx(256 * w / h, abs=2), "padded to a square"
    raw = tpl.read_landmarks(GH_UV)["nose_tip"]
    assert maps.landmarks_uv["nose_tip"][1] == pytest.approx(raw[1])
    assert maps.landmarks_uv["nose_tip"][0] == pytest.approx(0.5 + (raw[0] - 0.5) * w / h, abs=1e-3)


def test_statistics_from_photo_and_scan_are_compatible(lps_ellipsoid, gh_photo):
    from app.engine import profiles

    photo = profiles.extract_statistics(gh_photo.normals, gh_photo.mask, gh_photo.placement)
    scan = profiles.extract_statistics(lps_ellipsoid.normals, lps_ellipsoid.mask, lps_ellipsoid.placement)
    assert (photo.template_id, photo.template_sha256) == (scan.template_id, scan.template_sha256)
    assert photo.resolution == scan.resolution and np.array_equal(photo.sigmas_px, scan.sigmas_px)
    assert photo.theta.shape == scan.theta.shape and photo.lines.sum() > 1000 and scan.lines.sum() > 1000
    from stats_library import operators

    mixed = operators.blend([(photo, 0.5), (scan, 0.5)])
    assert mixed.theta.shape == scan.theta.shape and math.isfinite(float(mixed.theta.sum()))
