"""The extraction dock on every kind of real example source (SPEC §2, §4, §8): the Lee Perry-Smith
tangent normal map and displacement map (JPEG, in the scan's UVs, with its UV landmarks), the
scan's mesh, and Grace Hopper's photo. Each loads in the worker, the template is placed on the
landmarks, and the extracted entry is stored in a `dir:` or `h5:` store and reads back naming its
source file. A landmarks file with a missing name gives one clear error and keeps the face.

Real data read in place from ../shared/data (skips when absent). "Infinite, 3D Head Scan by Lee
Perry-Smith, www.triplegangers.com / www.ir-ltd.net" (CC BY 3.0); Grace Hopper photo: public domain.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.engine.cells import uv_to_cell_coords
from app.engine.landmarks import read_landmarks
from app.engine.placement import identity_placement
from app.ui.face_form import KINDS
from app.ui.selftest import settle
from stats_library import registry
from stats_library.atomic import file_sha256

pytestmark = pytest.mark.timeout(60)

SIZE = 256
DATA = Path(__file__).resolve().parents[1] / "data"
LPS_UV = DATA / "leeperrysmith_uv_landmarks.json"
LPS_XYZ = DATA / "leeperrysmith_landmarks_xyz.json"
GH_UV = DATA / "gracehopper_landmarks_uv.json"
NORMAL_MAP, DISPLACEMENT, MESH, PHOTO = KINDS
DISP_STRENGTH_PX = 1.0  # full grey range at N = 256 (facemaps' default 4 px at 1024)

# id: (file under ../shared/data, kind, landmarks, FaceMaps.kind, store scheme)
SOURCES = {
    "normal-map": ("leeperrysmith/Infinite-Level_02_Tangent_SmoothUV.jpg", NORMAL_MAP, LPS_UV, "normal-map", "dir"),
    "displacement": ("leeperrysmith/Infinite-Level_02_Disp_NoSmoothUV-4096.jpg", DISPLACEMENT, LPS_UV,
                     "displacement", "h5"),
    "mesh": ("leeperrysmith/LeePerrySmith.glb", MESH, None, "mesh-own-uv", "dir"),
    "photo": ("photo_gracehopper/grace_hopper.jpg", PHOTO, GH_UV, "photo", "h5"),
}


@pytest.fixture
def panel(window):
    panel = window.extraction
    window.extraction_dock.show()
    window.extraction_dock.raise_()
    panel.size.setCurrentIndex(panel.size.findData(SIZE))
    settle(20)
    return panel


@pytest.fixture
def errors(panel):
    seen: list[tuple[str, str]] = []

    def slot(title: str, message: str) -> None:
        seen.append((title, message))

    panel.error.connect(slot)
    yield seen
    panel.error.disconnect(slot)


def _set(panel, source: Path, kind: str, landmarks: Path | None) -> None:
    panel.source.setText(str(source))
    panel.kind.setCurrentIndex(KINDS.index(kind))
    panel.landmarks.setText("" if landmarks is None else str(landmarks))
    panel.strength.setValue(DISP_STRENGTH_PX)


def _run(qtbot, panel, start) -> bool:
    with qtbot.waitSignal(panel.bar.finished, timeout=50_000) as blocker:
        assert start(), "the job did not start"
    return blocker.args[0]


def _placed_off_identity(face) -> bool:
    identity = identity_placement(face.placement.template)
    return not np.allclose(face.placement.vertices, identity.vertices, atol=1e-3)


def _extract_and_read_back(qtbot, panel, window, uri: str):
    panel.target.setText(uri)
    assert _run(qtbot, panel, panel.extract), f"extraction failed: {panel.bar.message.text()}"
    stats = registry.get_entry(uri)
    assert uri in window.library.entry_uris(), "the new entry is listed in the library dock"
    return stats


@pytest.mark.parametrize("case", list(SOURCES))
def test_each_kind_of_source_loads_places_the_template_and_extracts(qtbot, window, panel, errors, shared_data,
                                                                    tmp_path, case):
    name, kind, landmarks, face_kind, scheme = SOURCES[case]
    source = shared_data / name
    _set(panel, source, kind, landmarks)
    assert _run(qtbot, panel, panel.load), f"loading {source.name} failed: {errors}"
    face = panel.face
    assert face.kind == face_kind and face.size == SIZE and face.mask.mean() > 0.5
    assert face.approximate == (kind == PHOTO)
    if landmarks is None:
        assert face.landmarks_uv is None and not _placed_off_identity(face)
    else:
        assert face.landmarks_uv is not None and _placed_off_identity(face), "the template sits on the landmarks"
        if kind != PHOTO:  # images and maps in the scan's UVs take the file's [u, v] as they are
            for mark, point in read_landmarks(landmarks).items():
                np.testing.assert_allclose(face.landmarks_uv[mark], point)
        assert face.placement.non_convex_cells().size == 0
    if kind == DISPLACEMENT:
        assert face.params["displacement_strength_px"] == pytest.approx(DISP_STRENGTH_PX)

    store = f"dir:{tmp_path / 'lib'}" if scheme == "dir" else f"h5:{tmp_path / 'lib.h5'}"
    stats = _extract_and_read_back(qtbot, panel, window, f"{store}#{case}")
    assert stats.source["file"] == source.name and stats.source["sha256"] == file_sha256(source)
    assert source.name in stats.description
    assert stats.resolution == SIZE and stats.template_id == face.placement.template.id
    assert int(stats.lines.sum()) > 0, f"no wrinkle cross-sections traced on {source.name}"
    np.testing.assert_allclose(np.array(stats.params["placement"]).reshape(face.placement.vertices.shape),
                               face.placement.vertices, atol=1e-6)
    assert errors == []


@pytest.mark.parametrize("landmarks", [LPS_UV, LPS_XYZ], ids=["uv-landmarks", "xyz-landmarks"])
def test_the_scan_mesh_with_its_landmarks_has_its_nose_in_a_nose_cell(qtbot, panel, errors, shared_data, landmarks):
    _set(panel, shared_data / "leeperrysmith" / "LeePerrySmith.glb", MESH, landmarks)
    assert panel.flip_v.currentData() is None, "which way v runs is found by default"
    assert panel.mesh_row.isVisible() or not panel.isVisible()
    assert _run(qtbot, panel, panel.load), f"loading failed: {errors}"
    face = panel.face
    if landmarks == LPS_UV:  # trimesh reports glTF's v flipped: found from the [u, v] landmarks and said
        assert face.params["flip_v"] is True
        assert "v flipped" in panel.bar.message.text() and "LeePerrySmith.glb" in panel.bar.message.text()
        assert panel.face_ref()["flip_v"] is True, "the project re-opens the face the way it was found"
    z = np.where(face.mask, face.positions[..., 2], -np.inf)  # the bust faces +z: the nose tip sticks out most
    r, c = np.unravel_index(np.argmax(z), z.shape)
    cell = uv_to_cell_coords(face.placement, np.array([[(c + 0.5) / SIZE, 1 - (r + 0.5) / SIZE]]))[0][0]
    rr, cc = face.placement.template.cell_rc(int(cell))
    assert face.placement.template.regions[rr, cc] == "nose"


def test_the_scan_mesh_with_its_displacement_texture_extracts_its_wrinkles(qtbot, window, panel, errors, shared_data,
                                                                          tmp_path):
    folder = shared_data / "leeperrysmith"
    _set(panel, folder / "LeePerrySmith.glb", MESH, LPS_UV)
    panel.texture.setText(str(folder / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"))
    panel.flip_v.setCurrentIndex(panel.flip_v.findData(True))  # the override: what auto finds too
    try:
        assert panel.strength.isEnabled(), "a grey texture takes a strength"
        assert _run(qtbot, panel, panel.load), f"loading failed: {errors}"
        face = panel.face
        assert face.kind == "mesh-own-uv" and face.params["texture"] == "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"
        assert face.params["displacement_strength_px"] == pytest.approx(DISP_STRENGTH_PX)
        stats = _extract_and_read_back(qtbot, panel, window, f"dir:{tmp_path / 'lib'}#textured")
        assert stats.params["texture"] == face.params["texture"] and stats.params["flip_v"] is True
        assert int(stats.lines.sum()) > 0
    finally:
        panel.texture.setText("")
        panel.flip_v.setCurrentIndex(panel.flip_v.findData(None))


def test_an_entry_extracted_from_a_photo_is_marked_approximate(qtbot, window, panel, errors, shared_data, tmp_path):
    _set(panel, shared_data / "photo_gracehopper" / "grace_hopper.jpg", PHOTO, GH_UV)
    assert _run(qtbot, panel, panel.load) and panel.face.approximate
    stats = _extract_and_read_back(qtbot, panel, window, f"dir:{tmp_path / 'lib'}#photo")
    assert "approximate" in json.dumps(stats.params) + stats.description


def test_a_landmarks_file_missing_a_name_gives_one_error_naming_it_and_keeps_the_face(qtbot, window, panel, errors,
                                                                                     shared_data, tmp_path):
    photo = shared_data / "photo_gracehopper" / "grace_hopper.jpg"
    _set(panel, photo, PHOTO, GH_UV)
    assert _run(qtbot, panel, panel.load)
    before = panel.face
    assert before is not None and errors == []
    marks = json.loads(GH_UV.read_text())
    del marks["chin"]
    broken = tmp_path / "no_chin.json"
    broken.write_text(json.dumps(marks))
    panel.landmarks.setText(str(broken))
    assert not _run(qtbot, panel, panel.load), "a load with bad landmarks must fail"
    assert len(errors) == 1, f"one error, not {errors}"
    title, message = errors[0]
    assert title and broken.name in message and "chin" in message and "missing" in message
    assert "\n" not in message and "Traceback" not in message
    assert panel.face is before, "the face loaded before stays"
    assert "failed" in panel.bar.message.text()
    assert panel.extract_button.isEnabled(), "the kept face can still be extracted"


def test_a_text_file_named_png_is_one_dialog(qtbot, panel, errors, tmp_path):
    text = tmp_path / "notes.png"
    text.write_text("not an image\n")
    _set(panel, text, NORMAL_MAP, None)  # the source first: the kind guess reads it
    assert errors and errors[-1][0] == "Extraction" and errors[-1][1].startswith(str(text))
    count = len(errors)
    assert not _run(qtbot, panel, panel.load)
    assert len(errors) == count + 1 and "not a PNG, JPEG or EXR image" in errors[-1][1]
    panel.source.setText("")
