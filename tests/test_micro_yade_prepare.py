"""Preparation of unit cells: clumps (angular grains, the default), target void ratio by
friction reduction, infeasible targets; and the energy balance of a clump cell (the stress
of eq. 21 with clump centroids is the one conjugate to the cell strain)."""

from __future__ import annotations

import numpy as np
import pytest

from ddfenics.data.loading_path import LoadingPath
from micro_yade import JobError, YadeUnitCellOracle
from yade_support import TRIAXIAL_MASK, YADE_MARKS, prepared_oracle

pytestmark = YADE_MARKS

CLUMPS = {"shape": "clumps", "n_particles": 120, "seed": 1}
FREE = TRIAXIAL_MASK


@pytest.fixture(scope="module")
def clumps(tmp_path_factory):
    return prepared_oracle(CLUMPS, tmp_path_factory.getbasetemp() / "micro_yade")


def test_clump_cell_is_consolidated(clumps):
    f = clumps.cell_info
    assert f["n_grains"] == 120 and f["n_bodies"] > 2.5 * 120      # 2-4 members per grain
    assert np.allclose(f["stress_Pa"][:3], -1e5, rtol=0.002)
    # grain volumes equal those of the volume-equivalent spheres of the PSD (within the
    # 1-2 % of YADE's mass integration with discretization=10)
    from micro_yade.cell.geometry import diameters
    from micro_yade.cell.spec import normalise_cell
    d = diameters(normalise_cell(CLUMPS)["psd"], 120)
    assert f["solid_volume_m3"] == pytest.approx(np.sum(np.pi * d ** 3 / 6), rel=0.03)


def test_clump_cell_energy_balance_and_control(clumps):
    inc = np.zeros((4, 6))
    inc[:, 2] = -0.0025
    r = clumps.run(LoadingPath(inc, FREE))
    diag = r.metadata["diagnostics"]
    assert np.abs(diag["energy_residual"]).max() < r.metadata["energy_tolerance"]
    assert max(diag["stress_asymmetry"]) < 1e-2
    assert np.allclose(r.strain[:, 2], -0.0025 * np.arange(5), atol=1e-12)
    p = -r.stress[1:, :3].mean(axis=1)
    assert np.all(np.abs(r.stress[1:, :2] - r.stress[0, :2]).max(axis=1) < 0.01 * p)
    assert r.stress[-1, 2] < r.stress[0, 2] - 10.0           # the cell carries the load
    assert np.all(np.diff(r.dissipation) > 0)


def test_target_void_ratio_by_friction_reduction(tmp_path):
    o = YadeUnitCellOracle({"shape": "spheres", "n_particles": 200, "seed": 3,
                            "void_ratio": 0.64, "void_ratio_tol": 0.015},
                           workdir=tmp_path, retries=0)
    f = o.prepare()
    assert abs(f["void_ratio"] - 0.64) <= 0.015
    mus = [m for m, _ in f["friction_history"]]
    assert mus[0] == 0.5 and all(b < a for a, b in zip(mus, mus[1:])) and len(mus) >= 2
    assert f["friction"] == 0.5                              # the test friction is restored
    assert np.allclose(f["stress_Pa"][:3], -1e5, rtol=0.002)


def test_a_target_looser_than_the_compacted_cell_is_infeasible(tmp_path):
    o = YadeUnitCellOracle({"shape": "spheres", "n_particles": 200, "seed": 3,
                            "void_ratio": 1.2}, workdir=tmp_path, retries=3)
    with pytest.raises(JobError) as exc:
        o.prepare()
    assert exc.value.kind == "infeasible" and exc.value.attempts == 1
    assert "cannot be loosened" in exc.value.message and "compaction_friction" in exc.value.message
    assert not o.cell_file.exists()


@pytest.mark.slow   # 18 s, a second clump preparation (make test-all); make test checks a seed's
                    # reproducibility on the sphere cell: test_micro_yade_cell.py::test_same_seed_same_cell_same_response
def test_clump_cell_is_reproducible_with_its_seed(clumps, tmp_path):
    twin = YadeUnitCellOracle(CLUMPS, workdir=tmp_path, retries=0)
    f, g = twin.prepare(), clumps.cell_info
    assert f["void_ratio"] == g["void_ratio"] and f["stress_Pa"] == g["stress_Pa"]
    assert f["solid_volume_m3"] == g["solid_volume_m3"]
