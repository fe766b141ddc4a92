"""The dependency picture of ddfenics, drawn from its imports (docs/architecture.md).

Reads every module of ``ddfenics/`` with :mod:`ast` (nothing is imported), takes the imports
of one ddfenics module by another (at module level or inside a function; imports under
``if TYPE_CHECKING:`` are annotations only and left out) and groups the modules by layer: a
subpackage (``data``, ``method``, ``fem``, ...) or a top-level module (``errors``, ``abort``,
...). It prints a mermaid graph of the layers, and checks the layering: every import runs
down :data:`LAYERS`, the data layer imports no dolfinx, and no modules import each other in a
circle. The shims at the old paths of moved modules (:data:`ddfenics._moved.MOVED`) are left
out. Exit status 1 when a check fails, with the imports at fault.

    .venv/bin/python scripts/import_graph.py            # the mermaid graph, then the checks
    .venv/bin/python scripts/import_graph.py --check    # the checks only
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ddfenics"
#: Layers from the ground up; a layer may import the layers before it. Top-level modules that
#: stand in one layer are named ``ddfenics.<module>``.
LAYERS = (
    ("errors", "import_order", "mpi_setup", "abort", "collective"),
    ("data",),
    ("method",),
    ("oracle",),
    ("fem",),
    ("output",),
    ("solve",),
    ("materials",),
    ("sampling",),
    ("cases",),
    ("jit", "comparison"),
)
#: Layers that must not import dolfinx (or its companions) at all.
NO_DOLFINX = ("data", "method", "sampling")
DOLFINX = ("dolfinx", "dolfinx_solver", "petsc4py", "ufl", "basix")


def modules() -> dict[str, Path]:
    """Module name -> file, for every module of the package but the shims of moved ones."""
    sys.path.insert(0, str(ROOT))
    from ddfenics._moved import MOVED
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if name not in MOVED and name != "ddfenics._moved":
            found[name] = path
    return found


def _type_checking_lines(tree: ast.Module) -> set[int]:
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                lines.update(range(child.lineno, child.end_lineno + 1))
    return lines


def imports(name: str, path: Path, known: set[str]) -> tuple[set[str], set[str]]:
    """The ddfenics modules that module ``name`` imports, and the other top-level packages."""
    tree = ast.parse(path.read_text(), str(path))
    typing_only = _type_checking_lines(tree)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    inner, outer = set(), set()
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in typing_only:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            (inner if t.split(".")[0] == "ddfenics" else outer).add(t if t.split(".")[0] == "ddfenics"
                                                                     else t.split(".")[0])
    return {t for t in inner if t in known and t != name}, outer


def layer_of(module: str) -> str:
    """``ddfenics.data.dataset`` -> ``data``; ``ddfenics.errors`` -> ``errors``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "ddfenics"


def rank(layer: str) -> int:
    return next((i for i, names in enumerate(LAYERS) if layer in names), len(LAYERS))


def graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """Module -> the ddfenics modules it imports, and module -> the other packages it imports."""
    found = modules()
    inner, outer = {}, {}
    for name, path in found.items():
        inner[name], outer[name] = imports(name, path, set(found))
    return inner, outer


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def problems(inner: dict[str, set[str]], outer: dict[str, set[str]]) -> list[str]:
    """What breaks the layering, one line each (empty: the layering holds)."""
    found = []
    for a, targets in sorted(inner.items()):
        for b in sorted(targets):
            la, lb = layer_of(a), layer_of(b)
            if la != lb and la != "ddfenics" and rank(lb) > rank(la):
                found.append(f"{a} imports {b}: layer {la!r} stands below {lb!r}")
    for a, packages in sorted(outer.items()):
        if layer_of(a) in NO_DOLFINX and packages & set(DOLFINX):
            found.append(f"{a} imports {sorted(packages & set(DOLFINX))}: layer {layer_of(a)!r} imports no dolfinx")
    found += [f"circle of imports: {' -> '.join(c)}" for c in circles(inner)]
    return found


def mermaid(inner: dict[str, set[str]]) -> str:
    """The layers and the imports between them, as a mermaid flowchart (A --> B: A imports B)."""
    edges = sorted({(layer_of(a), layer_of(b)) for a, ts in inner.items() for b in ts
                    if layer_of(a) != layer_of(b) and "ddfenics" not in (layer_of(a), layer_of(b))})
    lines = ["flowchart BT"] + [f"    {a} --> {b}" for a, b in edges]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="print only what breaks the layering")
    args = ap.parse_args()
    inner, outer = graph()
    if not args.check:
        print(mermaid(inner))
    found = problems(inner, outer)
    for p in found:
        print(p, file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
