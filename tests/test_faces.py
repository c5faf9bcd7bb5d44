"""Loading a face from every kind of source: a bare normal-map image, a mesh through the CLI, photo
coordinates, landmarks in a source's own coordinates, guessed image kinds, and the real data
(Lee Perry-Smith on its own UVs and over the ellipsoid, Grace Hopper through the photo path)."""

import json
import math

import numpy as np
import pytest

from app import cli
from app.engine import demo
from app.engine.cells import uv_to_cell_coords
from app.engine.facemaps import FaceMaps, flat_facemaps, load_facemaps
from app.engine.faces import guess_image_kind, load_face, map_to_photo_uv, photo_to_map_uv, source_landmarks
from app.engine.landmarks import LANDMARK_NAMES, LandmarkError, read_landmarks
from tests.conftest import REPO

DATA = REPO / "tests" / "data"
LPS_UV = DATA / "leeperrysmith_uv_landmarks.json"
LPS_XYZ = DATA / "leeperrysmith_landmarks_xyz.json"
GH_UV = DATA / "gracehopper_landmarks_uv.json"


def test_bare_normal_map_image_gives_flat_facemaps(tmp_path):
    from app.engine import imagefiles
    from app.engine.normalmaps import encode_normal_map

    normals, _ = demo.demo_normals(64)
    path = tmp_path / "n.png"
    imagefiles.write_png16(path, encode_normal_map(normals))
    maps = load_face(path, size=None)
    assert maps.kind == "normal-map" and maps.size == 64 and np.all(maps.texel_size == 1)
    assert np.array_equal(maps.frame[5, 7], np.eye(3))
    assert maps.placement.fit_info["method"] == "identity"
    placed = load_face(path, LPS_UV, size=32)
    assert placed.size == 32 and placed.placement.fit_info["method"] == "tps"
    with pytest.raises(LandmarkError, match=r"\[u, v\]"):
        load_face(path, LPS_XYZ)


def test_cli_maps_writes_a_facemaps_file_and_refuses_bad_input(bumped_sphere, tmp_path, capsys):
    mesh, marks = bumped_sphere
    obj = tmp_path / "sphere.ply"
    mesh.export(obj)
    lm = tmp_path / "marks.json"
    lm.write_text(json.dumps({n: [float(x) for x in p] for n, p in marks.items()}))
    out = tmp_path / "face.h5"
    assert cli.main(["maps", str(obj), "--landmarks", str(lm), "--size", "64", "-o", str(out)]) == 0
    assert "mesh-ellipsoid" in capsys.readouterr().out
    assert load_facemaps(out).size == 64
    assert cli.main(["maps", str(obj), "--size", "64", "-o", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs landmarks" in err and "sphere.ply" in err
    assert not (tmp_path / "x.h5").exists()


def test_photo_uv_round_trips_through_the_square_map():
    rng = np.random.default_rng(3)
    for width, height in [(512, 600), (640, 480), (300, 300)]:
        p = rng.uniform(0, 1, (20, 2))
        assert np.allclose(map_to_photo_uv(photo_to_map_uv(p, width, height), width, height), p,
                           atol=1e-12)


def test_source_landmarks_follow_what_load_face_takes(tmp_path, anchor_marks):
    from PIL import Image

    grey = (np.random.default_rng(1).uniform(80, 160, (60, 48))).astype(np.uint8)
    photo = tmp_path / "photo.png"
    Image.fromarray(grey).save(photo)
    photo_marks = {n: np.array([0.3 + 0.4 * p[0], 0.2 + 0.6 * p[1]]) for n, p in anchor_marks.items()}
    face = load_face(photo, photo_marks, size=64, photo=True)
    back = source_landmarks(face, face.landmarks_uv)
    assert all(np.allclose(back[n], photo_marks[n], atol=1e-12) for n in LANDMARK_NAMES)
    path = tmp_path / "marks.json"
    path.write_text(json.dumps({n: list(map(float, p)) for n, p in back.items()}))
    again = load_face(photo, path, size=64, photo=True)
    assert np.allclose(again.placement.vertices, face.placement.vertices, atol=1e-12)
    flat = flat_facemaps(face.normals, face.mask, anchor_marks)
    assert all(np.array_equal(source_landmarks(flat, anchor_marks)[n], anchor_marks[n]) for n in anchor_marks)


def test_a_failing_placement_names_the_landmarks_file(tmp_path, anchor_marks):
    normals, mask = demo.demo_normals(64)
    from app.engine import export

    image = export.write_normal_map(tmp_path / "face.png", normals, mask)
    mirrored = {n: [1.0 - float(p[0]), float(p[1])] for n, p in anchor_marks.items()}
    path = tmp_path / "mirrored.json"
    path.write_text(json.dumps(mirrored))
    with pytest.raises(LandmarkError, match=r"^mirrored\.json: they are mirrored"):
        load_face(image, path, size=64)


def test_image_kinds_are_guessed_from_their_colours(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(5)
    tilt = rng.normal(0.0, 0.15, (64, 64, 2))
    normal = np.dstack([tilt, np.sqrt(1.0 - (tilt ** 2).sum(-1))])
    Image.fromarray(((normal * 0.5 + 0.5) * 255).astype(np.uint8)).save(tmp_path / "n.png")
    Image.fromarray(rng.integers(0, 255, (64, 64), dtype=np.uint8)).save(tmp_path / "h.png")
    skin = np.broadcast_to(np.array([200, 150, 120], dtype=np.uint8), (64, 64, 3)).copy()
    Image.fromarray(skin).save(tmp_path / "p.jpg")
    assert guess_image_kind(tmp_path / "n.png") == "normal-map"
    assert guess_image_kind(tmp_path / "h.png") == "displacement"
    assert guess_image_kind(tmp_path / "p.jpg") == "photo"
    from app.engine.imagefiles import write_exr

    write_exr(tmp_path / "g.exr", np.zeros((8, 8), np.float32))
    assert guess_image_kind(tmp_path / "g.exr") == "displacement"


# ----------------------------------------------------------------------------- real data


EXPECTED_CELLS = {
    "eye_inner_L": ("eye_L", 1), "eye_outer_L": ("eye_L", 1), "eye_inner_R": ("eye_R", 1),
    "eye_outer_R": ("eye_R", 1), "nose_tip": ("nose", 0), "mouth_L": ("mouth", 1),
    "mouth_R": ("mouth", 1), "chin": ("chin", 1),
}
"""Landmark → region it must be in (0) or next to (1, the 8 neighbouring cells)."""


def _check_landmark_cells(maps: FaceMaps) -> None:
    t = maps.placement.template
    names = list(EXPECTED_CELLS)
    cells, a, b = uv_to_cell_coords(maps.placement, np.array([maps.landmarks_uv[n] for n in names]))
    for name, cell, ca, cb in zip(names, cells, a, b):
        assert -1e-6 <= ca <= 1 + 1e-6 and -1e-6 <= cb <= 1 + 1e-6, f"{name} is inside its cell"
        region, reach = EXPECTED_CELLS[name]
        r, c = t.cell_rc(cell)
        near = {str(t.regions[i, j]) for i in range(max(r - reach, 0), min(r + reach, t.rows - 1) + 1)
                for j in range(max(c - reach, 0), min(c + reach, t.cols - 1) + 1)}
        assert region in near, f"{name} in cell ({r}, {c}) {t.regions[r, c]}, expected {region}"


def _check_nose_is_the_most_forward(maps: FaceMaps) -> None:
    """Geometry, not landmarks: the texel of the face sticking out furthest (+z) is a nose cell."""
    z = np.where(maps.mask, maps.positions[..., 2], -np.inf)
    r, c = np.unravel_index(np.argmax(z), z.shape)
    u, v = (c + 0.5) / maps.size, 1 - (r + 0.5) / maps.size
    cell = uv_to_cell_coords(maps.placement, np.array([[u, v]]))[0][0]
    assert maps.placement.template.cell_regions()[cell] == "masked"
    rr, cc = maps.placement.template.cell_rc(cell)
    assert maps.placement.template.regions[rr, cc] == "nose"


@pytest.fixture(scope="module")
def lps_ellipsoid(shared_data):
    return load_face(shared_data / "leeperrysmith" / "LeePerrySmith.glb", LPS_XYZ, size=256, uv="ellipsoid")


@pytest.fixture(scope="module")
def gh_photo(shared_data):
    return load_face(shared_data / "photo_gracehopper" / "grace_hopper.jpg", GH_UV, size=256, photo=True)


def test_lps_own_uvs_with_its_displacement_map(shared_data):
    folder = shared_data / "leeperrysmith"
    maps = load_face(folder / "LeePerrySmith.glb", LPS_UV, size=256, flip_v=True,
                     texture=folder / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg")
    assert maps.kind == "mesh-own-uv" and 0.85 < maps.mask.mean() < 0.97
    assert maps.params["displacement_strength_px"] == pytest.approx(1.0)
    marks = read_landmarks(LPS_UV)
    for name, p in marks.items():
        np.testing.assert_allclose(maps.landmarks_uv[name], p)
    _check_landmark_cells(maps)
    _check_nose_is_the_most_forward(maps)
    assert np.median(maps.normals[maps.mask][:, 2]) > 0.99, "the texture is detail only"
    from_xyz = load_face(folder / "LeePerrySmith.glb", LPS_XYZ, size=64, flip_v=True)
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
    raw = read_landmarks(GH_UV)["nose_tip"]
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
