"""Long unit-cell runs (marked slow; not part of `make test`): the calibration workflow
(dense-sand peak and dilatancy) and a level-set cell."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from ddfenics.data.loading_path import LoadingPath
from micro_yade import JobError, YadeUnitCellOracle

pytestmark = [pytest.mark.yade, pytest.mark.slow,
              pytest.mark.skipif(shutil.which("yade") is None, reason="needs the yade executable")]

ROOT = Path(__file__).resolve().parents[1]


def test_calibration_shows_a_dense_sand_peak_and_dilatancy(tmp_path):
    sys.path.insert(0, str(ROOT / "workflows"))
    try:
        import calibrate_unit_cell as cal
    finally:
        sys.path.pop(0)
    assert cal.main(["--out", str(tmp_path), "--grains", "300", "--strain", "0.08",
                     "--increments", "40"]) == 0
    s = json.loads((tmp_path / "calibration.json").read_text())
    assert (tmp_path / "calibration.png").stat().st_size > 10_000
    assert abs(s["cell"]["void_ratio"] - 0.43) <= 0.01
    assert s["peak_friction_angle_deg"] > 38                  # dense sand: 38-45 degrees
    assert s["peak_stress_ratio"] > 1.1 * s["final_stress_ratio"]   # softening after the peak
    assert s["axial_strain_at_peak"] < 0.05
    assert s["final_volumetric_strain"] > 0.02 and s["max_dilatancy_rate"] > 0.3
    assert s["max_energy_residual"] < 0.01 and s["max_stress_error"] <= 0.005 + 1e-9


def test_level_set_cell_runs_but_its_energy_balance_does_not_close(tmp_path):
    """YADE 2023.02a level-set contacts (surface nodes in a distance field) are not energy
    consistent: the job runs and controls the stresses, but the energy balance misses by
    more than 10 %, so the host rejects the response for a data set unless the tolerance
    is raised on purpose. (If this test fails because the balance closes, update
    docs/micro_yade.md: level sets became usable.)"""
    cell = {"shape": "level_sets", "n_particles": 150, "seed": 1}
    o = YadeUnitCellOracle(cell, workdir=tmp_path, retries=0, timeout=3600)
    facts = o.prepare()
    assert facts["n_grains"] == 150 and np.allclose(facts["stress_Pa"][:3], -1e5, rtol=0.005)
    inc = np.zeros((2, 6))
    inc[:, 2] = -0.001
    path = LoadingPath(inc, [True, True, False, True, True, True])
    with pytest.raises(JobError) as exc:
        o.run(path)
    assert exc.value.kind == "energy_balance"
    lax = YadeUnitCellOracle(cell, workdir=tmp_path, retries=0, timeout=3600,
                             control={"energy_tolerance": 10.0})
    r = lax.run(path)
    assert np.allclose(r.strain[:, 2], [0, -0.001, -0.002], atol=1e-12)
    assert np.all(np.abs(r.stress[1:, :2] - r.stress[0, :2]) < 0.01 * 100)
    assert np.abs(r.metadata["diagnostics"]["energy_residual"]).max() > 0.1
