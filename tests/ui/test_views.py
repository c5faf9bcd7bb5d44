"""Stroke overlay, split A/B view, 2D map view, pressure-curve editor, load cancel, approximate faces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import QEvent, QPoint, QPointF, Qt
from PySide6.QtGui import QImage
from PySide6.QtTest import QTest

from app.engine import conventions as cv
from app.ui import synthetic
from app.ui.selftest import settle, stroke_path

pytestmark = pytest.mark.timeout(60)

PHOTO = Path(__file__).resolve().parents[3] / "shared" / "data" / "photo_gracehopper"
PHOTO_LANDMARKS = Path(__file__).resolve().parents[1] / "data" / "gracehopper_landmarks_uv.json"


def _frame(viewport) -> np.ndarray:
    """The viewport's rendered frame as `(h, w, 3)` uint8."""
    image = viewport.grabFramebuffer().convertToFormat(QImage.Format.Format_RGB888)
    h, w = image.height(), image.width()
    rows = np.frombuffer(image.constBits(), np.uint8).reshape(h, image.bytesPerLine())
    return rows[:, :w * 3].reshape(h, w, 3).copy()


def _draw(window, samples=30, **kw):
    points, pressures = stroke_path(window.viewport, samples=samples, **kw)
    synthetic.pen_stroke(window.viewport, points, pressures)
    settle(50)
    return points


def _near(points, shape, radius) -> np.ndarray:
    """Pixels within `radius` of the screen polyline through `points` (dense enough to use points)."""
    yy, xx = np.mgrid[:shape[0], :shape[1]]
    near = np.zeros(shape, bool)
    pts = np.array(points)
    dense = np.concatenate([np.linspace(a, b, 8) for a, b in zip(pts[:-1], pts[1:])])
    for x, y in dense:
        near |= (xx - x) ** 2 + (yy - y) ** 2 <= radius ** 2
    return near


def test_stroke_overlay_shows_drawn_and_in_progress_strokes_in_the_3d_view(window):
    vp = window.viewport
    points = _draw(window)
    assert window.overlay.image[..., 3].max() > 0
    shown = _frame(vp)
    window.strokes_action.setChecked(False)
    hidden = _frame(vp)
    window.strokes_action.setChecked(True)
    diff = np.abs(shown.astype(int) - hidden).max(axis=2) > 40
    assert diff.sum() > 50, "the overlay is visible on the face"
    assert not (diff & ~_near(points, diff.shape, 8)).any(), "and only along the stroke"
    assert shown[diff][:, 0].mean() > shown[diff][:, 2].mean() + 40, "in the warm thickness ramp"

    live, pressures = stroke_path(vp, v=0.8, samples=60)  # dense: UV chords stay under the pen
    synthetic.send_tablet(vp, QEvent.Type.TabletPress, *live[0], pressures[0])
    for (x, y), p in zip(live[1:], pressures[1:]):
        synthetic.send_tablet(vp, QEvent.Type.TabletMove, x, y, p)
    settle(60)
    assert window.session.live is not None
    with_live = _frame(vp)
    window.strokes_action.setChecked(False)
    in_progress = np.abs(with_live.astype(int) - _frame(vp)).max(axis=2) > 40
    window.strokes_action.setChecked(True)
    in_progress &= ~_near(points, diff.shape, 8)
    assert in_progress.sum() > 30 and not (in_progress & ~_near(live, diff.shape, 8)).any()
    synthetic.send_tablet(vp, QEvent.Type.TabletRelease, *live[-1], 0.0)
    settle(50)
    assert window.session.live is None and len(window.session.strokes) == 2


def test_split_view_shows_the_original_left_and_the_result_right(window):
    vp = window.viewport
    window.strokes_action.setChecked(False)
    window.session.set_gain(4.0)  # the demo forehead's coarse scales are faint at the example's own strength
    _draw(window)
    result = _frame(vp)
    window.result_action.setChecked(False)
    original = _frame(vp)
    window.result_action.setChecked(True)
    window.split_action.setChecked(True)
    split = _frame(vp)
    mid = split.shape[1] // 2
    changed = np.abs(result.astype(int) - original).max(axis=2) > 2
    assert changed[:, :mid - 2].any() and changed[:, mid + 2:].any(), "the stroke crosses the divider"
    np.testing.assert_array_equal(split[:, :mid - 2], original[:, :mid - 2])
    np.testing.assert_array_equal(split[:, mid + 2:], result[:, mid + 2:])
    assert (split[:, mid] > 200).all(), "the divider line"

    count = len(window.session.strokes)
    synthetic.mouse_stroke(vp, [(mid, 300), (mid - 60, 300), (0.3 * vp.width(), 300)])
    assert vp.split == pytest.approx(0.3, abs=0.01), "dragging the divider moves it"
    assert len(window.session.strokes) == count, "and draws nothing"


def _map_point(map_view, col: float, row: float) -> QPointF:
    """Canvas point of map pixel (col, row)."""
    scene = map_view.box.mapViewToScene(QPointF(col + 0.5, row + 0.5))
    return map_view.view.viewportTransform().map(scene)


def test_drawing_on_the_2d_map_view_makes_a_stroke_at_the_right_uv(window):
    window.map_action.setChecked(True)
    settle(150)
    mv = window.map_view
    assert window.map_dock.isVisible() and mv.canvas.isVisible()
    window.panel.smoothing.setValue(0)
    size = window.session.size
    cols = np.linspace(0.35 * size, 0.6 * size, 25)
    row = 0.3 * size
    points = [(p.x(), p.y()) for p in (_map_point(mv, c, row) for c in cols)]
    try:
        synthetic.pen_stroke(mv.canvas, points, list(np.linspace(0.2, 0.8, len(points))))
        settle(80)
        strokes = window.session.strokes
        assert len(strokes) == 1
        tol = 1.5 * size / mv.box.width() / size + 1.0 / size  # a canvas pixel plus a texel, in UV
        u0, v0 = cv.pixel_to_uv(row, cols[0], size)
        u1, v1 = cv.pixel_to_uv(row, cols[-1], size)
        assert strokes[0].points[0, :2] == pytest.approx((u0, v0), abs=tol)
        assert strokes[0].points[-1, :2] == pytest.approx((u1, v1), abs=tol)
        assert strokes[0].points[-1, 2] > strokes[0].points[0, 2]
        changed = np.any(window.session.synth.output != window.session.synth.input, axis=-1)
        assert changed[int(row), int(cols[12])]
        shown = mv.image.image
        assert shown is not None and shown.shape[:2] == (size, size)
        synthetic.mouse_stroke(mv.canvas, points[:10])
        assert len(window.session.strokes) == 2, "a mouse draws on the map view too"
    finally:
        window.map_action.setChecked(False)
    assert not window.map_dock.isVisible()


def test_pressure_curve_edit_changes_the_map_undoably_and_is_saved(window, tmp_path):
    from app.ui.project import read_project

    _draw(window)
    session = window.session
    drawn, colours = session.synth.output.copy(), window.overlay.image.copy()
    editor = window.panel.curve
    assert editor.points[2] == (0.5, 0.5)
    start = editor.to_widget(0.5, 0.5).toPoint()
    end = editor.to_widget(0.5, 0.3).toPoint()
    QTest.mousePress(editor, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, start)
    QTest.mouseMove(editor, QPoint(start.x(), (start.y() + end.y()) // 2))
    QTest.mouseMove(editor, end)
    QTest.mouseRelease(editor, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, end)
    settle(50)
    assert session.synth.curve.points[2] == pytest.approx((0.5, 0.3), abs=0.03)
    assert np.abs(session.synth.output - drawn).max() > 1e-3, "the wrinkle was re-synthesized with the curve"
    assert np.abs(window.overlay.image.astype(int) - colours).max() > 20, "and recoloured"

    window.panel.smoothing.setValue(30)
    window.panel.spacing.setValue(2.5)
    path = tmp_path / "curve.wrinkles"
    assert window.save_to(path)
    settings = read_project(path)[0]["settings"]
    assert settings["smoothing"] == pytest.approx(0.3) and settings["spacing_px"] == 2.5
    assert window._saved_curve(settings) == session.synth.curve

    session.undo.undo()
    np.testing.assert_allclose(session.synth.output, drawn, atol=1e-6)
    assert editor.points[2] == (0.5, 0.5), "the editor follows undo"


def test_cancelling_a_load_keeps_the_current_session(window, tmp_path):
    _draw(window)
    session, ids = window.session, [s.id for s in window.session.strokes]
    path = tmp_path / "other.wrinkles"
    assert window.save_to(path)
    window.project_path = None
    for _attempt in range(2):  # a second load can start right after a cancel
        window._open(path)
        assert window.loading and window.loads.cancel_button.isVisible()
        window.loads.cancel_button.click()
        assert not window.loading and not window.loads.cancel_button.isVisible()
    for loader in list(window.loads.cancelled):
        loader.wait(30_000)
    settle(100)
    assert window.session is session and [s.id for s in session.strokes] == ids
    assert window.project_path is None, "the cancelled project was not adopted"


def test_approximate_face_is_flagged_in_title_and_status_bar(window):
    face = window.session.face
    assert not window.approximate_label.isVisible() and "approximate" not in window.windowTitle()
    face.approximate = True
    try:
        window._update_title()
        assert window.approximate_label.isVisible() and "[approximate face]" in window.windowTitle()
        assert "approximate" in window.map_view.notice.text()
    finally:
        face.approximate = False
        window._update_title()
    assert not window.approximate_label.isVisible()


@pytest.mark.skipif(not PHOTO.is_dir(), reason="needs ../shared/data/photo_gracehopper")
def test_a_photo_face_opens_map_only_flagged_approximate_and_drawable_in_2d(qapp, tmp_path):
    from app.ui.main_window import MainWindow
    from app.ui.project import PROJECT_FORMAT, save_project
    from app.ui.selftest import wait_ready

    project = tmp_path / "photo.wrinkles"
    face = {"path": str(PHOTO / "grace_hopper.jpg"), "landmarks": str(PHOTO_LANDMARKS),
            "size": 256, "photo": True}
    save_project(project, {"format": PROJECT_FORMAT, "version": 1, "face": face, "statistics": "demo",
                              "strokes": {"format": "wrinkle-strokes", "version": 1, "strokes": []}})
    window = MainWindow(project, recovery=False)
    window.show()
    try:
        assert wait_ready(window, 60_000), "the photo face did not load"
        settle(150)
        assert window.session.face.approximate and window.session.face.mesh is None
        assert window.approximate_label.isVisible() and "[approximate face]" in window.windowTitle()
        assert window.map_dock.isVisible(), "a face without a mesh is shown in the 2D map view"
        mv = window.map_view
        points = [(p.x(), p.y()) for p in (_map_point(mv, c, 100) for c in np.linspace(90, 160, 15))]
        synthetic.pen_stroke(mv.canvas, points, [0.6] * len(points))
        settle(50)
        assert len(window.session.strokes) == 1
    finally:
        window.confirm_close = False
        window.close()
