"""Check that the issue-14 moves kept every definition: each top-level definition of the old
modules (at git ref OLD, default 38cd642, where the branch started) is found in exactly one new
module of the working tree, with the same text apart from import lines, the dropped `tpl.` /
`operators.` qualifiers, two private helpers made public and the indentation of continuation
lines. `python scripts/issue14/check_moves.py [OLD]` prints the table old -> new."""
import ast
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
OLD_REF = sys.argv[1] if len(sys.argv) > 1 else "38cd642"

MOVES = {  # old module -> candidate new modules
    "app/engine/facemaps.py": ["app/engine/meshes.py", "app/engine/align.py", "app/engine/ellipsoid.py",
                               "app/engine/raster.py", "app/engine/frames.py", "app/engine/facemaps.py",
                               "app/engine/faces.py", "app/engine/views.py"],
    "app/engine/template.py": ["app/engine/landmarks.py", "app/engine/template.py", "app/engine/placement.py",
                               "app/engine/cells.py"],
    "app/engine/atomic.py": ["stats_library/atomic.py"],
    "app/engine/profiles.py": ["app/engine/profiles.py", "stats_library/atomic.py"],
    "stats_library/recipes.py": ["stats_library/recipes.py", "stats_library/operators.py"],
}
RENAMES = {"_unit": "unit_vectors", "_non_convex_cells": "non_convex_cells"}
DROPPED_QUALIFIERS = ("tpl", "operators")


def definitions(source: str) -> dict[str, str]:
    tree = ast.parse(source)
    lines = source.splitlines(keepends=True)
    out: dict[str, str] = {}
    last = None
    for i, node in enumerate(tree.body):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        if i == 0 and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue
        if isinstance(node, ast.Expr) and last:  # an attribute docstring or a statement of the one before
            out[last] += "".join(lines[node.lineno - 1:node.end_lineno])
            continue
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            start, name = min([d.lineno for d in node.decorator_list] + [node.lineno]), node.name
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            target = node.targets[0] if isinstance(node, ast.Assign) else node.target
            start, name = node.lineno, target.id
        else:
            raise SystemExit(f"unexpected top-level statement at line {node.lineno}")
        out[name] = "".join(lines[start - 1:node.end_lineno])
        last = name
    return out


def normalized(text: str) -> str:
    for q in DROPPED_QUALIFIERS:
        text = re.sub(rf"(?<![\w.]){q}\.(?=[A-Za-z_])", "", text)
    for old, new in RENAMES.items():
        text = re.sub(rf"(?<![\w.]){old}\b", new, text)
    text = re.sub(r"(?m)^[ \t]*(from [\w.]+ )?import [^\n]*\n", "", text)  # function-level imports
    text = re.sub(r"\n\s*\n", "\n", text)  # blank lines (one went with a removed import)
    text = re.sub(r"(?m)^[ \t]+(?=\S)", "", text)  # indentation of continuation lines
    return text


def main() -> int:
    problems = 0
    rows = []
    for old_path, candidates in MOVES.items():
        old = definitions(subprocess.run(["git", "-C", str(REPO), "show", f"{OLD_REF}:{old_path}"],
                                         capture_output=True, text=True, check=True).stdout)
        new = {c: definitions((REPO / c).read_text()) for c in candidates if (REPO / c).is_file()}
        for name, text in old.items():
            new_name = RENAMES.get(name, name)
            homes = [c for c, defs in new.items() if new_name in defs]
            if old_path == "app/engine/profiles.py" and homes == ["app/engine/profiles.py"]:
                continue
            if old_path == "stats_library/recipes.py" and homes == ["stats_library/recipes.py"]:
                continue
            if len(homes) != 1:
                print(f"PROBLEM {old_path}:{name}: found in {homes or 'no module'}")
                problems += 1
                continue
            same = normalized(new[homes[0]][new_name]) == normalized(text)
            if not same:
                print(f"PROBLEM {old_path}:{name}: text differs in {homes[0]}")
                problems += 1
            rows.append((old_path, name, homes[0], new_name))
    for old_path, name, home, new_name in rows:
        label = name if name == new_name else f"{name} -> {new_name}"
        print(f"{old_path[:-3].replace('/', '.'):26s} {label:34s} {home[:-3].replace('/', '.')}")
    print(f"{len(rows)} definitions moved or kept, {problems} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
