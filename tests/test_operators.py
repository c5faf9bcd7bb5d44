"""Operators on statistics entries and their recipes (SPEC §5, paper §6.2 / Fig. 17), with numbers,
and the `wrinkles stats scale|blend|mix|eval|recipe` commands (SPEC §12)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from app import cli
from stats_library import operators, recipes, registry
from stats_library.errors import EntryNotFoundError
from stats_library.recipes import RecipeError
from stats_library.statistics import StatisticsError, WrinkleStatistics, profile_extent
from tests.test_hdf5_store import make_stats

F64 = np.float64


def at_resolution(stats: WrinkleStatistics, resolution: int, radius: int, seed: int) -> WrinkleStatistics:
    """The same template and scale set measured on a map of another size (σ scale with N)."""
    rng = np.random.default_rng(seed)
    m, cells = stats.theta.shape[:2]
    return dataclasses.replace(
        stats,
        theta=rng.random((m, cells, 8, radius + 1), dtype=np.float32) * 0.01,
        sigmas_px=stats.sigmas_px * (resolution / stats.resolution),
        resolution=resolution,
    )


def cells_of(stats: WrinkleStatistics, *regions: str) -> np.ndarray:
    return np.array([i for i, r in enumerate(stats.cell_regions) if r in regions])


def bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


@pytest.fixture
def a() -> WrinkleStatistics:
    return make_stats(1)


@pytest.fixture
def b() -> WrinkleStatistics:
    return make_stats(2)


# ---- scale --------------------------------------------------------------------------------------


def test_scale_multiplies_exactly_the_chosen_cells_and_scales(a: WrinkleStatistics) -> None:
    out = operators.scale(a, 1.5, regions=["forehead", "cheek_L"], scales=[2, 4])
    cells = cells_of(a, "forehead", "cheek_L")
    chosen = np.zeros(a.theta.shape, dtype=bool)
    chosen[np.ix_([1, 3], cells)] = True
    expected = np.where(chosen, (a.theta.astype(F64) * 1.5).astype(np.float32), a.theta)
    assert bits(out.theta) == bits(expected)
    assert not np.array_equal(out.theta[chosen], a.theta[chosen])
    assert bits(out.theta[~chosen]) == bits(a.theta[~chosen])
    assert bits(out.lines) == bits(a.lines)
    assert np.array_equal(out.extent, profile_extent(out.theta))
    assert out.provenance == {"op": "scale", "factor": 1.5, "regions": ["forehead", "cheek_L"], "scales": [2, 4],
                              "input": operators.input_recipe(a)}
    assert a.theta is not out.theta and bits(a.theta) == bits(make_stats(1).theta), "input untouched"


def test_scale_defaults_to_all_cells_or_all_scales(a: WrinkleStatistics) -> None:
    everything = operators.scale(a, 0.25)
    assert bits(everything.theta) == bits((a.theta.astype(F64) * 0.25).astype(np.float32))
    by_cells = operators.scale(a, 2.0, regions=[(3, 0)])
    assert by_cells.provenance["regions"] == ["cells:0,3"] and by_cells.provenance["scales"] is None
    assert bits(by_cells.theta[:, [0, 3]]) == bits(a.theta[:, [0, 3]] * np.float32(2))
    assert bits(by_cells.theta[:, 4:]) == bits(a.theta[:, 4:])


@pytest.mark.parametrize("kwargs, fragment", [
    (dict(factor=-1.0), "negative"),
    (dict(factor=float("nan")), "not finite"),
    (dict(factor="2"), "not a number"),
    (dict(factor=2.0, regions=["nose"]), "unknown region 'nose'"),
    (dict(factor=2.0, regions=["masked"]), "takes no statistics"),
    (dict(factor=2.0, regions=[(99,)]), "cell 99 is outside"),
    (dict(factor=2.0, scales=[0]), "scale 0 is outside 1..6"),
    (dict(factor=2.0, scales=[7]), "scale 7 is outside 1..6"),
    (dict(factor=2.0, regions=[]), "empty"),
])
def test_scale_refuses_bad_arguments(a: WrinkleStatistics, kwargs: dict, fragment: str) -> None:
    with pytest.raises(StatisticsError, match=fragment):
        operators.scale(a, **kwargs)


# ---- blend --------------------------------------------------------------------------------------


def test_blend_with_weights_one_zero_returns_the_first_entry(a: WrinkleStatistics, b: WrinkleStatistics) -> None:
    out = operators.blend([(a, 1.0), (b, 0.0)])
    assert bits(out.theta) == bits(a.theta) and bits(out.lines) == bits(a.lines)
    assert np.array_equal(out.extent, profile_extent(a.theta))
    assert bits(operators.blend([(a, 0), (b, 1)]).theta) == bits(b.theta)


def test_blend_is_linear(a: WrinkleStatistics, b: WrinkleStatistics) -> None:
    c = make_stats(3)
    for weights in [(0.3, 0.7), (0.25, 0.9), (2.0, 0.5)]:
        out = operators.blend(list(zip([a, b], weights)))
        expected = (weights[0] * a.theta.astype(F64) + weights[1] * b.theta.astype(F64)).astype(np.float32)
        assert bits(out.theta) == bits(expected), weights
    three = operators.blend([(a, 0.2), (b, 0.3), (c, 0.5)])
    assert np.allclose(three.theta, 0.2 * a.theta + 0.3 * b.theta + 0.5 * c.theta, rtol=1e-6, atol=0)
    assert three.provenance["op"] == "blend" and [i["weight"] for i in three.provenance["inputs"]] == [0.2, 0.3, 0.5]


def test_blend_lines_keep_every_observed_bin(a: WrinkleStatistics, b: WrinkleStatistics) -> None:
    a.lines[0, 0] = 0
    b.lines[0, 0, :4] = 0
    out = operators.blend([(a, 0.5), (b, 0.5)])
    expected = np.rint(0.5 * a.lines.astype(F64) + 0.5 * b.lines).astype(np.int32)
    observed = (a.lines > 0) | (b.lines > 0)
    expected[observed & (expected == 0)] = 1
    assert bits(out.lines) == bits(expected)
    assert np.all((out.lines > 0) == observed)
    assert np.all(out.lines[0, 0, :4] == 0) and np.all(out.lines[0, 0, 4:] >= 1)


def test_blend_extrapolation_is_clipped_at_zero(a: WrinkleStatistics, b: WrinkleStatistics) -> None:
    out = operators.blend([(a, 1.5), (b, -0.5)])
    raw = 1.5 * a.theta.astype(F64) - 0.5 * b.theta.astype(F64)
    assert (raw < 0).any()
    assert bits(out.theta) == bits(np.maximum(raw, 0).astype(np.float32))


def reference_resample(theta: np.ndarray, from_res: int, to_res: int, length: int) -> np.ndarray:
    """Plain np.interp per profile: value at t px on the target map = source at t·from/to px."""
    out = np.zeros(theta.shape[:-1] + (length,))
    x = np.arange(length) * from_res / to_res
    src = np.arange(theta.shape[-1])
    for index in np.ndindex(theta.shape[:-1]):
        out[index] = np.interp(x, src, theta[index].astype(F64), right=0.0)
    return out


@pytest.mark.parametrize("first, second", [((1024, 20), (2048, 30)), ((1024, 20), (512, 6)), ((2048, 40), (1024, 16))])
def test_blend_resamples_other_resolutions_in_r(first: tuple, second: tuple) -> None:
    base = make_stats(4, m=3, cells=8)
    x = at_resolution(base, *first, seed=5)
    y = at_resolution(base, *second, seed=6)
    out = operators.blend([(x, 0.0), (y, 1.0)])
    assert out.resolution == x.resolution and out.theta.shape == x.theta.shape
    expected = reference_resample(y.theta, y.resolution, x.resolution, x.max_radius + 1)
    assert np.allclose(out.theta, expected, rtol=1e-6, atol=1e-9)
    stop = int(np.floor(y.max_radius * x.resolution / y.resolution))
    if stop < x.max_radius:
        assert np.all(out.theta[..., stop + 1:] == 0) and np.any(out.theta[..., stop] > 0), "zero beyond the end"
    half = operators.blend([(x, 0.5), (y, 0.5)])
    assert np.allclose(half.theta, 0.5 * x.theta + 0.5 * expected, rtol=1e-6, atol=1e-9)


# ---- mix ----------------------------------------------------------------------------------------


def test_mix_takes_each_region_from_its_entry(a: WrinkleStatistics, b: WrinkleStatistics) -> None:
    c = make_stats(3)
    out = operators.mix({"forehead": a, (2, 6): c}, default=b)
    from_a = cells_of(a, "forehead")
    from_c = np.array([2, 6])
    rest = np.setdiff1d(np.arange(a.n_cells), np.concatenate([from_a, from_c]))
    for source, cells in ((a, from_a), (c, from_c), (b, rest)):
        assert bits(out.theta[:, cells]) == bits(source.theta[:, cells])
        assert bits(out.lines[:, cells]) == bits(source.lines[:, cells])
    assert set(out.provenance["regions"]) == {"forehead", "cells:2,6"}
    assert out.provenance["default"] == operators.input_recipe(b)


def test_mix_resamples_to_the_default_resolution(a: WrinkleStatistics) -> None:
    hi = at_resolution(a, 2048, 30, seed=8)
    out = operators.mix({"glabella": hi}, default=a)
    cells = cells_of(a, "glabella")
    expected = reference_resample(hi.theta[:, cells], 2048, 1024, a.max_radius + 1)
    assert np.allclose(out.theta[:, cells], expected, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("choices, fragment", [
    ({"chin": "A"}, "unknown region 'chin'"),
    ({"forehead": "A", (0,): "A"}, "cell 0 is in both"),
    ({}, "at least one region"),
])
def test_mix_refuses_bad_regions(a: WrinkleStatistics, b: WrinkleStatistics, choices: dict, fragment: str) -> None:
    with pytest.raises(StatisticsError, match=fragment):
        operators.mix({key: a for key in choices}, default=b)


# ---- compatibility ------------------------------------------------------------------------------


@pytest.mark.parametrize("change, fragment", [
    (dict(template_sha256=hashlib.sha256(b"other").hexdigest()), "different face templates"),
    (dict(template_id="default-v2"), "different face templates"),
    (dict(sigmas_px=np.array([2, 4, 6, 10, 18, 30], np.float32)), "different scale sets"),
    (dict(resolution=2048), "different scale sets"),
])
def test_incompatible_entries_are_refused_naming_both(tmp_path: Path, change: dict, fragment: str) -> None:
    lib = tmp_path / "lib.h5"
    registry.put_entry(f"h5:{lib}#A", make_stats(1))
    registry.put_entry(f"h5:{lib}#B", dataclasses.replace(make_stats(2), **change))
    a, b = registry.get_entry(f"h5:{lib}#A"), registry.get_entry(f"h5:{lib}#B")
    for call in (lambda: operators.blend([(a, 0.5), (b, 0.5)]), lambda: operators.mix({"forehead": b}, default=a)):
        with pytest.raises(StatisticsError, match=fragment) as info:
            call()
        assert f"'h5:{lib}#A'" in str(info.value) and f"'h5:{lib}#B'" in str(info.value)


def test_fewer_scales_are_refused(a: WrinkleStatistics) -> None:
    with pytest.raises(StatisticsError, match="different scale sets"):
        operators.blend([(a, 0.5), (make_stats(2, m=5), 0.5)])


# ---- recipes ------------------------------------------------------------------------------------


@pytest.fixture
def library(tmp_path: Path) -> str:
    uri = f"h5:{tmp_path / 'lib.h5'}"
    registry.put_entry(f"{uri}#A", make_stats(1))
    registry.put_entry(f"{uri}#B", make_stats(2))
    registry.put_entry(f"{uri}#HI", at_resolution(make_stats(3), 2048, 30, seed=9))
    return uri


def test_recipes_round_trip_and_re_evaluate_bit_exactly(library: str) -> None:
    a, b, hi = (registry.get_entry(f"{library}#{n}") for n in ("A", "B", "HI"))
    eyes = operators.scale(a, 1.5, regions=["glabella"], scales=[1, 3])
    mixed = operators.mix({"forehead": operators.blend([(eyes, 0.4), (hi, 0.6)]), "cells:2,3": b}, default=a)
    recipe = json.loads(json.dumps(mixed.provenance))
    assert recipes.validate_recipe(recipe) == [f"{library}#A", f"{library}#HI", f"{library}#B"]
    again = operators.evaluate(recipe)
    for key in ("theta", "lines", "extent"):
        assert bits(getattr(again, key)) == bits(getattr(mixed, key)), key
    assert again.provenance == recipe
    registry.put_entry(f"{library}#M", mixed)
    stored = registry.get_entry(f"{library}#M")
    assert stored.provenance == recipe and bits(operators.evaluate(stored.provenance).theta) == bits(stored.theta)
    assert operators.input_recipe(stored) == {"entry": f"{library}#M"}


def test_format_recipe(library: str) -> None:
    a, b = registry.get_entry(f"{library}#A"), registry.get_entry(f"{library}#B")
    blended = operators.blend([(a, 0.5), (b, 0.5)])
    assert recipes.format_recipe(blended.provenance) == f"blend(0.5 × {library}#A, 0.5 × {library}#B)"
    assert blended.description == recipes.format_recipe(blended.provenance)
    scaled = operators.scale(blended, 1.5, regions=["forehead"], scales=[2])
    text = recipes.format_recipe(scaled.provenance)
    assert text == f"scale(1.5 × blend(0.5 × {library}#A, 0.5 × {library}#B), regions=[forehead], scales=[2])"
    mixed = operators.mix({"forehead": a}, default=b)
    assert recipes.format_recipe(mixed.provenance) == f"mix(forehead={library}#A, default={library}#B)"
    assert recipes.format_recipe(scaled.provenance, indent=2).splitlines()[:3] == [
        "scale(", "  1.5 × blend(", f"    0.5 × {library}#A,"]
    assert recipes.format_recipe({"op": "extract", "args": {"size": 64}}) == 'extract(args={"size": 64})'


def test_in_memory_inputs_are_recorded_but_not_re_evaluable(a: WrinkleStatistics) -> None:
    out = operators.scale(a, 2.0)
    assert out.provenance["input"]["unstored"]["description"] == a.description
    with pytest.raises(RecipeError, match="never stored in a library"):
        operators.evaluate(out.provenance)


ENTRY = {"entry": "h5:lib.h5#A"}
MALFORMED = [
    ([1, 2], "expected a JSON object"),
    ({"op": "warp", "input": ENTRY}, "unknown op 'warp'"),
    ({"factor": 2, "input": ENTRY}, "neither an 'op' nor an 'entry'"),
    ({"op": "scale", "input": ENTRY}, "scale needs key 'factor'"),
    ({"op": "scale", "factor": 2, "input": ENTRY, "colour": 1}, "unexpected key 'colour'"),
    ({"op": "scale", "factor": "big", "input": ENTRY}, "recipe.factor: expected a number"),
    ({"op": "scale", "factor": 2, "scales": [0], "input": ENTRY}, "recipe.scales"),
    ({"op": "scale", "factor": 2, "regions": ["cells:x"], "input": ENTRY}, "cells:x"),
    ({"op": "blend", "inputs": []}, "non-empty list"),
    ({"op": "blend", "inputs": [{"weight": "½", "input": ENTRY}]}, r"inputs\[0\].weight: expected a number"),
    ({"op": "blend", "inputs": [{"weight": float("inf"), "input": ENTRY}]}, "not finite"),
    ({"op": "blend", "inputs": [{"weight": 0, "input": ENTRY}]}, "all zero"),
    ({"op": "blend", "inputs": [{"weight": 1, "input": {"entry": "zip:lib#A"}}]}, "unknown scheme 'zip:'"),
    ({"op": "mix", "regions": {"forehead": {"entry": "lib.h5"}}, "default": ENTRY}, "names no entry"),
    ({"op": "mix", "regions": {}, "default": ENTRY}, "non-empty object"),
    ({"op": "mix", "regions": {"forehead": ENTRY}}, "mix needs key 'default'"),
]


@pytest.mark.parametrize("recipe, fragment", MALFORMED)
def test_malformed_recipes_are_refused_clearly(recipe: object, fragment: str) -> None:
    with pytest.raises(RecipeError, match=fragment) as info:
        recipes.validate_recipe(recipe)
    assert "\n" not in str(info.value)
    with pytest.raises(RecipeError):
        operators.evaluate(recipe)  # type: ignore[arg-type]


def test_unknown_entry_fails_before_computing(library: str) -> None:
    recipe = {"op": "blend", "inputs": [{"weight": 1, "input": {"entry": f"{library}#A"}},
                                        {"weight": 1, "input": {"entry": f"{library}#nope"}}]}
    with pytest.raises(EntryNotFoundError, match="no entry 'nope'"):
        operators.evaluate(recipe)


# ---- command line -------------------------------------------------------------------------------


def digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_cli_scale_blend_mix_end_to_end(library: str, tmp_path: Path, capsys) -> None:
    lib = library[len("h5:"):]
    a, b = registry.get_entry(f"{library}#A"), registry.get_entry(f"{library}#B")
    assert cli.main(["stats", "scale", f"{lib}#A", "1.5", "--regions", "forehead,glabella", "--scales", "1,2",
                     "-o", f"{library}#S"]) == 0
    s = registry.get_entry(f"{library}#S")
    assert bits(s.theta) == bits(operators.scale(a, 1.5, regions=["forehead", "glabella"], scales=[1, 2]).theta)
    assert s.provenance["input"] == {"entry": f"h5:{lib}#A"}

    out = f"dir:{tmp_path / 'derived'}"
    assert cli.main(["stats", "blend", f"{library}#A:0.25", f"{library}#S:0.75", "-o", f"{out}#C"]) == 0
    c = registry.get_entry(f"{out}#C")
    expected = (0.25 * a.theta.astype(F64) + 0.75 * s.theta.astype(F64)).astype(np.float32)
    assert bits(c.theta) == bits(expected)

    assert cli.main(["stats", "mix", "--region", f"forehead={library}#A", "--region", f"cells:2,3={out}#C",
                     "--default", f"{library}#B", "-o", f"{library}#M"]) == 0
    m = registry.get_entry(f"{library}#M")
    assert bits(m.theta) == bits(operators.mix({"forehead": a, (2, 3): c}, default=b).theta)
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed[-1] == f"{library}#M: mix(forehead={library}#A, cells:2,3={out}#C, default={library}#B)"

    assert cli.main(["stats", "show", f"{library}#M"]) == 0
    assert f"recipe mix(forehead={library}#A" in capsys.readouterr().out
    assert cli.main(["stats", "recipe", f"{library}#M", "--json"]) == 0
    recipe_file = tmp_path / "m.json"
    recipe_file.write_text(capsys.readouterr().out)
    assert cli.main(["stats", "eval", str(recipe_file), "-o", f"{library}#M2"]) == 0
    assert cli.main(["stats", "eval", f"{library}#M", "-o", f"{out}#M3"]) == 0
    for again in (registry.get_entry(f"{library}#M2"), registry.get_entry(f"{out}#M3")):
        assert bits(again.theta) == bits(m.theta) and bits(again.lines) == bits(m.lines)
    assert cli.main(["stats", "scale", f"{library}#A", "2", "-o", f"{library}#S", "--overwrite"]) == 0
    assert bits(registry.get_entry(f"{library}#S").theta) == bits(operators.scale(a, 2.0).theta)
    assert cli.main(["stats", "scale", f"{library}#A", "3", "--regions", "cells:0,5,glabella,cells:7",
                     "-o", f"{library}#S3"]) == 0
    s3 = registry.get_entry(f"{library}#S3")
    assert s3.provenance["regions"] == ["cells:0,5", "glabella", "cells:7"]
    assert bits(s3.theta) == bits(operators.scale(a, 3.0, regions=[(0, 5), "glabella", (7,)]).theta)


BAD_CLI = [
    (["stats", "scale", "zip:{lib}#A", "2", "-o", "{lib}#X"], "unknown scheme 'zip:'"),
    (["stats", "scale", "{lib}#nope", "2", "-o", "{lib}#X"], "no entry 'nope'"),
    (["stats", "scale", "{lib}#A", "2", "--regions", "nose", "-o", "{lib}#X"], "unknown region 'nose'"),
    (["stats", "scale", "{lib}#A", "2", "--scales", "1,x", "-o", "{lib}#X"], "--scales"),
    (["stats", "scale", "{lib}#A", "2", "--scales", "9", "-o", "{lib}#X"], "scale 9 is outside"),
    (["stats", "scale", "{lib}#A", "-2", "-o", "{lib}#X"], "negative"),
    (["stats", "scale", "{lib}#A", "2", "-o", "{lib}#B"], "exists already"),
    (["stats", "scale", "{lib}#A", "2", "-o", "{lib}#bad/name"], "bad/name"),
    (["stats", "scale", "{lib}#A", "2", "-o", "zip:{lib}#X"], "unknown scheme 'zip:'"),
    (["stats", "blend", "{lib}#A:0.5", "{lib}#odd:0.5", "-o", "{lib}#X"], "different face templates"),
    (["stats", "blend", "{lib}#A:0.5", "{lib}#B", "-o", "{lib}#X"], "expected STORE#NAME:WEIGHT"),
    (["stats", "blend", "{lib}#A:half", "-o", "{lib}#X"], "weight 'half' is not a number"),
    (["stats", "blend", "{lib}#A:0", "-o", "{lib}#X"], "all zero"),
    (["stats", "mix", "--region", "forehead={lib}#odd", "--default", "{lib}#A", "-o", "{lib}#X"], "different face templates"),
    (["stats", "mix", "--region", "chin={lib}#B", "--default", "{lib}#A", "-o", "{lib}#X"], "unknown region 'chin'"),
    (["stats", "mix", "--region", "forehead", "--default", "{lib}#A", "-o", "{lib}#X"], "REGION=STORE#NAME"),
    (["stats", "eval", "{bad_recipe}", "-o", "{lib}#X"], "unknown op 'warp'"),
    (["stats", "eval", "{not_json}", "-o", "{lib}#X"], "not a valid JSON recipe"),
    (["stats", "eval", "{lib}#A", "-o", "{lib}#X"], "was not made by operators"),
]


@pytest.mark.parametrize("args, fragment", BAD_CLI)
def test_cli_bad_input_one_line_exit_2_nothing_written(tmp_path: Path, capsys, args: list, fragment: str) -> None:
    lib = tmp_path / "lib.h5"
    registry.put_entry(f"{lib}#A", make_stats(1))
    registry.put_entry(f"{lib}#B", make_stats(2))
    registry.put_entry(f"{lib}#odd", dataclasses.replace(make_stats(3), template_sha256="0" * 64))
    (tmp_path / "bad.json").write_text(json.dumps({"op": "warp", "input": {"entry": f"{lib}#A"}}))
    (tmp_path / "text.json").write_text("{not json")
    before = digests(tmp_path)
    names = dict(lib=str(lib), bad_recipe=str(tmp_path / "bad.json"), not_json=str(tmp_path / "text.json"))
    assert cli.main([arg.format(**names) for arg in args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("wrinkles: error: "), err
    assert fragment in err
    assert digests(tmp_path) == before
