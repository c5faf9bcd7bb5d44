"""The face-maps object and its HDF5 file: a bit-exact round trip, refusals naming the file, new
landmarks placing the template afresh, surface points under UV landmarks."""

import numpy as np
import pytest

from app.engine import demo
from app.engine.facemaps import (
    FaceMapsError,
    flat_facemaps,
    load_facemaps,
    save_facemaps,
    surface_landmarks,
    with_landmarks,
)
from app.engine.faces import load_face, mesh_maps
from app.engine.landmarks import LANDMARK_NAMES, LandmarkError
from app.engine.meshes import uv_to_surface
from app.engine.placement import place_template
from app.engine.template import default_template


@pytest.fixture(scope="module")
def small_maps(bumped_sphere):
    mesh, marks = bumped_sphere
    maps = mesh_maps(mesh, marks, 64, uv_mode="ellipsoid")
    maps.source = {"file": "sphere", "sha256": "0" * 64}
    return maps


def test_facemaps_round_trip_is_bit_exact(small_maps, tmp_path):
    path = tmp_path / "face.h5"
    save_facemaps(small_maps, path)
    back = load_facemaps(path)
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
    again = load_face(path, size=None)
    assert np.array_equal(again.normals, small_maps.normals)
    half = load_face(path, size=32)
    assert half.size == 32 and np.median(half.texel_size) == pytest.approx(2 * np.median(small_maps.texel_size), rel=0.05)


def test_bad_facemaps_files_are_refused(small_maps, tmp_path):
    import h5py

    good = tmp_path / "good.h5"
    save_facemaps(small_maps, good)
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
        with pytest.raises(FaceMapsError) as info:
            load_facemaps(path)
        assert path.name in str(info.value) and fragment in str(info.value)
    with pytest.raises(FileNotFoundError):
        save_facemaps(small_maps, tmp_path / "no" / "such" / "face.h5")


def test_with_landmarks_places_the_template_afresh_and_keeps_the_maps(anchor_marks):
    normals, mask = demo.demo_normals(64)
    face = flat_facemaps(normals, mask)
    moved = with_landmarks(face, anchor_marks)
    assert moved.normals is face.normals and face.landmarks_uv is None
    assert np.array_equal(moved.placement.vertices, place_template(default_template(), anchor_marks).vertices)
    with pytest.raises(LandmarkError, match="missing"):
        with_landmarks(face, {n: p for n, p in anchor_marks.items() if n != "nose_tip"})


def test_surface_landmarks_are_the_mesh_points_under_the_uv(anchor_marks):
    face = demo.demo_face(128)
    head = demo.demo_head_mesh()
    points = surface_landmarks(face, anchor_marks)
    uv = np.stack([anchor_marks[n] for n in LANDMARK_NAMES])
    exact = uv_to_surface(np.asarray(head.vertices), np.asarray(head.faces), np.asarray(head.visual.uv), uv)
    got = np.stack([points[n] for n in LANDMARK_NAMES])
    half_texel = 0.5 * np.sqrt(2) * 2.2 / 128  # the head is ~2.2 units across the 128-px map
    assert np.abs(got - exact).max() < half_texel
    with pytest.raises(LandmarkError, match="not on the face"):
        surface_landmarks(face, {**anchor_marks, "chin": np.array([0.5, -0.2])})
    with pytest.raises(FaceMapsError, match="no surface positions"):
        surface_landmarks(flat_facemaps(face.normals, face.mask), anchor_marks)
