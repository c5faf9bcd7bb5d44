"""One open face with its strokes, as the window sees it: the Qt adapter of `Document`.

The document (app/engine/document.py) holds the drawing, its synthesizer and its undo history;
the session re-emits the document's events as Qt signals, shows the history to the UI as a
`QUndoStack` would (`UndoStack`), keeps the brush settings of new strokes and previews the
stroke being drawn on a zero-delay timer, so pen events are never blocked by synthesis and
several samples that arrive together cost one update.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from typing import TYPE_CHECKING, Any

from PySide6.QtCore import QObject, QTimer, Signal

from app.engine.document import Document
from app.engine.history import History
from app.engine.strokes import PressureCurve, Stroke, StrokeSet
from app.ui.loader import Assets

if TYPE_CHECKING:
    from app.engine.facemaps import FaceMaps
    from app.engine.placement import Placement
    from app.engine.synthesis import Synthesizer

PREVIEW_THREADS = 1  # a tail update is small; two threads fight the GL renderer for 2 cores


class UndoStack(QObject):
    """A `History` behind the names and signals of `QUndoStack`, for the menus and the window
    (the placement editor's real `QUndoStack` and this one are used alike)."""

    indexChanged = Signal(int)
    cleanChanged = Signal(bool)
    canUndoChanged = Signal(bool)
    canRedoChanged = Signal(bool)
    undoTextChanged = Signal(str)
    redoTextChanged = Signal(str)

    def __init__(self, history: History, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.history = history
        history.index_changed.connect(self._index_changed)
        history.clean_changed.connect(self.cleanChanged.emit)

    def _index_changed(self, index: int) -> None:
        """`QUndoStack` announces every index move with these five signals together."""
        self.indexChanged.emit(index)
        self.canUndoChanged.emit(self.canUndo())
        self.undoTextChanged.emit(self.undoText())
        self.canRedoChanged.emit(self.canRedo())
        self.redoTextChanged.emit(self.redoText())

    def undo(self) -> None:
        self.history.undo()

    def redo(self) -> None:
        self.history.redo()

    def setIndex(self, index: int) -> None:
        self.history.set_index(index)

    def index(self) -> int:
        return self.history.index

    def count(self) -> int:
        return self.history.count

    def cleanIndex(self) -> int:
        return self.history.clean_index

    def isClean(self) -> bool:
        return self.history.is_clean()

    def setClean(self) -> None:
        self.history.set_clean()

    def resetClean(self) -> None:
        self.history.reset_clean()

    def clear(self) -> None:
        self.history.clear()

    def canUndo(self) -> bool:
        return self.history.can_undo()

    def canRedo(self) -> bool:
        return self.history.can_redo()

    def undoText(self) -> str:
        return self.history.undo_text()

    def redoText(self) -> str:
        return self.history.redo_text()


class Session(QObject):
    """The document of one face, its brush settings for new strokes and the preview timer."""

    normals_changed = Signal(object)  # Change.box of the texels to re-upload
    strokes_changed = Signal()
    committed = Signal()  # an undoable edit happened, was undone or redone (autosave hook)
    live_changed = Signal()  # the in-progress stroke (`live`) grew, or ended
    statistics_changed = Signal()  # the entry that drives synthesis was swapped

    def __init__(self, assets: Assets, gain: float | None = None, curve: PressureCurve | None = None,
                 parent: QObject | None = None, strokes: list[Stroke] | None = None) -> None:
        super().__init__(parent)
        self._assets = assets
        self.document = Document(assets.face, assets.stats, assets.stats_ref, gain=gain, curve=curve,
                                 strokes=strokes or ())
        self.document.preview_threads = PREVIEW_THREADS
        self.document.normals_changed.connect(self.normals_changed.emit)
        self.document.strokes_changed.connect(self.strokes_changed.emit)
        self.document.live_changed.connect(self.live_changed.emit)
        self.document.statistics_changed.connect(self.statistics_changed.emit)
        self.undo = UndoStack(self.document.history, self)
        self.document.history.index_changed.connect(lambda _index: self.committed.emit())
        self.smoothing = 0.5
        self.spacing_px = 1.0
        self.mirror = False
        self.taper = (0.0, 0.0)  # brush taper of new strokes, UV units
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self.flush_preview)

    # ---- the document's state ------------------------------------------------------

    @property
    def assets(self) -> Assets:
        """The loaded assets, with the statistics entry the document draws with now."""
        return dataclasses.replace(self._assets, stats=self.document.stats, stats_ref=self.document.saved_ref)

    @property
    def face(self) -> FaceMaps:
        return self.document.face

    @property
    def placement(self) -> Placement:
        return self.document.placement

    @property
    def synth(self) -> Synthesizer:
        return self.document.synth

    @property
    def strokes(self) -> list[Stroke]:
        return self.document.strokes

    @property
    def stats_uri(self) -> str | None:
        """`STORE#NAME` of the entry drawn with (None for an unsaved mix preview)."""
        return self.document.stats_ref

    @property
    def live(self) -> Stroke | None:
        return self.document.live

    @property
    def preview_times(self) -> deque[float]:
        return self.document.preview_times

    @property
    def size(self) -> int:
        return self.document.size

    @property
    def drawing(self) -> bool:
        return self.document.drawing

    def stroke(self, stroke_id: str) -> Stroke:
        return self.document.stroke(stroke_id)

    def stroke_set(self) -> StrokeSet:
        return self.document.stroke_set()

    # ---- the stroke being drawn ----------------------------------------------------

    def begin_stroke(self, brush: dict[str, Any] | None = None) -> None:
        """Start a stroke with the current stabilizer settings (ends any stroke in progress)."""
        self.end_stroke()
        taper = {"taper": [float(t) for t in self.taper]} if any(self.taper) else {}
        self.document.begin_stroke(self.spacing_px, self.smoothing,
                                   {"gain": 1.0, "mirror": self.mirror, **taper, **(brush or {})})

    def extend_stroke(self, u: float, v: float, pressure: float, tilt: tuple[float, float] = (0.0, 0.0),
                      t: float = 0.0) -> None:
        """Add a pen sample; a jump (seam, off the mesh) ends the stroke and starts a new one there."""
        if not self.document.drawing:
            self.begin_stroke()
        if self.document.extend_stroke(u, v, pressure, tilt, t) and not self._timer.isActive():
            self._timer.start()

    def flush_preview(self) -> None:
        """Synthesize the in-progress stroke as it is now (only its tail is recomputed)."""
        self.document.update_preview()

    def end_stroke(self) -> Stroke | None:
        """Commit the stroke in progress as an undoable edit; returns it (None if it had no points)."""
        self._timer.stop()
        return self.document.end_stroke()

    # ---- edits (all undoable, see Document) ----------------------------------------

    def erase_at(self, u: float, v: float) -> list[str]:
        return self.document.erase_at(u, v)

    def delete(self, ids: list[str]) -> None:
        self.document.delete(ids)

    def set_brush(self, stroke_id: str, **changes: Any) -> None:
        self.document.set_brush(stroke_id, **changes)

    def set_gain(self, gain: float) -> None:
        self.document.set_gain(gain)

    def set_curve(self, curve: PressureCurve) -> None:
        self.document.set_curve(curve)

    def set_statistics(self, stats, ref: str | None, label: str = "Use statistics") -> None:
        self.document.set_statistics(stats, ref, label)

    def name_statistics(self, ref: str) -> None:
        self.document.name_statistics(ref)

    def replace_all(self, new: list[Stroke], label: str) -> None:
        self.document.replace_all(new, label)
