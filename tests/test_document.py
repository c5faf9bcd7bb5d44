"""The drawing document (app/engine/document.py) without Qt: drawing, erasing, deleting, brush,
gain, curve and statistics edits, each undoable, with the synthesizer in step with the strokes
in drawing order and the change events a UI listens to."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from app.engine import template
from app.engine.document import Document
from app.engine.facemaps import FaceMaps
from app.engine.placement import identity_placement
from app.engine.strokes import PressureCurve
from app.engine.synthesis import synthesize
from benchmarks.ground_truth import flat_face, line_stroke, uniform_statistics

SIZE = 96


@pytest.fixture(scope="module")
def face() -> FaceMaps:
    normals, mask = flat_face(SIZE)
    frame = np.broadcast_to(np.eye(3, dtype=np.float32), (SIZE, SIZE, 3, 3)).copy()
    return FaceMaps(normals=normals, mask=mask, frame=frame, texel_size=np.ones((SIZE, SIZE), np.float32),
                    landmarks_uv=None, placement=identity_placement(template.default_template()))


@pytest.fixture(scope="module")
def stats():
    return uniform_statistics(SIZE)


def _document(face, stats, **kw) -> tuple[Document, list[tuple]]:
    document = Document(face, stats, "h5:lib.h5#A", **kw)
    events: list[tuple] = []
    document.normals_changed.connect(lambda box: events.append(("normals", box)))
    document.strokes_changed.connect(lambda: events.append(("strokes",)))
    document.live_changed.connect(lambda: events.append(("live",)))
    document.statistics_changed.connect(lambda: events.append(("statistics",)))
    document.history.index_changed.connect(lambda index: events.append(("index", index)))
    return document, events


def _same_as_fresh(document: Document) -> None:
    """The document's normal map is the one synthesized from scratch from its strokes (to 1e-4 rad)."""
    fresh = synthesize(document.face.normals, document.face.mask, document.stats, document.placement,
                       document.strokes, gain=document.gain, curve=document.curve).astype(np.float64)
    ours = document.synth.output.astype(np.float64)
    ours, fresh = (n / np.linalg.norm(n, axis=-1, keepdims=True) for n in (ours, fresh))
    angles = np.arctan2(np.linalg.norm(np.cross(ours, fresh), axis=-1), (ours * fresh).sum(-1))
    assert angles.max() < 1e-4


def _strokes(n: int = 3):
    """`n` strokes 11.5 px apart (more than the eraser's radius), lightest first."""
    return [line_stroke(0.35, 0.45 + 0.12 * i, 0.65, 0.47 + 0.12 * i, 0.2 + 0.2 * i, sid=f"s{i}") for i in range(n)]


def test_the_document_and_history_import_no_qt():
    code = ("import sys, app.engine.document, app.engine.history; "
            "print(sorted(m for m in sys.modules if m.startswith('PySide6')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_a_drawn_stroke_previews_then_commits_as_one_undoable_step(face, stats):
    document, events = _document(face, stats)
    document.begin_stroke(spacing_px=1.0, smoothing=0.0, brush={"gain": 1.0})
    assert document.drawing and document.live is None
    for k, u in enumerate(np.linspace(0.3, 0.7, 30)):  # 1.3 px apart: every sample is a point
        assert document.extend_stroke(float(u), 0.7, 0.3 + 0.01 * k, t=0.01 * k)
        if k % 10 == 9:
            document.update_preview()
    assert len(document.live.points) == 30 and document.strokes == []
    assert ("live",) in events and ("strokes",) not in events, "the preview is not a committed stroke"
    stroke = document.end_stroke()
    assert document.strokes == [stroke] and document.live is None and not document.drawing
    assert len(stroke.points) == 30 and stroke.points[-1, 2] == pytest.approx(0.59)
    assert document.history.undo_text() == "Draw stroke" and events[-1] == ("index", 1)
    drawn = document.synth.output.copy()
    assert np.any(drawn != face.normals)
    _same_as_fresh(document)
    document.history.undo()
    assert document.strokes == [] and np.allclose(document.synth.output, face.normals, atol=1e-6)
    document.history.redo()
    np.testing.assert_allclose(document.synth.output, drawn, atol=1e-6)


def test_a_stroke_without_points_leaves_no_step_and_a_jump_starts_a_new_stroke(face, stats):
    document, _ = _document(face, stats)
    with pytest.raises(ValueError, match="begin_stroke"):
        document.extend_stroke(0.5, 0.5, 0.5)
    document.begin_stroke()
    assert document.end_stroke() is None and document.history.count == 0
    document.begin_stroke(smoothing=0.0)
    for u in np.linspace(0.3, 0.4, 10):
        document.extend_stroke(float(u), 0.6, 0.5)
    for u in np.linspace(0.3, 0.4, 10):  # 0.5 lower in UV: a 48 px jump (more than BREAK_PX)
        document.extend_stroke(float(u), 0.1, 0.5)
    document.end_stroke()
    assert len(document.strokes) == 2 and document.history.count == 2
    assert document.strokes[0].id != document.strokes[1].id


def test_undoing_a_deletion_puts_the_stroke_back_in_its_drawing_position(face, stats):
    document, _ = _document(face, stats, strokes=_strokes(4))
    assert document.history.count == 0, "strokes given to the constructor are not an edit"
    document.delete(["s1", "s2"])
    assert [s.id for s in document.strokes] == ["s0", "s3"]
    assert document.history.undo_text() == "Delete 2 strokes"
    _same_as_fresh(document)
    document.history.undo()
    assert [s.id for s in document.strokes] == ["s0", "s1", "s2", "s3"]
    assert set(document.synth.strokes) == {"s0", "s1", "s2", "s3"}
    _same_as_fresh(document)


def test_the_eraser_removes_what_it_touches(face, stats):
    document, _ = _document(face, stats, strokes=_strokes(3))
    assert document.erase_at(0.5, 0.2) == []
    assert document.history.count == 0
    middle = document.strokes[1].points[15, :2]
    assert document.erase_at(float(middle[0]), float(middle[1])) == ["s1"]
    assert [s.id for s in document.strokes] == ["s0", "s2"] and document.history.undo_text() == "Erase stroke"
    document.history.undo()
    assert [s.id for s in document.strokes] == ["s0", "s1", "s2"]


def test_brush_edits_and_curve_are_undoable(face, stats):
    document, _ = _document(face, stats, strokes=_strokes(2))
    before = document.synth.output.copy()
    document.set_brush("s0", visible=False)
    assert document.history.undo_text() == "Change stroke visible" and not document.stroke("s0").visible
    document.set_brush("s0", visible=False)  # no change: no step
    assert document.history.count == 1
    document.set_brush("s1", gain=2.0, mirror=True)
    assert document.stroke("s1").gain == 2.0 and document.stroke("s1").mirror
    _same_as_fresh(document)
    steep = PressureCurve(((0.0, 0.0), (0.3, 0.8), (1.0, 1.0)))
    document.set_curve(steep)
    assert document.curve == steep and document.history.undo_text() == "Change pressure curve"
    _same_as_fresh(document)
    document.history.set_index(0)
    assert document.stroke("s0").visible and document.stroke("s1").gain == 1.0 and document.curve != steep
    np.testing.assert_allclose(document.synth.output, before, atol=1e-6)


def test_gain_changes_merge_until_the_document_is_saved(face, stats):
    document, events = _document(face, stats, strokes=_strokes(2))
    for gain in (1.5, 2.0, 2.5):
        document.set_gain(gain)
    assert document.gain == 2.5 and document.history.count == 1
    assert [e for e in events if e[0] == "index"] == [("index", 1)] * 3, "every merged move still reports"
    _same_as_fresh(document)
    document.history.set_clean()
    document.set_gain(3.0)
    document.set_gain(3.5)
    assert document.history.count == 2 and not document.history.is_clean()
    document.history.undo()
    assert document.gain == 2.5 and document.history.is_clean()
    document.history.undo()
    assert document.gain == 1.0
    document.set_gain(1.0)  # no change: no step
    assert document.history.index == 0


def test_statistics_choice_and_the_entry_a_project_names(face, stats):
    document, events = _document(face, stats, strokes=_strokes(2))
    other = uniform_statistics(SIZE, radius=30)
    other.theta *= 2.0
    document.set_statistics(other, None, "Preview mixed statistics")
    assert document.stats is other and document.stats_ref is None and document.saved_ref == "h5:lib.h5#A"
    assert ("statistics",) in events
    _same_as_fresh(document)
    document.name_statistics("h5:lib.h5#mix")
    assert document.stats_ref == document.saved_ref == "h5:lib.h5#mix" and document.history.count == 1
    document.set_statistics(other, "h5:lib.h5#mix")  # the same entry: no step
    assert document.history.count == 1
    document.history.undo()
    assert document.stats is stats and document.stats_ref == "h5:lib.h5#A" and document.saved_ref == "h5:lib.h5#A"
    _same_as_fresh(document)
    foreign = uniform_statistics(SIZE)
    foreign.template_id = "another-template"
    with pytest.raises(ValueError, match="another-template"):
        document.set_statistics(foreign, "h5:lib.h5#X")
    assert document.history.index == 0 and document.stats is stats


def test_replace_all_is_one_step_and_events_name_the_changed_texels(face, stats):
    document, events = _document(face, stats, strokes=_strokes(1))
    events.clear()
    document.replace_all(_strokes(3), "Import strokes.json")
    assert [s.id for s in document.strokes] == ["s0", "s1", "s2"] and document.history.count == 1
    assert events[0][0] == "normals" and events[0][1] is not None and events[1:] == [("strokes",), ("index", 1)]
    r0, r1, c0, c1 = events[0][1]
    changed = np.argwhere(np.any(document.synth.output != face.normals, axis=-1))
    assert changed[:, 0].min() >= r0 and changed[:, 0].max() < r1
    assert changed[:, 1].min() >= c0 and changed[:, 1].max() < c1
    document.history.undo()
    assert [s.id for s in document.strokes] == ["s0"]
    stroke_set = document.stroke_set()
    assert [s.id for s in stroke_set.strokes] == ["s0"] and stroke_set.strokes[0] is not document.strokes[0]


def test_random_edits_keep_the_synthesizer_in_step_with_the_strokes(face, stats):
    """Draws, deletions, brush edits, undo, redo and jumps through the history in random order:
    the synthesizer always holds the document's strokes, and the result is a fresh synthesis."""
    rng = np.random.default_rng(14)
    document, _ = _document(face, stats)
    most, checked = 0, 0
    for step in range(60):
        action = rng.choice(["draw", "draw", "draw", "delete", "brush", "undo", "redo", "index"])
        if action == "draw":
            u, v = rng.uniform(0.3, 0.6), rng.uniform(0.45, 0.85)
            document.begin_stroke(smoothing=0.0, brush={"gain": float(rng.uniform(0.5, 2))})
            for k in range(int(rng.integers(2, 12))):
                document.extend_stroke(u + 0.02 * k, v + rng.normal(0, 0.003), float(rng.uniform(0, 1)))
                if k % 3 == 0:
                    document.update_preview()
            document.end_stroke()
        elif action == "delete" and document.strokes:
            ids = [s.id for s in document.strokes]
            document.delete(list(rng.choice(ids, size=min(len(ids), int(rng.integers(1, 3))), replace=False)))
        elif action == "brush" and document.strokes:
            document.set_brush(document.strokes[int(rng.integers(len(document.strokes)))].id,
                               gain=float(rng.uniform(0.5, 2)))
        elif action == "undo":
            document.history.undo()
        elif action == "redo":
            document.history.redo()
        elif action == "index":
            document.history.set_index(int(rng.integers(0, document.history.count + 1)))
        assert set(document.synth.strokes) == {s.id for s in document.strokes}, f"step {step}"
        most = max(most, len(document.strokes))
        if step % 10 == 9 and document.strokes:
            _same_as_fresh(document)
            checked += 1
    assert most >= 4 and checked >= 3, (most, checked)
