"""File › Open face…: the face form and dialog, opening a face as a new untitled drawing that
keeps the statistics, importing a stroke set onto it, and never dropping unsaved strokes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtWidgets import QMessageBox

from app.engine import demo, export
from app.engine.cells import uv_to_cell_coords
from app.engine.landmarks import LANDMARK_NAMES
from app.engine.strokes import load_stroke_set, save_stroke_set
from app.ui.face_form import DISPLACEMENT, MESH, PHOTO, FaceSourceForm, OpenFaceDialog
from app.ui.selftest import settle, wait_ready

pytestmark = pytest.mark.timeout(90)


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    folder = tmp_path_factory.mktemp("open-face")
    normals, mask = demo.demo_normals(256)
    path = export.write_normal_map(folder / "other_face.png", normals, mask)
    marks = folder / "other_face.landmarks.json"
    marks.write_text(json.dumps({k: [0.9 * float(v[0]) + 0.06, 0.93 * float(v[1]) + 0.03]
                                 for k, v in demo.demo_face(128).landmarks_uv.items()}))
    grey = folder / "height.png"
    from PIL import Image

    Image.fromarray(np.full((16, 16), 128, dtype=np.uint8)).save(grey)
    return path, marks, grey


@pytest.fixture
def second(qapp):
    """A second main window on the demo face (the shared one keeps its face for other tests)."""
    from app.ui.main_window import MainWindow

    window = MainWindow(recovery=False)
    window.show()
    assert wait_ready(window, 60_000)
    yield window
    window.confirm_close = False
    window.close()


def test_the_face_form_makes_project_face_references(qapp, example, tmp_path):
    form = FaceSourceForm()
    with pytest.raises(ValueError, match="choose a face file"):
        form.face_ref()
    form.source.setText(str(tmp_path / "bust.glb"))
    assert form.kind.currentText() == MESH, "a mesh is told by its suffix"
    form.texture.setText(str(example[2]))
    assert "flip_v" not in form.face_ref(), "auto: the engine finds which way v runs"
    form.flip_v.setCurrentIndex(form.flip_v.findData(True))
    form.uv_mode.setCurrentIndex(form.uv_mode.findData("own"))
    form.strength.setValue(3.0)
    form.size.setCurrentIndex(form.size.findData(512))
    assert form.face_ref() == {"path": str(tmp_path / "bust.glb"), "size": 512, "texture": str(example[2]),
                               "uv": "own", "flip_v": True}
    assert form.texture_strength() == 3.0, "a grey texture is a displacement map with the strength"
    form.source.setText(str(example[0]))
    assert form.kind.currentText() != MESH
    form.kind.setCurrentText(DISPLACEMENT)
    assert form.face_ref()["displacement"] == 3.0
    form.kind.setCurrentText(PHOTO)
    form.landmarks.setText(str(example[1]))
    assert form.face_ref() == {"path": str(example[0]), "size": 512, "landmarks": str(example[1]), "photo": True}


def test_the_dialog_refuses_a_missing_file_in_one_line(qapp, tmp_path):
    dialog = OpenFaceDialog()
    dialog.form.source.setText(str(tmp_path / "nothing.png"))
    dialog._accept()
    assert dialog.ref is None and "nothing.png: no such file" in dialog.message.text()
    dialog.close()


def test_opening_a_face_starts_an_untitled_drawing_with_the_same_statistics_and_takes_a_stroke_set(second, example,
                                                                                                  tmp_path):
    window = second
    window.confirm_close = False
    source = window.session.placement
    stats_ref = window.session.assets.stats_ref
    window.session.replace_all(list(demo.demo_stroke_set().strokes), "demo strokes")
    exported = tmp_path / "sketch.strokes.json"
    save_stroke_set(window.session.stroke_set(), exported)
    assert window.open_face({"path": str(example[0]), "landmarks": str(example[1]), "size": 256})
    old = window.session
    for _ in range(600):
        settle(50)
        if window.session is not old:
            break
    session = window.session
    assert session is not old and session.size == 256 and session.strokes == []
    assert session.assets.stats_ref == stats_ref and window.project_path is None
    assert "Untitled (other_face.png)" in window.windowTitle()
    assert session.face.mesh is None and window.no_mesh_label.isVisible() and window.map_dock.isVisible()
    assert not window.split_action.isEnabled(), "no split view without a mesh to show"
    assert window.width() <= window.screen().availableGeometry().width()
    window.import_strokes(exported)
    drawn = load_stroke_set(exported).strokes
    assert len(session.strokes) == len(drawn)
    for before, after in zip(drawn, session.strokes):
        cell_a, a_a, b_a = uv_to_cell_coords(source, before.points[:, :2])
        cell_b, a_b, b_b = uv_to_cell_coords(session.placement, after.points[:, :2])
        inside = (a_a > 0.01) & (a_a < 0.99) & (b_a > 0.01) & (b_a < 0.99)
        assert np.array_equal(cell_a[inside], cell_b[inside])
        assert np.allclose(a_a[inside], a_b[inside], atol=1e-6)
    window.strokes_action.setChecked(False)
    assert not window.map_view.strokes.isVisible(), "the stroke overlay toggle covers the 2D map"
    window.strokes_action.setChecked(True)


@pytest.mark.parametrize("answer", ["cancel", "discard"])
def test_unsaved_strokes_are_offered_for_saving_before_another_face_opens(second, example, monkeypatch, answer):
    window = second
    window.confirm_close = True
    window.session.replace_all(list(demo.demo_stroke_set().strokes)[:2], "two strokes")
    asked = []
    button = QMessageBox.StandardButton.Cancel if answer == "cancel" else QMessageBox.StandardButton.Discard

    def question(*args, **kwargs):
        asked.append(args[2] if len(args) > 2 else "")
        return button

    monkeypatch.setattr(QMessageBox, "question", question)
    session = window.session
    opened = window.open_face({"path": str(example[0]), "size": 256})
    assert asked and "save the project first" in asked[0]
    if answer == "cancel":
        assert not opened and not window.loading and window.session is session and len(session.strokes) == 2
    else:
        assert opened and window.loading
        window.cancel_loading()
    window.confirm_close = False


def test_draw_on_this_face_carries_the_landmarks_and_the_dragged_placement(second, example, qtbot, tmp_path):
    from app.ui.project import read_project

    window = second
    window.confirm_close = False
    panel = window.extraction
    window.extraction_dock.show()
    window.extraction_dock.raise_()
    panel.source.setText(str(example[0]))
    panel.landmarks.setText("")
    panel.size.setCurrentIndex(panel.size.findData(256))
    with qtbot.waitSignal(panel.bar.finished, timeout=60_000):
        assert panel.load()
    marks = {n: np.array(p) for n, p in json.loads(example[1].read_text()).items()}
    for name in LANDMARK_NAMES:
        panel.editor.set_landmark(name, marks[name])
    v = panel.face.placement.vertices
    panel.editor.move_vertex(6, 4, v[6, 4] + (0.01, -0.006))
    placed = panel.face.placement.vertices.copy()
    old = window.session
    assert panel.draw_here()
    for _ in range(600):
        settle(50)
        if window.session is not old:
            break
    session = window.session
    assert session is not old and session.size == 256
    assert np.array_equal(session.placement.vertices, placed), "the dragged vertex came along"
    for name in LANDMARK_NAMES:
        assert np.allclose(session.face.landmarks_uv[name], marks[name])
    path = tmp_path / "placed.wrinkles"
    assert window.save_to(path)
    doc, _ = read_project(path)
    assert isinstance(doc["face"]["landmarks"], dict) and "placement" in doc["face"]


def test_a_bad_image_chosen_in_the_face_form_is_one_message_not_a_traceback(qapp, example, tmp_path):
    from app.engine import imagefiles

    text = tmp_path / "notes.png"
    text.write_text("not an image\n")
    dialog = OpenFaceDialog()
    said: list[str] = []
    dialog.form.problem.connect(said.append)
    dialog.form.source.setText(str(text))  # the kind guess reads the file: it must not raise in a slot
    assert len(said) == 1 and said[0].startswith(str(text)) and "\n" not in said[0]
    assert dialog.message.text() == said[0]
    limit = imagefiles.max_pixels()
    imagefiles.set_max_pixels(16 * 16)  # the pixel limit, read from the header by the guess
    try:
        dialog.form.source.setText(str(example[0]))
    finally:
        imagefiles.set_max_pixels(limit)
    assert len(said) == 2 and "more than the limit" in said[1] and str(example[0]) in said[1]
    dialog.close()


@pytest.mark.realdata
def test_opening_the_lps_glb_says_which_way_its_uvs_were_read(second, shared_data):
    window = second
    window.confirm_close = False
    lps = shared_data / "leeperrysmith"
    marks = Path(__file__).resolve().parents[1] / "data" / "leeperrysmith_uv_landmarks.json"
    old = window.session
    assert window.open_face({"path": str(lps / "LeePerrySmith.glb"), "landmarks": str(marks), "size": 256})
    for _ in range(900):
        settle(50)
        if window.session is not old:
            break
    assert window.session is not old and window.session.face.params["flip_v"] is True
    assert "read the mesh's UVs with v flipped" in window.statusBar().currentMessage()
