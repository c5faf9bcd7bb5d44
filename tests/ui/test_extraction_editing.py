"""Placing the template by hand in the extraction dock: landmark picking with real mouse and
pen events, template-vertex dragging, undo, folded cells, saved landmarks and placements,
extraction parameters, and the re-parametrization of a mesh over the ellipsoid."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from PySide6.QtCore import QEvent

from app.engine import demo, export, facemaps, profiles
from app.engine.landmarks import LANDMARK_NAMES, read_landmarks
from app.engine.meshes import uv_to_surface
from app.engine.placement import place_template
from app.engine.template import default_template
from app.ui import synthetic
from app.ui.selftest import settle
from stats_library import registry

pytestmark = pytest.mark.timeout(90)

SIZE = 256


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """The demo example face as a bare normal map (no landmarks file) and where its landmarks are."""
    folder = tmp_path_factory.mktemp("editing")
    normals, mask = demo.demo_normals(SIZE)
    path = export.write_normal_map(folder / "example_normal.png", normals, mask)
    marks = {k: np.array([0.9 * float(v[0]) + 0.06, 0.93 * float(v[1]) + 0.03])
             for k, v in demo.demo_face(128).landmarks_uv.items()}
    return path, marks


@pytest.fixture
def panel(window, example, qtbot):
    """The extraction dock with the example loaded without landmarks (identity placement)."""
    panel = window.extraction
    window.extraction_dock.show()
    window.extraction_dock.raise_()
    panel.source.setText(str(example[0]))
    panel.landmarks.setText("")
    panel.kind.setCurrentIndex(0)
    panel.size.setCurrentIndex(panel.size.findData(256))
    _load(qtbot, panel)
    panel.view.box.setRange(xRange=(0, SIZE), yRange=(0, SIZE), padding=0.0)
    settle(60)
    yield panel
    panel.set_tool("navigate")


def _load(qtbot, panel) -> None:
    with qtbot.waitSignal(panel.bar.finished, timeout=60_000) as blocker:
        assert panel.load()
    assert blocker.args[0], panel.bar.message.text()


def _point(panel, uv) -> tuple[float, float]:
    p = panel.view.widget_point(float(uv[0]), float(uv[1]))
    return p.x(), p.y()


def _click(panel, uv) -> None:
    synthetic.mouse_stroke(panel.view.canvas, [_point(panel, uv)])


def _pick_all(panel, marks) -> None:
    panel.set_tool("landmarks")
    for name in LANDMARK_NAMES:
        assert panel.editor.selected == name, "the next unset landmark is selected after each click"
        assert panel.mark_choice.currentData() == name, "the chooser shows the landmark the next click sets"
        _click(panel, marks[name])


def test_clicking_the_eight_landmarks_places_the_template_as_the_engine_does(panel, example):
    face = panel.face
    assert face.landmarks_uv is None and face.placement.fit_info["method"] == "identity"
    _pick_all(panel, example[1])
    face = panel.face
    px = 1.0 / SIZE
    for name, target in example[1].items():
        assert np.abs(face.landmarks_uv[name] - target).max() < 1.5 * px, name
    expected = place_template(default_template(), face.landmarks_uv)
    assert np.array_equal(face.placement.vertices, expected.vertices)
    assert panel.editor.undo.count() == 8
    assert "not set" not in " ".join(panel.mark_choice.itemText(i) for i in range(8))
    panel.undo_button.click()
    assert panel.face.placement.fit_info["method"] == "identity" and len(panel.editor.marks) == 7
    panel.redo_button.click()
    assert np.array_equal(panel.face.placement.vertices, expected.vertices)


def test_the_pen_moves_a_landmark_and_the_template_follows(panel, example):
    _pick_all(panel, example[1])
    before = panel.face.placement.vertices.copy()
    marks_before = dict(panel.face.landmarks_uv)
    start = marks_before["nose_tip"]
    end = start + np.array([0.02, -0.015])
    path = [_point(panel, start + t * (end - start)) for t in np.linspace(0.0, 1.0, 6)]
    synthetic.pen_stroke(panel.view.canvas, path, [0.6] * len(path))
    face = panel.face
    assert np.abs(face.landmarks_uv["nose_tip"] - end).max() < 1.5 / SIZE
    for name in LANDMARK_NAMES:
        if name != "nose_tip":
            assert np.array_equal(face.landmarks_uv[name], marks_before[name])
    assert not np.allclose(face.placement.vertices, before)
    assert panel.editor.undo.undoText() == "Move landmark nose_tip"


def test_dragging_a_template_vertex_moves_only_it_and_extraction_uses_the_edited_placement(panel, example,
                                                                                          tmp_path, qtbot):
    _pick_all(panel, example[1])
    panel.set_tool("vertices")
    placed = panel.face.placement
    i, j = 5, 6
    start = placed.vertices[i, j]
    end = start + np.array([0.012, 0.008])
    synthetic.mouse_stroke(panel.view.canvas, [_point(panel, start + t * (end - start)) for t in (0, 0.5, 1)])
    moved = panel.face.placement
    assert np.abs(moved.vertices[i, j] - end).max() < 1.5 / SIZE
    others = np.ones(moved.vertices.shape[:2], dtype=bool)
    others[i, j] = False
    assert np.array_equal(moved.vertices[others], placed.vertices[others])
    assert moved.fit_info.get("edited") and not moved.non_convex_cells().size
    uri = f"dir:{tmp_path / 'lib'}#edited"
    panel.target.setText(uri)
    with qtbot.waitSignal(panel.bar.finished, timeout=60_000) as blocker:
        assert panel.extract()
    assert blocker.args[0]
    stored = registry.get_entry(uri)
    assert np.allclose(np.array(stored.params["placement"]).reshape(moved.vertices.shape), moved.vertices)
    assert stored.params["placement_edited"] is True
    reference = profiles.extract_statistics(panel.face.normals, panel.face.mask, moved)
    assert np.array_equal(stored.theta, reference.theta) and np.array_equal(stored.lines, reference.lines)
    unedited = profiles.extract_statistics(panel.face.normals, panel.face.mask, placed)
    assert not np.array_equal(unedited.lines, reference.lines), "the dragged vertex moves pixels between cells"


def test_a_folded_cell_is_drawn_red_and_extraction_waits_until_it_is_undone(panel, example, window):
    _pick_all(panel, example[1])
    panel.set_tool("vertices")
    v = panel.face.placement.vertices
    i, j = 5, 6
    start, end = v[i, j], v[i, j + 2] + np.array([0.01, 0.0])  # past the next vertex: the cells fold
    synthetic.mouse_stroke(panel.view.canvas, [_point(panel, start + t * (end - start)) for t in (0, 0.5, 1)])
    assert panel.face.placement.non_convex_cells().size
    assert not panel.view.folded.path().isEmpty()
    errors = []
    panel.error.connect(lambda title, message: errors.append(message))
    panel.target.setText("dir:/nonexistent-never-written#x")
    assert not panel.extract()
    assert errors and "folded" in errors[-1]
    panel.undo_button.click()
    assert not panel.face.placement.non_convex_cells().size and panel.view.folded.path().isEmpty()


def test_saved_landmarks_and_placements_read_back_and_reload(panel, example, tmp_path, qtbot):
    _pick_all(panel, example[1])
    panel.set_tool("vertices")
    v = panel.face.placement.vertices
    synthetic.mouse_stroke(panel.view.canvas, [_point(panel, v[3, 3]), _point(panel, v[3, 3] + 0.01)])
    marks_file, placement_file = tmp_path / "marks.json", tmp_path / "placement.json"
    assert panel.save_landmarks(marks_file) and panel.save_placement(placement_file)
    read = read_landmarks(marks_file)
    assert all(np.array_equal(read[n], panel.face.landmarks_uv[n]) for n in LANDMARK_NAMES)
    edited = panel.face.placement.vertices.copy()
    assert panel.landmarks.text() == str(marks_file)
    _load(qtbot, panel)  # the source again, now with the saved landmarks: the TPS placement
    assert np.array_equal(panel.face.placement.vertices,
                          place_template(default_template(), read).vertices)
    assert panel.editor.undo.count() == 0
    assert panel.load_placement(placement_file)
    assert np.array_equal(panel.face.placement.vertices, edited)
    bad = tmp_path / "bad.json"
    bad.write_text("{\"format\": \"wrinkle-placement\"")
    errors = []
    panel.error.connect(lambda title, message: errors.append(message))
    assert not panel.load_placement(bad)
    assert len(errors) == 1 and "bad.json" in errors[0]
    assert np.array_equal(panel.face.placement.vertices, edited), "a bad file changes nothing"


def test_extraction_parameters_set_in_the_panel_reach_the_entry(panel, tmp_path, qtbot):
    panel.parameters_toggle.setChecked(True)
    panel.sigmas.setText("3, 8, 20")
    panel.epsilon.setText("1e-4")
    panel.max_length.setValue(60)
    try:
        uri = f"h5:{tmp_path / 'lib.h5'}#params"
        panel.target.setText(uri)
        with qtbot.waitSignal(panel.bar.finished, timeout=60_000):
            assert panel.extract()
        stored = registry.get_entry(uri)
        assert stored.n_scales == 3
        assert stored.params["sigmas_at_1024"] == [3.0, 8.0, 20.0]
        assert stored.params["epsilon"] == 1e-4 and stored.params["max_length_at_1024"] == 60.0
        errors = []
        panel.error.connect(lambda title, message: errors.append(message))
        panel.sigmas.setText("8, 3")
        panel.target.setText(f"h5:{tmp_path / 'lib.h5'}#never")
        assert not panel.extract()
        assert errors and "increasing" in errors[-1]
        assert registry.open_store(f"h5:{tmp_path / 'lib.h5'}").list() == ["params"]
    finally:
        defaults = profiles.ExtractionParams()
        panel.sigmas.setText(", ".join(f"{s:g}" for s in defaults.sigmas_at_1024))
        panel.epsilon.setText(f"{defaults.epsilon:g}")
        panel.max_length.setValue(int(defaults.max_length_at_1024))
        panel.parameters_toggle.setChecked(False)


def test_moving_a_landmark_of_a_mesh_over_the_ellipsoid_reparametrizes_it(window, tmp_path, qtbot):
    head = demo.demo_head_mesh(120, 100)
    anchors = np.stack([default_template().anchors[n] for n in LANDMARK_NAMES])
    xyz = uv_to_surface(np.asarray(head.vertices), np.asarray(head.faces), np.asarray(head.visual.uv),
                        anchors)
    path = tmp_path / "head.ply"
    trimesh.Trimesh(head.vertices, head.faces, process=False).export(path)  # no UVs: the ellipsoid it is
    marks = tmp_path / "head_landmarks.json"
    marks.write_text(json.dumps({n: [float(x) for x in p] for n, p in zip(LANDMARK_NAMES, xyz)}))
    panel = window.extraction
    window.extraction_dock.show()
    window.extraction_dock.raise_()
    panel.source.setText(str(path))
    panel.landmarks.setText(str(marks))
    panel.kind.setCurrentIndex(2)
    panel.size.setCurrentIndex(panel.size.findData(256))
    _load(qtbot, panel)
    first = panel.face
    assert first.kind == "mesh-ellipsoid"
    panel.view.box.setRange(xRange=(0, SIZE), yRange=(0, SIZE), padding=0.0)
    settle(60)
    panel.set_tool("landmarks")
    try:
        start = first.landmarks_uv["chin"]
        end = start + np.array([0.0, -0.03])
        with qtbot.waitSignal(panel.bar.finished, timeout=60_000) as blocker:
            synthetic.mouse_stroke(panel.view.canvas, [_point(panel, start), _point(panel, end)])
        assert blocker.args[0], panel.bar.message.text()
        second = panel.face
        assert second is not first and second.kind == "mesh-ellipsoid"
        assert second.params["ellipsoid_centre"] != first.params["ellipsoid_centre"]
        moved = facemaps.surface_landmarks(first, {**first.landmarks_uv, "chin": end})["chin"]
        assert np.linalg.norm(moved - xyz[LANDMARK_NAMES.index("chin")]) > 0.01
        assert panel.editor.undo.count() == 1
        assert panel.view._normals is second.normals, "the 2D view shows the new maps"
        assert np.allclose(panel.view3d._mesh_data[:, 12:14], second.mesh.uv[second.mesh.faces.reshape(-1)]), \
            "the 3D view picks through the new UVs"
        panel.undo_button.click()
        assert panel.face is first and panel.view._normals is first.normals
    finally:
        panel.set_tool("navigate")


def test_the_view_maps_uv_to_widget_points_and_back(panel):
    for uv in [(0.2, 0.3), (0.5, 0.5), (0.81, 0.66)]:
        x, y = _point(panel, uv)
        back = panel.view.pick(x, y)
        assert np.abs(np.array(back) - uv).max() < 1e-6
    assert 0.0 < panel.view.uv_per_pixel() < 0.05


def test_pen_clicks_outside_the_map_change_nothing(panel):
    panel.set_tool("landmarks")
    count = panel.editor.undo.count()
    synthetic.send_tablet(panel.view.canvas, QEvent.Type.TabletPress, 2.0, 2.0, 0.5)
    synthetic.send_tablet(panel.view.canvas, QEvent.Type.TabletRelease, 2.0, 2.0, 0.0)
    assert panel.editor.undo.count() == count


def test_ctrl_z_undoes_the_placement_while_the_dock_has_focus_and_the_drawing_elsewhere(panel, example, window):
    from PySide6.QtWidgets import QApplication

    _pick_all(panel, example[1])
    window.activateWindow()
    panel.mark_choice.setFocus()
    settle(100)
    assert QApplication.focusWidget() is panel.mark_choice
    drawing_steps = window.session.undo.index()
    window.undo_action.trigger()
    assert len(panel.editor.marks) == 7 and window.session.undo.index() == drawing_steps
    window.redo_action.trigger()
    assert len(panel.editor.marks) == 8


def test_extraction_waits_for_all_eight_landmarks_once_picking_has_begun(panel, example, tmp_path):
    panel.set_tool("landmarks")
    for name in LANDMARK_NAMES[:3]:
        _click(panel, example[1][name])
    errors = []
    panel.error.connect(lambda title, message: errors.append(message))
    uri = f"dir:{tmp_path / 'lib'}#partial"
    panel.target.setText(uri)
    assert not panel.extract()
    assert errors and "3 of 8 landmarks" in errors[-1] and "nose_tip" in errors[-1]
    assert not (tmp_path / "lib").exists() or registry.open_store(f"dir:{tmp_path / 'lib'}").list() == []
