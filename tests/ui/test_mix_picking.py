"""Per-region mix by picking: clicks on the 3D viewport or the 2D map view give the region under
them to the Mix tab's Assign entry; the face is tinted by the entry each region takes."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import QEvent, QPointF, Qt
from PySide6.QtGui import QInputDevice, QMouseEvent, QPointingDevice
from PySide6.QtTest import QTest
from PySide6.QtWidgets import QApplication

from app.engine import conventions
from app.engine.cells import region_at
from app.engine.template import MASKED_CELL
from app.ui import synthetic
from app.ui.mixing_panel import LIVE_DELAY_MS, MIX_TAB
from app.ui.selftest import settle
from stats_library import operators, registry

pytestmark = pytest.mark.timeout(90)


@pytest.fixture
def picking(window, store):
    """The Mix tab shown with default B, Assign A, no region chosen and picking armed."""
    mixing = window.mixing
    window.mixing_dock.show()
    window.mixing_dock.raise_()
    mixing.tabs.setCurrentIndex(MIX_TAB)
    _reset_rows(mixing)
    mixing.mix_default.choose(f"{store}#B")
    mixing.mix_assign.choose(f"{store}#A")
    settle(50)
    mixing.pick_button.click()
    assert window.picker.armed and mixing.pick_button.isChecked()
    yield window
    mixing.pick_button.setChecked(False)
    mixing.live.setChecked(False)
    _reset_rows(mixing)
    window.map_action.setChecked(False)
    window.session.undo.setIndex(0)


def _reset_rows(mixing) -> None:
    for row in range(mixing.mix_table.rowCount()):
        mixing.mix_table.cellWidget(row, 1).choose(None)


def _choices(mixing) -> dict[str, str | None]:
    table = mixing.mix_table
    return {table.item(r, 0).text(): table.cellWidget(r, 1).currentData() for r in range(table.rowCount())}


def _row(mixing, region: str) -> int:
    return list(_choices(mixing)).index(region)


def _click(widget, x: float, y: float, release_at: tuple[float, float] | None = None) -> None:
    """A real left click of the mouse (press and release; the release may be elsewhere: a drag)."""
    device = QPointingDevice.primaryPointingDevice()
    assert device.type() == QInputDevice.DeviceType.Mouse
    left, none = Qt.MouseButton.LeftButton, Qt.MouseButton.NoButton
    steps = [(QEvent.Type.MouseButtonPress, (x, y), left, left)]
    if release_at is not None:
        steps.append((QEvent.Type.MouseMove, release_at, none, left))
    steps.append((QEvent.Type.MouseButtonRelease, release_at or (x, y), left, none))
    for kind, (px, py), button, buttons in steps:
        local = QPointF(px, py)
        event = QMouseEvent(kind, local, QPointF(widget.mapToGlobal(local)), button, buttons,
                            Qt.KeyboardModifier.NoModifier, device)
        QApplication.sendEvent(widget, event)
        QApplication.processEvents()


def _viewport_point(window, wanted: str) -> tuple[float, float]:
    """A viewport point whose region (and that of the points 8 px around it) is `wanted`."""
    vp, placement = window.viewport, window.session.placement

    def region(x: float, y: float) -> str | None:
        uv = vp.pick(x, y)
        return None if uv is None else region_at(placement, uv)

    for y in np.arange(10.0, vp.height() - 10.0, 12.0):
        for x in np.arange(10.0, vp.width() - 10.0, 12.0):
            if all(region(x + dx, y + dy) == wanted for dx, dy in ((0, 0), (8, 0), (-8, 0), (0, 8), (0, -8))):
                return float(x), float(y)
    raise AssertionError(f"no viewport point shows region {wanted}")


def _map_point(window, region: str) -> tuple[float, float]:
    """Canvas point of the 2D map view at the centre of the first cell of `region`."""
    placement, size, mv = window.session.placement, window.session.size, window.map_view
    cell = placement.template.cell_regions().index(region)
    u, v = placement.cell_centres().reshape(-1, 2)[cell]
    row, col = conventions.uv_to_pixel(u, v, size)
    point = mv.view.viewportTransform().map(mv.box.mapViewToScene(QPointF(float(col) + 0.5, float(row) + 0.5)))
    return point.x(), point.y()


def _same(a, b) -> bool:
    return np.array_equal(a.theta, b.theta) and np.array_equal(a.lines, b.lines)


def test_clicking_the_forehead_on_the_face_takes_it_from_the_assign_entry(picking, store):
    window, mixing, session = picking, picking.mixing, picking.session
    a, b = registry.get_entry(f"{store}#A"), registry.get_entry(f"{store}#B")
    mixing.live.setChecked(True)
    x, y = _viewport_point(window, "forehead")
    _click(window.viewport, x, y)
    assert _choices(mixing)["forehead"] == f"{store}#A"
    assert sum(uri is not None for uri in _choices(mixing).values()) == 1
    assert mixing.mix_table.currentRow() == _row(mixing, "forehead")
    assert session.strokes == [], "a click while picking draws nothing"
    assert "forehead" in window.statusBar().currentMessage()
    want = operators.mix([("forehead", a)], b)
    assert _same(mixing.result(), want)
    settle(LIVE_DELAY_MS + 300)
    assert _same(session.synth.stats, want), "the live preview shows the new mix on the face"
    mixing.live.setChecked(False)

    assert window.viewport.show_overlay and window.map_view.tint.isVisible()
    tint = window.map_view.tint.image
    assert tint.shape == (session.size, session.size, 4)
    names = np.array(session.placement.template.cell_regions())
    u, v = session.placement.cell_centres().reshape(-1, 2)[list(names).index("forehead")]
    row, col = conventions.uv_to_pixel(u, v, session.size)
    assert tint[int(row), int(col), 3] > 100, "the forehead is tinted with A's colour"
    assert "A" in mixing.legend.text() and "B (default)" in mixing.legend.text() and mixing.legend.isVisible()

    tablet = _viewport_point(window, "chin")
    synthetic.pen_stroke(window.viewport, [tablet, tablet], [0.5, 0.5])
    assert _choices(mixing)["chin"] == f"{store}#A", "a pen tap picks too"
    assert session.strokes == []

    mixing.pick_button.setChecked(False)
    assert not window.picker.armed
    assert not window.viewport.show_overlay and not window.map_view.tint.isVisible() and not mixing.legend.isVisible()
    _click(window.viewport, x, y)
    settle(50)
    assert len(session.strokes) == 1, "unarmed, a click draws (a one-point stroke) as before"
    assert _choices(mixing)["forehead"] == f"{store}#A"


def test_a_drag_while_picking_picks_nothing_and_draws_nothing(picking):
    window = picking
    x, y = _viewport_point(window, "forehead")
    _click(window.viewport, x, y, release_at=(x + 40, y))
    assert all(uri is None for uri in _choices(window.mixing).values())
    assert window.session.strokes == []


def test_clicking_on_the_2d_map_view_picks_too(picking, store):
    window, mixing = picking, picking.mixing
    window.map_action.setChecked(True)
    settle(150)
    assert window.map_view.canvas.isVisible()
    mixing.mix_assign.choose(None)
    mixing.set_mix_region("cheek_L", f"{store}#A")
    _click(window.map_view.canvas, *_map_point(window, "cheek_L"))
    assert _choices(mixing)["cheek_L"] is None, "Assign (default) gives the region back to the default entry"
    mixing.mix_assign.choose(f"{store}#A")
    _click(window.map_view.canvas, *_map_point(window, "chin"))
    assert _choices(mixing)["chin"] == f"{store}#A"
    assert window.session.strokes == []
    assert window.map_view.tint.isVisible() and window.map_view.tint.image.shape[:2] == (window.session.size,) * 2
    want = operators.mix([("chin", registry.get_entry(f"{store}#A"))], registry.get_entry(f"{store}#B"))
    assert _same(mixing.result(), want)


def test_masked_cell_and_off_face_clicks_change_nothing(picking):
    window, mixing = picking, picking.mixing
    before = _choices(mixing)
    x, y = _viewport_point(window, MASKED_CELL)
    _click(window.viewport, x, y)
    assert _choices(mixing) == before
    assert "masked" in window.statusBar().currentMessage()
    _click(window.viewport, 3.0, 3.0)
    assert window.viewport.pick(3.0, 3.0) is None
    assert _choices(mixing) == before
    assert "no template region" in window.statusBar().currentMessage()
    assert window.session.strokes == []


def test_escape_another_tab_or_hiding_the_dock_disarms(picking):
    window, mixing = picking, picking.mixing
    window.activateWindow()
    if not QTest.qWaitForWindowActive(window, 2000):
        pytest.skip("the window cannot be made active on this display (no window manager)")
    QTest.keyClick(window.viewport, Qt.Key.Key_Escape)
    assert not window.picker.armed and not mixing.pick_button.isChecked()
    mixing.pick_button.setChecked(True)
    mixing.tabs.setCurrentIndex(1)
    assert not window.picker.armed and not mixing.pick_button.isChecked()
    mixing.tabs.setCurrentIndex(MIX_TAB)
    mixing.pick_button.setChecked(True)
    window.library_dock.raise_()
    settle(50)
    assert not window.picker.armed, "a hidden mixing dock does not keep the clicks"
