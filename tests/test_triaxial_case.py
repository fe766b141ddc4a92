"""The §4.2 triaxial case (ddfenics.cases.triaxial) on a small box, against closed forms.

Linear elastic data along the exact homogeneous path: consolidated at -p0 I (data strain 0),
then axial compression with the lateral stress held at -p0, so that the strain increment is
d eps = eps_zz (-nu, -nu, 1, 0, 0, 0) and sig = -p0 I + C d eps. The free energy is the work
A = -p0 tr(d eps) + d eps . C d eps / 2 (no dissipation), which closes eq. (16) exactly.
"""

import numpy as np
import pytest
from dolfinx import mesh as dmesh
from mpi4py import MPI

from support import triaxial_exact

from ddfenics.cases.triaxial import REGION_TAGS, TriaxialCase, dataset_from_responses, monotonic_path, union
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.method.metric import Metric
from ddfenics.solve.reference import LinearElasticFE
from ddfenics.data.response import ResponsePath
from ddfenics.output.results import DDResults
from meshes import create_box

E, NU, P0, EPS_A, H, N_STEPS = 100.0, 0.3, 10.0, 0.02, 2.3, 4
METRIC = Metric.isotropic(E, NU)
I6 = np.array([1.0, 1, 1, 0, 0, 0])


def exact_path(n: int = N_STEPS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Strain, stress and free energy at t = 0, 1/n, ..., 1 of the homogeneous solution."""
    eps_zz = -EPS_A * np.arange(n + 1) / n
    eps = eps_zz[:, None] * np.array([-NU, -NU, 1.0, 0, 0, 0])
    sig = -P0 * I6 + eps @ METRIC.C.T
    A = -P0 * eps @ I6 + 0.5 * np.einsum("ki,ij,kj->k", eps, METRIC.C, eps)
    return eps, sig, A


def exact_dataset() -> MaterialDataSet:
    eps, sig, A = exact_path()
    return dataset_from_responses([ResponsePath(eps, sig, A, np.zeros(len(A)))], ["exact"])


def upper_half_inside(msh) -> dmesh.MeshTags:
    """Cell tags of two regions: the cells above mid-height inside, the others outside."""
    n = msh.topology.index_map(3).size_local
    mid = msh.geometry.x[msh.geometry.dofmaps[0][:n], 2].mean(axis=1) > H / 2
    tags = np.where(mid, REGION_TAGS["inside"], REGION_TAGS["outside"]).astype(np.int32)
    return dmesh.meshtags(msh, 3, np.arange(n, dtype=np.int32), tags)


@pytest.fixture(scope="module")
def box():
    return create_box(MPI.COMM_WORLD, lz=H, nx=2, ny=2, nz=4)


def test_history_path_and_data_sets_from_responses():
    p = monotonic_path("zz", 4, -0.1)
    assert np.array_equal(p.increments[:, 2], np.full(4, -0.025)) and not p.increments[:, [0, 1, 3, 4, 5]].any()
    assert p.stress_controlled.tolist() == [[True, True, False, True, True, True]] * 4
    eps, sig, A = exact_path(2)
    r = ResponsePath(eps, sig, A, np.zeros(3))
    ds = dataset_from_responses([r, r], ["a", "b"])
    assert ds.path_id.tolist() == [0, 0, 0, 1, 1, 1] and ds.step.tolist() == [0, 1, 2] * 2
    assert [b["produced_by"] for b in ds.provenance] == ["a", "b"]
    both, offsets = union([ds, dataset_from_responses([r], ["c"])])
    assert offsets == [0, 6] and len(both) == 9 and len(set(both.path_id.tolist())) == 3
    assert np.array_equal(both.stress[6], sig[0])
    with pytest.raises(ValueError, match="no response"):
        dataset_from_responses([], [])


def test_conditions_give_the_homogeneous_triaxial_state(box):
    """Linear elastic FE from u = 0 with the case's conditions (bottom u_z = 0, top u_z =
    -eps_a t H, the pins, lateral pressure p0) is the homogeneous triaxial state: lateral
    stress -p0, eps_zz = -eps_a t, exactly (support.triaxial_exact)."""
    msh, _, ft = box
    case = TriaxialCase(msh, None, ft, ["outside"], METRIC, P0, EPS_A, H, N_STEPS)
    fe = LinearElasticFE(case.problem({"outside": exact_dataset()}), METRIC.C)
    for t in case.times:
        _, sig = fe.solve(t)
        eps0, sig0 = triaxial_exact(E, NU, P0, -EPS_A * t)
        assert np.allclose(fe.eps, eps0, atol=1e-12) and np.allclose(sig, sig0, atol=1e-9)
        assert np.allclose(fe.reactions()[2:], 0.0, atol=1e-9)        # the pins carry no load


def test_simulation_and_evaluation_recover_the_exact_response(box, tmp_path):
    """A DD run with the exact data finds it at every step (global distance 0), and the
    macroscopic response (§4.2.6) is the closed form: stress ratio sigma_zz / (-p0),
    volumetric strain eps_zz (1 - 2 nu); its error against that reference is 0."""
    msh, _, ft = box
    case = TriaxialCase(msh, None, ft, ["outside"], METRIC, P0, EPS_A, H, N_STEPS)
    datasets = {"outside": exact_dataset()}
    path = case.simulation(lambda s: None, "test")(datasets, 3, tmp_path)
    res = DDResults(path)
    assert res.complete and res.metadata == {"workflow": "test", "iteration": 3, "shared_data": False}
    assert np.all(res.global_distance < 1e-8) and np.array_equal(res.field("index")[:, 0], np.arange(1, N_STEPS + 1))
    eps, sig, _ = exact_path()
    reference = {"stress_ratio": sig[1:, 2] / -P0, "volumetric_strain": eps[1:, :3].sum(axis=1)}
    rec = case.evaluation(reference)(3, res, datasets)
    assert np.allclose(rec["mechanical_response"]["stress_ratio"], reference["stress_ratio"], rtol=1e-9)
    assert np.allclose(rec["material_response"]["volumetric_strain"], reference["volumetric_strain"], rtol=1e-9)
    assert rec["response_error"] < 1e-9 and rec["material_response_error"] < 1e-9 and rec["shared_data"] is False


def test_restricted_and_shared_data_sets(box):
    """Two regions (cells above mid-height inside): restricted, every region has its own data
    set and starts at its index 0; shared (§4.2.6), both search the union and start at their
    own region's consolidated state (its offset in the union)."""
    msh, _, ft = box
    ct = upper_half_inside(msh)
    case = TriaxialCase(msh, ct, ft, ["outside", "inside"], METRIC, P0, EPS_A, H, N_STEPS)
    ds = exact_dataset()
    sets = {"outside": ds, "inside": union([ds, ds])[0]}
    restricted = case.problem(sets)
    assert [len(r.dataset) for r in restricted.regions] == [5, 10]
    assert np.array_equal(restricted.projection.current.index, np.zeros(restricted.points.M))
    shared = case.problem(sets, shared=True)
    assert [len(r.dataset) for r in shared.regions] == [15, 15]
    inside = shared.points.region == 1
    assert np.all(shared.projection.current.index[inside] == 5) and np.all(shared.projection.current.index[~inside] == 0)
    with pytest.raises(ValueError, match="two regions need the cell tags"):
        TriaxialCase(msh, None, ft, ["outside", "inside"], METRIC, P0, EPS_A, H, N_STEPS)
    with pytest.raises(ValueError, match="regions must be among"):
        TriaxialCase(msh, ct, ft, ["band"], METRIC, P0, EPS_A, H, N_STEPS)


def test_localisation_record_of_a_homogeneous_solution_is_one(box, tmp_path):
    """``TriaxialCase.localisation``: the exact homogeneous path in both regions gives a
    band/outside deviatoric strain ratio of 1 at every step; one region has no band."""
    msh, _, ft = box
    ct = upper_half_inside(msh)
    case = TriaxialCase(msh, ct, ft, ["outside", "inside"], METRIC, P0, EPS_A, H, N_STEPS)
    res = DDResults(case.simulation(lambda s: None, "test")({"outside": exact_dataset(), "inside": exact_dataset()},
                                                            0, tmp_path))
    rec = case.localisation(res)
    assert len(rec["localisation_ratio_dd_per_step"]) == N_STEPS
    assert np.allclose(rec["localisation_ratio_dd_per_step"], 1.0, rtol=1e-9)
    assert rec["localisation_ratio_dd"] == rec["localisation_ratio_dd_per_step"][-1]
    with pytest.raises(ValueError, match="needs a band"):
        TriaxialCase(msh, None, ft, ["outside"], METRIC, P0, EPS_A, H, N_STEPS).localisation(res)


def test_moved_fraction_is_checked_and_reaches_the_solver(box, tmp_path, monkeypatch):
    """TriaxialCase(moved_fraction=...) is validated when the case is made (not at its first DD
    run, after the initial data) and forwarded to the DD solver of every run."""
    import ddfenics.cases.triaxial as triaxial

    msh, _, ft = box
    with pytest.raises(ValueError, match=r"moved_fraction must be in \[0, 1\), got 1.5"):
        TriaxialCase(msh, None, ft, ["outside"], METRIC, P0, EPS_A, H, N_STEPS, moved_fraction=1.5)
    seen = {}
    monkeypatch.setattr(triaxial, "run_dd", lambda pb, times, out, **kw: seen.update(kw) or out)
    case = TriaxialCase(msh, None, ft, ["outside"], METRIC, P0, EPS_A, H, N_STEPS, moved_fraction=1e-3)
    case.simulation(lambda s: None, "test")({"outside": exact_dataset()}, 0, tmp_path)
    assert seen["moved_fraction"] == 1e-3
