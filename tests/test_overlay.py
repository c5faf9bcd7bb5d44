"""The stroke overlay (paper §6.1): colour by thickness, rasterization, region updates."""

import numpy as np

from app.engine import conventions, template
from app.engine.cells import cell_index_map
from app.engine.overlay import (
    ALPHA,
    BORDER_TINT,
    DEFAULT_TINT,
    ENTRY_ALPHA,
    ENTRY_COLORS,
    MAX_SEGMENT_PX,
    RAMP,
    StrokeOverlay,
    entry_color,
    mix_tint,
    rasterize,
    subdivide,
    thickness_colors,
)
from app.engine.placement import identity_placement
from app.engine.strokes import PressureCurve, Stroke


def _stroke(sid="a", n=60, pressure=(0.1, 0.9), mirror=False):
    u = np.linspace(0.2, 0.45, n)
    v = 0.6 + 0.05 * np.sin(np.linspace(0.0, 3.0, n))
    return Stroke(np.column_stack([u, v, np.linspace(*pressure, n)]), id=sid, brush={"mirror": mirror})


def test_colours_follow_the_continuous_scale_along_the_ramp():
    rgb = thickness_colors(np.array([0.0, 0.5, 1.0]), 6)
    np.testing.assert_allclose(rgb[0], RAMP[0])
    np.testing.assert_allclose(rgb[2], RAMP[-1])
    assert rgb[0, 1] > rgb[1, 1] > rgb[2, 1], "greener (paler) for thin, darker for thick"
    squashed = thickness_colors(np.array([0.5]), 6, PressureCurve(((0.0, 0.0), (1.0, 0.0))))
    np.testing.assert_allclose(squashed[0], RAMP[0])


def test_rasterize_covers_the_line_and_nothing_far_from_it():
    xy = np.array([[10.0, 20.0], [50.0, 20.0]])
    rgb = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    img = rasterize([subdivide(xy, rgb, MAX_SEGMENT_PX)], (0, 40, 0, 64), width_px=3.0)
    alpha = img[..., 3]
    assert alpha[20, 10:51].min() >= int(0.9 * 255 * ALPHA)
    assert alpha[:17].max() == 0 and alpha[24:].max() == 0 and alpha[:, 53:].max() == 0
    assert img[20, 12, 0] > img[20, 12, 2] and img[20, 48, 2] > img[20, 48, 0], "colour interpolated along"
    part = rasterize([subdivide(xy, rgb, MAX_SEGMENT_PX)], (15, 25, 30, 40), width_px=3.0)
    np.testing.assert_array_equal(part, img[15:25, 30:40])


def test_overlay_draws_strokes_where_they_are_and_redraws_only_a_growing_tail():
    stroke = _stroke()
    full = StrokeOverlay(256, 6)
    full.sync([stroke])
    rows, cols = conventions.uv_to_pixel(stroke.points[:, 0], stroke.points[:, 1], 256)
    assert np.all(full.image[np.round(rows).astype(int), np.round(cols).astype(int), 3] > 0)
    grown = StrokeOverlay(256, 6)
    boxes = [grown.sync([Stroke(stroke.points[:k], id="a")]) for k in range(3, 61, 5)]
    grown.sync([stroke])
    np.testing.assert_array_equal(grown.image, full.image)
    r0, r1, c0, c1 = boxes[-1]
    assert (r1 - r0) * (c1 - c0) < 0.1 * 256 * 256, "a tail update redraws a small box"
    assert grown.sync([stroke]) is None, "nothing changed: nothing redrawn"


def test_overlay_removes_hidden_and_deleted_strokes_and_recolours_for_a_curve():
    overlay = StrokeOverlay(256, 6)
    a, b = _stroke("a"), _stroke("b", pressure=(0.5, 0.5))
    b.points[:, 1] -= 0.3
    overlay.sync([a, b])
    only_a = StrokeOverlay(256, 6)
    only_a.sync([a])
    overlay.sync([a, b.copy(brush={"visible": False})])
    np.testing.assert_array_equal(overlay.image, only_a.image)
    overlay.sync([])
    assert overlay.image.max() == 0
    overlay.sync([b])
    before = overlay.image.copy()
    overlay.set_curve(PressureCurve(((0.0, 0.0), (0.5, 1.0), (1.0, 1.0))))
    drawn = overlay.image[..., 3] > 0
    assert np.array_equal(drawn, before[..., 3] > 0)
    assert np.abs(overlay.image[drawn, :3].astype(int) - before[drawn, :3]).max() > 40


def test_mirrored_strokes_are_drawn_on_both_sides():
    placement = identity_placement(template.default_template())
    overlay = StrokeOverlay(256, 6, placement)
    overlay.sync([_stroke(mirror=True)])
    alpha = overlay.image[..., 3]
    assert alpha[:, :128].max() > 0 and alpha[:, 128:].max() > 0



def _tint_reference(placement, size: int, region_entries: dict, rows=None) -> np.ndarray:
    """`mix_tint` pixel by pixel (for `rows` only, if given; others stay clear): the colour of the
    pixel's region, or the border where a neighbour within `width` px (clamped to the image) lies in
    another region; masked and outside pixels clear."""
    cells = cell_index_map(placement, size)
    names = placement.template.cell_regions()
    width = max(1, size // 512)

    def label(r, c):
        k = cells[min(max(r, 0), size - 1), min(max(c, 0), size - 1)]
        return None if k < 0 else names[k]

    out = np.zeros((size, size, 4), dtype=np.uint8)
    for r in range(size) if rows is None else rows:
        for c in range(size):
            own = label(r, c)
            if own is None or own == template.MASKED_CELL:
                continue
            near = [label(r + d * s, c + e * s) for s in range(1, width + 1)
                    for d, e in ((-1, 0), (1, 0), (0, -1), (0, 1))]
            if any(n != own for n in near):
                out[r, c] = BORDER_TINT
            elif own in region_entries:
                out[r, c] = (*ENTRY_COLORS[region_entries[own] % len(ENTRY_COLORS)], ENTRY_ALPHA)
            else:
                out[r, c] = DEFAULT_TINT
    return out


def test_mix_tint_matches_a_pixel_by_pixel_reference():
    t = template.default_template()
    p = identity_placement(t)
    choices = {"forehead": 1, "cheek_L": 0, "chin": 9, "neck": 1}
    img = mix_tint(p, 96, choices)
    assert img.dtype == np.uint8 and img.shape == (96, 96, 4)
    np.testing.assert_array_equal(img, _tint_reference(p, 96, choices))
    assert entry_color(9) == entry_color(9 - len(ENTRY_COLORS)), "the palette repeats"
    assert len({entry_color(i) for i in range(len(ENTRY_COLORS))}) == len(ENTRY_COLORS)


def test_mix_tint_at_full_size_keeps_masked_cells_clear_and_draws_wider_borders():
    t = template.default_template()
    p = identity_placement(t)
    size, choices = 1024, {"forehead": 2}
    img = mix_tint(p, size, choices)
    names = np.array(t.cell_regions() + ["outside"])[cell_index_map(p, size)]
    assert not img[(names == template.MASKED_CELL) | (names == "outside"), 3].any()
    inner = (img[..., 3] > 0) & np.any(img != np.array(BORDER_TINT, np.uint8), axis=-1)
    assert np.all(img[inner & (names == "forehead")] == (*entry_color(2), ENTRY_ALPHA))
    assert np.all(img[inner & (names == "cheek_R")] == DEFAULT_TINT)
    rows = [100, 333, 500, 517, 700]
    np.testing.assert_array_equal(img[rows], _tint_reference(p, size, choices, rows)[rows])
