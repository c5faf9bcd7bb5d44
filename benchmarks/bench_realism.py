"""Realism: does synthesis with an example's statistics reproduce the example's wrinkles?

Every figure compares the statistics with a Gaussian furrow profile fitted globally per scale
(the parametric shape earlier methods use, paper §4.3 discussion) and with drawing nothing:

- `realism_furrows_*` (a): synthetic furrows 6 px deep, 10 px wide, 96 px apart, with pores of
  a tenth of their depth (σ 1.5 px). Their known centre-lines are drawn at every scale on the
  pores alone, against the furrowed face; statistics target ≤ 0.5× nothing. The paper's plain
  mean of Eq. 2 is printed beside.
- `realism_leeperrysmith_strongest_*` (b): the Lee Perry-Smith example, scale by scale: the
  centre-lines of its wrinkles that make its strongest 10 % of detail texels (Θ_s) drawn along
  their valleys on its n_s, against n_{s−1}, on those texels; statistics target ≤ 0.8× the
  Gaussian. `..._own_*`: the same on those of the texels whose own traced line starts on a
  drawn centre-line.
- `realism_{demo,leeperrysmith}_*`: self-reconstruction over the whole mask (the centre-lines
  of the strong wrinkles of every scale drawn on n_m, against n_0): it moves little whatever is
  drawn, kept for reference.
- `wrinkle_*` (c): the synthesis figures of strokes that meet, end, run straight or straddle
  texels (uniform statistics, flat face), `sum` mode beside `paper` mode.
- `statistics_*`: pores' effect on mid-scale profiles, and a gain-1 stroke along the strongest
  forehead line of the Lee Perry-Smith example against that line's own cross-section.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from benchmarks.harness import Figure, wanted

SIZE = 1024
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "leeperrysmith"
LPS_MARKS = Path(__file__).resolve().parents[1] / "tests" / "data" / "leeperrysmith_uv_landmarks.json"


def _lps_example():
    """`(normals, placement, mask, params, stats, cells)` of the Lee Perry-Smith example, or None."""
    from app.engine import profiles

    loaded = _lps()
    if loaded is None:
        return None
    normals, placement = loaded
    mask = np.ones((SIZE, SIZE), dtype=bool)
    params = profiles.ExtractionParams()
    stats = profiles.extract_statistics(normals, mask, placement, params)
    return normals, placement, mask, params, stats, profiles.extraction_cells(placement, SIZE)


def _lps():
    """The Lee Perry-Smith example (displacement read as height, 4 px) and its placement, or None."""
    from app.engine import normalmaps, template
    from app.engine.landmarks import read_landmarks
    from app.engine.placement import place_template

    disp = SHARED / "Infinite-Level_02_Disp_NoSmoothUV-4096.jpg"
    if not (disp.is_file() and LPS_MARKS.is_file()):
        return None
    normals = normalmaps.height_to_normals(normalmaps.load_height_map(disp, size=SIZE), 4.0)
    return normals, place_template(template.default_template(), read_landmarks(LPS_MARKS))


def gaussian_profile(t: np.ndarray, depth: float, width: float) -> np.ndarray:
    """Normal-rotation angle across a Gaussian furrow −a·exp(−r²/w²) (the parametric model)."""
    return np.arctan(2.0 * depth * t / width ** 2 * np.exp(-(t / width) ** 2))


def fitted_gaussian_statistics(stats):
    """The entry with every cell's profile replaced by one Gaussian furrow per scale, fitted
    (least squares) to the line-weighted mean profile over all cells and directions."""
    from scipy.optimize import curve_fit

    t = np.arange(stats.max_radius + 1, dtype=np.float64)
    theta = np.zeros_like(stats.theta)
    for s in range(stats.n_scales):
        lines = stats.lines[s].astype(np.float64)
        mean = (stats.theta[s] * lines[..., None]).sum(axis=(0, 1)) / max(lines.sum(), 1.0)
        if mean.max() <= 0:
            continue
        guess = (float(mean.max()) * 3.0, float(np.argmax(mean)) * 1.4 + 1.0)
        (depth, width), _ = curve_fit(gaussian_profile, t, mean, p0=guess, maxfev=20000)
        theta[s] = gaussian_profile(t, depth, width)[None, None, :]
    theta[:, stats.masked_cells] = 0.0
    return stats.with_theta(theta, {"op": "gaussian-fit", "input": stats.provenance})


def mean_angle(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    cross = np.linalg.norm(np.cross(a[mask], b[mask]), axis=-1)
    return float(np.arctan2(cross, (a[mask] * b[mask]).sum(-1)).mean())


def pixel_rows(pixels: np.ndarray, size: int, groups: np.ndarray | None = None,
               at: np.ndarray | None = None) -> np.ndarray:
    """Segment rows joining 8-neighbouring pixels `(K, 2)` (row, col) of the same group (default:
    connected components), so each wrinkle is one group; lone pixels are zero-length segments.
    `at (K, 2)` (row, col) places each pixel's end of its segments elsewhere (default: its centre)."""
    from scipy.ndimage import label

    from app.engine.synthesis import segment_rows

    if len(pixels) == 0:
        return segment_rows(np.zeros((0, 5)))
    if groups is None:
        grid = np.zeros((size, size), dtype=bool)
        grid[pixels[:, 0], pixels[:, 1]] = True
        labels, _ = label(grid, structure=np.ones((3, 3)))
        groups = labels[pixels[:, 0], pixels[:, 1]]
    index = -np.ones((size, size), dtype=np.int64)
    index[pixels[:, 0], pixels[:, 1]] = np.arange(len(pixels))
    segs, owner = [], []
    for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):
        r2, c2 = pixels[:, 0] + dr, pixels[:, 1] + dc
        ok = (r2 >= 0) & (r2 < size) & (c2 >= 0) & (c2 < size)
        j = np.full(len(pixels), -1)
        j[ok] = index[r2[ok], c2[ok]]
        hit = (j >= 0) & (groups[np.maximum(j, 0)] == groups)
        i = np.nonzero(hit)[0]
        segs.append(np.column_stack([pixels[i, 1], pixels[i, 0], pixels[j[i], 1], pixels[j[i], 0], np.ones(len(i))]))
        owner.append(groups[i])
    alone = np.ones(len(pixels), dtype=bool)
    for part in segs:
        if len(part):
            a = index[part[:, 1].astype(int), part[:, 0].astype(int)]
            b = index[part[:, 3].astype(int), part[:, 2].astype(int)]
            alone[a] = False
            alone[b] = False
    i = np.nonzero(alone)[0]
    segs.append(np.column_stack([pixels[i, 1], pixels[i, 0], pixels[i, 1], pixels[i, 0], np.ones(len(i))]))
    owner.append(groups[i])
    segs = np.concatenate(segs)
    if at is not None:
        for cx, cy in ((0, 1), (2, 3)):
            k = index[segs[:, cy].astype(int), segs[:, cx].astype(int)]
            segs[:, cx], segs[:, cy] = at[k, 1], at[k, 0]
    return segment_rows(segs, np.concatenate(owner))


# --------------------------------------------------------------------------------------
# (a) synthetic furrows with pores
# --------------------------------------------------------------------------------------


def furrows_with_pores() -> dict[str, float]:
    """Mean angle to the furrowed face of: nothing, the Gaussian, the plain mean, the statistics."""
    from app.engine import profiles, template
    from app.engine.cells import dual_graph_weights
    from app.engine.placement import identity_placement
    from app.engine.synthesis import Synthesizer, segment_rows
    from benchmarks.ground_truth import FurrowFace, normals_of

    face = FurrowFace(size=SIZE, pore_std=0.6)
    example, input_face = normals_of(face.height()), normals_of(face.pores())
    mask = np.ones((SIZE, SIZE), dtype=bool)
    placement = identity_placement(template.default_template())
    _, weights = dual_graph_weights(placement, SIZE)
    inside = (weights > 0).any(axis=-1)
    lines = np.array([[c, 0.0, c, SIZE - 1.0, 1.0] for c in face.centres])
    rows = segment_rows(lines, np.arange(len(lines)))
    robust = profiles.extract_statistics(example, mask, placement)
    plain = profiles.extract_statistics(example, mask, placement,
                                        profiles.ExtractionParams(noise_floor_factor=0.0, strength_power=0.0))
    out = {"none": mean_angle(input_face, example, inside)}
    for kind, entry in (("gaussian", fitted_gaussian_statistics(robust)), ("plain", plain), ("statistics", robust)):
        engine = Synthesizer(input_face, mask, entry, placement)
        engine.set_segments([rows] * entry.n_scales)
        out[kind] = mean_angle(engine.output, example, inside)
    return out


# --------------------------------------------------------------------------------------
# Lee Perry-Smith: lines, strongest forehead line, per-scale reconstruction
# --------------------------------------------------------------------------------------


def _walks(theta: np.ndarray, v: np.ndarray, mask: np.ndarray, max_len: int):
    """§4.3 for every pixel: `(to_centre, to_boundary, ok)`, the first centre-line and boundary
    pixels along its walks (flat indices) and whether it yields a line."""
    from app.engine import profiles

    plus, minus = profiles.walk_steps(v, mask, 1.0), profiles.walk_steps(v, mask, -1.0)
    centre, boundary = profiles.centerlines_and_boundaries(theta, v, mask, max_len, steps=(plus, minus))
    to_centre, dc = profiles.first_marked(plus, centre)
    to_boundary, db = profiles.first_marked(minus, boundary)
    ok = (theta.ravel() > 1e-6) & (to_centre >= 0) & (to_boundary >= 0) & (dc <= max_len) & (db <= max_len)
    return to_centre, to_boundary, ok


def traced_lines(theta: np.ndarray, v: np.ndarray, mask: np.ndarray, max_len: int, walks=None):
    """Every pixel's traced line (§4.3): `(x0, x1, peak, valley)` flat indices, the largest Θ_s on
    it and the sub-pixel point `(row, col)` where it crosses its wrinkle's valley, one entry per
    distinct line.

    The walk stops on the last pixel before v_s turns (the centre-line pixels of §4.3 are the two
    rows either side of a valley), so the valley lies up to two steps behind `x0`, where the
    signed tilt `Θ_s v_s · d` along the line changes sign (linear between samples).
    """
    from scipy.ndimage import map_coordinates

    h, w = theta.shape
    to_centre, to_boundary, ok = _walks(theta, v, mask, max_len) if walks is None else walks
    key = np.unique(to_centre[ok].astype(np.int64) * theta.size + to_boundary[ok])
    x0, x1 = key // theta.size, key % theta.size
    (r0, c0), (r1, c1) = np.divmod(x0, w), np.divmod(x1, w)
    length = np.hypot(r1 - r0, c1 - c0)
    keep = (length > 0) & (length <= max_len)
    x0, x1, r0, c0, r1, c1, length = (a[keep] for a in (x0, x1, r0, c0, r1, c1, length))
    t = np.arange(max_len + 1)
    dr, dcol = (r1 - r0) / length, (c1 - c0) / length
    rr = r0[:, None] + t[None, :] * dr[:, None]
    cc = c0[:, None] + t[None, :] * dcol[:, None]
    samples = map_coordinates(theta, [rr.ravel(), cc.ravel()], order=1, mode="nearest").reshape(rr.shape)
    samples[t[None, :] > np.floor(length)[:, None]] = 0.0
    back = -np.arange(3.0)
    rr, cc = r0[:, None] + back * dr[:, None], c0[:, None] + back * dcol[:, None]
    tilt = [map_coordinates(theta * v[..., k], [rr.ravel(), cc.ravel()], order=1, mode="nearest").reshape(rr.shape)
            for k in (0, 1)]
    g = -(tilt[0] * dcol[:, None] - tilt[1] * dr[:, None])  # v_s is (x right, y up); > 0 on the line's side
    tc = np.zeros(len(x0))
    done = g[:, 0] <= 0
    for k in range(2):
        cross = ~done & (g[:, k] > 0) & (g[:, k + 1] <= 0)
        tc[cross] = back[k] - g[cross, k] / (g[cross, k] - g[cross, k + 1])
        done |= cross
    valley = np.column_stack([r0 + tc * dr, c0 + tc * dcol])
    return x0, x1, samples.max(axis=1), valley


def strongest_line(theta, v, mask, cells, region_cells, floor, max_len, min_pixels: int = 40):
    """The strongest long wrinkle of a region at one scale: its centre-line pixels `(K, 2)` and the
    median peak Θ_s of the lines traced to it (its own cross-section peak)."""
    from scipy.ndimage import label

    x0, _, peak, _ = traced_lines(theta, v, mask, max_len)
    in_region = np.isin(cells.ravel()[x0], region_cells) & (peak > 2.0 * floor[np.maximum(cells.ravel()[x0], 0)])
    grid = np.zeros(theta.shape, dtype=bool)
    grid.ravel()[x0[in_region]] = True
    labels, n = label(grid, structure=np.ones((3, 3)))
    best, best_peak = None, 0.0
    for k in range(1, n + 1):
        pixels = np.argwhere(labels == k)
        if len(pixels) < min_pixels:
            continue
        flat = pixels[:, 0] * theta.shape[1] + pixels[:, 1]
        mine = np.isin(x0, flat)
        value = float(np.median(peak[mine]))
        if value > best_peak:
            best, best_peak = pixels, value
    return best, best_peak


def line_stroke(pixels: np.ndarray, size: int, pressure: float):
    """A stroke along centre-line pixels: ordered along their main axis, averaged every 4 px."""
    from app.engine import conventions
    from app.engine.strokes import Stroke

    centre = pixels.mean(axis=0)
    axis = np.linalg.svd(pixels - centre, full_matrices=False)[2][0]
    along = (pixels - centre) @ axis
    bins = np.round(along / 4.0).astype(int)
    points = np.array([pixels[bins == b].mean(axis=0) for b in np.unique(bins)])
    u, v = conventions.pixel_to_uv(points[:, 0], points[:, 1], size)
    return Stroke(np.column_stack([u, v, np.full(len(u), pressure)]), id="strongest")


def strongest_forehead_line() -> dict[int, tuple[float, float]] | None:
    """Per scale 3–5: (synthesized peak of a gain-1 stroke along the strongest LPS forehead line,
    that line's own cross-section peak)."""
    from app.engine import detail
    from app.engine.synthesis import Synthesizer

    example = _lps_example()
    if example is None:
        return None
    normals, placement, mask, params, stats, cells = example
    forehead = [i for i, r in enumerate(stats.cell_regions) if r == "forehead"]
    flat = np.zeros((SIZE, SIZE, 3), dtype=np.float32)
    flat[..., 2] = 1.0
    out = {}
    maps = detail.detail_maps(normals, mask, params.sigmas_px(SIZE))
    for s in (2, 3, 4):
        floor = stats.noise_floor[s]
        pixels, own = strongest_line(maps.theta[s], maps.v[s], mask, cells, forehead, floor,
                                     params.max_length_px(SIZE))
        if pixels is None:
            continue
        engine = Synthesizer(flat, mask, stats, placement)
        engine.set_strokes([line_stroke(pixels, SIZE, s / (stats.n_scales - 1))])
        magnitude = np.linalg.norm(engine.rotation(s), axis=-1)
        from scipy.ndimage import maximum_filter

        reach = int(max(stats.extent[s], 2))
        near = maximum_filter(magnitude, size=2 * reach + 1)
        order = np.argsort((pixels - pixels.mean(0)) @ np.linalg.svd(pixels - pixels.mean(0), full_matrices=False)[2][0])
        middle = pixels[order[len(order) // 5: len(order) - len(order) // 5]]
        out[s + 1] = (float(np.median(near[middle[:, 0], middle[:, 1]])), own)
    return out


def strong_centrelines(theta, v, mask, cells, threshold: float, max_len: int, min_pixels: int = 10,
                       walks=None, drawn: list | None = None) -> np.ndarray:
    """Segment rows along the centre-lines of an example's strong wrinkles at one scale: the
    8-connected centre-line pieces (in template cells, at least `min_pixels` long) whose traced
    lines (§4.3) reach, on average, half of `threshold` — one wrinkle each — drawn where an artist
    would draw them, along the valley: each centre-line pixel moves to the mean valley crossing of
    its lines (`traced_lines`), so the two pixel rows either side of a valley become one line.
    `drawn`, when given, receives the flat indices of the centre-line pixels drawn."""
    from scipy.ndimage import label

    x0, _, peak, valley = traced_lines(theta, v, mask, max_len, walks)
    inside = cells.ravel()[x0] >= 0
    grid = np.zeros(theta.shape, dtype=bool)
    grid.ravel()[x0[inside]] = True
    labels, n = label(grid, structure=np.ones((3, 3)))
    owner = labels.ravel()[x0[inside]]
    mean_peak = np.bincount(owner, weights=peak[inside], minlength=n + 1) / np.maximum(
        np.bincount(owner, minlength=n + 1), 1)
    keep = (mean_peak >= 0.5 * threshold) & (np.bincount(labels.ravel(), minlength=n + 1) >= min_pixels)
    keep[0] = False
    pixels = np.argwhere(keep[labels])
    flat = pixels[:, 0] * theta.shape[1] + pixels[:, 1]
    count = np.bincount(x0, minlength=theta.size)[flat]
    at = np.column_stack([np.bincount(x0, weights=valley[:, k], minlength=theta.size)[flat] for k in (0, 1)])
    at = np.where(count[:, None] > 0, at / np.maximum(count, 1)[:, None], pixels)
    if drawn is not None:
        drawn.append(flat)
    return pixel_rows(pixels, theta.shape[0], labels[pixels[:, 0], pixels[:, 1]], at)


def strongest_texels() -> dict[str, list[float]] | None:
    """Per scale, the mean angle to n_{s−1} on the strongest 10 % of Θ_s texels of: nothing (n_s),
    the Gaussian and the statistics, with the centre-lines of the example's own wrinkles that
    make those texels (`strong_centrelines`) drawn on n_s. `own_*`: the same on the strongest
    texels whose own traced line (§4.3) starts on a drawn centre-line (the others are tilted
    towards a wrinkle nobody drew); `own_fraction`: their share."""
    from app.engine import detail
    from app.engine.synthesis import N_COLUMNS, Synthesizer

    example = _lps_example()
    if example is None:
        return None
    normals, placement, mask, params, stats, cells = example
    gaussian = fitted_gaussian_statistics(stats)
    inside = cells >= 0
    smoothed = [normals.astype(np.float32)] + list(detail.smoothed_normals(normals, mask, params.sigmas_px(SIZE)))
    maps = detail.detail_maps(normals, mask, params.sigmas_px(SIZE))
    result = {f"{p}{k}": [] for p in ("", "own_") for k in ("none", "gaussian", "statistics")}
    result["own_fraction"] = []
    max_len = params.max_length_px(SIZE)
    for s in range(stats.n_scales):
        theta = maps.theta[s]
        threshold = np.percentile(theta[inside], 90)
        walks = _walks(theta, maps.v[s], mask, max_len)
        drawn = []
        rows = strong_centrelines(theta, maps.v[s], mask, cells, threshold, max_len, walks=walks, drawn=drawn)
        strongest = inside & (theta >= threshold)
        to_centre, _, ok = walks
        own = strongest & (ok & np.isin(to_centre, drawn[0])).reshape(theta.shape)
        result["own_fraction"].append(float(own.sum() / max(strongest.sum(), 1)))
        target, start = smoothed[s], smoothed[s + 1]
        result["none"].append(mean_angle(start, target, strongest))
        result["own_none"].append(mean_angle(start, target, own))
        per_scale = [np.zeros((0, N_COLUMNS))] * stats.n_scales
        per_scale[s] = rows
        for kind, entry in (("gaussian", gaussian), ("statistics", stats)):
            engine = Synthesizer(start, mask, entry, placement)
            engine.set_segments(per_scale)
            result[kind].append(mean_angle(engine.output, target, strongest))
            result[f"own_{kind}"].append(mean_angle(engine.output, target, own))
    return result


# --------------------------------------------------------------------------------------
# (c) synthesis: creases, ends, streaks, sub-texel centre-lines
# --------------------------------------------------------------------------------------


def synthesis_figures(mode: str) -> dict[str, float]:
    """The issue's synthesis measurements on uniform statistics and a flat face (N = 512)."""
    from scipy.ndimage import map_coordinates

    from app.engine import conventions
    from app.engine.placement import identity_placement
    from app.engine.profiles import filled_profiles, profile_value
    from app.engine.synthesis import synthesize
    from app.engine.template import default_template
    from benchmarks.ground_truth import flat_face as flat, line_stroke as line, pressure_for, slopes, uniform_statistics

    size = 512
    stats = uniform_statistics(size)
    placement = identity_placement(default_template())

    def run(strokes):
        return slopes(synthesize(*flat(size), stats, placement, strokes, mode=mode))

    out = {}
    a = line(0.3, 0.84, 0.7, 0.84, pressure_for(2), n=50, sid="a")
    b = line(0.3, 0.84 + 8 / size, 0.7, 0.84 + 8 / size, pressure_for(2), n=50, sid="b")
    sa, sb, both = run([a]), run([b]), run([a, b])
    out["parallel_off_sum"] = float(np.abs(both - (sa + sb)).max() / np.abs(sa).max())
    jumps, tips = [], []
    row = int(round(conventions.uv_to_pixel(0.5, 0.84, size)[0]))
    for scale in (1, 2, 3, 4, 5):
        band = run([line(0.3, 0.84, 0.7, 0.84, pressure_for(scale))])[row - 40:row + 41]
        magnitude = np.hypot(band[..., 0], band[..., 1])
        jumps.append(float(np.abs(np.diff(band, axis=1)).max() / magnitude.max()))
        along = magnitude.max(axis=0)
        tips.append(float(along.max() / along[size // 2 - 5:size // 2 + 5].max()))
    out["end_jump"], out["tip_over_middle"] = max(jumps), max(tips)
    spreads = []
    for angle in (7.0, 20.0, 45.0):
        t = np.deg2rad(angle)
        slope = run([line(0.5 - 0.2 * np.cos(t), 0.8 - 0.2 * np.sin(t), 0.5 + 0.2 * np.cos(t), 0.8 + 0.2 * np.sin(t),
                          pressure_for(2.5), n=80)])
        r0, c0 = conventions.uv_to_pixel(0.5, 0.8, size)
        across = slope[..., 0] * np.sin(t) - slope[..., 1] * np.cos(t)
        cross = np.arange(0.0, 25.0, 0.25)
        depths = [abs(map_coordinates(across, [r0 - k * np.sin(t) + cross * np.cos(t),
                                               c0 + k * np.cos(t) + cross * np.sin(t)], order=1).sum()) * 0.25
                  for k in np.arange(-40, 41, 1.0)]
        spreads.append(float(np.ptp(depths) / np.mean(depths)))
    out["streak_spread"] = max(spreads)
    profile = filled_profiles(stats.theta, stats.lines)
    own = 2 * profile_value(profile, 1, 0, 0.0, 1.0, 0.5, float(stats.extent[1]), mode == "sum")
    flips = []
    for offset in np.linspace(0.0, 0.95, 12):
        v = 0.84 + offset / size
        out_map = synthesize(*flat(size), stats, placement, [line(0.3, v, 0.7, v, pressure_for(2))], mode=mode)
        tilt = np.arctan2(out_map[:, size // 2, 1], out_map[:, size // 2, 2])
        below = int(np.floor(conventions.uv_to_pixel(0.5, v, size)[0]))
        flips.append(float(abs(tilt[below + 1] - tilt[below]) / own))
    out["centre_flip"] = max(flips)
    return out


def pores_effect() -> float:
    """Largest relative change of the scale 3–5 profile peaks (across the furrows) when pores of a
    tenth of the furrow depth are added."""
    from app.engine import profiles
    from benchmarks.ground_truth import FurrowFace, normals_of

    peaks = []
    for face in (FurrowFace(size=SIZE), FurrowFace(size=SIZE, pore_std=0.6)):
        cells = np.zeros((SIZE, SIZE), dtype=np.int32)
        stats = profiles.patch_statistics(normals_of(face.height()), np.ones((SIZE, SIZE), bool), cells, ["forehead"],
                                          "t", "x")
        peaks.append(stats.theta[:, 0, [0, 4]].max(axis=(1, 2)))
    return float(np.abs(peaks[1][2:5] / peaks[0][2:5] - 1.0).max())


# --------------------------------------------------------------------------------------
# self-reconstruction over the whole mask (kept for reference)
# --------------------------------------------------------------------------------------


def _faces():
    from app.engine import demo, template
    from app.engine.placement import identity_placement

    yield "demo", *demo.demo_normals(SIZE), identity_placement(template.default_template())
    loaded = _lps()
    if loaded is not None:
        yield "leeperrysmith", loaded[0], np.ones((SIZE, SIZE), bool), loaded[1]


def centerline_segments(normals, mask, cells, params, size):
    """Each scale's centre-lines of the example's strong wrinkles (lines reaching its strongest
    10 % of Θ_s, `strong_centrelines`) as wrinkles with coverage 1."""
    from app.engine.detail import iter_detail_maps

    out = []
    inside = cells >= 0
    for v, theta in iter_detail_maps(normals, mask, params.sigmas_px(size)):
        threshold = np.percentile(theta[inside & mask], 90)
        out.append(strong_centrelines(theta, v, mask, cells, threshold, params.max_length_px(size)))
    return out


def _strongest_figures(b: dict[str, list[float]], prefix: str, texels: str) -> Iterator[Figure]:
    """The (b) figures of one texel selection: per kind the mean over the 6 scales, the ratio
    statistics ÷ Gaussian over all scales and over scales 3–5."""
    name = f"realism_leeperrysmith_strongest_{prefix}"
    note = f"per scale, {texels}, mean over the 6 scales; reference: the Gaussian"
    mean = {k: float(np.mean(b[prefix + k])) for k in ("none", "gaussian", "statistics")}
    for kind in ("none", "gaussian", "statistics"):
        per = ", ".join(f"{x * 1000:.1f}" for x in b[prefix + kind])
        yield Figure(f"{name}{kind}", mean[kind] * 1000, "mrad", mean["gaussian"] * 1000, None,
                     note=f"{note}; per scale {per}")
    yield Figure(f"{name}ratio", mean["statistics"] / mean["gaussian"], "×", mean["none"] / mean["gaussian"], 0.8,
                 note="statistics ÷ Gaussian; reference: nothing ÷ Gaussian")
    mid = {k: float(np.mean(b[prefix + k][2:5])) for k in ("none", "gaussian", "statistics")}
    yield Figure(f"{name}mid_ratio", mid["statistics"] / mid["gaussian"], "×", mid["none"] / mid["gaussian"], 0.8,
                 note="the same over scales 3–5")


def run(select: list[str]) -> Iterator[Figure]:
    from app.engine import profiles
    from app.engine.detail import smoothed_normals
    from app.engine.synthesis import Synthesizer

    names = [f"realism_furrows_{k}" for k in ("none", "gaussian", "plain", "statistics", "ratio")]
    if any(wanted(n, select) for n in names):
        a = furrows_with_pores()
        note = "furrows with pores: mean angle to the furrowed face; reference: nothing drawn"
        for kind in ("none", "gaussian", "plain", "statistics"):
            yield Figure(f"realism_furrows_{kind}", a[kind] * 1000, "mrad", a["none"] * 1000, None, note=note)
        yield Figure("realism_furrows_ratio", a["statistics"] / a["none"], "×", a["gaussian"] / a["none"], 0.5,
                     note="statistics ÷ nothing; reference: the Gaussian ÷ nothing")
    names = [f"realism_leeperrysmith_strongest_{k}" for k in ("none", "gaussian", "statistics", "ratio")]
    if any(wanted(n, select) for n in names):
        b = strongest_texels()
        if b is not None:
            yield from _strongest_figures(b, "", "strongest 10 % of Θ_s texels")
            share = ", ".join(f"{x:.2f}" for x in b["own_fraction"])
            yield from _strongest_figures(b, "own_", f"those of them whose own traced line starts on a drawn "
                                                     f"centre-line (per scale {share} of them)")
    if any(wanted(f"wrinkle_{k}", select) for k in ("parallel", "end", "tip", "streak", "centre")):
        ours, paper = synthesis_figures("sum"), synthesis_figures("paper")
        targets = {"parallel_off_sum": 0.10, "end_jump": 0.25, "tip_over_middle": 1.1, "streak_spread": 0.02,
                   "centre_flip": 1.15}
        notes = {"parallel_off_sum": "two strokes 8 px apart vs each alone, added; of one's peak slope",
                 "end_jump": "largest texel-to-texel step along a stroke, of its peak (scales 1–5)",
                 "tip_over_middle": "strongest tilt near the tips ÷ the middle's",
                 "streak_spread": "spread of the furrow depth along straight strokes at 7°, 20°, 45°",
                 "centre_flip": "tilt flip between the texels straddling the centre-line ÷ the profile's own ±0.5 px"}
        for key, value in ours.items():
            yield Figure(f"wrinkle_{key}", value, "×", paper[key], targets[key],
                         note=notes[key] + "; reference: paper mode (§5.2 literally)")
    if wanted("statistics_pores_change", select):
        yield Figure("statistics_pores_change", pores_effect(), "×", None, 0.10,
                     note="largest change of the scale 3–5 profile peaks when pores of 10 % of the depth are added")
    if wanted("statistics_strongest_forehead_line", select):
        lines = strongest_forehead_line()
        if lines:
            for scale, (synth, own) in lines.items():
                yield Figure(f"statistics_strongest_forehead_line_s{scale}", synth / own, "×", None, None,
                             note=f"gain-1 stroke {synth * 1000:.1f} mrad vs the line's own {own * 1000:.1f} mrad "
                                  f"(target 0.7–1.3)")
    params = profiles.ExtractionParams()
    for label, normals, mask, placement in _faces():
        names = [f"realism_{label}_{k}" for k in ("none", "gaussian", "statistics")]
        if not any(wanted(n, select) for n in names):
            continue
        stats = profiles.extract_statistics(normals, mask, placement, params)
        *_, smoothest = smoothed_normals(normals, mask, params.sigmas_px(SIZE))
        segments = centerline_segments(normals, mask, profiles.extraction_cells(placement, SIZE), params, SIZE)
        none = mean_angle(smoothest, normals, mask)
        errors = {}
        for kind, entry in (("gaussian", fitted_gaussian_statistics(stats)), ("statistics", stats)):
            engine = Synthesizer(smoothest, mask, entry, placement)
            engine.set_segments(segments)
            errors[kind] = mean_angle(engine.output, normals, mask)
        note = (f"{label}: centre-lines of the strong wrinkles of every scale drawn on n_m, mean angle to n_0 over "
                "the mask; reference: no wrinkles")
        yield Figure(names[0], none * 1000, "mrad", none * 1000, None, note=note)
        yield Figure(names[1], errors["gaussian"] * 1000, "mrad", none * 1000, None, note=note)
        yield Figure(names[2], errors["statistics"] * 1000, "mrad", none * 1000, None, note=note)
