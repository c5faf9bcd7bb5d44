"""One open face with its strokes: the document the window edits (no math: it calls the engine).

Every committed edit goes through the `QUndoStack` (commands below); the in-progress stroke is
previewed with `Synthesizer.replace` on a zero-delay timer, so pen events are never blocked by
synthesis and several samples that arrive together cost one update.
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from typing import Any

import numba
from PySide6.QtCore import QObject, QTimer, Signal
from PySide6.QtGui import QUndoCommand, QUndoStack

from app.engine import strokes as st
from app.engine.synthesis import Change, Synthesizer
from app.ui.loader import Assets

ERASER_RADIUS_PX = 8.0
BREAK_PX = 40.0


class Session(QObject):
    """Face, statistics, synthesizer, ordered strokes and the undo stack."""

    normals_changed = Signal(object)  # Change.box of the texels to re-upload
    strokes_changed = Signal()
    committed = Signal()  # an undoable edit happened, was undone or redone (autosave hook)
    live_changed = Signal()  # the in-progress stroke (`live`) grew, or ended
    statistics_changed = Signal()  # the entry that drives synthesis was swapped

    def __init__(self, assets: Assets, gain: float | None = None, curve: st.PressureCurve | None = None,
                 parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.assets = assets
        self.face = assets.face
        self.placement = assets.face.placement
        self.synth = Synthesizer(self.face.normals, self.face.mask, assets.stats, self.placement,
                                 gain=1.0 if gain is None else gain, curve=curve or st.IDENTITY_CURVE)
        self.strokes: list[st.Stroke] = []
        self.stats_uri: str | None = assets.stats_ref  # None while drawing with an unsaved mix preview
        self.undo = QUndoStack(self)
        self.undo.indexChanged.connect(lambda _index: self.committed.emit())
        self.smoothing = 0.5
        self.spacing_px = 1.0
        self.mirror = False
        self.taper = (0.0, 0.0)  # brush taper of new strokes, UV units
        self.preview_times: deque[float] = deque(maxlen=1000)
        self.live: st.Stroke | None = None  # the in-progress stroke as last synthesized
        self._builder: st.StrokeBuilder | None = None
        self._live_id: str | None = None
        self._brush: dict[str, Any] = {}
        self._dirty = False
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self.flush_preview)

    # ---- queries -------------------------------------------------------------------

    @property
    def size(self) -> int:
        return self.synth.size

    def stroke(self, stroke_id: str) -> st.Stroke:
        return next(s for s in self.strokes if s.id == stroke_id)

    def stroke_set(self) -> st.StrokeSet:
        from app.engine.placement import placement_to_dict

        return st.StrokeSet([s.copy() for s in self.strokes], placement_to_dict(self.placement))

    @property
    def drawing(self) -> bool:
        return self._builder is not None

    # ---- the stroke being drawn ----------------------------------------------------

    def begin_stroke(self, brush: dict[str, Any] | None = None) -> None:
        """Start a stroke with the current stabilizer settings (ends any stroke in progress)."""
        self.end_stroke()
        self._builder = st.StrokeBuilder(self.size, self.spacing_px, self.smoothing, BREAK_PX)
        self._live_id = st.new_stroke_id()
        taper = {"taper": [float(t) for t in self.taper]} if any(self.taper) else {}
        self._brush = {"gain": 1.0, "mirror": self.mirror, **taper, **(brush or {})}

    def extend_stroke(self, u: float, v: float, pressure: float, tilt: tuple[float, float] = (0.0, 0.0),
                      t: float = 0.0) -> None:
        """Add a pen sample; a jump (seam, off the mesh) ends the stroke and starts a new one there."""
        if self._builder is None:
            self.begin_stroke()
        if self._builder.jumps(u, v):
            brush = dict(self._brush)
            self.end_stroke()
            self.begin_stroke(brush)
        if self._builder.add(u, v, pressure, tilt, t):
            self._dirty = True
            if not self._timer.isActive():
                self._timer.start()

    def flush_preview(self) -> None:
        """Synthesize the in-progress stroke as it is now (only its tail is recomputed)."""
        if not self._dirty or self._builder is None or len(self._builder) == 0:
            return
        self._dirty = False
        start = time.perf_counter()
        threads = numba.get_num_threads()
        numba.set_num_threads(1)  # a tail update is small; two threads fight the GL renderer for 2 cores
        self.live = self._builder.stroke(self._live_id, self._brush)
        try:
            change = self.synth.replace(self.live, open_end=True)
        finally:
            numba.set_num_threads(threads)
        self.preview_times.append(time.perf_counter() - start)
        self.normals_changed.emit(change.box)
        self.live_changed.emit()

    def end_stroke(self) -> st.Stroke | None:
        """Commit the stroke in progress as an undoable edit; returns it (None if it had no points)."""
        builder, self._builder = self._builder, None
        if builder is None:
            return None
        self._timer.stop()
        builder.finish()
        self._dirty = False
        was_live, self.live = self.live is not None, None
        if len(builder) == 0:
            if was_live:
                self.live_changed.emit()
            return None
        stroke = builder.stroke(self._live_id, self._brush)
        self.undo.push(AddStroke(self, stroke))
        return stroke

    # ---- edits (all undoable) ------------------------------------------------------

    def erase_at(self, u: float, v: float) -> list[str]:
        """Delete the strokes under the eraser at (u, v); returns their ids."""
        hits = st.strokes_near(self.strokes, (u, v), ERASER_RADIUS_PX / self.size, self.placement)
        if hits:
            self.undo.push(RemoveStrokes(self, hits, "Erase stroke"))
        return hits

    def delete(self, ids: list[str]) -> None:
        if ids:
            self.undo.push(RemoveStrokes(self, ids, "Delete stroke" if len(ids) == 1 else f"Delete {len(ids)} strokes"))

    def set_brush(self, stroke_id: str, **changes: Any) -> None:
        """Change a stroke's brush settings (visible, gain, mirror)."""
        old = self.stroke(stroke_id)
        brush = {**old.brush, **changes}
        if brush != old.brush:
            self.undo.push(EditStroke(self, old, old.copy(brush=brush), ", ".join(changes)))

    def set_gain(self, gain: float) -> None:
        if abs(gain - self.synth.gain) > 1e-12:
            self.undo.push(SetGain(self, self.synth.gain, gain))

    def set_curve(self, curve: st.PressureCurve) -> None:
        """The pressure curve (pressure → scale) of every stroke, as an undoable edit."""
        if curve != self.synth.curve:
            self.undo.push(SetCurve(self, self.synth.curve, curve))

    def set_statistics(self, stats, ref: str | None, label: str = "Use statistics") -> None:
        """Synthesize with another entry as an undoable edit; `ref` is its `STORE#NAME` (None for an
        unsaved preview: the project keeps naming the last stored entry)."""
        if stats.template_id != self.placement.template.id:
            raise ValueError(f"{ref or 'the entry'} uses template '{stats.template_id}', this face "
                             f"'{self.placement.template.id}'")
        if stats is not self.synth.stats:
            self.undo.push(SetStatistics(self, (self.synth.stats, self.stats_uri), (stats, ref), label))

    def name_statistics(self, ref: str) -> None:
        """The unsaved entry drawn with was saved as `ref` (the project names it from now on)."""
        self.stats_uri = ref
        self.assets = dataclasses.replace(self.assets, stats_ref=ref)
        self.statistics_changed.emit()

    def replace_all(self, new: list[st.Stroke], label: str) -> None:
        """Replace every stroke (import, recovery) as one undoable edit."""
        self.undo.push(ReplaceAll(self, list(self.strokes), new, label))

    # ---- primitives the commands call ----------------------------------------------

    def _apply(self, change: Change) -> None:
        self.normals_changed.emit(change.box)
        self.strokes_changed.emit()

    def _insert(self, stroke: st.Stroke, index: int) -> None:
        self.strokes.insert(min(index, len(self.strokes)), stroke)
        self._apply(self.synth.add(stroke))

    def _remove(self, stroke_id: str) -> tuple[int, st.Stroke]:
        index = next(i for i, s in enumerate(self.strokes) if s.id == stroke_id)
        stroke = self.strokes.pop(index)
        self._apply(self.synth.remove(stroke_id))
        return index, stroke

    def _replace(self, stroke: st.Stroke) -> None:
        index = next(i for i, s in enumerate(self.strokes) if s.id == stroke.id)
        self.strokes[index] = stroke
        self._apply(self.synth.replace(stroke))

    def _set_all(self, strokes: list[st.Stroke]) -> None:
        self.strokes = list(strokes)
        self._apply(self.synth.set_strokes(self.strokes))

    def _set_statistics(self, stats, ref: str | None) -> None:
        self.stats_uri = ref
        self.assets = dataclasses.replace(self.assets, stats=stats, stats_ref=ref or self.assets.stats_ref)
        self._apply(self.synth.set_statistics(stats))
        self.statistics_changed.emit()

    def _set_gain(self, gain: float) -> None:
        self._apply(self.synth.set_parameters(gain=gain))

    def _set_curve(self, curve: st.PressureCurve) -> None:
        self._apply(self.synth.set_parameters(curve=curve))


class AddStroke(QUndoCommand):
    """A drawn stroke (it is already in the synthesizer as the preview; redo re-adds it cheaply)."""

    def __init__(self, session: Session, stroke: st.Stroke) -> None:
        super().__init__("Draw stroke")
        self.session, self.stroke, self.index = session, stroke, len(session.strokes)

    def redo(self) -> None:
        self.session._insert(self.stroke, self.index)

    def undo(self) -> None:
        self.session._remove(self.stroke.id)


class RemoveStrokes(QUndoCommand):
    def __init__(self, session: Session, ids: list[str], label: str) -> None:
        super().__init__(label)
        self.session, self.ids = session, list(ids)
        self.removed: list[tuple[int, st.Stroke]] = []

    def redo(self) -> None:
        self.removed = [self.session._remove(i) for i in self.ids]

    def undo(self) -> None:
        for index, stroke in reversed(self.removed):
            self.session._insert(stroke, index)


class EditStroke(QUndoCommand):
    def __init__(self, session: Session, old: st.Stroke, new: st.Stroke, what: str) -> None:
        super().__init__(f"Change stroke {what}")
        self.session, self.old, self.new = session, old, new

    def redo(self) -> None:
        self.session._replace(self.new)

    def undo(self) -> None:
        self.session._replace(self.old)


class ReplaceAll(QUndoCommand):
    def __init__(self, session: Session, old: list[st.Stroke], new: list[st.Stroke], label: str) -> None:
        super().__init__(label)
        self.session, self.old, self.new = session, old, new

    def redo(self) -> None:
        self.session._set_all(self.new)

    def undo(self) -> None:
        self.session._set_all(self.old)


class SetStatistics(QUndoCommand):
    """Swap the statistics entry (every stroke is re-synthesized with it)."""

    def __init__(self, session: Session, old: tuple[Any, str | None], new: tuple[Any, str | None], label: str) -> None:
        super().__init__(label)
        self.session, self.old, self.new = session, old, new

    def redo(self) -> None:
        self.session._set_statistics(*self.new)

    def undo(self) -> None:
        self.session._set_statistics(*self.old)


class SetGain(QUndoCommand):
    """Global gain; consecutive slider moves merge into one undo step."""

    ID = 1001

    def __init__(self, session: Session, old: float, new: float) -> None:
        super().__init__("Change gain")
        self.session, self.old, self.new = session, old, new

    def id(self) -> int:
        return self.ID

    def mergeWith(self, other: QUndoCommand) -> bool:
        if other.id() != self.ID:
            return False
        self.new = other.new
        return True

    def redo(self) -> None:
        self.session._set_gain(self.new)

    def undo(self) -> None:
        self.session._set_gain(self.old)


class SetCurve(QUndoCommand):
    def __init__(self, session: Session, old: st.PressureCurve, new: st.PressureCurve) -> None:
        super().__init__("Change pressure curve")
        self.session, self.old, self.new = session, old, new

    def redo(self) -> None:
        self.session._set_curve(self.new)

    def undo(self) -> None:
        self.session._set_curve(self.old)
