"""Pen and mouse input on the viewport → stroke samples in UV (SPEC §8 "Input").

`PenInput` is an event filter on the viewport. Tablet events carry pressure and tilt; the pen's
eraser end (pointer type Eraser) erases strokes under it. The mouse event Qt synthesizes for the
same pen contact is ignored (the tablet event is accepted and a pen-down flag is kept, and mouse
events from a non-mouse device are skipped). Left-drag with a plain mouse draws at a constant
pressure (the "thickness" setting). Modified or right/middle drags go to the viewport's camera.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from PySide6.QtCore import QEvent, QObject, Qt, Signal
from PySide6.QtGui import QInputDevice, QMouseEvent, QPointingDevice, QTabletEvent

TABLET_EVENTS = {QEvent.Type.TabletPress, QEvent.Type.TabletMove, QEvent.Type.TabletRelease}
MOUSE_EVENTS = {QEvent.Type.MouseButtonPress, QEvent.Type.MouseMove, QEvent.Type.MouseButtonRelease}


class PenInput(QObject):
    """Routes drawing input from a widget (the 3D viewport or the 2D map view) to the current session.

    `pick(x, y)` maps a widget point to UV (None off the face); a left mouse press where
    `passthrough(x, y)` is true (the split view's divider) is left to the widget."""

    pressure_changed = Signal(float)  # live pen pressure (for the status bar / tablet test)
    pen_sample = Signal(float, float, float, str)  # pressure, x tilt, y tilt (degrees), pointer type name
    hover_uv = Signal(object)  # (u, v) under the pointer or None

    def __init__(self, widget, parent: QObject | None = None,
                 pick: Callable[[float, float], tuple[float, float] | None] | None = None,
                 passthrough: Callable[[float, float], bool] | None = None) -> None:
        super().__init__(parent)
        self.widget = widget
        self.pick = pick or widget.pick
        self.passthrough = passthrough
        self.session = None
        self.mouse_pressure = 0.5
        self.pen_down = False
        self.erasing = False
        self.mouse_down = False
        self._t0 = time.perf_counter()
        widget.installEventFilter(self)

    def eventFilter(self, watched: QObject, event: QEvent) -> bool:
        kind = event.type()
        if kind in TABLET_EVENTS:
            return self._tablet(event)
        if kind in MOUSE_EVENTS:
            return self._mouse(event)
        return False

    # ---- tablet --------------------------------------------------------------------

    def _tablet(self, event: QTabletEvent) -> bool:
        event.accept()
        kind = event.type()
        pressure = float(event.pressure())
        self.pressure_changed.emit(pressure)
        self.pen_sample.emit(pressure, float(event.xTilt()), float(event.yTilt()), event.pointerType().name)
        if kind == QEvent.Type.TabletPress:
            self.pen_down = True
            self.erasing = event.pointerType() == QPointingDevice.PointerType.Eraser
            if self.session is not None and not self.erasing:
                self.session.begin_stroke()
        if self.pen_down and self.session is not None and kind != QEvent.Type.TabletRelease:
            pos = event.position()
            if self.erasing:
                self._erase(pos.x(), pos.y())
            else:
                self._sample(pos.x(), pos.y(), pressure, (event.xTilt(), event.yTilt()))
        elif kind == QEvent.Type.TabletMove:
            self.hover_uv.emit(self.pick(event.position().x(), event.position().y()))
        if kind == QEvent.Type.TabletRelease:
            self.pen_down = False
            if self.session is not None and not self.erasing:
                self.session.end_stroke()
            self.erasing = False
        return True

    # ---- mouse ---------------------------------------------------------------------

    def _mouse(self, event: QMouseEvent) -> bool:
        if self.pen_down or event.device().type() != QInputDevice.DeviceType.Mouse:
            return True  # the pen's own contact, synthesized as a mouse event: already handled
        kind = event.type()
        plain_left = event.modifiers() == Qt.KeyboardModifier.NoModifier
        if kind == QEvent.Type.MouseButtonPress:
            if event.button() != Qt.MouseButton.LeftButton or not plain_left or self.session is None:
                return False
            if self.passthrough is not None and self.passthrough(event.position().x(), event.position().y()):
                return False
            self.mouse_down = True
            self.session.begin_stroke()
        if not self.mouse_down:
            if kind == QEvent.Type.MouseMove:
                self.hover_uv.emit(self.pick(event.position().x(), event.position().y()))
            return False
        if kind == QEvent.Type.MouseButtonRelease:
            if event.button() == Qt.MouseButton.LeftButton:
                self.mouse_down = False
                self.session.end_stroke()
            return True
        pos = event.position()
        self._sample(pos.x(), pos.y(), self.mouse_pressure, (0.0, 0.0))
        return True

    # ---- shared --------------------------------------------------------------------

    def _sample(self, x: float, y: float, pressure: float, tilt: tuple[float, float]) -> None:
        uv = self.pick(x, y)
        self.hover_uv.emit(uv)
        if uv is None:
            if self.session.drawing:
                self.session.begin_stroke()  # off the mesh: the stroke so far is committed
            return
        self.session.extend_stroke(uv[0], uv[1], pressure, tilt, time.perf_counter() - self._t0)

    def _erase(self, x: float, y: float) -> None:
        uv = self.pick(x, y)
        if uv is not None:
            self.session.erase_at(*uv)
