"""Placing the template (paper §4.1): the thin-plate spline maps the anchors exactly, wild
landmarks are regularized and mirrored ones refused, vertices are edited and grabbed, placement
files round-trip and bad ones are refused; on Lee Perry-Smith the placed cells match the face."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from app.engine.cells import cell_coords_to_uv, cell_index_map, uv_to_cell_coords
from app.engine.landmarks import LANDMARK_NAMES, LandmarkError, read_landmarks
from app.engine.placement import (
    PlacementError,
    fit_anchor_warp,
    identity_placement,
    load_placement,
    nearest_vertex,
    place_template,
    placement_from_dict,
    placement_to_dict,
    save_placement,
)
from app.engine.template import Template, default_template
from tests.conftest import LPS_UV, perturbed_placement, regions_near, write_file


def _shared_data() -> Path | None:
    for base in (
        Path(__file__).resolve().parents[1].parent / "shared" / "data",
        Path("/work/shared/data"),
    ):
        if base.is_dir():
            return base
    return None


def _similar_landmarks(t: Template, seed: int, noise: float) -> dict:
    rng = np.random.default_rng(seed)
    ang, s = rng.uniform(-0.2, 0.2), rng.uniform(0.8, 1.2)
    rot = s * np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    pts = (t.anchor_array() - 0.5) @ rot.T + 0.5 + rng.uniform(-0.03, 0.03, 2)
    pts = pts + rng.normal(0.0, noise, pts.shape)
    return dict(zip(LANDMARK_NAMES, pts))


@pytest.mark.parametrize("seed", range(5))
def test_tps_placement_maps_anchors_exactly(seed):
    t = default_template()
    lms = _similar_landmarks(t, seed, noise=0.006)
    warp = fit_anchor_warp(t, lms)
    assert warp.method == "tps" and warp.regularization == 0.0
    target = np.stack([lms[n] for n in LANDMARK_NAMES])
    assert np.allclose(warp(t.anchor_array()), target, atol=1e-12)
    p = place_template(t, lms)
    assert p.fit_info["max_anchor_error"] < 1e-12
    assert np.allclose(p.vertices, warp(t.vertices))
    assert p.non_convex_cells().size == 0
    # the anchors' bilinear coordinates carried to the placement land near the landmarks
    cell, a, b = uv_to_cell_coords(identity_placement(t), t.anchor_array())
    assert np.abs(cell_coords_to_uv(p, cell, a, b) - target).max() < 0.01


def test_placement_on_the_anchors_is_the_identity_and_affine_stays_affine():
    t = default_template()
    assert np.allclose(place_template(t, t.anchors).vertices, t.vertices, atol=1e-12)
    ident = identity_placement(t)
    assert np.array_equal(ident.vertices, t.vertices) and ident.template is t
    m = np.array([[1.1, 0.15], [-0.05, 0.9]])
    off = np.array([0.02, -0.03])
    lms = {n: m @ np.asarray(q) + off for n, q in t.anchors.items()}
    p = place_template(t, lms)
    assert np.allclose(p.vertices, t.vertices @ m.T + off, atol=1e-10)


def test_wild_landmarks_are_regularized_and_mirrored_ones_refused():
    t = default_template()
    lms = {n: np.array(q) for n, q in t.anchors.items()}
    lms["chin"] = lms["chin"] + [0.0, 0.14]  # chin above the mouth: a TPS would fold the grid
    p = place_template(t, lms)
    assert p.fit_info["method"] == "affine" or p.fit_info["regularization"] > 0
    assert p.non_convex_cells().size == 0
    mirrored = {n: (1.0 - q[0], q[1]) for n, q in t.anchors.items()}
    with pytest.raises(LandmarkError, match="mirrored"):
        place_template(t, mirrored)
    with pytest.raises(LandmarkError, match="expected 2D"):
        place_template(t, {n: (q[0], q[1], 0.0) for n, q in t.anchors.items()})


def test_with_vertex_returns_a_new_placement():
    t = default_template()
    p = identity_placement(t)
    q = p.with_vertex(3, 4, (0.41, 0.77))
    assert np.array_equal(p.vertices, t.vertices)
    assert tuple(q.vertices[3, 4]) == (0.41, 0.77)
    assert np.count_nonzero(np.any(q.vertices != p.vertices, axis=-1)) == 1
    with pytest.raises(IndexError):
        p.with_vertex(t.rows + 1, 0, (0.5, 0.5))
    with pytest.raises(PlacementError):
        p.with_vertex(0, 0, (math.nan, 0.5))


def test_nearest_vertex_grabs_within_the_radius_only():
    placement = identity_placement(default_template())
    v = placement.vertices
    assert nearest_vertex(placement, v[4, 7] + [0.003, -0.002], 0.005) == (4, 7)
    assert nearest_vertex(placement, v[4, 7] + [0.003, -0.002], 0.002) is None
    d = np.sqrt(((v - (0.41, 0.62)) ** 2).sum(-1))  # plain reference: argmin over all vertices
    expected = np.unravel_index(np.argmin(d), d.shape)
    assert nearest_vertex(placement, (0.41, 0.62), 1.0) == tuple(int(x) for x in expected)


# ----------------------------------------------------------------------------- placement files


def test_placement_save_load_round_trip(tmp_path):
    t = default_template()
    p = perturbed_placement(t, 0.2)
    d = placement_to_dict(p)
    assert d["id"] == "default-v1" and d["sha256"] == t.sha256
    assert len(d["vertices"]) == (t.rows + 1) * (t.cols + 1)
    assert d["vertices"][1] == list(p.vertices[0, 1])  # flattened row-major
    json.dumps(d)
    path = tmp_path / "face.placement.json"
    save_placement(p, path)
    q = load_placement(path)
    assert q.template is t and np.array_equal(q.vertices, p.vertices)
    # the stroke-set form {"id", "vertices"} without sha256 is accepted too
    q2 = placement_from_dict({"id": "default-v1", "vertices": d["vertices"]})
    assert np.array_equal(q2.vertices, p.vertices)
    assert not list(tmp_path.glob(".*tmp*"))


def test_bad_placement_files(tmp_path, small_template):
    t = default_template()
    good = placement_to_dict(identity_placement(t))

    def load(name, doc, template=None):
        path = write_file(tmp_path / name, doc)
        return load_placement(path, template)

    with pytest.raises(PlacementError, match=r"short\.json: .*vertices, template 'default-v1'"):
        load("short.json", {**good, "vertices": good["vertices"][:-1]})
    bad = [list(v) for v in good["vertices"]]
    bad[5] = [float("nan"), 0.5]
    with pytest.raises(PlacementError, match=r"nan\.json: vertex 5 is not finite"):
        load("nan.json", json.dumps({**good, "vertices": bad}))
    with pytest.raises(PlacementError, match=r"other\.json: .*'default-v1', not 'small-test'"):
        load("other.json", good, small_template)
    with pytest.raises(PlacementError, match="not built in"):
        load("unknown.json", {**good, "id": "mystery-v9"})
    with pytest.raises(PlacementError, match="newer"):
        load("future.json", {"format": "wrinkle-placement", "version": 9, **good})
    with pytest.raises(PlacementError, match=r"garbage\.json: not valid JSON"):
        load("garbage.json", "[1, 2")
    with pytest.raises(PlacementError, match="pair of numbers"):
        load("strings.json", {**good, "vertices": [["a", "b"]] * len(good["vertices"])})
    with pytest.warns(UserWarning, match="sha256"):
        load("edited.json", {**good, "sha256": "0" * 64})


# ----------------------------------------------------------------------------- the Lee Perry-Smith head


def test_lps_landmarks_fall_into_the_right_cells():
    t = default_template()
    lms = read_landmarks(LPS_UV)
    p = place_template(t, lms)
    assert p.fit_info["method"] == "tps" and p.fit_info["max_anchor_error"] < 1e-9
    assert p.non_convex_cells().size == 0
    for side in "LR":
        assert f"eye_{side}" in regions_near(p, lms[f"eye_outer_{side}"], 0.008)
        assert f"eye_{side}" in regions_near(p, lms[f"eye_inner_{side}"], 0.008)
        assert "mouth" in regions_near(p, lms[f"mouth_{side}"], 0.008)
    assert "nose" in regions_near(p, lms["nose_tip"], 0.005)
    assert "chin" in regions_near(p, lms["chin"], 0.01)


@pytest.mark.realdata
def test_lps_placed_template_matches_the_albedo():
    data = _shared_data()
    if data is None or not (data / "leeperrysmith" / "Map-COL.jpg").is_file():
        pytest.skip("needs ../shared/data/leeperrysmith/Map-COL.jpg (the shared face data)")
    from PIL import Image

    img = np.asarray(Image.open(data / "leeperrysmith" / "Map-COL.jpg").convert("RGB"), float)
    n = img.shape[0]
    t = default_template()
    p = place_template(t, read_landmarks(LPS_UV))
    cim = cell_index_map(p, n)
    regions = np.where(cim >= 0, t.regions.ravel()[np.clip(cim, 0, None)], "")
    redness = img[..., 0] - img[..., 1]
    grey = img.mean(-1)

    def mean(values, *labels):
        return values[np.isin(regions, labels)].mean()

    # the mouth cells hold the red lips; the brow cells the dark eyebrows
    assert mean(redness, "mouth") > mean(redness, "upper_lip", "lower_lip", "chin") + 15
    assert mean(grey, "brow_L", "brow_R") < mean(grey, "forehead") - 15
    assert mean(grey, "glabella") > mean(grey, "brow_L", "brow_R") + 8
