"""The app's causal stabilizer (`strokes.StrokeBuilder`): smoothing, spacing, breaks."""

import numpy as np
import pytest

from app.engine.strokes import StrokeBuilder


def test_raw_samples_pass_through_without_smoothing():
    b = StrokeBuilder(1024, spacing_px=0.0, smoothing=0.0)
    for i in range(5):
        b.add(0.1 + 0.01 * i, 0.5, 0.2 * i, tilt=(0.1, -0.2), t=0.01 * i)
    s = b.stroke("a", {"gain": 2.0})
    assert s.id == "a" and s.gain == 2.0
    np.testing.assert_allclose(s.points[:, 0], 0.1 + 0.01 * np.arange(5))
    np.testing.assert_allclose(s.points[:, 2], 0.2 * np.arange(5))
    np.testing.assert_allclose(s.tilt, [[0.1, -0.2]] * 5)


def test_growing_stroke_only_changes_at_its_tail():
    b = StrokeBuilder(1024, spacing_px=1.0, smoothing=0.7)
    rng = np.random.default_rng(0)
    before = None
    for i in range(40):
        b.add(0.3 + 0.002 * i + rng.normal(0, 0.001), 0.5 + rng.normal(0, 0.001), 0.5)
        now = b.stroke("a").points
        if before is not None:
            np.testing.assert_array_equal(now[:len(before)], before)
        before = now


def test_smoothing_reduces_jitter():
    rng = np.random.default_rng(1)
    u = np.linspace(0.3, 0.5, 200)
    v = 0.5 + rng.normal(0, 0.002, 200)
    jitter = []
    for strength in (0.0, 0.8):
        b = StrokeBuilder(1024, spacing_px=0.0, smoothing=strength)
        for a, c in zip(u, v):
            b.add(a, c, 0.5)
        jitter.append(np.std(np.diff(b.stroke("a").points[:, 1])))
    assert jitter[1] < 0.5 * jitter[0]


def test_spacing_holds_back_close_samples_and_finish_keeps_the_end():
    b = StrokeBuilder(1000, spacing_px=5.0, smoothing=0.0)
    kept = [b.add(0.5 + 0.001 * i, 0.5, 0.5) for i in range(12)]
    assert kept.count(True) == 3
    b.finish()
    assert b.stroke("a").points[-1, 0] == pytest.approx(0.511)


def test_jump_breaks_the_stroke():
    b = StrokeBuilder(1024, break_px=20.0)
    assert not b.jumps(0.5, 0.5)
    b.add(0.5, 0.5, 0.5)
    assert not b.jumps(0.51, 0.5)
    assert b.jumps(0.6, 0.5)


def test_bad_smoothing_is_refused():
    with pytest.raises(ValueError, match="smoothing"):
        StrokeBuilder(512, smoothing=1.0)


def test_polyline_distance_and_eraser_hits():
    from app.engine import template
    from app.engine.placement import identity_placement
    from app.engine.strokes import Stroke, polyline_distance, strokes_near

    line = np.array([[0.3, 0.5], [0.4, 0.5]])
    assert polyline_distance(line, (0.35, 0.52)) == pytest.approx(0.02)
    assert polyline_distance(line, (0.45, 0.5)) == pytest.approx(0.05)
    assert polyline_distance(line[:1], (0.3, 0.6)) == pytest.approx(0.1)
    a = Stroke(np.array([[0.3, 0.5, 0.5], [0.4, 0.5, 0.5]]), id="a")
    b = Stroke(np.array([[0.3, 0.7, 0.5], [0.4, 0.7, 0.5]]), id="b", brush={"mirror": True})
    assert strokes_near([a, b], (0.35, 0.505), 0.01) == ["a"]
    assert strokes_near([a, b], (0.5, 0.5), 0.01) == []
    placement = identity_placement(template.default_template())
    assert strokes_near([a, b], (0.65, 0.7), 0.01, placement) == ["b"]
