"""Library dock (entries, polar previews, "Use for drawing") and mixing dock (blend, mix, save)."""

from __future__ import annotations

import numpy as np
import pytest

from app.engine import demo, synthesis
from app.ui.loader import demo_entry_uri
from app.ui.selftest import settle
from stats_library import operators, registry

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def drawn(window):
    window.session.replace_all(list(demo.demo_stroke_set().strokes), "demo strokes")
    yield window
    window.session.undo.setIndex(0)


def _expected(window, stats) -> np.ndarray:
    session = window.session
    return synthesis.synthesize(session.face.normals, session.face.mask, stats, session.placement, session.strokes,
                                mode=session.synth.mode, gain=session.synth.gain, curve=session.synth.curve)


def test_the_demo_entry_is_listed_with_polar_plots_per_scale(window):
    library = window.library
    assert demo_entry_uri() in library.entry_uris()
    library.select(demo_entry_uri())
    settle(20)
    item = library.tree.currentItem()
    assert item.text(0) == demo.DEMO_ENTRY and item.text(2) == "1024" and item.text(3) == "default-v1"
    assert "demo" in item.text(1)
    assert library.cell.currentData() is not None
    stats = library.stats(demo_entry_uri())
    assert len(library.polar.images) == stats.n_scales
    assert max(float(np.max(image.image)) for image in library.polar.images) > 0
    assert "drawing with" in library.active.text()


def test_use_for_drawing_switches_statistics_keeps_strokes_and_undoes(drawn, store):
    window, session = drawn, drawn.session
    before = session.synth.output.copy()
    strokes = list(session.strokes)
    window.library.select(f"{store}#B")
    window.library.use_button.click()
    settle(20)
    assert session.stats_uri == f"{store}#B" and session.strokes == strokes
    assert np.array_equal(session.synth.output, _expected(window, registry.get_entry(f"{store}#B")))
    assert not np.array_equal(session.synth.output, before)
    assert window.document()["statistics"] == f"{store}#B"
    session.undo.undo()
    assert np.array_equal(session.synth.output, before)


def test_blend_in_the_ui_equals_the_engine_blend(drawn, store):
    window = drawn
    window.mixing.set_blend([(f"{store}#A", 0.3), (f"{store}#B", 0.7)])
    window.mixing.preview_button.click()
    settle(20)
    want = operators.blend([(registry.get_entry(f"{store}#A"), 0.3), (registry.get_entry(f"{store}#B"), 0.7)])
    assert np.array_equal(window.session.synth.stats.theta, want.theta)
    assert np.array_equal(window.session.synth.output, _expected(window, want))
    assert window.session.stats_uri is None and "unsaved" in window.library.active.text()
    assert window.mixing.recipe.text().startswith("blend(0.3 × ")


def test_mix_forehead_from_one_entry_and_the_rest_from_another(drawn, store):
    window, mixing = drawn, drawn.mixing
    mixing.mix_default.choose(f"{store}#A")
    mixing.set_mix_region("forehead", f"{store}#B")
    mixing.preview_button.click()
    settle(20)
    want = operators.mix({"forehead": registry.get_entry(f"{store}#B")}, default=registry.get_entry(f"{store}#A"))
    assert np.array_equal(window.session.synth.stats.theta, want.theta)
    assert np.array_equal(window.session.synth.output, _expected(window, want))
    mixing.set_mix_region("forehead", None)


def test_saving_writes_an_entry_whose_recipe_re_evaluates_to_the_same_arrays(drawn, store):
    window, mixing = drawn, drawn.mixing
    mixing.set_blend([(f"{store}#A", 0.5), (f"{store}#B", 0.5)])
    mixing.preview_button.click()
    mixing.target.setText(f"{store}#halfway")
    mixing.save_button.click()
    settle(20)
    saved = registry.get_entry(f"{store}#halfway")
    again = operators.evaluate(saved.provenance)
    assert np.array_equal(saved.theta, again.theta) and np.array_equal(saved.lines, again.lines)
    assert f"{store}#halfway" in window.library.entry_uris()
    assert window.session.stats_uri == f"{store}#halfway", "the preview on the face is now that entry"
    mixing.save_button.click()
    message = window.statusBar().currentMessage()
    assert "'halfway' exists already; choose another name" in message and "overwrite" not in message
    assert mixing.recipe.text().startswith("blend(0.5 × A, 0.5 × B)"), "the recipe reads in entry names"
    assert store in mixing.recipe.toolTip(), "the tooltip keeps the full URIs"


def test_a_bad_store_uri_gives_a_one_line_message(window):
    assert not window.library.open_store("nosuch:whatever")
    message = window.statusBar().currentMessage()
    assert "nosuch:whatever" in message and "\n" not in message
