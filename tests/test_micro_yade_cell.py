"""YADE unit cells (spheres, ~200 grains): stress/strain control, energies, symmetry, units,
reproducibility. Every job is a real `yade` subprocess; each test takes a few seconds."""

from __future__ import annotations

import numpy as np
import pytest

from ddfenics.data.loading_path import LoadingPath
from ddfenics.data.notation import SQRT2
from micro_yade import JobError, YadeUnitCellOracle
from yade_support import SPHERE_CELL, TRIAXIAL_MASK, YADE_MARKS, prepared_oracle

pytestmark = YADE_MARKS

CELL = SPHERE_CELL
FREE = TRIAXIAL_MASK


def triaxial(n=8, de=-0.0025):
    inc = np.zeros((n, 6))
    inc[:, 2] = de
    return LoadingPath(inc, FREE, metadata={"test": "triaxial"})


def targets(path: LoadingPath, strain: np.ndarray, stress: np.ndarray) -> np.ndarray:
    """Targets of the controlled quantities at rows 1..n, by the rule of docs/formats.md
    (cumulative within a control segment, from the value achieved when it began)."""
    n, m = path.increments.shape
    out = np.zeros((n, m))
    for i in range(m):
        for k in range(n):
            s = k
            while s > 0 and path.stress_controlled[s - 1, i] == path.stress_controlled[k, i]:
                s -= 1
            X = stress if path.stress_controlled[k, i] else strain
            out[k, i] = X[s, i] + path.increments[s:k + 1, i].sum()
    return out


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    return prepared_oracle(CELL, tmp_path_factory.getbasetemp() / "micro_yade")


@pytest.fixture(scope="module")
def triax(oracle):
    return oracle.run(triaxial())


def test_consolidated_cell_is_at_p0(oracle):
    f = oracle.cell_info
    sig = np.array(f["stress_Pa"])
    assert np.allclose(sig[:3], -1e5, rtol=0.002)            # settled to 0.2 % of p0
    assert np.all(np.abs(sig[3:]) < 0.002 * 1e5)
    assert f["unbalanced_force"] < 1e-3
    assert 0.4 < f["void_ratio"] < 1.0 and f["n_grains"] == 200


def test_stress_controlled_components_within_one_percent(triax):
    path = triaxial()
    tau = targets(path, triax.strain, triax.stress)
    got = triax.stress[1:]
    p = -triax.stress[1:, :3].mean(axis=1)
    for i in np.flatnonzero(FREE):
        scale = np.abs(tau[:, i]) if i < 3 else p             # shear targets are zero
        err = np.abs(got[:, i] - tau[:, i]) / scale
        assert err.max() < 0.01, (i, err.max())
    assert np.abs(tau[:, 0] + 100.0).max() < 0.5               # targets: row-0 stress ~ -p0


def test_strain_path_is_followed(triax):
    ezz = triax.strain[:, 2]
    assert np.allclose(ezz, -0.0025 * np.arange(9), rtol=0, atol=1e-12)
    assert triax.stress[-1, 2] < triax.stress[0, 2] - 10.0     # the cell took load
    assert np.all(np.diff(triax.strain[:, 0]) > -1e-3)         # lateral expansion


def test_energy_balance_closes_within_the_stated_tolerance(triax):
    m, d = triax.metadata, triax.diagnostics
    tol = m["energy_tolerance"]
    res = np.array(m["diagnostics"]["energy_residual"])
    assert np.abs(res).max() < tol
    W, A, D = d["external_work"], triax.free_energy, triax.dissipation
    assert np.allclose(D, W - (A - A[0]), rtol=0, atol=1e-12 * np.abs(W).max())  # eq. (23)
    # Hill-Mandel dissipation = friction (eq. 24) + numerical damping + kinetic change
    rhs = d["frictional_dissipation"] + d["damping_dissipation"] + (d["kinetic_energy"] - d["kinetic_energy"][0])
    assert np.abs(D - rhs).max() < tol * np.abs(W).max()
    assert np.all(np.diff(d["frictional_dissipation"]) >= 0)
    assert np.all(np.diff(d["damping_dissipation"]) >= 0)
    assert d["frictional_dissipation"][-1] > 5 * d["damping_dissipation"][-1]  # friction dominates
    # units and sign: the work summed step by step is close to a trapezoid over the 8 rows
    # (which misses the curvature inside the increments: 15 %)
    coarse = np.sum(0.5 * np.einsum("ki,ki->k", triax.stress[1:] + triax.stress[:-1],
                                    np.diff(triax.strain, axis=0)))
    assert W[-1] > 0 and abs(coarse - W[-1]) < 0.15 * W[-1]
    # eq. (22) from the contacts equals YADE's tracked elastic energy
    assert max(m["diagnostics"]["elastic_energy_check"]) < 1e-9


def test_stress_is_symmetric_and_loading_quasi_static(triax):
    diag = triax.metadata["diagnostics"]
    assert max(diag["stress_asymmetry"]) < 1e-2
    I = triax.diagnostics["inertial_number"]
    assert I[0] == 0 and 0 < I[1:].max() < 2.5e-3             # target 1e-3
    assert np.all(triax.diagnostics["kinetic_energy"] < 1e-2 * triax.free_energy)


def test_control_switch_mid_path_uses_the_achieved_state(oracle):
    n = 6
    inc = np.zeros((n, 6))
    mask = np.tile(FREE, (n, 1))
    inc[:3, 2] = -0.002                       # axial strain ...
    mask[3:, 2] = True                        # ... then axial stress: unload 5 kPa/increment
    inc[3:, 2] = 5.0
    mask[3:, 4] = False                       # and xz strain-controlled: shear
    inc[3:, 4] = 0.001 * SQRT2
    path = LoadingPath(inc, mask)
    r = oracle.run(path)
    # the oracle runs the path on its grid (LoadingPath.quantised: 8 significant digits)
    ran = path.quantised()
    assert np.abs(ran.increments - path.increments).max() <= 1e-10
    tau = targets(ran, r.strain, r.stress)
    assert np.allclose(r.stress[4:, 2], r.stress[3, 2] + 5.0 * np.arange(1, 4), rtol=0.01)
    assert np.allclose(tau[3:, 2], r.stress[3, 2] + 5.0 * np.arange(1, 4))
    assert np.allclose(r.strain[4:, 4], r.strain[3, 4] + ran.increments[3, 4] * np.arange(1, 4),
                       rtol=0, atol=1e-12)
    p = -r.stress[1:, :3].mean(axis=1)
    assert np.all(np.abs(r.stress[1:, 0] - r.stress[0, 0]) < 0.01 * p)


def test_stress_unit_is_applied_to_paths_and_responses(oracle, triax, tmp_path):
    o = YadeUnitCellOracle(CELL, workdir=oracle.workdir, stress_unit="MPa", retries=0)
    r = o.run(triaxial())
    assert o.cell_file == oracle.cell_file                     # same saved cell reused
    assert r.metadata["stress_unit"] == "MPa"
    assert np.allclose(r.stress * 1e3, triax.stress, rtol=1e-12, atol=1e-12)
    assert np.allclose(r.free_energy * 1e3, triax.free_energy, rtol=1e-12)


def test_plane_strain_path_has_three_components(oracle):
    inc = np.zeros((4, 3))
    inc[:, 0] = -0.002
    r = oracle.run(LoadingPath(inc, [False, True, True]))
    assert r.strain.shape == (5, 3) and r.stress.shape == (5, 3)
    assert np.allclose(r.strain[:, 0], -0.002 * np.arange(5), atol=1e-12)
    assert np.all(np.abs(r.stress[1:, 1] - r.stress[0, 1]) < 0.01 * abs(r.stress[0, 1]))


def test_unreachable_stress_fails_cleanly_and_keeps_the_rows(oracle, tmp_path):
    o = YadeUnitCellOracle(CELL, workdir=oracle.workdir, retries=0,
                           control={"max_hold_strain": 0.01})
    inc = np.zeros((3, 6))
    inc[:, 2] = -200.0                        # sigma_zz to -700 kPa at sigma_xx = -100 kPa
    path = LoadingPath(inc, np.ones(6, bool))
    [job] = o.job_files([path])
    from micro_yade.jobs import run_job
    res = run_job(job, retries=0)
    assert not res.ok and res.error.kind == "infeasible"
    assert "stress target not reachable" in res.error.message and "zz" in res.error.message
    assert not (job.parent / "response.npz").exists()
    assert (job.parent / "response.partial.npz").exists()   # rows done are not lost
    with pytest.raises(JobError):
        res.unwrap()


def test_same_seed_same_cell_same_response(oracle, triax, tmp_path):
    again = oracle.run(triaxial())                               # same cell, new job
    for a, b in ((again.stress, triax.stress), (again.strain, triax.strain),
                 (again.dissipation, triax.dissipation)):
        assert np.array_equal(a, b)
    twin = YadeUnitCellOracle(CELL, workdir=tmp_path / "twin", retries=0)   # new preparation
    assert twin.prepare()["void_ratio"] == oracle.cell_info["void_ratio"]
    assert np.array_equal(twin.run(triaxial()).stress, triax.stress)
    other = YadeUnitCellOracle(dict(CELL, seed=4), workdir=tmp_path / "other", retries=0)
    assert other.prepare()["void_ratio"] != oracle.cell_info["void_ratio"]
