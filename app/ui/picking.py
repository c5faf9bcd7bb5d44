"""Click picking on the face views: while armed, a plain left click reports the UV under it.

`ClickPicker` is an event filter on the 3D viewport and the 2D map view. It must be installed
after their `PenInput` filters, because Qt asks the most recently installed filter first: an
armed picker consumes the click, so nothing is drawn. Unarmed, every event passes through.
Escape (or `set_armed(False)`) disarms it, unless it was made with `escape=False` (a tool that
stays armed while it is chosen).
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6.QtCore import QEvent, QObject, QPointF, Qt, Signal
from PySide6.QtGui import QInputDevice, QKeySequence, QShortcut
from PySide6.QtWidgets import QWidget

CLICK_SLOP_PX = 4.0
"""How far (logical pixels) the pointer may move between press and release of a click."""

Pick = Callable[[float, float], "tuple[float, float] | None"]

PRESSES = {QEvent.Type.MouseButtonPress, QEvent.Type.MouseButtonDblClick, QEvent.Type.TabletPress}
RELEASES = {QEvent.Type.MouseButtonRelease, QEvent.Type.TabletRelease}
MOVES = {QEvent.Type.MouseMove, QEvent.Type.TabletMove}
TABLET = {QEvent.Type.TabletPress, QEvent.Type.TabletMove, QEvent.Type.TabletRelease}
POINTER_EVENTS = PRESSES | RELEASES | MOVES


class ClickPicker(QObject):
    """Turns clicks on watched widgets into UV points (`picked`) while armed."""

    picked = Signal(object)  # (u, v) under the click, or None off the face
    armed_changed = Signal(bool)

    def __init__(self, window: QWidget, escape: bool = True) -> None:
        super().__init__(window)
        self.armed = False
        self.escape = escape
        self._picks: dict[QObject, Pick] = {}
        self._pressed: QObject | None = None  # the widget a click started on
        self._start = QPointF()
        self._dragged = False
        self._escape = QShortcut(QKeySequence(Qt.Key.Key_Escape), window)
        self._escape.setEnabled(False)
        self._escape.activated.connect(lambda: self.set_armed(False))

    def watch(self, widget: QWidget, pick: Pick) -> None:
        """Pick on `widget` with `pick(x, y) -> (u, v) | None` (widget coordinates)."""
        self._picks[widget] = pick
        widget.installEventFilter(self)

    def set_armed(self, on: bool) -> None:
        """Start (True) or stop (False) consuming clicks."""
        on = bool(on)
        self._pressed = None
        self._escape.setEnabled(on and self.escape)
        if on != self.armed:
            self.armed = on
            self.armed_changed.emit(on)

    def eventFilter(self, watched: QObject, event: QEvent) -> bool:
        kind = event.type()
        if not self.armed or watched not in self._picks or kind not in POINTER_EVENTS:
            return False
        if kind in TABLET:
            event.accept()  # no mouse event is synthesized for an accepted pen contact
        elif event.device().type() != QInputDevice.DeviceType.Mouse:
            return True  # a mouse event made from a pen or touch contact
        left = event.button() == Qt.MouseButton.LeftButton
        if kind in PRESSES:
            if not left or event.modifiers() != Qt.KeyboardModifier.NoModifier:
                return False  # camera drags (right/middle button or modified) still work
            self._pressed, self._start, self._dragged = watched, event.position(), False
            return True
        if self._pressed is not watched:
            return False  # hovering: the pen filter shows the UV under the pointer
        self._dragged |= (event.position() - self._start).manhattanLength() > CLICK_SLOP_PX
        if kind in RELEASES:
            if not left:
                return False
            self._pressed = None
            if not self._dragged:
                self.picked.emit(self._picks[watched](self._start.x(), self._start.y()))
        return True
