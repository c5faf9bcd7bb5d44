"""The pressure-curve editor: drag the control points of a monotone piecewise-linear curve."""

from __future__ import annotations

from PySide6.QtCore import QPointF, QRectF, QSize, Qt, Signal
from PySide6.QtGui import QColor, QMouseEvent, QPainter, QPaintEvent, QPen, QPolygonF
from PySide6.QtWidgets import QSizePolicy, QWidget

from app.engine.strokes import (
    IDENTITY_CURVE,
    PressureCurve,
    editable_points,
    move_curve_point,
)

MARGIN = 8
HANDLE = 5.0


class CurveEditor(QWidget):
    """Pressure (x) → output p' (y). `edited(points)` is emitted when a drag ends."""

    edited = Signal(tuple)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.points = editable_points(IDENTITY_CURVE)
        self._drag: int | None = None
        self.setMinimumHeight(110)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Fixed)
        self.setToolTip("Pressure curve: drag the points (pen pressure → wrinkle scale)")

    def sizeHint(self) -> QSize:
        return QSize(220, 120)

    def set_curve(self, curve: PressureCurve) -> None:
        """Show `curve` (ignored while the user drags a point)."""
        if self._drag is None:
            self.points = editable_points(curve)
            self.update()

    def curve(self) -> PressureCurve:
        return PressureCurve(self.points)

    # ---- coordinates ---------------------------------------------------------------

    def _area(self) -> QRectF:
        return QRectF(MARGIN, MARGIN, self.width() - 2 * MARGIN, self.height() - 2 * MARGIN)

    def to_widget(self, x: float, y: float) -> QPointF:
        area = self._area()
        return QPointF(area.left() + x * area.width(), area.bottom() - y * area.height())

    def to_curve(self, point: QPointF) -> tuple[float, float]:
        area = self._area()
        return (point.x() - area.left()) / area.width(), (area.bottom() - point.y()) / area.height()

    # ---- drawing and dragging ------------------------------------------------------

    def paintEvent(self, event: QPaintEvent) -> None:
        painter = QPainter(self)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        area = self._area()
        painter.fillRect(self.rect(), self.palette().base())
        painter.setPen(QPen(QColor(80, 82, 88), 1.0, Qt.PenStyle.DotLine))
        painter.drawLine(self.to_widget(0, 0), self.to_widget(1, 1))
        painter.setPen(QPen(QColor(90, 92, 98), 1.0))
        painter.drawRect(area)
        painter.setPen(QPen(QColor(214, 130, 92), 2.0))
        painter.drawPolyline(QPolygonF([self.to_widget(x, y) for x, y in self.points]))
        painter.setBrush(QColor(240, 240, 240))
        painter.setPen(Qt.PenStyle.NoPen)
        for x, y in self.points:
            painter.drawEllipse(self.to_widget(x, y), HANDLE, HANDLE)
        painter.end()

    def _nearest(self, pos: QPointF) -> int | None:
        best, index = (2.0 * HANDLE) ** 2, None
        for i, (x, y) in enumerate(self.points):
            d = self.to_widget(x, y) - pos
            if d.x() ** 2 + d.y() ** 2 <= best:
                best, index = d.x() ** 2 + d.y() ** 2, i
        return index

    def mousePressEvent(self, event: QMouseEvent) -> None:
        if event.button() == Qt.MouseButton.LeftButton:
            self._drag = self._nearest(event.position())

    def mouseMoveEvent(self, event: QMouseEvent) -> None:
        if self._drag is not None:
            self.points = move_curve_point(self.points, self._drag, *self.to_curve(event.position()))
            self.update()

    def mouseReleaseEvent(self, event: QMouseEvent) -> None:
        if self._drag is not None and event.button() == Qt.MouseButton.LeftButton:
            self._drag = None
            self.edited.emit(self.points)
