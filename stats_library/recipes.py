"""Recipes: the JSON trees of operators stored as an entry's `provenance` (SPEC §5).

Nodes:
- `{"entry": "h5:lib.h5#A"}`: a library entry, by URI;
- `{"op": "scale", "factor": 1.5, "regions": ["forehead"] | null, "scales": [1, 2] | null, "input": NODE}`;
- `{"op": "blend", "inputs": [{"weight": 0.5, "input": NODE}, ...]}`;
- `{"op": "mix", "regions": {"forehead": NODE, "cells:3,4": NODE}, "default": NODE}`;
- `{"unstored": {...}}`: an input that was never in a library (recorded, not re-evaluable).

Region keys are template region names or `cells:` plus comma-separated 0-based cell ids;
scales are numbered from 1 as on the command line. Entry URIs are kept as written, so relative
paths resolve against the current folder. `operators.evaluate` re-runs the operators on the
entries a recipe names; the arrays come out bit-identical to the first evaluation.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from stats_library import registry
from stats_library.atomic import read_json
from stats_library.errors import StoreError
from stats_library.statistics import StatisticsError

OPERATOR_OPS = ("scale", "blend", "mix")
CELLS_PREFIX = "cells:"
MAX_DEPTH = 64

_KEYS = {
    "scale": ({"op", "factor", "input"}, {"regions", "scales"}),
    "blend": ({"op", "inputs"}, set()),
    "mix": ({"op", "regions", "default"}, set()),
}


class RecipeError(StatisticsError):
    """A recipe is malformed or cannot be re-evaluated; the message says where and why."""


# ---- region keys ------------------------------------------------------------------------------


def cells_key(cells: list[int]) -> str:
    """The recipe key of an explicit cell list: `cells:3,4,5` (sorted, unique)."""
    if not cells:
        raise StatisticsError("a cell list must name at least one cell")
    return CELLS_PREFIX + ",".join(str(c) for c in sorted(set(cells)))


def parse_region_key(key: str) -> str | list[int]:
    """A region name, or the cell ids of a `cells:…` key."""
    if not key.startswith(CELLS_PREFIX):
        if not key or "=" in key or "," in key:
            raise StatisticsError(f"region {key!r} is not a region name or 'cells:ID,ID,...'")
        return key
    try:
        cells = [int(part) for part in key[len(CELLS_PREFIX):].split(",")]
    except ValueError:
        raise StatisticsError(f"region {key!r}: expected 'cells:' and comma-separated cell ids, e.g. cells:3,4") from None
    if not cells:
        raise StatisticsError(f"region {key!r} names no cells")
    return cells


# ---- validation -------------------------------------------------------------------------------


def validate_recipe(recipe: Any) -> list[str]:
    """Check the structure of `recipe` and the syntax of its URIs; return the entry URIs it
    refers to (unique, in order). Raise `RecipeError` naming the faulty node."""
    found: list[str] = []
    _check(recipe, "recipe", found, 0)
    return list(dict.fromkeys(found))


def _check(node: Any, path: str, found: list[str], depth: int) -> None:
    if depth > MAX_DEPTH:
        raise RecipeError(f"{path}: recipe nested deeper than {MAX_DEPTH} levels")
    if not isinstance(node, dict):
        raise RecipeError(f"{path}: expected a JSON object, got {_kind(node)}")
    if "entry" in node:
        if set(node) != {"entry"}:
            raise RecipeError(f"{path}: an entry node holds only 'entry', not {sorted(set(node) - {'entry'})}")
        uri = node["entry"]
        if not isinstance(uri, str):
            raise RecipeError(f"{path}.entry: expected a STORE#NAME string, got {_kind(uri)}")
        try:
            registry.split_entry_uri(uri)
        except StoreError as exc:
            raise RecipeError(f"{path}.entry: {exc}") from None
        found.append(uri)
        return
    if "unstored" in node:
        raise RecipeError(f"{path}: input was never stored in a library, so the recipe cannot be re-evaluated")
    op = node.get("op")
    if op is None:
        raise RecipeError(f"{path}: neither an 'op' nor an 'entry' node")
    if op not in _KEYS:
        raise RecipeError(f"{path}: unknown op {op!r} (expected one of {', '.join(OPERATOR_OPS)})")
    required, optional = _KEYS[op]
    missing = sorted(required - set(node))
    if missing:
        raise RecipeError(f"{path}: {op} needs key '{missing[0]}'")
    extra = sorted(set(node) - required - optional)
    if extra:
        raise RecipeError(f"{path}: {op} has unexpected key '{extra[0]}'")
    if op == "scale":
        factor = _check_number(node["factor"], f"{path}.factor")
        if factor < 0:
            raise RecipeError(f"{path}.factor: {factor:g} is negative")
        regions = node.get("regions")
        if regions is not None:
            if not isinstance(regions, list) or not regions or not all(isinstance(r, str) for r in regions):
                raise RecipeError(f"{path}.regions: expected null or a non-empty list of region names")
            for i, key in enumerate(regions):
                _check_region_key(key, f"{path}.regions[{i}]")
        scales = node.get("scales")
        if scales is not None and (not isinstance(scales, list) or not scales
                                   or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in scales)):
            raise RecipeError(f"{path}.scales: expected null or a non-empty list of scale numbers (1, 2, ...)")
        _check(node["input"], f"{path}.input", found, depth + 1)
    elif op == "blend":
        inputs = node["inputs"]
        if not isinstance(inputs, list) or not inputs:
            raise RecipeError(f"{path}.inputs: expected a non-empty list of {{\"weight\", \"input\"}} objects")
        weights = []
        for i, item in enumerate(inputs):
            where = f"{path}.inputs[{i}]"
            if not isinstance(item, dict) or set(item) != {"weight", "input"}:
                raise RecipeError(f"{where}: expected an object with exactly 'weight' and 'input'")
            weights.append(_check_number(item["weight"], f"{where}.weight"))
            _check(item["input"], f"{where}.input", found, depth + 1)
        if all(w == 0 for w in weights):
            raise RecipeError(f"{path}.inputs: the weights are all zero")
    else:
        regions = node["regions"]
        if not isinstance(regions, dict) or not regions:
            raise RecipeError(f"{path}.regions: expected a non-empty object of region → input")
        for key, child in regions.items():
            _check_region_key(key, f"{path}.regions[{key!r}]")
            _check(child, f"{path}.regions[{key!r}]", found, depth + 1)
        _check(node["default"], f"{path}.default", found, depth + 1)


def _check_number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RecipeError(f"{path}: expected a number, got {_kind(value)}")
    if not math.isfinite(value):
        raise RecipeError(f"{path}: {value} is not finite")
    return float(value)


def _check_region_key(key: str, path: str) -> None:
    try:
        parse_region_key(key)
    except StatisticsError as exc:
        raise RecipeError(f"{path}: {exc}") from None


def _kind(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(value), f"the number {value!r}" if isinstance(value, (int, float)) else type(value).__name__)


# ---- files ------------------------------------------------------------------------------------


def load_recipe(path: str | Path) -> dict[str, Any]:
    """Read and validate a recipe JSON file; errors name the file."""
    path = Path(path)
    recipe = read_json(path, RecipeError, "JSON recipe")
    try:
        validate_recipe(recipe)
    except RecipeError as exc:
        raise RecipeError(f"{path}: {exc}") from None
    return recipe


# ---- printing ---------------------------------------------------------------------------------


def format_recipe(recipe: Any, indent: int | None = None) -> str:
    """A recipe in words, e.g. `blend(0.5 × h5:lib.h5#A, 0.5 × h5:lib.h5#B)`; with `indent`,
    one argument per line. Never raises: unknown nodes are shown as JSON."""
    return _format(recipe, indent, 0)


def _format(node: Any, indent: int | None, level: int) -> str:
    if not isinstance(node, dict):
        return json.dumps(node)
    if isinstance(node.get("entry"), str):
        return node["entry"]
    if "unstored" in node:
        info = node["unstored"] if isinstance(node["unstored"], dict) else {}
        return f"<unstored: {info.get('description') or 'in-memory entry'}>"
    op = node.get("op")

    def sub(child: Any) -> str:
        return _format(child, indent, level + 1)

    if op == "scale" and "input" in node:
        args = [f"{_num(node.get('factor'))} × {sub(node['input'])}"]
        if node.get("regions"):
            args.append("regions=[" + ", ".join(map(str, node["regions"])) + "]")
        if node.get("scales"):
            args.append("scales=[" + ", ".join(map(str, node["scales"])) + "]")
    elif op == "blend" and isinstance(node.get("inputs"), list):
        args = [f"{_num(item.get('weight'))} × {sub(item.get('input'))}" if isinstance(item, dict) else sub(item)
                for item in node["inputs"]]
    elif op == "mix" and isinstance(node.get("regions"), dict):
        args = [f"{key}={sub(child)}" for key, child in node["regions"].items()]
        args.append(f"default={sub(node.get('default'))}")
    elif isinstance(op, str):
        args = [f"{key}={json.dumps(value, default=str)}" for key, value in node.items() if key != "op"]
    else:
        return json.dumps(node, default=str)
    if indent is None:
        return f"{op}({', '.join(args)})"
    inner = " " * (indent * (level + 1))
    return f"{op}(\n" + ",\n".join(inner + a for a in args) + "\n" + " " * (indent * level) + ")"


def _num(value: Any) -> str:
    return f"{value:g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else repr(value)
