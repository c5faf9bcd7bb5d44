"""The drawing as a document (no Qt): one face, its strokes in drawing order, the statistics
entry they are synthesized with, the global gain and pressure curve, and the undo history.

Every committed edit is a command on the document's `History`; the synthesizer is kept in step
with the strokes (the document's list is the drawing order; the synthesizer's result is derived
from it). A stroke being drawn is previewed with `Synthesizer.replace(..., open_end=True)` as
samples arrive and becomes one undoable "Draw stroke" when it ends. Changes are announced
through plain events, which a UI adapts (the Qt session re-emits them as signals).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numba

from app.engine.history import Command, Event, History
from app.engine.strokes import (
    IDENTITY_CURVE,
    PressureCurve,
    Stroke,
    StrokeBuilder,
    StrokeSet,
    new_stroke_id,
    strokes_near,
)
from app.engine.synthesis import Change, Synthesizer

if TYPE_CHECKING:
    from app.engine.facemaps import FaceMaps
    from stats_library.statistics import WrinkleStatistics

ERASER_RADIUS_PX = 8.0
BREAK_PX = 40.0  # a jump between pen samples longer than this (a UV seam, off the mesh) ends a stroke


class Document:
    """Face, statistics choice, gain, pressure curve, ordered strokes, the synthesizer and the history.

    `stats_ref` is the entry's `STORE#NAME` (None while drawing with an unsaved preview);
    `saved_ref` is the last stored entry drawn with, the one a project file names. Events:
    `normals_changed(box)` with the `Change.box` of the texels that changed, `strokes_changed()`,
    `live_changed()` when the stroke being drawn (`live`) grew or ended, `statistics_changed()`;
    the history's own events tell when an edit was made, undone or redone."""

    def __init__(self, face: FaceMaps, stats: WrinkleStatistics, stats_ref: str | None,
                 gain: float | None = None, curve: PressureCurve | None = None,
                 strokes: Iterable[Stroke] = ()) -> None:
        self.face = face
        self.placement = face.placement
        self.stats = stats
        self.stats_ref = stats_ref
        self.saved_ref = stats_ref
        self.synth = Synthesizer(face.normals, face.mask, stats, self.placement,
                                 gain=1.0 if gain is None else gain, curve=curve or IDENTITY_CURVE)
        self.strokes: list[Stroke] = []
        self.history = History()
        self.normals_changed = Event()
        self.strokes_changed = Event()
        self.live_changed = Event()
        self.statistics_changed = Event()
        self.live: Stroke | None = None  # the stroke being drawn as last synthesized
        self.preview_threads: int | None = None  # Numba threads for a preview update (None: unchanged)
        self.preview_times: deque[float] = deque(maxlen=1000)  # seconds per preview update (synthesis only)
        self._builder: StrokeBuilder | None = None
        self._builder_settings = (1.0, 0.5)
        self._live_id: str | None = None
        self._brush: dict[str, Any] = {}
        self._dirty = False
        strokes = list(strokes)
        if strokes:
            self._set_all(strokes)

    # ---- queries -------------------------------------------------------------------

    @property
    def size(self) -> int:
        return self.synth.size

    @property
    def gain(self) -> float:
        return self.synth.gain

    @property
    def curve(self) -> PressureCurve:
        return self.synth.curve

    def stroke(self, stroke_id: str) -> Stroke:
        return next(s for s in self.strokes if s.id == stroke_id)

    def stroke_set(self) -> StrokeSet:
        """Copies of the strokes with the placement they were drawn on (the stroke-set file's content)."""
        from app.engine.placement import placement_to_dict

        return StrokeSet([s.copy() for s in self.strokes], placement_to_dict(self.placement))

    @property
    def drawing(self) -> bool:
        """Whether a stroke is being drawn."""
        return self._builder is not None

    # ---- the stroke being drawn ----------------------------------------------------

    def begin_stroke(self, spacing_px: float = 1.0, smoothing: float = 0.5,
                     brush: dict[str, Any] | None = None) -> None:
        """Start a stroke with these stabilizer settings and brush (ends any stroke in progress)."""
        self.end_stroke()
        self._builder = StrokeBuilder(self.size, spacing_px, smoothing, BREAK_PX)
        self._builder_settings = (spacing_px, smoothing)
        self._live_id = new_stroke_id()
        self._brush = dict(brush or {})

    def extend_stroke(self, u: float, v: float, pressure: float, tilt: tuple[float, float] = (0.0, 0.0),
                      t: float = 0.0) -> bool:
        """Add a pen sample to the stroke being drawn; a jump (seam, off the mesh) ends the stroke
        and starts a new one there. True when the sample made a new point (`update_preview` is due)."""
        if self._builder is None:
            raise ValueError("no stroke is being drawn (begin_stroke first)")
        if self._builder.jumps(u, v):
            brush, settings = dict(self._brush), self._builder_settings
            self.end_stroke()
            self.begin_stroke(*settings, brush)
        if self._builder.add(u, v, pressure, tilt, t):
            self._dirty = True
            return True
        return False

    def update_preview(self) -> None:
        """Synthesize the stroke being drawn as it is now (only its tail is recomputed)."""
        if not self._dirty or self._builder is None or len(self._builder) == 0:
            return
        self._dirty = False
        start = time.perf_counter()
        threads = numba.get_num_threads()
        if self.preview_threads is not None:
            numba.set_num_threads(self.preview_threads)
        self.live = self._builder.stroke(self._live_id, self._brush)
        try:
            change = self.synth.replace(self.live, open_end=True)
        finally:
            numba.set_num_threads(threads)
        self.preview_times.append(time.perf_counter() - start)
        self.normals_changed.emit(change.box)
        self.live_changed.emit()

    def end_stroke(self) -> Stroke | None:
        """Commit the stroke in progress as an undoable edit; returns it (None if it had no points)."""
        builder, self._builder = self._builder, None
        if builder is None:
            return None
        builder.finish()
        self._dirty = False
        was_live, self.live = self.live is not None, None
        if len(builder) == 0:
            if was_live:
                self.live_changed.emit()
            return None
        stroke = builder.stroke(self._live_id, self._brush)
        self.history.push(AddStroke(self, stroke))
        return stroke

    # ---- edits (all undoable) ------------------------------------------------------

    def erase_at(self, u: float, v: float, radius_px: float = ERASER_RADIUS_PX) -> list[str]:
        """Delete the strokes under the eraser at (u, v); returns their ids."""
        hits = strokes_near(self.strokes, (u, v), radius_px / self.size, self.placement)
        if hits:
            self.history.push(RemoveStrokes(self, hits, "Erase stroke"))
        return hits

    def delete(self, ids: list[str]) -> None:
        if ids:
            label = "Delete stroke" if len(ids) == 1 else f"Delete {len(ids)} strokes"
            self.history.push(RemoveStrokes(self, ids, label))

    def set_brush(self, stroke_id: str, **changes: Any) -> None:
        """Change a stroke's brush settings (visible, gain, mirror)."""
        old = self.stroke(stroke_id)
        brush = {**old.brush, **changes}
        if brush != old.brush:
            self.history.push(EditStroke(self, old, old.copy(brush=brush), ", ".join(changes)))

    def set_gain(self, gain: float) -> None:
        """The global gain; consecutive changes merge into one undo step."""
        if abs(gain - self.gain) > 1e-12:
            self.history.push(SetGain(self, self.gain, gain))

    def set_curve(self, curve: PressureCurve) -> None:
        """The pressure curve (pressure → scale) of every stroke, as an undoable edit."""
        if curve != self.curve:
            self.history.push(SetCurve(self, self.curve, curve))

    def set_statistics(self, stats: WrinkleStatistics, ref: str | None, label: str = "Use statistics") -> None:
        """Synthesize with another entry as an undoable edit; `ref` is its `STORE#NAME` (None for an
        unsaved preview: the project keeps naming the last stored entry)."""
        if stats.template_id != self.placement.template.id:
            raise ValueError(f"{ref or 'the entry'} uses template '{stats.template_id}', this face "
                             f"'{self.placement.template.id}'")
        if stats is not self.stats:
            self.history.push(SetStatistics(self, (self.stats, self.stats_ref), (stats, ref), label))

    def name_statistics(self, ref: str) -> None:
        """The unsaved entry drawn with was saved as `ref` (the project names it from now on)."""
        self.stats_ref = self.saved_ref = ref
        self.statistics_changed.emit()

    def replace_all(self, new: list[Stroke], label: str) -> None:
        """Replace every stroke (import, recovery) as one undoable edit."""
        self.history.push(ReplaceAll(self, list(self.strokes), new, label))

    # ---- primitives the commands call ----------------------------------------------

    def _apply(self, change: Change) -> None:
        self.normals_changed.emit(change.box)
        self.strokes_changed.emit()

    def _insert(self, stroke: Stroke, index: int) -> None:
        index = min(index, len(self.strokes))
        self.strokes.insert(index, stroke)
        self._apply(self._synthesize_at(stroke, index))

    def _synthesize_at(self, stroke: Stroke, index: int) -> Change:
        """Add `stroke` to the synthesizer as the stroke at drawing-order position `index`
        (the one place a stroke re-enters the synthesizer, e.g. when a deletion is undone)."""
        return self.synth.add(stroke)

    def _remove(self, stroke_id: str) -> tuple[int, Stroke]:
        index = next(i for i, s in enumerate(self.strokes) if s.id == stroke_id)
        stroke = self.strokes.pop(index)
        self._apply(self.synth.remove(stroke_id))
        return index, stroke

    def _replace(self, stroke: Stroke) -> None:
        index = next(i for i, s in enumerate(self.strokes) if s.id == stroke.id)
        self.strokes[index] = stroke
        self._apply(self.synth.replace(stroke))

    def _set_all(self, strokes: list[Stroke]) -> None:
        self.strokes = list(strokes)
        self._apply(self.synth.set_strokes(self.strokes))

    def _set_statistics(self, stats: WrinkleStatistics, ref: str | None) -> None:
        self.stats, self.stats_ref = stats, ref
        self.saved_ref = ref or self.saved_ref
        self._apply(self.synth.set_statistics(stats))
        self.statistics_changed.emit()

    def _set_gain(self, gain: float) -> None:
        self._apply(self.synth.set_parameters(gain=gain))

    def _set_curve(self, curve: PressureCurve) -> None:
        self._apply(self.synth.set_parameters(curve=curve))


class AddStroke(Command):
    """A drawn stroke (it is already in the synthesizer as the preview; redo re-adds it cheaply)."""

    def __init__(self, document: Document, stroke: Stroke) -> None:
        super().__init__("Draw stroke")
        self.document, self.stroke, self.index = document, stroke, len(document.strokes)

    def redo(self) -> None:
        self.document._insert(self.stroke, self.index)

    def undo(self) -> None:
        self.document._remove(self.stroke.id)


class RemoveStrokes(Command):
    def __init__(self, document: Document, ids: list[str], label: str) -> None:
        super().__init__(label)
        self.document, self.ids = document, list(ids)
        self.removed: list[tuple[int, Stroke]] = []

    def redo(self) -> None:
        self.removed = [self.document._remove(i) for i in self.ids]

    def undo(self) -> None:
        for index, stroke in reversed(self.removed):
            self.document._insert(stroke, index)


class EditStroke(Command):
    def __init__(self, document: Document, old: Stroke, new: Stroke, what: str) -> None:
        super().__init__(f"Change stroke {what}")
        self.document, self.old, self.new = document, old, new

    def redo(self) -> None:
        self.document._replace(self.new)

    def undo(self) -> None:
        self.document._replace(self.old)


class ReplaceAll(Command):
    def __init__(self, document: Document, old: list[Stroke], new: list[Stroke], label: str) -> None:
        super().__init__(label)
        self.document, self.old, self.new = document, old, new

    def redo(self) -> None:
        self.document._set_all(self.new)

    def undo(self) -> None:
        self.document._set_all(self.old)


class SetStatistics(Command):
    """Swap the statistics entry (every stroke is re-synthesized with it)."""

    def __init__(self, document: Document, old: tuple[WrinkleStatistics, str | None],
                 new: tuple[WrinkleStatistics, str | None], label: str) -> None:
        super().__init__(label)
        self.document, self.old, self.new = document, old, new

    def redo(self) -> None:
        self.document._set_statistics(*self.new)

    def undo(self) -> None:
        self.document._set_statistics(*self.old)


class SetGain(Command):
    """Global gain; consecutive slider moves merge into one undo step."""

    merge_id = 1001

    def __init__(self, document: Document, old: float, new: float) -> None:
        super().__init__("Change gain")
        self.document, self.old, self.new = document, old, new

    def merge_with(self, other: Command) -> bool:
        if not isinstance(other, SetGain):
            return False
        self.new = other.new
        return True

    def redo(self) -> None:
        self.document._set_gain(self.new)

    def undo(self) -> None:
        self.document._set_gain(self.old)


class SetCurve(Command):
    def __init__(self, document: Document, old: PressureCurve, new: PressureCurve) -> None:
        super().__init__("Change pressure curve")
        self.document, self.old, self.new = document, old, new

    def redo(self) -> None:
        self.document._set_curve(self.new)

    def undo(self) -> None:
        self.document._set_curve(self.old)
