"""Drawing through the real Qt input path: tablet pressure, eraser, mouse, undo/redo, picking."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import QEvent, QPointF, Qt
from PySide6.QtGui import QMouseEvent
from PySide6.QtWidgets import QApplication

from app.engine import conventions
from app.ui import synthetic
from app.ui.selftest import settle, stroke_path

pytestmark = pytest.mark.timeout(60)


def _draw(window, **kw):
    points, pressures = stroke_path(window.viewport, samples=30, **kw)
    synthetic.pen_stroke(window.viewport, points, pressures)
    settle(50)
    return points, pressures


def _changed(session) -> np.ndarray:
    return np.any(session.synth.output != session.synth.input, axis=-1)


def test_tablet_stroke_carries_pressure_changes_only_near_it_and_undoes(window):
    session = window.session
    points, pressures = _draw(window)
    assert len(session.strokes) == 1
    stroke = session.strokes[0]
    recorded = stroke.points[:, 2]
    assert len(recorded) >= 20
    assert np.all(np.diff(recorded) >= 0), "pressure rose along the stroke"
    assert recorded[0] == pytest.approx(pressures[0]) and recorded[-1] == pytest.approx(pressures[-1])
    assert set(np.round(recorded, 6)) <= set(np.round(pressures, 6))

    changed = _changed(session)
    assert changed.sum() > 500
    rows, cols = np.nonzero(changed)
    srow, scol = conventions.uv_to_pixel(stroke.points[:, 0], stroke.points[:, 1], session.size)
    reach = float(session.synth.reach.max()) + 2.0
    assert rows.min() >= srow.min() - reach and rows.max() <= srow.max() + reach
    assert cols.min() >= scol.min() - reach and cols.max() <= scol.max() + reach
    after = session.synth.output.copy()

    session.undo.undo()
    assert session.strokes == []
    np.testing.assert_allclose(session.synth.output, session.synth.input, atol=1e-6)
    session.undo.redo()
    assert [s.id for s in session.strokes] == [stroke.id]
    np.testing.assert_allclose(session.synth.output, after, atol=1e-6)


def test_eraser_end_removes_the_stroke_undoably(window):
    session = window.session
    points, _ = _draw(window)
    assert len(session.strokes) == 1
    synthetic.pen_stroke(window.viewport, points[10:20], [0.5] * 10, eraser=True)
    settle(50)
    assert session.strokes == []
    assert not _changed(session).any()
    session.undo.undo()
    assert len(session.strokes) == 1


def test_mouse_draws_at_the_thickness_pressure(window):
    window.panel.thickness.setValue(70)
    points, _ = stroke_path(window.viewport, samples=25)
    synthetic.mouse_stroke(window.viewport, points)
    settle(50)
    strokes = window.session.strokes
    assert len(strokes) == 1
    np.testing.assert_allclose(strokes[0].points[:, 2], 0.7)
    assert _changed(window.session).any()


def test_mouse_event_synthesized_for_the_pen_is_ignored(window):
    vp = window.viewport
    points, pressures = stroke_path(vp, samples=12)
    synthetic.send_tablet(vp, QEvent.Type.TabletPress, *points[0], pressures[0])
    for (x, y), p in zip(points[1:], pressures[1:]):
        assert synthetic.send_tablet(vp, QEvent.Type.TabletMove, x, y, p)
        mouse = QMouseEvent(QEvent.Type.MouseMove, QPointF(x, y + 40), QPointF(x, y + 40), Qt.MouseButton.NoButton,
                            Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier)
        QApplication.sendEvent(vp, mouse)
    synthetic.send_tablet(vp, QEvent.Type.TabletRelease, *points[-1], 0.0)
    settle(50)
    strokes = window.session.strokes
    assert len(strokes) == 1
    np.testing.assert_allclose(strokes[0].points[:, 2], np.sort(strokes[0].points[:, 2]))


def test_hide_and_gain_edits_are_undoable(window):
    session = window.session
    _draw(window)
    sid = session.strokes[0].id
    drawn = session.synth.output.copy()
    session.set_brush(sid, visible=False)
    assert not _changed(session).any()
    session.set_brush(sid, visible=True, gain=2.0)
    assert np.abs(session.synth.output - drawn).max() > 0
    session.undo.undo()
    session.undo.undo()
    np.testing.assert_allclose(session.synth.output, drawn, atol=1e-6)
    session.delete([sid])
    assert session.strokes == []


def test_picking_maps_screen_points_of_a_known_mesh_to_uv(qapp, qtbot):
    """A flat unit quad facing the camera: the viewport centre is UV (0.5, 0.5) and so on."""
    from PySide6.QtGui import QVector3D

    from app.ui.viewport import Viewport

    vp = Viewport()
    qtbot.addWidget(vp)
    vp.resize(400, 300)
    vp.show()
    qtbot.waitExposed(vp)
    quad = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    uv = (quad[:, :2] + 1.0) / 2.0
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    vp.set_mesh(quad, np.array([[0, 1, 2], [0, 2, 3]]), uv, normals, np.tile([2.0, 0, 0], (4, 1)),
                np.tile([0, 2.0, 0], (4, 1)))
    flat = np.zeros((8, 8, 3), np.float32)
    flat[..., 2] = 1.0
    vp.set_maps(flat, flat)
    vp.camera.target = QVector3D(0.0, 0.0, 0.0)
    vp.camera.distance = 3.0
    vp.repaint()
    settle(100)
    half_height = 3.0 * np.tan(np.radians(vp.camera.fov / 2))  # world units from the centre to the top edge
    w, h = vp.width(), vp.height()
    u, v = vp.pick(w / 2, h / 2)
    assert (u, v) == pytest.approx((0.5, 0.5), abs=2.0 / h)
    y = h / 2 - 0.5 / half_height * h / 2  # world y = +0.5 → v = 0.75
    x = w / 2 + 0.25 / half_height * h / 2  # world x = +0.25 → u = 0.625
    assert vp.pick(x, y) == pytest.approx((0.625, 0.75), abs=2.0 / h)
    assert vp.pick(2, 2) is None


def test_brush_taper_is_stored_with_new_strokes_and_fades_their_ends(window):
    """The Strokes dock's Taper reaches the stroke (UV units), and a tapered stroke's ends are
    weaker than the same stroke drawn without; the end of a stroke fades once the pen lifts."""
    session = window.session
    panel = window.panel
    _draw(window)
    plain = session.strokes[0]
    assert "taper" not in plain.brush
    panel.taper_start.setValue(60.0)
    panel.taper_end.setValue(60.0)
    _draw(window)
    tapered = session.strokes[1]
    assert tapered.brush["taper"] == pytest.approx([60 / 1024, 60 / 1024])
    assert tapered.taper == pytest.approx((60 / 1024, 60 / 1024))
    from app.engine.synthesis import synthesize

    face = session.face
    alone = [synthesize(face.normals, face.mask, session.synth.stats, face.placement, [s]) for s in (plain, tapered)]
    start = plain.points[2, :2]
    row, col = (int(round(x)) for x in conventions.uv_to_pixel(start[0], start[1], session.size))
    window_ = (slice(row - 12, row + 13), slice(col - 12, col + 13))
    tilt = [np.arccos(np.clip((a[window_] * face.normals[window_]).sum(-1), -1, 1)).max() for a in alone]
    assert 0 < tilt[1] < 0.6 * tilt[0]
    panel.taper_start.setValue(0.0)
    panel.taper_end.setValue(0.0)
