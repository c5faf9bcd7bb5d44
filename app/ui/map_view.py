"""The 2D map view (pyqtgraph): the current normal map shaded or as RGB, the stroke overlay,
the template grid (folded cells in red) and landmark markers. Drawing on it maps widget points
straight to UV (`pick`, and back with `widget_point`), no picking pass.

Images come from the engine (`previews.shaded_view`, `previews.normal_map_view`); a changed
box is re-rendered into the cached image and shown at most every `REFRESH_MS`.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPointF, Qt, QTimer
from PySide6.QtGui import QColor, QPainterPath
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QGraphicsPathItem,
    QHBoxLayout,
    QLabel,
    QVBoxLayout,
    QWidget,
)

from app.engine import conventions, previews

REFRESH_MS = 30
MODES = {"Shaded": previews.shaded_view, "Normals (RGB)": previews.normal_map_view}


def _label_anchor(name: str) -> tuple[float, float]:
    """Where a landmark's name sits so that neighbours' names do not overlap: inner eye corners
    below and apart, the subject's left (image right) to the right, the right to the left, others right."""
    if "inner" in name:
        return (1.0, -0.3) if name.endswith("_R") else (0.0, -0.3)
    if name.endswith("_R"):
        return (1.1, 1.0)
    return (-0.1, 1.0)


class MapView(QWidget):
    """`canvas` is the widget that receives pen and mouse events (the graphics view's viewport)."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.view = pg.GraphicsView(background=(24, 25, 28))
        self.box = pg.ViewBox(lockAspect=True, invertY=True, enableMenu=False)
        self.view.setCentralItem(self.box)
        self.image = pg.ImageItem(axisOrder="row-major")
        self.strokes = pg.ImageItem(axisOrder="row-major")
        self.grid = QGraphicsPathItem()
        self.grid.setPen(pg.mkPen(QColor(120, 220, 255, 170), width=1.2, cosmetic=True))
        self.folded = QGraphicsPathItem()
        self.folded.setPen(pg.mkPen(QColor(255, 70, 60), width=2.5, cosmetic=True))
        self.marks = pg.ScatterPlotItem(size=11, pen=pg.mkPen("k", width=1.5), brush=pg.mkBrush(255, 210, 60))
        self.tint = pg.ImageItem(axisOrder="row-major")
        self.tint.hide()
        for item in (self.image, self.strokes, self.tint, self.grid, self.folded, self.marks):
            self.box.addItem(item)
        self._labels: list[pg.TextItem] = []
        self.canvas = self.view.viewport()
        self.canvas.setAttribute(Qt.WidgetAttribute.WA_TabletTracking, True)
        self.mode = QComboBox()
        self.mode.addItems(list(MODES))
        self.show_grid = QCheckBox("Template grid")
        self.show_grid.setChecked(True)
        self.notice = QLabel("")
        self.notice.setStyleSheet("color: #f0b050;")
        bar = QHBoxLayout()
        bar.addWidget(self.mode)
        bar.addWidget(self.show_grid)
        bar.addStretch(1)
        bar.addWidget(self.notice)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(2, 2, 2, 2)
        layout.addLayout(bar)
        layout.addWidget(self.view, 1)
        self.size = 0
        self._normals: np.ndarray | None = None
        self._rgb: np.ndarray | None = None
        self._overlay: np.ndarray | None = None
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(REFRESH_MS)
        self._timer.timeout.connect(self.refresh)
        self.mode.currentTextChanged.connect(lambda _text: self.set_map(self._normals))
        self.show_grid.toggled.connect(self.grid.setVisible)

    def set_map(self, normals: np.ndarray | None) -> None:
        """Show the whole normal map `(N, N, 3)` (kept by reference: later boxes read it)."""
        self._normals = normals
        if normals is None:
            return
        first = self.size != normals.shape[0]
        self.size = normals.shape[0]
        self._rgb = MODES[self.mode.currentText()](normals)
        self.refresh()
        if first:
            self.box.setRange(xRange=(0, self.size), yRange=(0, self.size), padding=0.02)

    def set_picture(self, rgb: np.ndarray) -> None:
        """Show an RGB uint8 picture `(N, N, 3)` in map layout (Θ maps, center-lines) instead of a map."""
        self._normals = None
        first = self.size != rgb.shape[0]
        self.size = rgb.shape[0]
        self._rgb = rgb
        self.refresh()
        if first:
            self.box.setRange(xRange=(0, self.size), yRange=(0, self.size), padding=0.02)

    def update_map(self, box: tuple[int, int, int, int] | None) -> None:
        """Re-render the changed box `(r0, r1, c0, c1)` of the map given to `set_map`."""
        if box is None or self._rgb is None or self._normals is None:
            return
        r0, r1, c0, c1 = box
        self._rgb[r0:r1, c0:c1] = MODES[self.mode.currentText()](self._normals[r0:r1, c0:c1])
        self._schedule()

    def set_overlay(self, image: np.ndarray | None) -> None:
        """The stroke overlay, RGBA uint8 `(N, N, 4)` (kept by reference; call again after it changed)."""
        self._overlay = image
        self._schedule()

    def set_template(self, vertices_uv: np.ndarray | None) -> None:
        """The template grid `(rows+1, cols+1, 2)` in UV, or None."""
        path = QPainterPath()
        if vertices_uv is not None and self.size:
            rows, cols = conventions.uv_to_pixel(vertices_uv[..., 0], vertices_uv[..., 1], self.size)
            for line_r, line_c in ((rows, cols), (rows.T, cols.T)):
                for r, c in zip(line_r, line_c):
                    path.moveTo(c[0] + 0.5, r[0] + 0.5)
                    for k in range(1, len(r)):
                        path.lineTo(c[k] + 0.5, r[k] + 0.5)
        self.grid.setPath(path)

    def set_tint(self, rgba: np.ndarray | None) -> None:
        """An RGBA uint8 `(N, N, 4)` picture over the map (the mixing dock's regions), or None."""
        self.tint.setVisible(rgba is not None)
        if rgba is not None:
            self.tint.setImage(rgba, autoLevels=False, levels=(0, 255))

    def set_folded_cells(self, vertices_uv: np.ndarray | None, cells: np.ndarray | list[int] = ()) -> None:
        """Outline cells (ids into the grid `(rows+1, cols+1, 2)`) in red: folded or not convex."""
        path = QPainterPath()
        if vertices_uv is not None and self.size and len(cells):
            cols_n = vertices_uv.shape[1] - 1
            rows, cols = conventions.uv_to_pixel(vertices_uv[..., 0], vertices_uv[..., 1], self.size)
            for cell in cells:
                r, c = divmod(int(cell), cols_n)
                corners = [(r, c), (r, c + 1), (r + 1, c + 1), (r + 1, c), (r, c)]
                path.moveTo(cols[corners[0]] + 0.5, rows[corners[0]] + 0.5)
                for k in corners[1:]:
                    path.lineTo(cols[k] + 0.5, rows[k] + 0.5)
        self.folded.setPath(path)

    def set_landmarks(self, landmarks_uv: dict[str, np.ndarray] | None, selected: str | None = None) -> None:
        """Markers with names at the landmarks `{name: (u, v)}` (the selected one larger and red)."""
        for label in self._labels:
            self.box.removeItem(label)
        self._labels = []
        if not landmarks_uv or not self.size:
            self.marks.setData([])
            return
        spots = []
        for name, (u, v) in landmarks_uv.items():
            row, col = conventions.uv_to_pixel(u, v, self.size)
            chosen = name == selected
            spots.append({"pos": (float(col) + 0.5, float(row) + 0.5), "size": 15 if chosen else 11,
                          "brush": pg.mkBrush(255, 80, 60) if chosen else pg.mkBrush(255, 210, 60)})
            label = pg.TextItem(name, color=(255, 230, 150), anchor=_label_anchor(name))
            label.setPos(float(col) + 0.5, float(row) + 0.5)
            self.box.addItem(label)
            self._labels.append(label)
        self.marks.setData(spots)

    def widget_point(self, u: float, v: float) -> QPointF:
        """The canvas point over UV (u, v): the inverse of `pick`."""
        row, col = conventions.uv_to_pixel(u, v, self.size)
        scene = self.box.mapViewToScene(QPointF(float(col) + 0.5, float(row) + 0.5))
        return self.view.viewportTransform().map(scene)

    def uv_per_pixel(self) -> float:
        """UV length of one canvas pixel at the current zoom (for grab radii)."""
        inverse = self.view.viewportTransform().inverted()[0]
        a = self.box.mapSceneToView(inverse.map(QPointF(0.0, 0.0)))
        b = self.box.mapSceneToView(inverse.map(QPointF(100.0, 0.0)))
        return abs(b.x() - a.x()) / 100.0 / max(self.size, 1)

    def _schedule(self) -> None:
        if not self._timer.isActive():
            self._timer.start()

    def showEvent(self, event) -> None:
        super().showEvent(event)
        self.refresh()  # maps set while hidden (another tab, a closed dock) are drawn now

    def refresh(self) -> None:
        """Show the cached images now (a hidden view waits for `set_map` when it is shown)."""
        if not self.isVisible():
            return
        if self._rgb is not None:
            self.image.setImage(self._rgb, autoLevels=False, levels=(0, 255))
        if self._overlay is not None:
            self.strokes.setImage(self._overlay, autoLevels=False, levels=(0, 255))

    def pick(self, x: float, y: float) -> tuple[float, float] | None:
        """UV under canvas point (x, y), or None outside the map."""
        if not self.size:
            return None
        scene = self.view.viewportTransform().inverted()[0].map(QPointF(x, y))
        point = self.box.mapSceneToView(scene)
        u, v = conventions.pixel_to_uv(point.y() - 0.5, point.x() - 0.5, self.size)
        if not (0.0 <= u <= 1.0 and 0.0 <= v <= 1.0):
            return None
        return float(u), float(v)
