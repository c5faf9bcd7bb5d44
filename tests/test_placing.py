"""Engine side of placing the template by hand: grabbing vertices, writing landmarks, re-placing
on edited landmarks, surface points under UV landmarks, landmarks in a source's own coordinates."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.engine import demo, facemaps
from app.engine import template as tpl


@pytest.fixture(scope="module")
def marks():
    return {n: np.array(p) * 0.9 + 0.05 for n, p in tpl.default_template().anchors.items()}


def test_nearest_vertex_grabs_within_the_radius_only():
    placement = tpl.identity_placement(tpl.default_template())
    v = placement.vertices
    assert tpl.nearest_vertex(placement, v[4, 7] + [0.003, -0.002], 0.005) == (4, 7)
    assert tpl.nearest_vertex(placement, v[4, 7] + [0.003, -0.002], 0.002) is None
    d = np.sqrt(((v - (0.41, 0.62)) ** 2).sum(-1))  # plain reference: argmin over all vertices
    expected = np.unravel_index(np.argmin(d), d.shape)
    assert tpl.nearest_vertex(placement, (0.41, 0.62), 1.0) == tuple(int(x) for x in expected)


def test_written_landmarks_read_back_and_bad_ones_write_nothing(tmp_path, marks):
    path = tmp_path / "marks.json"
    tpl.write_landmarks(path, marks)
    back = tpl.read_landmarks(path)
    assert all(np.array_equal(back[n], marks[n]) for n in tpl.LANDMARK_NAMES)
    partial = {n: p for n, p in marks.items() if n != "chin"}
    with pytest.raises(tpl.LandmarkError, match="other.json: landmark 'chin' is missing"):
        tpl.write_landmarks(tmp_path / "other.json", partial)
    assert not (tmp_path / "other.json").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["marks.json"]


def test_with_landmarks_places_the_template_afresh_and_keeps_the_maps(marks):
    normals, mask = demo.demo_normals(64)
    face = facemaps.flat_facemaps(normals, mask)
    moved = facemaps.with_landmarks(face, marks)
    assert moved.normals is face.normals and face.landmarks_uv is None
    assert np.array_equal(moved.placement.vertices, tpl.place_template(tpl.default_template(), marks).vertices)
    with pytest.raises(tpl.LandmarkError, match="missing"):
        facemaps.with_landmarks(face, {n: p for n, p in marks.items() if n != "nose_tip"})


def test_surface_landmarks_are_the_mesh_points_under_the_uv(marks):
    face = demo.demo_face(128)
    head = demo.demo_head_mesh()
    points = facemaps.surface_landmarks(face, marks)
    uv = np.stack([marks[n] for n in tpl.LANDMARK_NAMES])
    exact = facemaps.uv_to_surface(np.asarray(head.vertices), np.asarray(head.faces), np.asarray(head.visual.uv), uv)
    got = np.stack([points[n] for n in tpl.LANDMARK_NAMES])
    half_texel = 0.5 * np.sqrt(2) * 2.2 / 128  # the head is ~2.2 units across the 128-px map
    assert np.abs(got - exact).max() < half_texel
    with pytest.raises(tpl.LandmarkError, match="not on the face"):
        facemaps.surface_landmarks(face, {**marks, "chin": np.array([0.5, -0.2])})
    with pytest.raises(facemaps.FaceMapsError, match="no surface positions"):
        facemaps.surface_landmarks(facemaps.flat_facemaps(face.normals, face.mask), marks)


def test_photo_uv_round_trips_through_the_square_map():
    rng = np.random.default_rng(3)
    for width, height in [(512, 600), (640, 480), (300, 300)]:
        p = rng.uniform(0, 1, (20, 2))
        assert np.allclose(facemaps.map_to_photo_uv(facemaps.photo_to_map_uv(p, width, height), width, height), p,
                           atol=1e-12)


def test_source_landmarks_follow_what_load_face_takes(tmp_path, marks):
    from PIL import Image

    grey = (np.random.default_rng(1).uniform(80, 160, (60, 48))).astype(np.uint8)
    photo = tmp_path / "photo.png"
    Image.fromarray(grey).save(photo)
    photo_marks = {n: np.array([0.3 + 0.4 * p[0], 0.2 + 0.6 * p[1]]) for n, p in marks.items()}
    face = facemaps.load_face(photo, photo_marks, size=64, photo=True)
    back = facemaps.source_landmarks(face, face.landmarks_uv)
    assert all(np.allclose(back[n], photo_marks[n], atol=1e-12) for n in tpl.LANDMARK_NAMES)
    path = tmp_path / "marks.json"
    path.write_text(json.dumps({n: list(map(float, p)) for n, p in back.items()}))
    again = facemaps.load_face(photo, path, size=64, photo=True)
    assert np.allclose(again.placement.vertices, face.placement.vertices, atol=1e-12)
    flat = facemaps.flat_facemaps(face.normals, face.mask, marks)
    assert all(np.array_equal(facemaps.source_landmarks(flat, marks)[n], marks[n]) for n in marks)


def test_a_failing_placement_names_the_landmarks_file(tmp_path, marks):
    normals, mask = demo.demo_normals(64)
    from app.engine import export

    image = export.write_normal_map(tmp_path / "face.png", normals, mask)
    mirrored = {n: [1.0 - float(p[0]), float(p[1])] for n, p in marks.items()}
    path = tmp_path / "mirrored.json"
    path.write_text(json.dumps(mirrored))
    with pytest.raises(tpl.LandmarkError, match=r"^mirrored\.json: they are mirrored"):
        facemaps.load_face(image, path, size=64)


def test_image_kinds_are_guessed_from_their_colours(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(5)
    tilt = rng.normal(0.0, 0.15, (64, 64, 2))
    normal = np.dstack([tilt, np.sqrt(1.0 - (tilt ** 2).sum(-1))])
    Image.fromarray(((normal * 0.5 + 0.5) * 255).astype(np.uint8)).save(tmp_path / "n.png")
    Image.fromarray(rng.integers(0, 255, (64, 64), dtype=np.uint8)).save(tmp_path / "h.png")
    skin = np.broadcast_to(np.array([200, 150, 120], dtype=np.uint8), (64, 64, 3)).copy()
    Image.fromarray(skin).save(tmp_path / "p.jpg")
    assert facemaps.guess_image_kind(tmp_path / "n.png") == "normal-map"
    assert facemaps.guess_image_kind(tmp_path / "h.png") == "displacement"
    assert facemaps.guess_image_kind(tmp_path / "p.jpg") == "photo"
    from app.engine.imagefiles import write_exr

    write_exr(tmp_path / "g.exr", np.zeros((8, 8), np.float32))
    assert facemaps.guess_image_kind(tmp_path / "g.exr") == "displacement"


def test_vertex_coverage_marks_the_layer_the_maps_hold():
    """Two sheets share one UV square (a fold); the position map holds the front one: only its
    vertices are covered. A vertex off the map is not covered either. Checked against a loop."""
    n = 32
    u, v = np.meshgrid(np.linspace(0.1, 0.9, 6), np.linspace(0.1, 0.9, 6))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    front = np.stack([uv[:, 0], uv[:, 1], np.zeros(len(uv))], axis=1)
    back = front - [0.0, 0.0, 0.5]
    vertices = np.concatenate([front, back, [[0.5, 0.5, 0.0]]])
    uvs = np.concatenate([uv, uv, [[1.4, 0.5]]])
    normals, mask = np.tile(np.float32([0, 0, 1]), (n, n, 1)), np.ones((n, n), dtype=bool)
    maps = facemaps.flat_facemaps(normals, mask)
    cu, cv = np.meshgrid((np.arange(n) + 0.5) / n, 1.0 - (np.arange(n) + 0.5) / n)
    maps.positions = np.stack([cu, cv, np.zeros_like(cu)], axis=-1).astype(np.float32)
    maps.texel_size = np.full((n, n), 1.0 / n, dtype=np.float32)
    maps.mesh = facemaps.MeshData(vertices, np.zeros((0, 3), dtype=np.int64), uvs, np.tile([0.0, 0.0, 1.0], (len(uvs), 1)))
    got = facemaps.vertex_coverage(maps)
    expected = []
    for p, (a, b) in zip(vertices, uvs):  # plain reference: the nearest texel's position is close enough
        col, row = a * n - 0.5, (1 - b) * n - 0.5
        ok = False
        for r in (int(np.floor(row)), int(np.ceil(row))):
            for c in (int(np.floor(col)), int(np.ceil(col))):
                if 0 <= r < n and 0 <= c < n and np.linalg.norm(maps.positions[r, c] - p) <= 4.0 / n:
                    ok = True
        expected.append(ok)
    assert np.array_equal(got > 0.5, np.array(expected))
    assert got[: len(uv)].all() and not got[len(uv):].any()
