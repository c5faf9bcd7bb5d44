"""Strokes and stroke sets (SPEC §6, §12): JSON format, validation, pressure, transfer."""

import json

import numpy as np
import pytest

from app.engine import strokes, template
from app.engine.cells import uv_to_cell_coords
from app.engine.placement import Placement, identity_placement, placement_to_dict
from app.engine.strokes import PressureCurve, Stroke, StrokeError, StrokeSet


def _set_dict(**over):
    data = {"format": "wrinkle-strokes", "version": 1, "app_note": {"kept": True},
            "strokes": [{"id": "s1", "points": [[0.4, 0.8, 0.2], [0.5, 0.82, 0.6]], "tilt": [[0.1, 0], [0.2, 0.1]],
                         "t": [0.0, 0.01], "brush": {"gain": 1.5, "mirror": True, "colour": "red"},
                         "layer": "forehead"}]}
    data.update(over)
    return data


def test_round_trip_keeps_unknown_keys(tmp_path):
    path = tmp_path / "a.strokes.json"
    path.write_text(json.dumps(_set_dict()))
    loaded = strokes.load_stroke_set(path)
    assert loaded.strokes[0].gain == 1.5 and loaded.strokes[0].mirror
    assert loaded.strokes[0].points.shape == (2, 3)
    out = tmp_path / "b.strokes.json"
    strokes.save_stroke_set(loaded, out)
    again = json.loads(out.read_text())
    assert again["app_note"] == {"kept": True}
    assert again["strokes"][0]["layer"] == "forehead"
    assert again["strokes"][0]["brush"]["colour"] == "red"
    assert again["strokes"][0]["points"] == _set_dict()["strokes"][0]["points"]
    assert not list(tmp_path.glob(".*")), "atomic save leaves no temporary file"


@pytest.mark.parametrize("change, fragment", [
    ({"version": 2}, "newer"),
    ({"format": "other"}, "not a stroke set"),
    ({"strokes": "x"}, "must be a list"),
    ({"strokes": [{"id": "a", "points": [[0.5, 1.2, 0.5]]}]}, "outside the UV square"),
    ({"strokes": [{"id": "a", "points": [[0.5, 0.5, 1.5]]}]}, "pressures outside"),
    ({"strokes": [{"id": "a", "points": [[0.5, 0.5]]}]}, "[u, v, pressure]"),
    ({"strokes": [{"id": "a", "points": []}]}, "[u, v, pressure]"),
    ({"strokes": [{"id": "a", "points": [[0.5, 0.5, 0.5]], "t": [0, 1]}]}, "2 t values"),
    ({"strokes": [{"id": "a", "points": [[0.5, 0.5, 0.5]]}, {"id": "a", "points": [[0.5, 0.5, 0.5]]}]}, "twice"),
    ({"strokes": [{"id": "a", "points": [[0.5, 0.5, 0.5]], "brush": {"gain": -1}}]}, "gain"),
])
def test_bad_stroke_files_are_refused_with_the_file_name(tmp_path, change, fragment):
    path = tmp_path / "bad.strokes.json"
    path.write_text(json.dumps(_set_dict(**change)))
    with pytest.raises(StrokeError) as err:
        strokes.load_stroke_set(path)
    assert "bad.strokes.json" in str(err.value) and fragment in str(err.value)


def test_not_json_is_refused(tmp_path):
    path = tmp_path / "x.strokes.json"
    path.write_text("{nope")
    with pytest.raises(StrokeError, match="x.strokes.json: not a valid JSON"):
        strokes.load_stroke_set(path)


def test_pressure_curve_lut_and_continuous_scale():
    curve = PressureCurve(((0.0, 0.0), (0.5, 0.8), (1.0, 1.0)))
    assert curve(np.array([0.0, 0.25, 0.5, 1.0])) == pytest.approx([0.0, 0.4, 0.8, 1.0], abs=2e-3)
    assert strokes.continuous_scale(np.array([0.0, 1.0]), 6) == pytest.approx([1.0, 6.0])
    with pytest.raises(ValueError):
        PressureCurve(((0.5, 0.0), (0.2, 1.0)))


def test_resample_and_simplify_keep_the_curve():
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    pts, vals = strokes.resample_polyline(xy, np.array([0.0, 1.0, 2.0]), 1.0)
    assert len(pts) == 21 and np.allclose(np.hypot(*np.diff(pts, axis=0).T), 1.0)
    assert vals[10, 0] == pytest.approx(1.0)
    keep = strokes.simplify_polyline(pts, vals)
    assert keep.tolist() == [0, 10, 20]


def _perturbed_placement(seed):
    base = identity_placement(template.default_template())
    rng = np.random.default_rng(seed)
    return Placement(base.template, base.vertices + rng.normal(0, 0.004, base.vertices.shape))


def test_transfer_lands_in_the_same_cells_at_the_same_coordinates():
    source = identity_placement(template.default_template())
    target = _perturbed_placement(3)
    rng = np.random.default_rng(5)
    pts = np.column_stack([rng.uniform(0.3, 0.7, 50), rng.uniform(0.35, 0.9, 50), rng.uniform(0, 1, 50)])
    drawn = StrokeSet([Stroke(pts[:25], id="a"), Stroke(pts[25:], id="b")], placement_to_dict(source))
    moved = strokes.transfer_stroke_set(drawn, source, target)
    assert moved.template["vertices"] == placement_to_dict(target)["vertices"]
    for before, after in zip(drawn.strokes, moved.strokes):
        c0, a0, b0 = uv_to_cell_coords(source, before.points[:, :2])
        c1, a1, b1 = uv_to_cell_coords(target, after.points[:, :2])
        assert np.array_equal(c0, c1)
        np.testing.assert_allclose(a0, a1, atol=1e-9)
        np.testing.assert_allclose(b0, b1, atol=1e-9)
        np.testing.assert_array_equal(before.points[:, 2], after.points[:, 2])
        assert after.id == before.id


def test_mirror_is_an_involution_through_the_template():
    placement = _perturbed_placement(8)
    uv = np.array([[0.40, 0.80], [0.35, 0.6], [0.45, 0.45]])
    mirrored = strokes.mirror_points(uv, placement)
    assert np.all(np.abs(mirrored[:, 0] - (1 - uv[:, 0])) < 0.02)
    np.testing.assert_allclose(strokes.mirror_points(mirrored, placement), uv, atol=1e-9)


# ----------------------------------------------------------------------------- curve editing


def test_editable_points_sample_a_short_curve_and_keep_a_long_one():
    pts = strokes.editable_points(strokes.IDENTITY_CURVE, 5)
    assert pts == ((0.0, 0.0), (0.25, 0.25), (0.5, 0.5), (0.75, 0.75), (1.0, 1.0))
    curve = strokes.PressureCurve(((0.0, 0.0), (0.2, 0.5), (0.4, 0.6), (0.7, 0.7), (0.9, 0.8), (1.0, 1.0)))
    assert strokes.editable_points(curve, 5) == curve.points


def test_move_curve_point_keeps_the_curve_monotone():
    pts = strokes.editable_points(strokes.IDENTITY_CURVE, 5)
    moved = strokes.move_curve_point(pts, 2, 0.9, 0.1)  # past its right neighbour and below its left one
    assert moved[2] == pytest.approx((0.75 - strokes.CURVE_GAP, 0.25))
    ends = strokes.move_curve_point(strokes.move_curve_point(pts, 0, 0.3, 0.2), 4, 0.5, 2.0)
    assert ends[0] == (0.0, 0.2) and ends[4] == (1.0, 1.0)
    curve = strokes.PressureCurve(strokes.move_curve_point(pts, 1, 0.3, 0.45))
    lut = curve.lut()
    assert np.all(np.diff(lut) >= 0)
    assert curve(np.array([0.3]))[0] == pytest.approx(0.45, abs=0.01)
