"""Face references of projects: the optional load options (`texture`, `displacement`, `uv`,
`flip_v`, `flip_green`) reach `facemaps.load_face`, round-trip through a project file, and a
value of the wrong kind is refused with one message naming the file and the key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.engine import profiles
from app.engine import template as tpl
from app.engine.landmarks import read_landmarks
from app.engine.placement import place_template, placement_to_dict
from app.ui.loader import face_load_options, load_assets
from app.ui.project import PROJECT_FORMAT, PROJECT_VERSION, ProjectError, read_project, save_project
from stats_library import registry

DATA = Path(__file__).resolve().parent / "data"
LPS_UV = DATA / "leeperrysmith_uv_landmarks.json"
DISP = "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"
EMPTY_STROKES = {"format": "wrinkle-strokes", "version": 1, "strokes": []}


def _document(face) -> dict:
    return {"format": PROJECT_FORMAT, "version": PROJECT_VERSION, "face": face, "statistics": "demo",
            "strokes": EMPTY_STROKES}


def test_options_of_a_face_reference():
    assert face_load_options({"path": "f.png"}) == {"size": 1024, "photo": False, "flip_green": False}
    assert face_load_options({"path": "h.glb", "flip_v": False, "flip_u": True}) == {
        "size": 1024, "photo": False, "flip_green": False, "flip_v": False, "flip_u": True}
    ref = {"path": "head.glb", "landmarks": "l.json", "size": 256, "texture": "d.jpg", "displacement": 3,
           "uv": "own", "flip_v": True, "flip_green": True, "photo": False}
    assert face_load_options(ref) == {"size": 256, "photo": False, "texture": "d.jpg", "displacement": 3.0,
                                      "uv": "own", "flip_v": True, "flip_green": True}


def test_lps_with_its_displacement_texture_loads_through_load_assets(shared_data, tmp_path):
    folder = shared_data / "leeperrysmith"
    ref = {"path": str(folder / "LeePerrySmith.glb"), "landmarks": str(LPS_UV), "size": 64,
           "texture": str(folder / DISP), "displacement": 0.75, "flip_v": True}
    plain = {k: v for k, v in ref.items() if k not in ("texture", "displacement")}
    # a small statistics entry of our own, so the test needs no demo cache
    from app.engine.faces import load_face

    small = load_face(ref["path"], LPS_UV, size=64, flip_v=True)
    uri = f"dir:{tmp_path / 'lib'}#lps64"
    registry.put_entry(uri, profiles.extract_statistics(small.normals, small.mask, small.placement))
    steps = []
    assets, writes = load_assets(ref, uri, lambda f, m: steps.append(m))
    face = assets.face
    assert writes == [] and assets.face_ref is ref
    assert face.kind == "mesh-own-uv" and face.size == 64
    assert face.params["texture"] == DISP and face.params["displacement_strength_px"] == pytest.approx(0.75)
    assert face.params["flip_v"] is True and f"with {DISP}" in steps[0]
    marks = read_landmarks(LPS_UV)
    for name, p in marks.items():
        np.testing.assert_allclose(face.landmarks_uv[name], p)  # flip_v reached the mesh: UVs match the file's
    untextured = load_assets(plain, uri, lambda f, m: None)[0].face
    assert "texture" not in untextured.params
    assert np.abs(face.normals - untextured.normals)[face.mask & untextured.mask].max() > 0.05, \
        "the displacement texture changed the normals"


def test_face_options_round_trip_through_a_project_file(tmp_path):
    face = {"path": "/faces/head.glb", "landmarks": "/faces/marks.json", "size": 512, "photo": False,
            "texture": "/faces/disp.jpg", "displacement": 2.5, "uv": "ellipsoid", "flip_v": True,
            "flip_green": False, "note": "kept"}
    path = tmp_path / "p.wrinkles"
    save_project(path, _document(face))
    doc, strokes = read_project(path)
    assert doc["face"] == face and strokes.strokes == []


@pytest.mark.parametrize("key, value", [("texture", 3), ("displacement", -1.0), ("displacement", "2"),
                                        ("uv", "sphere"), ("flip_v", "yes"), ("flip_u", 0), ("flip_green", 1),
                                        ("size", 0), ("size", 2.5), ("landmarks", ["a"]), ("photo", "no")])
def test_a_face_option_of_the_wrong_kind_is_refused_naming_file_and_key(tmp_path, key, value):
    path = tmp_path / "bad.wrinkles"
    path.write_text(json.dumps(_document({"path": "/faces/head.glb", key: value})))
    with pytest.raises(ProjectError) as info:
        read_project(path)
    message = str(info.value)
    assert str(path) in message and f'"{key}"' in message and repr(value) in message
    assert "\n" not in message


def test_relative_face_paths_are_read_relative_to_the_project_folder(tmp_path):
    folder = tmp_path / "job"
    folder.mkdir()
    absolute = str(tmp_path / "elsewhere" / "marks.json")
    path = folder / "p.wrinkles"
    save_project(path, _document({"path": "faces/head.glb", "landmarks": absolute, "texture": "tex/d.png"}))
    doc, _ = read_project(path)
    assert doc["face"]["path"] == str(folder / "faces" / "head.glb")
    assert doc["face"]["texture"] == str(folder / "tex" / "d.png")
    assert doc["face"]["landmarks"] == absolute
    assert json.loads(path.read_text())["face"]["path"] == "faces/head.glb", "the file keeps what was written"


def test_inline_landmarks_and_placement_are_checked_when_the_project_is_read(tmp_path):
    marks = {n: [float(p[0]), float(p[1])] for n, p in tpl.default_template().anchors.items()}
    placement = placement_to_dict(place_template(tpl.default_template(), marks))
    good = tmp_path / "good.wrinkles"
    save_project(good, _document({"path": "/faces/f.png", "landmarks": marks, "placement": placement}))
    doc, _ = read_project(good)
    assert doc["face"]["landmarks"] == marks and doc["face"]["placement"] == placement
    for name, face, fragment in [
        ("nochin", {"path": "f.png", "landmarks": {k: v for k, v in marks.items() if k != "chin"}}, "'chin' is missing"),
        ("short", {"path": "f.png", "placement": {**placement, "vertices": placement["vertices"][:5]}}, "5 vertices"),
        ("number", {"path": "f.png", "landmarks": 3}, "a file path or {name: point}"),
    ]:
        path = tmp_path / f"{name}.wrinkles"
        save_project(path, _document(face))
        with pytest.raises(ProjectError) as info:
            read_project(path)
        assert path.name in str(info.value) and fragment in str(info.value) and "\n" not in str(info.value)
