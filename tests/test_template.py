"""Tests of the face template, its placement and the dual-graph weights (SPEC §3, §12)."""

from __future__ import annotations

import hashlib
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from app.engine import template as T
from app.engine.conventions import pixel_to_uv

LPS_LANDMARKS = Path(__file__).resolve().parent / "data" / "leeperrysmith_uv_landmarks.json"


def _shared_data() -> Path | None:
    for base in (
        Path(__file__).resolve().parents[1].parent / "shared" / "data",
        Path("/work/shared/data"),
    ):
        if base.is_dir():
            return base
    return None


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def _small_template_doc(rows: int = 3, cols: int = 4) -> dict:
    """A regular rows × cols template over [0.2, 0.8]² with anchors inside it."""
    us = np.linspace(0.2, 0.8, cols + 1)
    vs = np.linspace(0.8, 0.2, rows + 1)
    verts = [[[float(u), float(v)] for u in us] for v in vs]
    regions = [["cheek_L"] * cols for _ in range(rows)]
    regions[1][1] = "nose"
    masked = [[lab == "nose" for lab in row] for row in regions]
    anchors = {
        "eye_outer_L": [0.65, 0.65], "eye_inner_L": [0.55, 0.66], "eye_inner_R": [0.45, 0.66],
        "eye_outer_R": [0.35, 0.65], "nose_tip": [0.5, 0.55], "mouth_L": [0.58, 0.4],
        "mouth_R": [0.42, 0.4], "chin": [0.5, 0.28],
    }  # fmt: skip
    return {
        "format": "wrinkle-template", "version": 1, "id": "small-test", "rows": rows,
        "cols": cols, "vertices": verts, "regions": regions, "masked": masked, "anchors": anchors,
    }  # fmt: skip


def _write(path: Path, doc) -> Path:
    path.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return path


@pytest.fixture
def small(tmp_path) -> T.Template:
    return T.load_template(_write(tmp_path / "small.json", _small_template_doc()))


def _perturbed(template: T.Template, amount: float, seed: int = 0) -> T.Placement:
    rng = np.random.default_rng(seed)
    v = np.array(template.vertices)
    step = np.abs(np.diff(v[..., 0], axis=1)).min()
    v = v + rng.uniform(-amount, amount, v.shape) * step
    p = T.Placement(template, v)
    assert p.non_convex_cells().size == 0
    return p


def _cells_near(placement: T.Placement, uv, radius: float) -> set[int]:
    """Cells containing `uv` or any point of a small circle around it."""
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    pts = np.vstack([[uv], np.asarray(uv) + radius * np.stack([np.cos(ang), np.sin(ang)], 1)])
    cell, a, b = T.uv_to_cell_coords(placement, pts)
    inside = (a >= -1e-9) & (a <= 1 + 1e-9) & (b >= -1e-9) & (b <= 1 + 1e-9)
    return {int(c) for c in cell[inside]}


def _regions_near(placement: T.Placement, uv, radius: float = 0.01) -> set[str]:
    regions = placement.template.regions.ravel()
    return {str(regions[c]) for c in _cells_near(placement, uv, radius)}


def _newton_inverse(p, q00, q01, q10, q11):
    """Reference bilinear inversion: plain Newton from the centre."""
    a = b = 0.5
    for _ in range(60):
        pt = (1 - a) * (1 - b) * q00 + a * (1 - b) * q01 + (1 - a) * b * q10 + a * b * q11
        ja = (1 - b) * (q01 - q00) + b * (q11 - q10)
        jb = (1 - a) * (q10 - q00) + a * (q11 - q01)
        det = ja[0] * jb[1] - jb[0] * ja[1]
        if det == 0:
            return math.nan, math.nan
        rx, ry = pt - p
        da = (jb[1] * rx - jb[0] * ry) / det
        db = (-ja[1] * rx + ja[0] * ry) / det
        a, b = a - da, b - db
        if max(abs(da), abs(db)) < 1e-15:
            break
    return a, b


def _point_in_polygon(x, y, poly) -> bool:
    inside = False
    n = len(poly)
    for k in range(n):
        x1, y1 = poly[k]
        x2, y2 = poly[(k + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def _seg_dist(p, a, b) -> float:
    d = b - a
    t = np.clip(np.dot(p - a, d) / np.dot(d, d), 0, 1)
    return float(np.linalg.norm(a + t * d - p))


# --------------------------------------------------------------------------------------
# the default template
# --------------------------------------------------------------------------------------


def test_default_template_loads_and_is_consistent():
    t = T.default_template()
    assert (t.id, t.version) == ("default-v1", 1)
    assert 8 <= t.rows <= 16 and 8 <= t.cols <= 14
    assert t.vertices.shape == (t.rows + 1, t.cols + 1, 2)
    assert t.regions.shape == t.masked.shape == (t.rows, t.cols)
    raw = resources.files("app.engine").joinpath("templates", "default-v1.json").read_bytes()
    assert t.sha256 == hashlib.sha256(raw).hexdigest()
    labels = set(t.regions.ravel())
    assert labels <= set(T.REGIONS) | set(T.MASKED_REGIONS)
    for needed in ("forehead", "glabella", "crowsfeet_L", "crowsfeet_R", "nasolabial_L",
                   "nasolabial_R", "cheek_L", "cheek_R", "chin", "neck", "eye_L", "eye_R",
                   "nose", "mouth"):  # fmt: skip
        assert needed in labels
    assert np.array_equal(t.masked, np.isin(t.regions, T.MASKED_REGIONS))
    assert T.identity_placement(t).non_convex_cells().size == 0
    assert np.all((t.vertices > 0) & (t.vertices < 1))
    # cell ids are row-major, row 0 at the top (largest v)
    cr = t.cell_regions()
    assert len(cr) == t.rows * t.cols
    for r in range(t.rows):
        for c in range(t.cols):
            expect = "masked" if t.masked[r, c] else t.regions[r, c]
            assert cr[r * t.cols + c] == expect
    assert cr[0] != "masked" and t.vertices[0, 0, 1] > t.vertices[-1, 0, 1]
    assert "forehead" in cr[: t.cols] and "neck" in cr[-t.cols :]
    # every region that takes statistics has a reasonable area (a few % of a face at most)
    assert t.masked.sum() < 0.15 * t.n_cells


def test_default_template_is_mirror_symmetric():
    t = T.default_template()
    mirrored = np.array(t.vertices[:, ::-1])
    mirrored[..., 0] = 1.0 - mirrored[..., 0]
    assert np.allclose(mirrored, t.vertices, atol=1e-9)
    swap = {"L": "R", "R": "L"}
    for r in range(t.rows):
        for c in range(t.cols):
            lab = str(t.regions[r, c])
            other = str(t.regions[r, t.cols - 1 - c])
            if lab.endswith(("_L", "_R")):
                assert other == lab[:-1] + swap[lab[-1]]
            else:
                assert other == lab
    for name, (u, v) in t.anchors.items():
        twin = name[:-1] + swap[name[-1]] if name.endswith(("_L", "_R")) else name
        assert t.anchors[twin] == pytest.approx((1.0 - u, v))


def test_anchors_sit_in_cells_of_their_kind():
    t = T.default_template()
    p = T.identity_placement(t)
    a = t.anchors
    assert a["eye_outer_L"][0] > a["eye_inner_L"][0] > a["eye_inner_R"][0] > a["eye_outer_R"][0]
    assert a["mouth_L"][0] > a["mouth_R"][0]
    for side in "LR":
        outer = _regions_near(p, a[f"eye_outer_{side}"])
        inner = _regions_near(p, a[f"eye_inner_{side}"])
        assert f"eye_{side}" in outer and f"crowsfeet_{side}" in outer
        assert f"eye_{side}" in inner and "nose" in inner
        mouth = _regions_near(p, a[f"mouth_{side}"])
        assert "mouth" in mouth and f"nasolabial_{side}" in mouth
    assert _regions_near(p, a["nose_tip"], 1e-3) == {"nose"}
    assert "chin" in _regions_near(p, a["chin"])


def test_regions_are_anatomically_placed():
    t = T.default_template()
    centres = T.identity_placement(t).cell_centres()
    a = t.anchors
    eye_v = max(a["eye_inner_L"][1], a["eye_outer_L"][1])

    def cells(label):
        return centres[t.regions == label]

    assert np.all(cells("forehead")[:, 1] > eye_v + 0.05)
    gl = cells("glabella")
    assert np.all((gl[:, 0] > a["eye_inner_R"][0]) & (gl[:, 0] < a["eye_inner_L"][0]))
    assert np.all(gl[:, 1] > eye_v) and np.all(gl[:, 1] < cells("forehead")[:, 1].min())
    assert np.all(cells("nose")[:, 1] >= a["nose_tip"][1] - 0.02)
    for side, sign in (("L", 1), ("R", -1)):
        cf = cells(f"crowsfeet_{side}")
        assert np.all(sign * (cf[:, 0] - a[f"eye_outer_{side}"][0]) > 0)
        assert np.all(np.abs(cf[:, 1] - a[f"eye_outer_{side}"][1]) < 0.05)
        nl = cells(f"nasolabial_{side}")
        assert np.all((nl[:, 1] < a["nose_tip"][1] + 0.01) & (nl[:, 1] > a[f"mouth_{side}"][1] - 0.03))
        assert np.all(sign * (nl[:, 0] - 0.5) > 0)
        assert np.all(cells(f"brow_{side}")[:, 1] > eye_v)
    assert np.all(cells("upper_lip")[:, 1] > a["mouth_L"][1])
    assert np.all(cells("lower_lip")[:, 1] < a["mouth_L"][1])
    assert np.all(cells("neck")[:, 1] < a["chin"][1])


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(version=2), "version 2"),
        (lambda d: d.update(format="something"), "not a template file"),
        (lambda d: d.update(rows=4), "\"vertices\" has shape"),
        (lambda d: d["vertices"][1].pop(), "\"vertices\""),
        (lambda d: d["regions"].pop(), "\"regions\""),
        (lambda d: d["masked"][0].__setitem__(0, 1), "\"masked\""),
        (lambda d: d["masked"][1].__setitem__(1, False), "labelled nose but not masked"),
        (lambda d: d["anchors"].pop("chin"), "'chin' is missing"),
        (lambda d: d["anchors"].update(chin="x"), "'chin'"),
        (lambda d: d["vertices"][1].__setitem__(1, [0.9, 0.1]), "folded"),
        (lambda d: d.update(id=""), "\"id\""),
    ],
)
def test_bad_template_files_are_refused_with_a_clear_message(tmp_path, edit, message):
    doc = _small_template_doc()
    edit(doc)
    path = _write(tmp_path / "bad_template.json", doc)
    with pytest.raises(T.TemplateError) as exc:
        T.load_template(path)
    assert "bad_template.json" in str(exc.value) and message in str(exc.value)


def test_template_file_that_is_not_json(tmp_path):
    with pytest.raises(T.TemplateError, match=r"broken\.json: not a valid JSON"):
        T.load_template(_write(tmp_path / "broken.json", "{ nope"))
    with pytest.raises(T.TemplateError, match="cannot read"):
        T.load_template(tmp_path / "absent.json")


# --------------------------------------------------------------------------------------
# placement
# --------------------------------------------------------------------------------------


def _similar_landmarks(t: T.Template, seed: int, noise: float) -> dict:
    rng = np.random.default_rng(seed)
    ang, s = rng.uniform(-0.2, 0.2), rng.uniform(0.8, 1.2)
    rot = s * np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    pts = (t.anchor_array() - 0.5) @ rot.T + 0.5 + rng.uniform(-0.03, 0.03, 2)
    pts = pts + rng.normal(0.0, noise, pts.shape)
    return dict(zip(T.LANDMARK_NAMES, pts))


@pytest.mark.parametrize("seed", range(5))
def test_tps_placement_maps_anchors_exactly(seed):
    t = T.default_template()
    lms = _similar_landmarks(t, seed, noise=0.006)
    warp = T.fit_anchor_warp(t, lms)
    assert warp.method == "tps" and warp.regularization == 0.0
    target = np.stack([lms[n] for n in T.LANDMARK_NAMES])
    assert np.allclose(warp(t.anchor_array()), target, atol=1e-12)
    p = T.place_template(t, lms)
    assert p.fit_info["max_anchor_error"] < 1e-12
    assert np.allclose(p.vertices, warp(t.vertices))
    assert p.non_convex_cells().size == 0
    # the anchors' bilinear coordinates carried to the placement land near the landmarks
    cell, a, b = T.uv_to_cell_coords(T.identity_placement(t), t.anchor_array())
    assert np.abs(T.cell_coords_to_uv(p, cell, a, b) - target).max() < 0.01


def test_placement_on_the_anchors_is_the_identity_and_affine_stays_affine():
    t = T.default_template()
    assert np.allclose(T.place_template(t, t.anchors).vertices, t.vertices, atol=1e-12)
    ident = T.identity_placement(t)
    assert np.array_equal(ident.vertices, t.vertices) and ident.template is t
    m = np.array([[1.1, 0.15], [-0.05, 0.9]])
    off = np.array([0.02, -0.03])
    lms = {n: m @ np.asarray(q) + off for n, q in t.anchors.items()}
    p = T.place_template(t, lms)
    assert np.allclose(p.vertices, t.vertices @ m.T + off, atol=1e-10)


def test_wild_landmarks_are_regularized_and_mirrored_ones_refused():
    t = T.default_template()
    lms = {n: np.array(q) for n, q in t.anchors.items()}
    lms["chin"] = lms["chin"] + [0.0, 0.14]  # chin above the mouth: a TPS would fold the grid
    p = T.place_template(t, lms)
    assert p.fit_info["method"] == "affine" or p.fit_info["regularization"] > 0
    assert p.non_convex_cells().size == 0
    mirrored = {n: (1.0 - q[0], q[1]) for n, q in t.anchors.items()}
    with pytest.raises(T.LandmarkError, match="mirrored"):
        T.place_template(t, mirrored)
    with pytest.raises(T.LandmarkError, match="expected 2D"):
        T.place_template(t, {n: (q[0], q[1], 0.0) for n, q in t.anchors.items()})


def test_with_vertex_returns_a_new_placement():
    t = T.default_template()
    p = T.identity_placement(t)
    q = p.with_vertex(3, 4, (0.41, 0.77))
    assert np.array_equal(p.vertices, t.vertices)
    assert tuple(q.vertices[3, 4]) == (0.41, 0.77)
    assert np.count_nonzero(np.any(q.vertices != p.vertices, axis=-1)) == 1
    with pytest.raises(IndexError):
        p.with_vertex(t.rows + 1, 0, (0.5, 0.5))
    with pytest.raises(T.PlacementError):
        p.with_vertex(0, 0, (math.nan, 0.5))


def test_placement_save_load_round_trip(tmp_path):
    t = T.default_template()
    p = _perturbed(t, 0.2)
    d = T.placement_to_dict(p)
    assert d["id"] == "default-v1" and d["sha256"] == t.sha256
    assert len(d["vertices"]) == (t.rows + 1) * (t.cols + 1)
    assert d["vertices"][1] == list(p.vertices[0, 1])  # flattened row-major
    json.dumps(d)
    path = tmp_path / "face.placement.json"
    T.save_placement(p, path)
    q = T.load_placement(path)
    assert q.template is t and np.array_equal(q.vertices, p.vertices)
    # the stroke-set form {"id", "vertices"} without sha256 is accepted too
    q2 = T.placement_from_dict({"id": "default-v1", "vertices": d["vertices"]})
    assert np.array_equal(q2.vertices, p.vertices)
    assert not list(tmp_path.glob(".*tmp*"))


def test_bad_placement_files(tmp_path, small):
    t = T.default_template()
    good = T.placement_to_dict(T.identity_placement(t))

    def load(name, doc, template=None):
        path = _write(tmp_path / name, doc)
        return T.load_placement(path, template)

    with pytest.raises(T.PlacementError, match=r"short\.json: .*vertices, template 'default-v1'"):
        load("short.json", {**good, "vertices": good["vertices"][:-1]})
    bad = [list(v) for v in good["vertices"]]
    bad[5] = [float("nan"), 0.5]
    with pytest.raises(T.PlacementError, match=r"nan\.json: vertex 5 is not finite"):
        load("nan.json", json.dumps({**good, "vertices": bad}))
    with pytest.raises(T.PlacementError, match=r"other\.json: .*'default-v1', not 'small-test'"):
        load("other.json", good, small)
    with pytest.raises(T.PlacementError, match="not built in"):
        load("unknown.json", {**good, "id": "mystery-v9"})
    with pytest.raises(T.PlacementError, match="newer"):
        load("future.json", {"format": "wrinkle-placement", "version": 9, **good})
    with pytest.raises(T.PlacementError, match=r"garbage\.json: not valid JSON"):
        load("garbage.json", "[1, 2")
    with pytest.raises(T.PlacementError, match="pair of numbers"):
        load("strings.json", {**good, "vertices": [["a", "b"]] * len(good["vertices"])})
    with pytest.warns(UserWarning, match="sha256"):
        load("edited.json", {**good, "sha256": "0" * 64})


# --------------------------------------------------------------------------------------
# maps: cell index, dual graph, bilinear coordinates
# --------------------------------------------------------------------------------------


def test_cell_index_map_matches_point_in_polygon(small):
    n = 48
    p = _perturbed(small, 0.25, seed=3)
    cim = T.cell_index_map(p, n)
    assert cim.dtype == np.int32 and cim.shape == (n, n)
    v = p.vertices
    u, vv = pixel_to_uv(*np.mgrid[0:n, 0:n], n)
    checked = 0
    for r in range(n):
        for c in range(n):
            pt = np.array([u[r, c], vv[r, c]])
            expect, near_edge = -1, False
            for cr in range(small.rows):
                for cc in range(small.cols):
                    poly = [v[cr, cc], v[cr, cc + 1], v[cr + 1, cc + 1], v[cr + 1, cc]]
                    if min(_seg_dist(pt, poly[k], poly[(k + 1) % 4]) for k in range(4)) < 1e-9:
                        near_edge = True
                    if _point_in_polygon(pt[0], pt[1], poly):
                        expect = cr * small.cols + cc
            if not near_edge:
                assert cim[r, c] == expect, (r, c)
                checked += 1
    assert checked > 0.95 * n * n
    assert (cim == -1).any() and set(np.unique(cim[cim >= 0])) == set(range(small.n_cells))
    assert small.masked.ravel()[4 + 1]  # the masked "nose" cell keeps its id in the map
    assert (cim == 5).any()


def _reference_dual(p: T.Placement, n: int):
    """Slow, plainly written SPEC §3 dual-graph weights: {id: weight} per pixel or None."""
    t = p.template
    cen = np.zeros((t.rows, t.cols, 2))
    for r in range(t.rows):
        for c in range(t.cols):
            cen[r, c] = (p.vertices[r, c] + p.vertices[r, c + 1] + p.vertices[r + 1, c]
                         + p.vertices[r + 1, c + 1]) / 4  # fmt: skip
    ext = np.zeros((t.rows + 2, t.cols + 2, 2))
    ext[1:-1, 1:-1] = cen
    ext[0, 1:-1] = 2 * cen[0] - cen[1]
    ext[-1, 1:-1] = 2 * cen[-1] - cen[-2]
    ext[:, 0] = 2 * ext[:, 1] - ext[:, 2]
    ext[:, -1] = 2 * ext[:, -2] - ext[:, -3]
    ids = np.zeros((t.rows + 2, t.cols + 2), dtype=int)
    for r in range(t.rows + 2):
        for c in range(t.cols + 2):
            ids[r, c] = min(max(r - 1, 0), t.rows - 1) * t.cols + min(max(c - 1, 0), t.cols - 1)
    out = {}
    for row in range(n):
        for col in range(n):
            pt = np.array([(col + 0.5) / n, 1 - (row + 0.5) / n])
            for q in range(t.rows + 1):
                for s in range(t.cols + 1):
                    quad = np.array([ext[q, s], ext[q, s + 1], ext[q + 1, s], ext[q + 1, s + 1]])
                    if np.any(pt < quad.min(0) - 1e-9) or np.any(pt > quad.max(0) + 1e-9):
                        continue
                    a, b = _newton_inverse(pt, ext[q, s], ext[q, s + 1], ext[q + 1, s],
                                           ext[q + 1, s + 1])  # fmt: skip
                    if -1e-9 <= a <= 1 + 1e-9 and -1e-9 <= b <= 1 + 1e-9:
                        w = {}
                        for cid, wt in ((ids[q, s], (1 - a) * (1 - b)), (ids[q, s + 1], a * (1 - b)),
                                        (ids[q + 1, s], (1 - a) * b), (ids[q + 1, s + 1], a * b)):
                            w[cid] = w.get(cid, 0.0) + wt  # fmt: skip
                        out[row, col] = w
                        break
                else:
                    continue
                break
    return out


def test_dual_graph_weights_match_slow_reference(small):
    n = 48
    p = _perturbed(small, 0.25, seed=1)
    ids, w = T.dual_graph_weights(p, n)
    assert ids.dtype == np.int16 and w.dtype == np.float32
    assert ids.shape == w.shape == (n, n, 4)
    ref = _reference_dual(p, n)
    assert len(ref) > 0.5 * n * n
    for r in range(n):
        for c in range(n):
            if (r, c) not in ref:
                assert np.all(ids[r, c] == -1) and np.all(w[r, c] == 0), (r, c)
                continue
            got = {}
            for k in range(4):
                got[int(ids[r, c, k])] = got.get(int(ids[r, c, k]), 0.0) + float(w[r, c, k])
            keys = {k for k, x in got.items() if x > 1e-6} | {k for k, x in ref[r, c].items() if x > 1e-6}
            for k in keys:
                assert got.get(k, 0.0) == pytest.approx(ref[r, c].get(k, 0.0), abs=2e-6), (r, c, k)


def test_dual_graph_weights_properties(small):
    n = 64
    p = _perturbed(small, 0.3, seed=2)
    ids, w, quad = T.dual_graph_weights(p, n, return_quad=True)
    inside = quad >= 0
    assert inside.sum() > 0.5 * n * n
    assert np.all((ids[inside] >= 0) & (ids[inside] < small.n_cells))
    assert np.allclose(w[inside].sum(-1), 1.0, atol=1e-6)
    assert np.all(w >= 0) and np.all(w[~inside] == 0) and np.all(ids[~inside] == -1)
    # every pixel inside the template is inside the extended dual graph
    assert np.all(inside[T.cell_index_map(p, n) >= 0])
    # bilinear invariance: the weights reproduce the pixel's position from the nodes
    nodes, node_ids = T.extended_dual_graph(p)
    q, s = np.divmod(quad[inside], small.cols + 1)
    corners = np.stack([nodes[q, s], nodes[q, s + 1], nodes[q + 1, s], nodes[q + 1, s + 1]], 1)
    pos = (w[inside][..., None] * corners).sum(1)
    u, v = pixel_to_uv(*np.nonzero(inside), n)
    assert np.abs(pos - np.stack([u, v], -1)).max() < 1e-6
    assert np.array_equal(
        ids[inside],
        np.stack([node_ids[q, s], node_ids[q, s + 1], node_ids[q + 1, s], node_ids[q + 1, s + 1]], 1),
    )
    # the point query agrees with the per-pixel map
    pts = np.stack([u, v], -1)
    pid, pw = T.dual_weights_at(p, pts)
    assert np.array_equal(pid, ids[inside]) and np.allclose(pw, w[inside], atol=1e-6)


def test_dual_weights_are_one_at_cell_centres(small):
    p = _perturbed(small, 0.3, seed=4)
    centres = p.cell_centres().reshape(-1, 2)
    ids, w = T.dual_weights_at(p, centres)
    for cell in range(small.n_cells):
        assert w[cell][ids[cell] == cell].sum() == pytest.approx(1.0, abs=1e-6)
    # on the pixel map: a regular grid whose cell centres are pixel centres
    n = 40
    # cells 8 px wide with corners at pixel centres, so the cell centres are pixel centres
    verts = np.array(small.vertices)
    verts[..., 0] = (4.5 + 8 * np.arange(small.cols + 1)[None, :]) / n
    verts[..., 1] = 1 - (4.5 + 8 * np.arange(small.rows + 1)[:, None]) / n
    grid = T.Placement(small, verts)
    ids, w = T.dual_graph_weights(grid, n)
    for r in range(small.rows):
        for c in range(small.cols):
            cu, cv = grid.cell_centres()[r, c]
            row, col = round((1 - cv) * n - 0.5), round(cu * n - 0.5)
            assert pixel_to_uv(row, col, n) == pytest.approx((cu, cv))
            cell = r * small.cols + c
            assert w[row, col][ids[row, col] == cell].sum() == pytest.approx(1.0, abs=1e-6)


def test_dual_graph_weights_on_default_template_cover_the_face():
    t = T.default_template()
    p = T.place_template(t, T.read_landmarks(LPS_LANDMARKS))
    ids, w = T.dual_graph_weights(p, 256)
    cim = T.cell_index_map(p, 256)
    assert np.all(ids[cim >= 0, 0] >= 0)
    assert np.allclose(w[ids[..., 0] >= 0].sum(-1), 1.0, atol=1e-6)


def test_uv_to_cell_coords_round_trip_and_transfer(small):
    p = _perturbed(small, 0.25, seed=5)
    rng = np.random.default_rng(0)
    inside_pts = T.cell_coords_to_uv(
        p, rng.integers(0, small.n_cells, 300), rng.uniform(0, 1, 300), rng.uniform(0, 1, 300)
    )
    outside_pts = rng.uniform(0.0, 1.0, (300, 2))
    for pts in (inside_pts, outside_pts):
        cell, a, b = T.uv_to_cell_coords(p, pts)
        assert np.abs(T.cell_coords_to_uv(p, cell, a, b) - pts).max() < 1e-10
    cell, a, b = T.uv_to_cell_coords(p, inside_pts)
    assert np.all((a > -1e-9) & (a < 1 + 1e-9) & (b > -1e-9) & (b < 1 + 1e-9))
    cim = T.cell_index_map(p, 64)
    # points outside every cell: nearest cell, coordinates extrapolated
    cell_o, a_o, b_o = T.uv_to_cell_coords(p, np.array([[0.05, 0.5], [0.5, 0.95]]))
    assert (a_o[0] < 0) and (b_o[1] < 0)
    assert cell_o[0] % small.cols == 0 and cell_o[1] // small.cols == 0
    # transfer to another placement keeps the cell and (a, b)
    q = _perturbed(small, 0.25, seed=6)
    moved = T.cell_coords_to_uv(q, cell, a, b)
    cell2, a2, b2 = T.uv_to_cell_coords(q, moved)
    assert np.array_equal(cell2, cell)
    assert np.allclose(a2, a, atol=1e-9) and np.allclose(b2, b, atol=1e-9)
    assert cim.max() == small.n_cells - 1


# --------------------------------------------------------------------------------------
# landmarks files
# --------------------------------------------------------------------------------------


def _lm_doc(dim: int = 3) -> dict:
    base = {
        "eye_outer_L": [3.0, 2.0, 0.0], "eye_inner_L": [1.0, 2.1, 0.5], "eye_inner_R": [-1.0, 2.1, 0.5],
        "eye_outer_R": [-3.0, 2.0, 0.0], "nose_tip": [0.0, 0.0, 2.0], "mouth_L": [1.5, -2.0, 0.8],
        "mouth_R": [-1.5, -2.0, 0.8], "chin": [0.0, -4.0, 0.6],
    }  # fmt: skip
    return {k: v[:dim] for k, v in base.items()}


def test_read_landmarks_valid_files(tmp_path):
    for dim in (2, 3):
        got = T.read_landmarks(_write(tmp_path / f"lm{dim}.json", {**_lm_doc(dim), "note": "x"}))
        assert set(got) == set(T.LANDMARK_NAMES)
        assert all(v.shape == (dim,) and v.dtype == np.float64 for v in got.values())
    lps = T.read_landmarks(LPS_LANDMARKS)
    assert lps["eye_outer_L"][0] > lps["eye_outer_R"][0] and lps["chin"][1] < lps["nose_tip"][1]


def _nan_chin(d):
    d["chin"] = [float("nan"), 1.0, 2.0]


def _collinear(d):
    for i, k in enumerate(d):
        d[k] = [float(i), 2.0 * i, -float(i)]


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("chin"), "face.json: landmark 'chin' is missing"),
        (_collinear, "face.json: landmarks are collinear"),
        (lambda d: d.update(chin=[1.0, 2.0]), "face.json: landmarks mix 2D and 3D points"),
        (lambda d: d.update(nose_tip=[1.0]), "face.json: landmark 'nose_tip' has 1 coordinates"),
        (lambda d: d.update(nose_tip="tip"), "face.json: landmark 'nose_tip' must be a list"),
        (lambda d: d.update(nose_tip=[1, "a", 2]), "face.json: landmark 'nose_tip' must hold numbers"),
        (lambda d: [d.__setitem__(k, [1.0, 1.0, 1.0]) for k in d], "at the same point"),
    ],
)
def test_read_landmarks_errors(tmp_path, edit, message):
    doc = _lm_doc(3)
    edit(doc)
    with pytest.raises(T.LandmarkError) as exc:
        T.read_landmarks(_write(tmp_path / "face.json", doc))
    assert message in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_read_landmarks_nan_and_bad_json(tmp_path):
    doc = _lm_doc(3)
    _nan_chin(doc)
    with pytest.raises(T.LandmarkError, match="face.json: landmark 'chin' is not finite"):
        T.read_landmarks(_write(tmp_path / "face.json", json.dumps(doc)))
    with pytest.raises(T.LandmarkError, match="face.json: not valid JSON"):
        T.read_landmarks(_write(tmp_path / "face.json", "{"))
    with pytest.raises(T.LandmarkError, match="face.json: landmarks must be a JSON object"):
        T.read_landmarks(_write(tmp_path / "face.json", "[1, 2]"))
    with pytest.raises(T.LandmarkError, match="cannot read"):
        T.read_landmarks(tmp_path / "missing.json")
    collinear_2d = {k: [0.1 * i, 0.2 * i] for i, k in enumerate(T.LANDMARK_NAMES)}
    with pytest.raises(T.LandmarkError, match="collinear"):
        T.read_landmarks(_write(tmp_path / "face.json", collinear_2d))


# --------------------------------------------------------------------------------------
# the Lee Perry-Smith head (UV landmarks in tests/data; images in ../shared/data)
# --------------------------------------------------------------------------------------


def test_lps_landmarks_fall_into_the_right_cells():
    t = T.default_template()
    lms = T.read_landmarks(LPS_LANDMARKS)
    p = T.place_template(t, lms)
    assert p.fit_info["method"] == "tps" and p.fit_info["max_anchor_error"] < 1e-9
    assert p.non_convex_cells().size == 0
    for side in "LR":
        assert f"eye_{side}" in _regions_near(p, lms[f"eye_outer_{side}"], 0.008)
        assert f"eye_{side}" in _regions_near(p, lms[f"eye_inner_{side}"], 0.008)
        assert "mouth" in _regions_near(p, lms[f"mouth_{side}"], 0.008)
    assert "nose" in _regions_near(p, lms["nose_tip"], 0.005)
    assert "chin" in _regions_near(p, lms["chin"], 0.01)


@pytest.mark.realdata
def test_lps_placed_template_matches_the_albedo():
    data = _shared_data()
    if data is None or not (data / "leeperrysmith" / "Map-COL.jpg").is_file():
        pytest.skip("needs ../shared/data/leeperrysmith/Map-COL.jpg (the shared face data)")
    from PIL import Image

    img = np.asarray(Image.open(data / "leeperrysmith" / "Map-COL.jpg").convert("RGB"), float)
    n = img.shape[0]
    t = T.default_template()
    p = T.place_template(t, T.read_landmarks(LPS_LANDMARKS))
    cim = T.cell_index_map(p, n)
    regions = np.where(cim >= 0, t.regions.ravel()[np.clip(cim, 0, None)], "")
    redness = img[..., 0] - img[..., 1]
    grey = img.mean(-1)

    def mean(values, *labels):
        return values[np.isin(regions, labels)].mean()

    # the mouth cells hold the red lips; the brow cells the dark eyebrows
    assert mean(redness, "mouth") > mean(redness, "upper_lip", "lower_lip", "chin") + 15
    assert mean(grey, "brow_L", "brow_R") < mean(grey, "forehead") - 15
    assert mean(grey, "glabella") > mean(grey, "brow_L", "brow_R") + 8


def test_region_at_matches_point_in_polygon(tmp_path):
    doc = _small_template_doc()
    doc["regions"] = [[T.REGIONS[r * 4 + c] if (r, c) != (1, 1) else "nose" for c in range(4)] for r in range(3)]
    small = T.load_template(_write(tmp_path / "labelled.json", doc))
    p = _perturbed(small, 0.25, seed=5)
    v = p.vertices
    names = small.cell_regions()
    rng = np.random.default_rng(7)
    checked, seen = 0, set()
    for pt in rng.uniform(0.1, 0.9, (400, 2)):
        expect, near_edge = None, False
        for cr in range(small.rows):
            for cc in range(small.cols):
                poly = [v[cr, cc], v[cr, cc + 1], v[cr + 1, cc + 1], v[cr + 1, cc]]
                near_edge |= min(_seg_dist(pt, poly[k], poly[(k + 1) % 4]) for k in range(4)) < 1e-9
                if _point_in_polygon(pt[0], pt[1], poly):
                    expect = names[cr * small.cols + cc]
        if not near_edge:
            assert T.region_at(p, pt) == expect, pt
            checked, seen = checked + 1, seen | {expect}
    assert checked > 390 and {None, T.MASKED_CELL} < seen and len(seen) > 8
    assert T.region_at(p, v[1:3, 1:3].reshape(-1, 2).mean(0)) in names
    assert T.region_at(p, (0.02, 0.98)) is None


def test_region_at_on_the_default_template():
    t = T.default_template()
    p = T.identity_placement(t)
    centres = p.cell_centres().reshape(-1, 2)
    assert [T.region_at(p, c) for c in centres] == t.cell_regions()
    assert T.MASKED_CELL in {T.region_at(p, c) for c in centres}
    with pytest.raises(ValueError, match="finite"):
        T.region_at(p, (math.nan, 0.5))
