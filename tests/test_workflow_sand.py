"""The sand workflow (YADE unit cells in the loop) at the small size of make test; the CI size
(two cells, four experiments: 2 min) is test_workflows.py::test_sand_cylinder_smoke (make
test-all). A file of its own, so that the parallel suite runs it beside test_workflows.py."""

import numpy as np
import pytest

from ddfenics.data.dataset import load_datasets
from test_workflows import _figure, _paraview_matches_results, _records, _run


@pytest.mark.yade
def test_sand_cylinder_one_cell_one_experiment(tmp_path):
    """The small size of the next test (make test, about 35 s): the homogeneous case, one YADE
    cell, its two initial histories (13 points each), one unit-cell experiment whose 7 points
    reach the data set of the next DD simulation, every figure of the case."""
    import shutil as _sh
    if _sh.which("yade") is None:
        pytest.skip("needs the yade executable")
    out = tmp_path / "sand"
    _run("sand_cylinder.py", "--smoke", "--case", "homogeneous", "--max-experiments", "1", "--out", str(out),
         timeout=900)
    rec = _records(out)
    assert len(rec) == 2 and rec[0]["unit_cell_jobs"] == 1 and rec[1]["unit_cell_jobs"] == 0
    assert rec[0]["database_size"] == 26 and rec[1]["database_size"] > 26
    data = load_datasets(out / "iterations/001/datasets.h5")["outside"]
    sources = [p["source"] for p in data.provenance]
    assert sources == ["initial", "initial", "oracle:yade:outside"]
    assert np.bincount(data.batch)[2] == rec[1]["database_size"] - 26 > 0
    assert list((out / "iterations/000/responses").glob("*.npz"))
    for fig in ("fig8b_localisation", "fig10_clustered_paths", "fig11_mechanical_response_stress_ratio",
                "fig12_material_response_volumetric_strain", "fig13a_path_distances", "fig13b_global_distance",
                "calibration_outside"):
        _figure(out / f"{fig}.png")
    _paraview_matches_results(out / "iterations/001")
