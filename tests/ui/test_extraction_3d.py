"""Landmark picking in the extraction dock's 3D view: a scan without UVs gets its eight landmarks
as surface points (mouse clicks and a pen tap through the real event path), is then parametrized
over the ellipsoid fitted to them exactly as the engine does it, and a mesh with UVs takes 3D
clicks as UV landmarks."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PySide6.QtCore import QEvent

from app.engine import demo
from app.engine.faces import load_face
from app.engine.landmarks import LANDMARK_NAMES
from app.engine.meshes import uv_to_surface
from app.engine.placement import place_template
from app.engine.template import default_template
from app.ui import synthetic
from app.ui.face_form import MESH
from app.ui.selftest import settle

pytestmark = pytest.mark.timeout(90)


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    """The demo head as a PLY without UVs and as an OBJ with them, and its true landmark points."""
    folder = tmp_path_factory.mktemp("head3d")
    mesh = demo.demo_head_mesh(120, 100)
    anchors = np.stack([default_template().anchors[n] for n in LANDMARK_NAMES])
    xyz = uv_to_surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), np.asarray(mesh.visual.uv), anchors)
    bare = folder / "head.ply"
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(bare)
    with_uv = folder / "head.obj"
    mesh.export(with_uv)
    return bare, with_uv, dict(zip(LANDMARK_NAMES, xyz)), dict(zip(LANDMARK_NAMES, anchors))


@pytest.fixture
def panel(window):
    panel = window.extraction
    window.extraction_dock.show()
    window.extraction_dock.raise_()
    yield panel
    panel.set_tool("navigate")
    panel.show_view("2d")


def _load(qtbot, panel, path) -> None:
    panel.source.setText(str(path))
    panel.kind.setCurrentText(MESH)
    panel.landmarks.setText("")
    panel.size.setCurrentIndex(panel.size.findData(256))
    with qtbot.waitSignal(panel.bar.finished, timeout=60_000) as blocker:
        assert panel.load()
    assert blocker.args[0], panel.bar.message.text()
    settle(150)


def _click3d(panel, point, pen: bool = False) -> None:
    x, y = panel.view3d.project(np.asarray([point]))[0]
    if pen:
        synthetic.send_tablet(panel.view3d, QEvent.Type.TabletPress, x, y, 0.5)
        synthetic.send_tablet(panel.view3d, QEvent.Type.TabletRelease, x, y, 0.0)
    else:
        synthetic.mouse_stroke(panel.view3d, [(x, y)])
    settle(10)


def test_a_scan_without_uvs_gets_its_landmarks_on_the_surface_then_its_maps(qtbot, panel, head):
    bare, _, truth, _ = head
    _load(qtbot, panel, bare)
    assert panel.face is None and panel.editor.surface is not None
    assert panel.views.currentWidget() is panel.view3d and panel.editor.tool == "landmarks"
    assert not panel.extract_button.isEnabled()
    size = np.ptp(panel.editor.surface.vertices, axis=0).max()
    camera = panel.view3d.camera
    pixel = 2.0 * camera.distance * np.tan(np.radians(camera.fov / 2)) / panel.view3d.height()  # at the target
    for i, name in enumerate(LANDMARK_NAMES[:-1]):
        assert panel.mark_choice.currentData() == name
        _click3d(panel, truth[name], pen=(i == 2))
        # the click lands on a pixel centre: within a couple of pixels' footprint on a slanted surface
        assert np.linalg.norm(panel.editor.marks[name] - truth[name]) < 3.0 * pixel, name
        assert name in panel.markers.spots
    asked = []
    panel.editor.reparametrize.connect(asked.append)
    with qtbot.waitSignal(panel.bar.finished, timeout=60_000) as blocker:
        _click3d(panel, truth["chin"])
    panel.editor.reparametrize.disconnect(asked.append)
    assert blocker.args[0], panel.bar.message.text()
    face = panel.face
    assert face is not None and face.kind == "mesh-ellipsoid"
    picked = {n: panel.editor.points()[n] for n in LANDMARK_NAMES}
    assert len(asked) == 1
    reference = load_face(bare, {n: [float(x) for x in p] for n, p in asked[0].items()}, size=256)
    assert np.array_equal(face.placement.vertices, reference.placement.vertices)
    assert max(np.linalg.norm(picked[n] - truth[n]) for n in LANDMARK_NAMES) < 0.02 * size
    assert panel.extract_button.isEnabled() and panel.view_buttons.button(0).isEnabled()
    assert panel.editor.undo.count() == 9, "eight picks and the parametrization, each undoable"
    panel.undo_button.click()
    assert panel.face is None and len(panel.editor.marks) == 8 and panel.views.currentWidget() is panel.view3d
    settle(150)  # the bare mesh is drawn (and its picking pass made) at the next paint
    assert panel.view3d.pick_point(*panel.view3d.project(np.asarray([truth["nose_tip"]]))[0]) is not None
    panel.redo_button.click()
    assert panel.face is face and panel.view_buttons.button(0).isEnabled()
    panel.show_view("2d")
    settle(50)
    assert panel.view.image.image is not None and panel.view.image.image.shape[:2] == (256, 256), \
        "the map made while the 3D view showed is drawn when the 2D view comes back"


def test_clicks_off_the_mesh_change_nothing(qtbot, panel, head):
    _load(qtbot, panel, head[0])
    count = panel.editor.undo.count()
    synthetic.mouse_stroke(panel.view3d, [(3.0, 3.0)])
    assert panel.editor.undo.count() == count and not panel.editor.marks
    assert "not on the mesh" in panel.bar.message.text()


def test_a_mesh_with_uvs_takes_3d_clicks_as_uv_landmarks(qtbot, panel, head):
    _, with_uv, truth, anchors = head
    _load(qtbot, panel, with_uv)
    assert panel.face is not None and panel.face.kind == "mesh-own-uv"
    panel.show_view("3d")
    panel.set_tool("landmarks")
    settle(150)
    for name in LANDMARK_NAMES:
        _click3d(panel, truth[name])
    face = panel.face
    assert face.landmarks_uv is not None
    for name in LANDMARK_NAMES:
        assert np.abs(face.landmarks_uv[name] - anchors[name]).max() < 0.006, name
    assert np.array_equal(face.placement.vertices,
                          place_template(default_template(), face.landmarks_uv).vertices)


def test_floating_and_docking_the_dock_keeps_the_3d_view_drawing_and_picking(qtbot, panel, window, head):
    """Moving a QOpenGLWidget to another window replaces its GL context: the view must upload its
    mesh and maps again rather than draw with the old context's objects."""
    _, with_uv, truth, anchors = head
    _load(qtbot, panel, with_uv)
    panel.show_view("3d")
    settle(150)
    dock = window.extraction_dock
    for floating in (True, False, True, False):
        dock.setFloating(floating)
        dock.show()
        dock.raise_()
        settle(200)
        panel.view3d.repaint()
        settle(50)
        x, y = panel.view3d.project(np.asarray([truth["nose_tip"]]))[0]
        uv = panel.view3d.pick(x, y)
        assert uv is not None and np.abs(np.array(uv) - anchors["nose_tip"]).max() < 0.006
        image = panel.view3d.grabFramebuffer()
        centre = image.pixelColor(int(x), int(y))
        assert centre.red() > 60, "the face is drawn, not just the background"
