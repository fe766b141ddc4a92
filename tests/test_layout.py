"""The package layout (docs/architecture.md): imports run down the layers, the old module paths
still import for one release with a DeprecationWarning, and the package warns of nothing."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import import_graph  # noqa: E402


def test_imports_run_down_the_layers():
    inner, outer = import_graph.graph()
    assert not import_graph.problems(inner, outer)
    assert "ddfenics.data.dataset" not in inner["ddfenics.data.tables"]   # the circle of old, broken


def test_the_checks_see_a_wrong_import():
    inner = {"ddfenics.data.dataset": {"ddfenics.solve.problem"}, "ddfenics.solve.problem": set(),
             "ddfenics.method.a": {"ddfenics.method.b"}, "ddfenics.method.b": {"ddfenics.method.a"}}
    found = import_graph.problems(inner, {"ddfenics.method.a": {"dolfinx"}})
    assert found == ["ddfenics.data.dataset imports ddfenics.solve.problem: layer 'data' stands below 'solve'",
                     "ddfenics.method.a imports ['dolfinx']: layer 'method' imports no dolfinx",
                     "circle of imports: ddfenics.method.a -> ddfenics.method.b"]


def test_old_paths_warn_and_hand_on_the_new_modules_names():
    """In a fresh interpreter: the package and all its public names load without a
    DeprecationWarning; then every old path warns once, naming the new one, and holds its names."""
    code = """
import importlib, warnings
warnings.simplefilter("error", DeprecationWarning)
import ddfenics as dd
for name in dd.__all__:
    getattr(dd, name)
from ddfenics._moved import MOVED
warnings.simplefilter("always", DeprecationWarning)
for old, new in MOVED.items():
    with warnings.catch_warnings(record=True) as caught:
        shim = importlib.import_module(old)
    assert [str(w.message).split(":")[0] for w in caught] == [f"{old} moved to {new}"], (old, caught)
    module = importlib.import_module(new)
    assert shim.__all__ and all(getattr(shim, n) is getattr(module, n) for n in shim.__all__), old
assert importlib.import_module("ddfenics.dataset").MaterialDataSet is dd.MaterialDataSet
print("ok")
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-3000:]


def test_the_architecture_doc_draws_the_code():
    """docs/architecture.md holds the graph scripts/import_graph.py draws today."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    drawn = text.split("```mermaid\n", 1)[1].split("```", 1)[0].strip()
    assert drawn == import_graph.mermaid(import_graph.graph()[0]), \
        "docs/architecture.md: the dependency graph is out of date; paste in `scripts/import_graph.py`'s"
