"""The layer that only reads files imports no FEniCSx (issue 16, item 1).

The sampling loop, the data sets and the results reader are imported in a fresh interpreter
in which every import of dolfinx, ufl, basix, petsc4py and dolfinx_solver raises
ImportError, as on a machine without FEniCSx.
"""

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ddfenics.errors import FormatError
from ddfenics.sampling.analysis import Analysis, RegionAnalysis

ROOT = Path(__file__).resolve().parents[1]
BLOCKED = ("dolfinx", "ufl", "basix", "petsc4py", "dolfinx_solver")
FILE_LAYER = ("ddfenics", "ddfenics.sampling", "ddfenics.sampling.analysis", "ddfenics.sampling.coverage",
              "ddfenics.sampling.orchestrator", "ddfenics.sampling.clustering", "ddfenics.sampling.expansion",
              "ddfenics.sampling.experiments", "ddfenics.data.dataset", "ddfenics.data.tables", "ddfenics.output.results")

_BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ImportError(f"blocked for the test: {{name}}")
sys.meta_path.insert(0, Block())
"""


def _run_blocked(code: str) -> subprocess.CompletedProcess:
    script = _BLOCKER.format(blocked=BLOCKED) + textwrap.dedent(code)
    return subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"})


def test_the_blocker_blocks():
    """The check can fail: a module that needs dolfinx does not import under the blocker."""
    p = _run_blocked("import ddfenics.output.results_writer")
    assert p.returncode != 0 and "blocked for the test: dolfinx" in p.stderr


@pytest.mark.parametrize("module", FILE_LAYER)
def test_file_layer_imports_without_dolfinx(module):
    p = _run_blocked(f"""
        import importlib, sys
        importlib.import_module({module!r})
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in {BLOCKED!r})
        assert not loaded, loaded
        print("ok")
    """)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-2000:]


def test_results_reader_reads_without_dolfinx(tmp_path):
    """DDResults opens a file and rejects a foreign one with the file's name, under the blocker."""
    import h5py
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "something-else"
    p = _run_blocked(f"""
        from ddfenics.errors import FormatError
        from ddfenics.output.results import DDResults
        try:
            DDResults({str(path)!r})
        except FormatError as exc:
            print(exc)
    """)
    assert p.returncode == 0, p.stderr[-2000:]
    assert str(path) in p.stdout and "not a ddfenics-results v1 file" in p.stdout


def test_analysis_file_round_trip(tmp_path):
    """Analysis.save writes the documented keys; Analysis.load reads them back exactly."""
    region = RegionAnalysis(np.array([1, 3]), np.array([0, -1]), np.array([1]), 0.25, 2)
    a = Analysis(np.array([0.1, 0.5, 0.2, 0.9]), np.array([4, 5, 6, 7]), np.array([2, 2, 2, 2]),
                 np.array([0, 0, 0, 0]), np.array([False, True, False, True]), {"band_1": region})
    a.save(tmp_path / "analysis.npz")
    with np.load(tmp_path / "analysis.npz") as f:
        assert sorted(f.files) == sorted(["coverage_distance", "coverage_cell", "coverage_step", "coverage_region",
                                          "poorly_covered", "band_1_samples", "band_1_labels",
                                          "band_1_representatives", "band_1_radius", "band_1_min_samples"])
    b = Analysis.load(tmp_path / "analysis.npz")
    assert np.array_equal(b.distance, a.distance) and np.array_equal(b.poorly_covered, a.poorly_covered)
    assert list(b.by_region) == ["band_1"]
    r = b.by_region["band_1"]
    assert np.array_equal(r.samples, [1, 3]) and np.array_equal(r.labels, [0, -1]) and r.n_clusters == 1
    assert r.radius == 0.25 and r.min_samples == 2


def test_analysis_file_missing_keys_named(tmp_path):
    np.savez(tmp_path / "a.npz", coverage_distance=np.zeros(2))
    with pytest.raises(FormatError, match=r"a\.npz.*missing \['coverage_cell'"):
        Analysis.load(tmp_path / "a.npz")
