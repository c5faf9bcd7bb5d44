"""Landmark picking and template-vertex dragging on the extraction view (paper §4.1, Fig. 5;
SPEC §3): the tools that place the face template on an example face by hand.

`PlacementEditor` is an event filter on a `MapView`'s canvas. With the *landmarks* tool a left
click sets the selected landmark (then the next unset one is selected) and a drag moves the
landmark under the pointer; with the *vertices* tool a drag moves the template vertex under the
pointer. The pen tip acts as the left button (tablet events are taken, not left to become
mouse events). Every edit is one step on its own `QUndoStack`; the state is `(face maps,
landmarks)` and the maths
(placement, surface points) is the engine's. Maps over the fitted ellipsoid depend on the
landmarks: there a landmark edit asks for a re-load (`reparametrize`) instead.

In the 3D view (`SurfacePicker` fed by a `picking.ClickPicker`, markers by `SurfaceMarkers`) a
click sets the selected landmark
on the surface: through the maps' UV when the face has maps, as a 3D point on a bare mesh — a
scan without UVs gets its eight landmarks this way before it can be parametrized.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from PySide6.QtCore import QEvent, QObject, QPointF, Qt, Signal
from PySide6.QtGui import QColor, QPainter, QPen, QUndoCommand, QUndoStack
from PySide6.QtWidgets import QWidget

from app.engine import facemaps
from app.engine.landmarks import LANDMARK_NAMES
from app.engine.placement import Placement, nearest_vertex
from app.ui.tablet import MOUSE_EVENTS, TABLET_EVENTS

TOOLS = ("navigate", "landmarks", "vertices")
GRAB_PX = 10.0  # a press this close (canvas pixels) to a landmark or vertex grabs it
TABLET_AS_MOUSE = {QEvent.Type.TabletPress: QEvent.Type.MouseButtonPress, QEvent.Type.TabletMove: QEvent.Type.MouseMove,
                   QEvent.Type.TabletRelease: QEvent.Type.MouseButtonRelease}

State = tuple[Any, dict[str, np.ndarray]]


class _Edit(QUndoCommand):
    def __init__(self, editor: PlacementEditor, old: State, new: State, label: str) -> None:
        super().__init__(label)
        self.editor, self.old, self.new = editor, old, new

    def redo(self) -> None:
        self.editor._show(self.new)

    def undo(self) -> None:
        self.editor._show(self.old)


class PlacementEditor(QObject):
    """Edits the landmarks and template placement of one face shown in `view`."""

    changed = Signal(object)  # the face maps after an edit, undo or redo
    reparametrize = Signal(object)  # {name: xyz}: re-load the mesh over the ellipsoid with these
    message = Signal(str)  # one line for the user (why nothing changed, what to do next)
    selected_changed = Signal(str)  # the landmark the next click sets

    def __init__(self, view, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.view = view
        self.undo = QUndoStack(self)
        self.face: Any = None
        self.surface: facemaps.MeshData | None = None  # a bare mesh: landmarks are [x, y, z] picked in 3D
        self.marks: dict[str, np.ndarray] = {}
        self.tool = TOOLS[0]
        self.selected = LANDMARK_NAMES[0]
        self._grab: tuple[str, Any] | None = None
        self._drag_uv: tuple[float, float] | None = None
        view.canvas.installEventFilter(self)

    # ---- state ---------------------------------------------------------------------

    def set_face(self, face) -> None:
        """Edit a newly loaded face (the history starts afresh)."""
        self.undo.clear()
        self.surface = None
        self._show((face, dict(face.landmarks_uv or {})))

    def set_surface(self, mesh: facemaps.MeshData) -> None:
        """Pick the landmarks of a bare mesh (no maps yet) on its surface, in 3D."""
        self.undo.clear()
        self.surface = mesh
        self._show((None, {}))
        self.select(LANDMARK_NAMES[0])

    def points(self) -> dict[str, np.ndarray]:
        """The landmarks set so far as points on the mesh (its own frame), for the 3D view."""
        if self.face is None and self.surface is not None:
            return dict(self.marks)
        if self.face is None or self.face.mesh is None or not self.marks:
            return {}
        names = list(self.marks)
        points = facemaps.surface_points(self.face, np.stack([self.marks[n] for n in names]))
        return {n: p for n, p in zip(names, points) if not np.isnan(p).any()}

    def _show(self, state: State) -> None:
        self.face, self.marks = state[0], dict(state[1])
        self.redraw()
        self.changed.emit(self.face)  # None while landmarks are picked on a bare mesh

    def _push(self, new: State, label: str) -> None:
        self.undo.push(_Edit(self, (self.face, dict(self.marks)), new, label))

    def redraw(self, vertices: np.ndarray | None = None, marks: dict[str, np.ndarray] | None = None) -> None:
        """Grid (folded cells red) and landmarks as they are, or as they would be mid-drag."""
        if self.face is None:
            return
        placement = (self.face.placement if vertices is None
                     else Placement(self.face.placement.template, vertices))
        self.view.set_template(placement.vertices)
        self.view.set_folded_cells(placement.vertices, placement.non_convex_cells())
        self.view.set_landmarks(self.marks if marks is None else marks,
                                self.selected if self.tool == "landmarks" else None)

    def set_tool(self, tool: str) -> None:
        if tool not in TOOLS:
            raise ValueError(f"tool must be one of {', '.join(TOOLS)}, not {tool!r}")
        self.tool = tool
        self.redraw()

    def select(self, name: str) -> None:
        """The landmark the next click sets."""
        self.selected = name
        self.redraw()
        self.selected_changed.emit(name)

    @property
    def missing(self) -> list[str]:
        """Landmarks not set yet, in SPEC §12 order."""
        return [n for n in LANDMARK_NAMES if n not in self.marks]

    # ---- edits ---------------------------------------------------------------------

    def set_landmark(self, name: str, uv: tuple[float, float]) -> None:
        """Put landmark `name` at `uv`; with all eight set, the template is placed on them."""
        if name in self.marks and np.array_equal(self.marks[name], np.asarray(uv, dtype=np.float64)):
            self.redraw()  # a click on the landmark where it is: nothing to do
            return
        marks = {**self.marks, name: np.array(uv, dtype=np.float64)}
        moved = name in self.marks
        missing = [n for n in LANDMARK_NAMES if n not in marks]
        if missing:
            self._push((self.face, marks), f"Pick landmark {name}")
            self.select(missing[0])
            self.message.emit(f"{name} set; next: {missing[0]} ({len(missing)} to go)")
            return
        if self.face.kind == "mesh-ellipsoid":
            try:
                points = facemaps.surface_landmarks(self.face, marks)
            except ValueError as exc:
                self.message.emit(str(exc))
                self.redraw()
                return
            self.reparametrize.emit(points)
            return
        try:
            face = facemaps.with_landmarks(self.face, marks)
        except ValueError as exc:
            self._push((self.face, marks), f"Pick landmark {name}")
            self.message.emit(f"template not placed: {exc}")
            return
        self._push((face, marks), f"Move landmark {name}" if moved else "Place template on landmarks")
        self.message.emit(f"template placed ({face.placement.fit_info.get('method', 'tps')})")

    def set_surface_landmark(self, name: str, point: np.ndarray) -> None:
        """Put landmark `name` at a point on the bare mesh; with all eight set, ask for the maps
        over the ellipsoid fitted to them (`reparametrize`)."""
        marks = {**self.marks, name: np.asarray(point, dtype=np.float64)}
        self._push((None, marks), f"Pick landmark {name}")
        missing = self.missing
        if missing:
            self.select(missing[0])
            self.message.emit(f"{name} set; next: {missing[0]} ({len(missing)} to go)")
            return
        self.message.emit("all eight landmarks set: parametrizing the mesh over the fitted ellipsoid")
        self.reparametrize.emit(dict(self.marks))

    def reparametrized(self, face) -> None:
        """The mesh re-loaded over the ellipsoid fitted to edited landmarks (one undo step)."""
        self._push((face, dict(face.landmarks_uv or {})), "Move landmarks (re-parametrize)")

    def move_vertex(self, i: int, j: int, uv: tuple[float, float]) -> None:
        """Drag template vertex `(i, j)` to `uv` (the paper's manual adjustment)."""
        if np.allclose(self.face.placement.vertices[i, j], uv, rtol=0.0, atol=1e-12):
            self.redraw()
            return
        placement = self.face.placement.with_vertex(i, j, uv)
        self._push((dataclasses.replace(self.face, placement=placement), self.marks), f"Move template vertex ({i}, {j})")
        folded = placement.non_convex_cells()
        if folded.size:
            self.message.emit(f"{folded.size} cell(s) folded or not convex (red): move the vertex back to extract")

    def set_placement(self, placement: Placement, label: str = "Load placement") -> None:
        """Use a whole placement (read from a file)."""
        self._push((dataclasses.replace(self.face, placement=placement), self.marks), label)

    def replace_from_landmarks(self) -> None:
        """Place the template afresh on the landmarks (drops vertex drags)."""
        if self.missing:
            self.message.emit(f"set every landmark first (missing: {', '.join(self.missing)})")
            return
        placement = facemaps.placement_for(self.marks)
        self._push((dataclasses.replace(self.face, placement=placement), self.marks), "Place template on landmarks")

    def clear_landmarks(self) -> None:
        """Start picking all eight afresh (the placement stays until they are all set)."""
        self._push((self.face, {}), "Clear landmarks")
        self.select(LANDMARK_NAMES[0])
        self.message.emit(f"landmarks cleared: click {LANDMARK_NAMES[0]} first "
                          "(the template stays until all are set)")

    # ---- pointer -------------------------------------------------------------------

    def eventFilter(self, watched: QObject, event: QEvent) -> bool:
        kind = event.type()
        if self.tool == "navigate" or self.face is None or (kind not in MOUSE_EVENTS and kind not in TABLET_EVENTS):
            return False
        pos, tablet = event.position(), kind in TABLET_EVENTS
        if tablet:
            event.accept()  # the pen tip acts as the left button; no mouse event is made of it
            left = True
            kind = TABLET_AS_MOUSE[kind]
        else:
            left = event.button() == Qt.MouseButton.LeftButton
        if kind == QEvent.Type.MouseButtonPress:
            return self._press(pos.x(), pos.y()) if left else False
        if self._grab is None:
            return tablet
        uv = self.view.pick(pos.x(), pos.y())
        if uv is not None:
            self._drag_uv = uv
        if kind == QEvent.Type.MouseMove:
            self._preview()
        elif left:
            self._release()
        return True

    def _press(self, x: float, y: float) -> bool:
        self.view.canvas.setFocus(Qt.FocusReason.MouseFocusReason)  # Ctrl+Z now undoes these edits
        uv = self.view.pick(x, y)
        if uv is None:
            self.message.emit("outside the map")
            return True
        radius = GRAB_PX * self.view.uv_per_pixel()
        if self.tool == "landmarks":
            near = [(float(np.hypot(*(p - uv))), n) for n, p in self.marks.items()]
            hit = min(near) if near else None
            name = hit[1] if hit is not None and hit[0] <= radius else self.selected
            if name != self.selected:
                self.selected = name
                self.selected_changed.emit(name)
            self._grab = ("landmark", name)
        else:
            vertex = nearest_vertex(self.face.placement, uv, radius)
            if vertex is None:
                self.message.emit("no template vertex here: press on a grid corner to drag it")
                return True
            self._grab = ("vertex", vertex)
        self._drag_uv = uv
        self._preview()
        return True

    def _preview(self) -> None:
        what, key = self._grab
        if what == "landmark":
            self.redraw(marks={**self.marks, key: np.array(self._drag_uv)})
        else:
            vertices = np.array(self.face.placement.vertices)
            vertices[key] = self._drag_uv
            self.redraw(vertices=vertices)

    def _release(self) -> None:
        (what, key), uv = self._grab, self._drag_uv
        self._grab = self._drag_uv = None
        if what == "landmark":
            self.set_landmark(key, uv)
        else:
            self.move_vertex(key[0], key[1], uv)


class SurfacePicker:
    """Landmark picking in the 3D view: `click(x, y)` (a `picking.ClickPicker` armed while the
    *landmarks* tool is chosen delivers mouse clicks and pen taps) sets the selected landmark where
    the ray meets the mesh — through the face maps' UV when there are maps, as a surface point on
    a bare mesh. Other buttons and drags stay the camera's."""

    def __init__(self, viewport, editor: PlacementEditor) -> None:
        self.viewport, self.editor = viewport, editor

    def click(self, x: float, y: float) -> bool:
        """Set the selected landmark under widget point (x, y); False (with a message) off the mesh."""
        editor = self.editor
        self.viewport.setFocus(Qt.FocusReason.MouseFocusReason)  # Ctrl+Z now undoes these picks
        if editor.face is None and editor.surface is not None:
            point = self.viewport.pick_point(x, y)
            if point is None:
                editor.message.emit("not on the mesh: click on the face")
                return False
            editor.set_surface_landmark(editor.selected, point)
            return True
        if editor.face is None or editor.face.mesh is None:
            return False
        uv = self.viewport.pick(x, y)
        if uv is None:
            editor.message.emit("not on the face maps: click on the face")
            return False
        editor.set_landmark(editor.selected, uv)
        return True


class SurfaceMarkers(QWidget):
    """The landmarks drawn over the 3D view (projected through its camera), the selected one red."""

    def __init__(self, viewport, editor: PlacementEditor) -> None:
        super().__init__(viewport)
        self.viewport, self.editor = viewport, editor
        self.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents, True)
        self.setAttribute(Qt.WidgetAttribute.WA_NoSystemBackground, True)
        self.points: dict[str, np.ndarray] = {}  # on the mesh; re-read when the landmarks change
        self.spots: dict[str, tuple[float, float]] = {}  # where they show; re-projected as the camera moves
        viewport.installEventFilter(self)
        viewport.camera_changed.connect(self.reproject)
        editor.changed.connect(lambda _face: self.refresh())
        editor.selected_changed.connect(lambda _name: self.update())

    def eventFilter(self, watched: QObject, event: QEvent) -> bool:
        if event.type() == QEvent.Type.Resize:
            self.setGeometry(self.viewport.rect())
            self.reproject()
        return False

    def refresh(self) -> None:
        """The landmarks changed: find them on the mesh again."""
        self.points = self.editor.points()
        self.reproject()

    def reproject(self) -> None:
        """The camera moved: place the markers again."""
        names = list(self.points)
        xy = self.viewport.project(np.stack([self.points[n] for n in names])) if names else np.zeros((0, 2))
        self.spots = {n: (float(p[0]), float(p[1])) for n, p in zip(names, xy) if np.isfinite(p).all()}
        self.update()

    def paintEvent(self, event) -> None:
        painter = QPainter(self)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        for name, (x, y) in self.spots.items():
            chosen = name == self.editor.selected
            painter.setPen(QPen(QColor(0, 0, 0), 1.5))
            painter.setBrush(QColor(255, 80, 60) if chosen else QColor(255, 210, 60))
            radius = 7.0 if chosen else 5.5
            painter.drawEllipse(QPointF(x, y), radius, radius)
            painter.setPen(QColor(255, 230, 150))
            width = painter.fontMetrics().horizontalAdvance(name)
            if "inner" in name:  # the inner eye corners are close together: their names go below, apart
                at = QPointF(x - width - 2.0, y + 18.0) if name.endswith("_R") else QPointF(x + 2.0, y + 18.0)
            else:
                at = QPointF(x - width - 8.0, y - 6.0) if name.endswith("_R") else QPointF(x + 8.0, y - 6.0)
            painter.drawText(at, name)
        painter.end()
