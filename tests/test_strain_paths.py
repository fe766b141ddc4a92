"""Experiments along the DD strain paths (SamplingOptions(strain_paths=K), a lever of the
sampling issue): the band workflow's loop on its homogeneous case, end to end."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ddfenics.data.loading_path import LoadingPath
from ddfenics.output.results import DDResults

ROOT = Path(__file__).resolve().parents[1]


def _records(out: Path) -> list[dict]:
    return json.loads((out / "summary.json").read_text())["iterations"]


@pytest.mark.slow   # 8 s (make test-all): the workflow end to end; make test checks the option's validation
def test_strain_paths_drive_every_representative_along_its_dd_strain_path(tmp_path):
    """--strain-paths 0: besides its mixed-control experiment, every representative of
    iteration 0 is driven along its own DD strain path under full strain control (the increments
    of its cell's DD strains, from the initial state), and both responses enter the data."""
    out = tmp_path / "sp"
    p = subprocess.run([sys.executable, str(ROOT / "workflows" / "inelastic_cylinder.py"), "--quick", "--case",
                        "homogeneous", "--iterations", "2", "--strain-paths", "0", "--consistency-sample", "0",
                        "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    rec = _records(out)
    assert rec[0]["n_experiments"] == 2 * rec[0]["n_clusters"] > 0
    res = DDResults(out / "iterations" / "000" / "results.h5")
    eps = np.concatenate([res.cell_average(res.initial_eps)[None], res.cell_field("eps")])   # (steps + 1, cells, 6)
    paths = [LoadingPath.load(f) for f in sorted((out / "iterations" / "000" / "responses").glob("*_path.json"))]
    strain = [p for p in paths if p.metadata.get("control") == "strain"]
    mixed = [p for p in paths if p.metadata.get("control") != "strain"]
    assert len(strain) == len(mixed) == rec[0]["n_clusters"]
    for sp, mp in zip(strain, mixed):
        assert not sp.stress_controlled.any() and mp.stress_controlled.any()
        assert sp.metadata["cell"] == mp.metadata["cell"]
        assert np.allclose(sp.increments, np.diff(eps[:, sp.metadata["cell"]], axis=0), rtol=0, atol=1e-12)
    assert rec[1]["database_size"] - rec[0]["database_size"] == rec[0]["n_added"] > 0
