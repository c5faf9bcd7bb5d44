"""Rewrite importers of the split modules app.engine.facemaps and app.engine.template (issue 14).

`python scripts/issue14/rewrite_importers.py FILE.py ...`: `from app.engine import facemaps
[as A]` + `A.load_face` becomes `load_face` with `from app.engine.faces import load_face` added
beside the module import (same scope); `from app.engine.template import a, b` is regrouped by
the new homes (see moves.py). Module imports left unused are for `ruff check --select F401
--fix`, import order for `ruff check --select I --fix`. Nothing else in a file changes. For
merging branches that were cut before the split; delete this folder once they are merged.
"""
import ast
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from moves import OLD, new_home

PKG = "app.engine"


def format_import(indent: str, module: str, names: list[str], width: int = 120) -> str:
    head = f"{indent}from {PKG}.{module} import "
    line = head + ", ".join(names)
    if len(line) <= width:
        return line + "\n"
    lines, current = [], head + "("
    pad = " " * len(current)
    for i, n in enumerate(names):
        piece = n + (", " if i < len(names) - 1 else ")")
        if len(current) + len(piece.rstrip()) > width and current.strip() not in ("", head.strip() + " ("):
            lines.append(current.rstrip())
            current = pad
        current += piece
    lines.append(current)
    return "\n".join(lines) + "\n"


def scopes_of(tree):
    """Map node -> innermost enclosing function (or None)."""
    parent = {}
    for node in ast.walk(tree):
        for child in ast.iter_child_nodes(node):
            parent[child] = node
    def scope(node):
        while node in parent:
            node = parent[node]
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                return node
        return None
    return scope


def rewrite(path: Path) -> bool:
    src = path.read_text()
    tree = ast.parse(src)
    scope = scopes_of(tree)
    lines = src.splitlines(keepends=True)
    bindings = {}  # (scope, alias) -> (old module, import node)
    direct = []  # ImportFrom nodes of an old module
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0:
            if node.module == PKG:
                for a in node.names:
                    if a.name in OLD:
                        bindings[(scope(node), a.asname or a.name)] = (a.name, node)
            elif node.module and node.module.startswith(PKG + ".") and node.module.split(".")[-1] in OLD:
                direct.append(node)
    edits = []  # (line index, col start, col end, text)
    needed = defaultdict(set)  # import node -> {(module, name)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            alias = node.value.id
            s = scope(node)
            chain = []
            while True:
                chain.append(s)
                if s is None:
                    break
                s = scope(s)
            binding = next((bindings[(sc, alias)] for sc in chain if (sc, alias) in bindings), None)
            if binding is None:
                continue
            old, imp = binding
            home = new_home(old, node.attr)
            if home is None or home[0] == old:
                continue
            module, name = home
            assert node.lineno == node.end_lineno
            edits.append((node.lineno - 1, node.col_offset, node.end_col_offset, name))
            needed[imp].add((module, name))
    if not edits and not direct:
        return False
    for li, c0, c1, text in sorted(edits, key=lambda e: (e[0], -e[1])):
        line = lines[li]
        lines[li] = line[:c0] + text + line[c1:]
    # insertions and replacements of import statements, bottom to top
    ops = []
    for imp, items in needed.items():
        indent = " " * imp.col_offset
        groups = defaultdict(list)
        for module, name in items:
            groups[module].append(name)
        text = "".join(format_import(indent, m, sorted(groups[m], key=_sort_key)) for m in sorted(groups))
        ops.append((imp.end_lineno, imp.end_lineno, text))  # insert after
    for imp in direct:
        old = imp.module.split(".")[-1]
        indent = " " * imp.col_offset
        groups = defaultdict(list)
        for a in imp.names:
            module, name = new_home(old, a.name) or (old, a.name)
            groups[module].append(name + (f" as {a.asname}" if a.asname else ""))
        text = "".join(format_import(indent, m, sorted(groups[m], key=_sort_key)) for m in sorted(groups))
        ops.append((imp.lineno - 1, imp.end_lineno, text))  # replace
    for start, end, text in sorted(ops, key=lambda o: -o[0]):
        lines[start:end] = [text]
    path.write_text("".join(lines))
    return True


def _sort_key(name: str):
    """isort's order within an import: CONSTANTS, Classes, functions."""
    return (0 if name.isupper() else 1 if name[0].isupper() else 2, name)


if __name__ == "__main__":
    for f in sys.argv[1:]:
        if rewrite(Path(f)):
            print("rewrote", f)
