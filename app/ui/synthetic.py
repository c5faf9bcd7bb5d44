"""Synthetic pen and mouse input through Qt's real event path (self-test, tests, automation)."""

from __future__ import annotations

from typing import Sequence

from PySide6.QtCore import QEvent, QPointF, Qt
from PySide6.QtGui import QInputDevice, QMouseEvent, QPointingDevice, QPointingDeviceUniqueId, QTabletEvent
from PySide6.QtWidgets import QApplication, QWidget

_DEVICES: dict[QPointingDevice.PointerType, QPointingDevice] = {}


def stylus(pointer: QPointingDevice.PointerType = QPointingDevice.PointerType.Pen) -> QPointingDevice:
    """A pressure- and tilt-capable stylus device (the pen tip or its eraser end)."""
    if pointer not in _DEVICES:
        caps = (QInputDevice.Capability.Position | QInputDevice.Capability.Pressure |
                QInputDevice.Capability.XTilt | QInputDevice.Capability.YTilt)
        _DEVICES[pointer] = QPointingDevice("test-stylus", 1234, QInputDevice.DeviceType.Stylus, pointer, caps,
                                            1, 3, "", QPointingDeviceUniqueId.fromNumericId(42))
    return _DEVICES[pointer]


def send_tablet(widget: QWidget, kind: QEvent.Type, x: float, y: float, pressure: float, eraser: bool = False,
                tilt: tuple[float, float] = (0.0, 0.0)) -> bool:
    """Deliver one QTabletEvent at widget point (x, y); returns whether it was accepted."""
    device = stylus(QPointingDevice.PointerType.Eraser if eraser else QPointingDevice.PointerType.Pen)
    local = QPointF(x, y)
    buttons = Qt.MouseButton.NoButton if kind == QEvent.Type.TabletRelease else Qt.MouseButton.LeftButton
    event = QTabletEvent(kind, device, local, QPointF(widget.mapToGlobal(local)), pressure, tilt[0], tilt[1],
                         0.0, 0.0, 0.0, Qt.KeyboardModifier.NoModifier, Qt.MouseButton.LeftButton, buttons)
    QApplication.sendEvent(widget, event)
    return event.isAccepted()


def pen_stroke(widget: QWidget, points: Sequence[tuple[float, float]], pressures: Sequence[float],
               eraser: bool = False, process_events: bool = True) -> None:
    """A whole pen contact: press at the first point, moves, release at the last point."""
    last = len(points) - 1
    for i, ((x, y), p) in enumerate(zip(points, pressures)):
        kind = QEvent.Type.TabletPress if i == 0 else QEvent.Type.TabletMove
        send_tablet(widget, kind, x, y, p, eraser)
        if process_events:
            QApplication.processEvents()
    send_tablet(widget, QEvent.Type.TabletRelease, *points[last], 0.0, eraser)
    if process_events:
        QApplication.processEvents()


def mouse_stroke(widget: QWidget, points: Sequence[tuple[float, float]]) -> None:
    """A left-button mouse drag through the points (a mouse, not a pen)."""
    def send(kind, x, y, button, buttons):
        local = QPointF(x, y)
        event = QMouseEvent(kind, local, QPointF(widget.mapToGlobal(local)), button, buttons,
                            Qt.KeyboardModifier.NoModifier)
        QApplication.sendEvent(widget, event)
        QApplication.processEvents()

    left, none = Qt.MouseButton.LeftButton, Qt.MouseButton.NoButton
    send(QEvent.Type.MouseButtonPress, *points[0], left, left)
    for x, y in points[1:]:
        send(QEvent.Type.MouseMove, x, y, none, left)
    send(QEvent.Type.MouseButtonRelease, *points[-1], left, none)
