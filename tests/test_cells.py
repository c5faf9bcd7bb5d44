"""Cells of a placed template on the map: the cell index map and region lookups against point in
polygon, the extended dual-graph weights against a slow plainly written reference, and UV ↔
in-cell coordinates round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.engine.cells import (
    cell_coords_to_uv,
    cell_index_map,
    dual_graph_weights,
    dual_weights_at,
    extended_dual_graph,
    region_at,
    uv_to_cell_coords,
)
from app.engine.conventions import pixel_to_uv
from app.engine.landmarks import read_landmarks
from app.engine.placement import Placement, identity_placement, place_template
from app.engine.template import MASKED_CELL, REGIONS, default_template, load_template
from tests.conftest import (
    LPS_UV,
    perturbed_placement,
    point_in_polygon,
    segment_distance,
    small_template_doc,
    write_file,
)


def test_cell_index_map_matches_point_in_polygon(small_template):
    n = 48
    p = perturbed_placement(small_template, 0.25, seed=3)
    cim = cell_index_map(p, n)
    assert cim.dtype == np.int32 and cim.shape == (n, n)
    v = p.vertices
    u, vv = pixel_to_uv(*np.mgrid[0:n, 0:n], n)
    checked = 0
    for r in range(n):
        for c in range(n):
            pt = np.array([u[r, c], vv[r, c]])
            expect, near_edge = -1, False
            for cr in range(small_template.rows):
                for cc in range(small_template.cols):
                    poly = [v[cr, cc], v[cr, cc + 1], v[cr + 1, cc + 1], v[cr + 1, cc]]
                    if min(segment_distance(pt, poly[k], poly[(k + 1) % 4]) for k in range(4)) < 1e-9:
                        near_edge = True
                    if point_in_polygon(pt[0], pt[1], poly):
                        expect = cr * small_template.cols + cc
            if not near_edge:
                assert cim[r, c] == expect, (r, c)
                checked += 1
    assert checked > 0.95 * n * n
    assert (cim == -1).any() and set(np.unique(cim[cim >= 0])) == set(range(small_template.n_cells))
    assert small_template.masked.ravel()[4 + 1]  # the masked "nose" cell keeps its id in the map
    assert (cim == 5).any()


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


def _reference_dual(p: Placement, n: int):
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


def test_dual_graph_weights_match_slow_reference(small_template):
    n = 48
    p = perturbed_placement(small_template, 0.25, seed=1)
    ids, w = dual_graph_weights(p, n)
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


def test_dual_graph_weights_properties(small_template):
    n = 64
    p = perturbed_placement(small_template, 0.3, seed=2)
    ids, w, quad = dual_graph_weights(p, n, return_quad=True)
    inside = quad >= 0
    assert inside.sum() > 0.5 * n * n
    assert np.all((ids[inside] >= 0) & (ids[inside] < small_template.n_cells))
    assert np.allclose(w[inside].sum(-1), 1.0, atol=1e-6)
    assert np.all(w >= 0) and np.all(w[~inside] == 0) and np.all(ids[~inside] == -1)
    # every pixel inside the template is inside the extended dual graph
    assert np.all(inside[cell_index_map(p, n) >= 0])
    # bilinear invariance: the weights reproduce the pixel's position from the nodes
    nodes, node_ids = extended_dual_graph(p)
    q, s = np.divmod(quad[inside], small_template.cols + 1)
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
    pid, pw = dual_weights_at(p, pts)
    assert np.array_equal(pid, ids[inside]) and np.allclose(pw, w[inside], atol=1e-6)


def test_dual_weights_are_one_at_cell_centres(small_template):
    p = perturbed_placement(small_template, 0.3, seed=4)
    centres = p.cell_centres().reshape(-1, 2)
    ids, w = dual_weights_at(p, centres)
    for cell in range(small_template.n_cells):
        assert w[cell][ids[cell] == cell].sum() == pytest.approx(1.0, abs=1e-6)
    # on the pixel map: a regular grid whose cell centres are pixel centres
    n = 40
    # cells 8 px wide with corners at pixel centres, so the cell centres are pixel centres
    verts = np.array(small_template.vertices)
    verts[..., 0] = (4.5 + 8 * np.arange(small_template.cols + 1)[None, :]) / n
    verts[..., 1] = 1 - (4.5 + 8 * np.arange(small_template.rows + 1)[:, None]) / n
    grid = Placement(small_template, verts)
    ids, w = dual_graph_weights(grid, n)
    for r in range(small_template.rows):
        for c in range(small_template.cols):
            cu, cv = grid.cell_centres()[r, c]
            row, col = round((1 - cv) * n - 0.5), round(cu * n - 0.5)
            assert pixel_to_uv(row, col, n) == pytest.approx((cu, cv))
            cell = r * small_template.cols + c
            assert w[row, col][ids[row, col] == cell].sum() == pytest.approx(1.0, abs=1e-6)


def test_dual_graph_weights_on_default_template_cover_the_face():
    t = default_template()
    p = place_template(t, read_landmarks(LPS_UV))
    ids, w = dual_graph_weights(p, 256)
    cim = cell_index_map(p, 256)
    assert np.all(ids[cim >= 0, 0] >= 0)
    assert np.allclose(w[ids[..., 0] >= 0].sum(-1), 1.0, atol=1e-6)


def test_uv_to_cell_coords_round_trip_and_transfer(small_template):
    p = perturbed_placement(small_template, 0.25, seed=5)
    rng = np.random.default_rng(0)
    inside_pts = cell_coords_to_uv(
        p, rng.integers(0, small_template.n_cells, 300), rng.uniform(0, 1, 300), rng.uniform(0, 1, 300)
    )
    outside_pts = rng.uniform(0.0, 1.0, (300, 2))
    for pts in (inside_pts, outside_pts):
        cell, a, b = uv_to_cell_coords(p, pts)
        assert np.abs(cell_coords_to_uv(p, cell, a, b) - pts).max() < 1e-10
    cell, a, b = uv_to_cell_coords(p, inside_pts)
    assert np.all((a > -1e-9) & (a < 1 + 1e-9) & (b > -1e-9) & (b < 1 + 1e-9))
    cim = cell_index_map(p, 64)
    # points outside every cell: nearest cell, coordinates extrapolated
    cell_o, a_o, b_o = uv_to_cell_coords(p, np.array([[0.05, 0.5], [0.5, 0.95]]))
    assert (a_o[0] < 0) and (b_o[1] < 0)
    assert cell_o[0] % small_template.cols == 0 and cell_o[1] // small_template.cols == 0
    # transfer to another placement keeps the cell and (a, b)
    q = perturbed_placement(small_template, 0.25, seed=6)
    moved = cell_coords_to_uv(q, cell, a, b)
    cell2, a2, b2 = uv_to_cell_coords(q, moved)
    assert np.array_equal(cell2, cell)
    assert np.allclose(a2, a, atol=1e-9) and np.allclose(b2, b, atol=1e-9)
    assert cim.max() == small_template.n_cells - 1


def test_region_at_matches_point_in_polygon(tmp_path):
    doc = small_template_doc()
    doc["regions"] = [[REGIONS[r * 4 + c] if (r, c) != (1, 1) else "nose" for c in range(4)] for r in range(3)]
    small = load_template(write_file(tmp_path / "labelled.json", doc))
    p = perturbed_placement(small, 0.25, seed=5)
    v = p.vertices
    names = small.cell_regions()
    rng = np.random.default_rng(7)
    checked, seen = 0, set()
    for pt in rng.uniform(0.1, 0.9, (400, 2)):
        expect, near_edge = None, False
        for cr in range(small.rows):
            for cc in range(small.cols):
                poly = [v[cr, cc], v[cr, cc + 1], v[cr + 1, cc + 1], v[cr + 1, cc]]
                near_edge |= min(segment_distance(pt, poly[k], poly[(k + 1) % 4]) for k in range(4)) < 1e-9
                if point_in_polygon(pt[0], pt[1], poly):
                    expect = names[cr * small.cols + cc]
        if not near_edge:
            assert region_at(p, pt) == expect, pt
            checked, seen = checked + 1, seen | {expect}
    assert checked > 390 and {None, MASKED_CELL} < seen and len(seen) > 8
    assert region_at(p, v[1:3, 1:3].reshape(-1, 2).mean(0)) in names
    assert region_at(p, (0.02, 0.98)) is None


def test_region_at_on_the_default_template():
    t = default_template()
    p = identity_placement(t)
    centres = p.cell_centres().reshape(-1, 2)
    assert [region_at(p, c) for c in centres] == t.cell_regions()
    assert MASKED_CELL in {region_at(p, c) for c in centres}
    with pytest.raises(ValueError, match="finite"):
        region_at(p, (math.nan, 0.5))
