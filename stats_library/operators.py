"""Operators on statistics entries (paper §6.2 "Combining example models", Fig. 17; SPEC §5).

Pure functions: each returns a new `WrinkleStatistics` and leaves its inputs alone. The new
entry's `provenance` is the JSON recipe that made it (see `recipes.py`), its `extent` is
recomputed from the new profiles and its `description` is the recipe in words.

An input is referred to in a recipe by its URI when it was read with `registry.get_entry`
(`{"entry": "h5:lib.h5#A"}`), by its own recipe when it is an unstored operator result, and
otherwise as `{"unstored": ...}` (fine for computing, but such a recipe cannot be
re-evaluated). `evaluate` re-runs a recipe on the entries it names.

Decisions:
- `theta` is combined linearly as stored, bin by bin: a bin or cell without lines is a zero
  profile, as in Eq. 2 (θ^P = 0 where no line was traced). Sums are formed in float64 and
  rounded to float32 once, so re-evaluating a recipe is bit-exact. Negative blend weights
  (extrapolation) are allowed; the result is clipped at 0 since Θ is an angle magnitude.
- `noise_floor` follows `theta`: scaled with it, `Σ |w_i| · floor_i` in a blend (a bound on
  the combined noise), taken with the cells in a mix.
- `lines` of a blend is `round(Σ |w_i| · lines_i)`, raised to 1 in every bin where an input of
  non-zero weight has lines, so a cell that carries statistics in any input still does (SPEC
  §3 drops cells without lines). Weights (1, 0) return the first entry's `lines` exactly.
  `scale` keeps `lines`; `mix` takes them from the entry chosen for each cell.
- Profiles at another resolution are resampled in `r` onto the reference entry's grid (the
  first blend input, the mix default): distance t px at resolution Na is t·Nb/Na px at Nb,
  linear interpolation, zero beyond the profile's end. The reference's `R` is kept.
- Entries combine only with the same template (id and sha256), the same cell layout and the
  same scale set (number of scales and σ at N = 1024); otherwise a `StatisticsError` names both.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Callable, Iterable, Mapping, Sequence, Union

import numpy as np

from stats_library import registry
from stats_library.recipes import (OPERATOR_OPS, RecipeError, cells_key, format_recipe, parse_region_key,
                                   validate_recipe)
from stats_library.statistics import MASKED_REGION, StatisticsError, WrinkleStatistics

RegionKey = Union[str, Sequence[int]]
"""A region name (`"forehead"`), `"cells:3,4"`, or a sequence of 0-based cell ids."""

SIGMA_RTOL = 1e-3


def scale(
    stats: WrinkleStatistics,
    factor: float,
    regions: Sequence[RegionKey] | None = None,
    scales: Sequence[int] | None = None,
) -> WrinkleStatistics:
    """`stats` with the profiles of the chosen cells (by region, default all) at the chosen
    scales (1-based, default all) multiplied by `factor` (e.g. the eye region × 1.5)."""
    factor = _number(factor, "scale factor")
    if factor < 0:
        raise StatisticsError(f"scale factor {factor:g} is negative; profiles are angle magnitudes")
    keys = None if regions is None else _unique([region_key(stats, key) for key in _as_list(regions, "regions")])
    if keys is not None and not keys:
        raise StatisticsError("scale: the list of regions is empty")
    cells = np.arange(stats.n_cells) if keys is None else np.unique(np.concatenate([region_cells(stats, k) for k in keys]))
    chosen = None if scales is None else _scale_numbers(stats, scales)
    rows = np.arange(stats.n_scales) if chosen is None else np.array(chosen) - 1
    theta = stats.theta.copy()
    floor = stats.noise_floor.copy()
    block = np.ix_(rows, cells)
    theta[block] = (theta[block].astype(np.float64) * factor).astype(np.float32)
    floor[block] = (floor[block].astype(np.float64) * factor).astype(np.float32)
    recipe = {"op": "scale", "factor": factor, "regions": keys, "scales": chosen, "input": input_recipe(stats)}
    return _result(stats, theta, stats.lines.copy(), recipe, dict(stats.source), floor)


def blend(inputs: Iterable[tuple[WrinkleStatistics, float]]) -> WrinkleStatistics:
    """The linear combination Σ w_i · θ_i of any number of entries (an interpolation when the
    weights sum to 1), on the first entry's resolution and radius grid."""
    pairs = []
    for i, item in enumerate(inputs):
        if not (isinstance(item, (tuple, list)) and len(item) == 2 and isinstance(item[0], WrinkleStatistics)):
            raise StatisticsError(f"blend input {i + 1} must be a (statistics, weight) pair")
        pairs.append((item[0], _number(item[1], f"weight of blend input {i + 1}")))
    if not pairs:
        raise StatisticsError("blend needs at least one (statistics, weight) pair")
    if all(w == 0 for _, w in pairs):
        raise StatisticsError("blend weights are all zero")
    reference = pairs[0][0]
    for other, _ in pairs[1:]:
        check_compatible(reference, other)
    theta = np.zeros(reference.theta.shape, dtype=np.float64)
    lines = np.zeros(reference.lines.shape, dtype=np.float64)
    floor = np.zeros(reference.noise_floor.shape, dtype=np.float64)
    observed = np.zeros(reference.lines.shape, dtype=bool)
    for stats, weight in pairs:
        if weight == 0:
            continue
        theta += weight * on_grid(stats, reference).astype(np.float64)
        lines += abs(weight) * stats.lines
        floor += abs(weight) * stats.noise_floor
        observed |= stats.lines > 0
    lines = np.minimum(np.rint(lines), np.iinfo(np.int32).max).astype(np.int32)
    lines[observed & (lines == 0)] = 1
    recipe = {"op": "blend", "inputs": [{"weight": w, "input": input_recipe(s)} for s, w in pairs]}
    return _result(reference, np.maximum(theta, 0.0).astype(np.float32), lines, recipe,
                   _sources([s for s, _ in pairs]), floor.astype(np.float32))


def mix(
    choices: Mapping[Any, WrinkleStatistics] | Iterable[tuple[RegionKey, WrinkleStatistics]],
    default: WrinkleStatistics,
) -> WrinkleStatistics:
    """Per-region choice: the cells of each named region (or cell list) take their profiles
    and line counts from its entry, all other cells from `default` (e.g. upper face from A,
    lower from B); borders blend later through the dual-graph interpolation (SPEC §3)."""
    items = list(choices.items()) if isinstance(choices, Mapping) else list(choices)
    if not items:
        raise StatisticsError("mix needs at least one region with its entry")
    if not isinstance(default, WrinkleStatistics):
        raise StatisticsError(f"mix default must be statistics, not {type(default).__name__}")
    theta = default.theta.copy()
    lines = default.lines.copy()
    floor = default.noise_floor.copy()
    owner: dict[int, str] = {}
    regions: dict[str, Any] = {}
    for key, stats in items:
        if not isinstance(stats, WrinkleStatistics):
            raise StatisticsError(f"mix region {key!r} must map to statistics, not {type(stats).__name__}")
        check_compatible(default, stats)
        name = region_key(default, key)
        cells = region_cells(default, name)
        for cell in cells.tolist():
            if cell in owner:
                raise StatisticsError(f"mix: cell {cell} is in both '{owner[cell]}' and '{name}'")
            owner[cell] = name
        theta[:, cells] = on_grid(stats, default)[:, cells]
        lines[:, cells] = stats.lines[:, cells]
        floor[:, cells] = stats.noise_floor[:, cells]
        regions[name] = input_recipe(stats)
    recipe = {"op": "mix", "regions": regions, "default": input_recipe(default)}
    return _result(default, theta, lines, recipe, _sources([default] + [s for _, s in items]), floor)


def evaluate(recipe: dict[str, Any],
             resolver: Callable[[str], WrinkleStatistics] = registry.get_entry) -> WrinkleStatistics:
    """Re-run `recipe` against the library: every entry it names is read once through
    `resolver` (all before any computing, so an unknown entry fails fast) and the operators
    are applied again. The result's provenance equals the recipe."""
    entries = {}
    for uri in validate_recipe(recipe):
        stats = resolver(uri)
        if not isinstance(stats, WrinkleStatistics):
            raise RecipeError(f"recipe entry '{uri}': the resolver returned {type(stats).__name__}, not statistics")
        stats = dataclasses.replace(stats)
        setattr(stats, registry.ENTRY_URI_ATTR, uri)
        entries[uri] = stats

    def run(node: dict[str, Any]) -> WrinkleStatistics:
        if "entry" in node:
            return entries[node["entry"]]
        if node["op"] == "scale":
            return scale(run(node["input"]), node["factor"], node.get("regions"), node.get("scales"))
        if node["op"] == "blend":
            return blend([(run(item["input"]), item["weight"]) for item in node["inputs"]])
        return mix([(key, run(child)) for key, child in node["regions"].items()], run(node["default"]))

    return run(recipe)


# ---- helpers shared by the operators (public where other modules or tests need them) ------


def input_recipe(stats: WrinkleStatistics) -> dict[str, Any]:
    """How a recipe refers to `stats`: its URI, its own recipe, or an `unstored` note."""
    uri = registry.entry_uri(stats)
    if uri is not None:
        return {"entry": uri}
    if stats.provenance.get("op") in OPERATOR_OPS:
        return json.loads(json.dumps(stats.provenance))
    return {"unstored": {"description": stats.description, "source": stats.source,
                         "provenance": stats.provenance}}


def check_compatible(reference: WrinkleStatistics, other: WrinkleStatistics) -> None:
    """Raise `StatisticsError` naming both entries unless they share template, cell layout
    and scale set (profiles at other resolutions are fine: they are resampled)."""
    a, b = label(reference), label(other)
    if (reference.template_id, reference.template_sha256) != (other.template_id, other.template_sha256):
        raise StatisticsError(
            f"cannot combine {a} (template {reference.template_id}, sha256 {reference.template_sha256[:12]}) "
            f"with {b} (template {other.template_id}, sha256 {other.template_sha256[:12]}): different face templates"
        )
    if reference.cell_regions != other.cell_regions:
        raise StatisticsError(f"cannot combine {a} with {b}: their template cells are labelled differently")
    sa, sb = _sigmas_at_1024(reference), _sigmas_at_1024(other)
    if sa.shape != sb.shape or not np.allclose(sa, sb, rtol=SIGMA_RTOL, atol=0):
        raise StatisticsError(
            f"cannot combine {a} (σ at 1024 px: {_fmt_list(sa)}) with {b} (σ at 1024 px: {_fmt_list(sb)}): "
            "different scale sets"
        )


def on_grid(stats: WrinkleStatistics, reference: WrinkleStatistics) -> np.ndarray:
    """`stats.theta` on the resolution and radius grid of `reference` (a view when equal)."""
    if stats.resolution == reference.resolution and stats.max_radius == reference.max_radius:
        return stats.theta
    return resample_profiles(stats.theta, stats.resolution, reference.resolution, reference.max_radius + 1)


def resample_profiles(theta: np.ndarray, from_resolution: int, to_resolution: int, length: int) -> np.ndarray:
    """Profiles measured at `from_resolution` as seen on a map of `to_resolution`: sample t =
    0..length-1 px reads the source at t·from/to px (linear; zero beyond the source's end)."""
    theta = np.asarray(theta, dtype=np.float64)
    last = theta.shape[-1] - 1
    x = np.arange(length, dtype=np.float64) * (from_resolution / to_resolution)
    inside = x <= last
    i0 = np.minimum(np.floor(x).astype(np.int64), last)
    i1 = np.minimum(i0 + 1, last)
    frac = x - i0
    out = theta[..., i0] * (1.0 - frac) + theta[..., i1] * frac
    out[..., ~inside] = 0.0
    return out.astype(np.float32)


def region_key(stats: WrinkleStatistics, key: RegionKey) -> str:
    """The canonical recipe spelling of a region key (`"forehead"` or `"cells:3,4"`), checked
    against `stats`' template."""
    if isinstance(key, str):
        parsed = parse_region_key(key)
    elif isinstance(key, (list, tuple, np.ndarray, range)):
        parsed = [_cell_id(c) for c in key]
    else:
        raise StatisticsError(f"region {key!r} must be a region name or a list of cell ids")
    if isinstance(parsed, str):
        _region_name_cells(stats, parsed)
        return parsed
    name = cells_key(parsed)
    region_cells(stats, name)
    return name


def region_cells(stats: WrinkleStatistics, key: str) -> np.ndarray:
    """0-based cell ids of a canonical region key in `stats`' template."""
    parsed = parse_region_key(key)
    if isinstance(parsed, str):
        return _region_name_cells(stats, parsed)
    bad = [c for c in parsed if not 0 <= c < stats.n_cells]
    if bad:
        raise StatisticsError(f"{label(stats)}: cell {bad[0]} is outside the template's cells 0..{stats.n_cells - 1}")
    return np.array(sorted(set(parsed)), dtype=np.int64)


def label(stats: WrinkleStatistics) -> str:
    """A short name of an entry for error messages: its URI, else its description."""
    uri = registry.entry_uri(stats)
    if uri is not None:
        return f"'{uri}'"
    return f"'{stats.description}'" if stats.description else "an unnamed entry"


def _region_name_cells(stats: WrinkleStatistics, name: str) -> np.ndarray:
    if name == MASKED_REGION:
        raise StatisticsError(f"region '{MASKED_REGION}' takes no statistics (eyes, nose, mouth)")
    cells = np.array([i for i, r in enumerate(stats.cell_regions) if r == name], dtype=np.int64)
    if cells.size == 0:
        known = ", ".join(sorted(set(stats.cell_regions) - {MASKED_REGION}))
        raise StatisticsError(f"{label(stats)}: unknown region '{name}' (template {stats.template_id} has: {known})")
    return cells


def _result(reference: WrinkleStatistics, theta: np.ndarray, lines: np.ndarray, recipe: dict[str, Any],
            source: dict[str, Any], noise_floor: np.ndarray) -> WrinkleStatistics:
    return reference.with_theta(theta, recipe, lines=lines, source=source, description=format_recipe(recipe),
                                params=dict(reference.params), noise_floor=noise_floor)


def _sources(entries: list[WrinkleStatistics]) -> dict[str, Any]:
    """`source` of a combination: the distinct example files of its inputs."""
    seen: list[dict[str, Any]] = []
    for stats in entries:
        for src in stats.source.get("sources", [stats.source]):
            if src and src not in seen:
                seen.append(src)
    return {"sources": seen}


def _scale_numbers(stats: WrinkleStatistics, scales: Sequence[int]) -> list[int]:
    numbers = [_cell_id(s, what="scale") for s in _as_list(scales, "scales")]
    if not numbers:
        raise StatisticsError("scale: the list of scales is empty")
    bad = [s for s in numbers if not 1 <= s <= stats.n_scales]
    if bad:
        raise StatisticsError(f"{label(stats)}: scale {bad[0]} is outside 1..{stats.n_scales} (scales are numbered from 1)")
    return sorted(set(numbers))


def _number(value: Any, what: str) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise StatisticsError(f"{what} {value!r} is not a number")
    value = float(value)
    if not math.isfinite(value):
        raise StatisticsError(f"{what} {value} is not finite")
    return value


def _cell_id(value: Any, what: str = "cell id") -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise StatisticsError(f"{what} {value!r} is not a whole number")
    return int(value)


def _as_list(value: Any, what: str) -> list:
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise StatisticsError(f"{what} must be a list, not {value!r}")
    return list(value)


def _unique(items: list[str]) -> list[str]:
    return list(dict.fromkeys(items))


def _sigmas_at_1024(stats: WrinkleStatistics) -> np.ndarray:
    return stats.sigmas_px.astype(np.float64) * 1024.0 / stats.resolution


def _fmt_list(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:g}" for v in values) + "]"
