"""History-dependent DD converges as its data grow (convergence issue, docs/history.md).

A small band cylinder (Drucker-Prager 35° outside, 30° in the band, 3 axial steps of 1 %)
with ideal data: the responses along the FE strain paths of its Gauss points, N data points
per region. At the smallest N the data hold few of the points' paths; at the largest they
hold all of them, so the DD material states must tend to the direct FE solution.
"""

import numpy as np
import pytest
from mpi4py import MPI

from ddfenics.method.admissible import Admissibility
from ddfenics.method.convex import history_interpolation
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.materials import DruckerPrager, isotropic_stress
from ddfenics.materials.fe import ConstitutiveFE
from ddfenics.materials.ideal_data import strain_path_data
from ddfenics.method.metric import Metric
from ddfenics.solve.reference import relative_l2_point_error
from ddfenics.cases.triaxial import TriaxialCase
from ddfenics.solve.solver import DDSolver
from meshes import BandSpec, create_cylinder

P0, H, STEPS, EPS_A = 100.0, 2.3, 3, 0.03
MODELS = [DruckerPrager(friction_angle=35.0), DruckerPrager(friction_angle=30.0)]
SIG0 = isotropic_stress(P0)


@pytest.fixture(scope="module")
def case():
    msh, ct, ft = create_cylinder(MPI.COMM_WORLD, h_xy=0.5, h_z=0.5, band=BandSpec())
    case = TriaxialCase(msh, ct, ft, ["outside", "inside"], Metric(MODELS[0].elastic_stiffness(6)), P0, EPS_A, H,
                        STEPS, admissibility=Admissibility(), local_convex=history_interpolation(8))
    dummy = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1))
    pb0 = case.problem(dict(zip(case.region_names, [dummy, dummy])))
    fe = ConstitutiveFE.from_problem(pb0, MODELS, initial_stress=SIG0)
    eps0, strains, stresses = fe.strain.copy(), [], []
    for t in case.times:
        fe.solve(t)   # raises if Newton fails
        strains.append(fe.strain - eps0)
        stresses.append(fe.stress.copy())
    return case, np.array(strains).transpose(1, 0, 2), stresses, pb0.points.region


def _run(case, n_per_region: int, update: str, max_iterations: int = 100, **kw) -> tuple[float, int]:
    """(largest stress error against FE over the steps, DD iterations over the steps)."""
    case, paths, stresses, region = case
    sets = [strain_path_data(MODELS[r], paths[region == r], SIG0, n_per_region, seed=r) for r in (0, 1)]
    pb = case.problem(dict(zip(case.region_names, sets)))
    solver = DDSolver(pb, update=update, max_iterations=max_iterations, **kw)
    errors, iterations = [], 0
    for t, ref in zip(case.times, stresses):
        iterations += solver.solve_step(t).iterations
        errors.append(relative_l2_point_error(pb, solver.sig, ref))
    return max(errors), iterations


def _error(case, n_per_region: int, update: str, max_iterations: int = 100) -> float:
    return _run(case, n_per_region, update, max_iterations)[0]


def test_history_dd_error_falls_as_the_data_grow(case):
    """Interpolated admissible states (k = 8) with the accelerated update: the largest stress
    error against FE over the steps falls strictly from 2 to 20 paths to the paths of every
    point, and ends below 2 %."""
    n_points = int((case[3] == 0).sum()), int((case[3] == 1).sum())
    sizes = [2 * (STEPS + 1), 20 * (STEPS + 1), max(n_points) * (STEPS + 1)]
    errors = [_error(case, n, "accelerated") for n in sizes]
    assert errors[0] > errors[1] > errors[2], errors
    assert errors[2] < 0.02, errors


def test_history_shift_converges_faster_and_closer(case):
    """The accelerated update's shift factor for history data (ddfenics.method.accelerated, point 5):
    with every point's own path in the data, a = 2 (the default with history) needs at most
    0.6x the iterations of a = 1/2 and ends no farther from FE (measured 23 against 59
    iterations, largest error 0.0014 against 0.0052)."""
    n = max(int((case[3] == 0).sum()), int((case[3] == 1).sum())) * (STEPS + 1)
    err_half, its_half = _run(case, n, "accelerated", shift=0.5)
    err_default, its_default = _run(case, n, "accelerated")
    assert its_default <= 0.6 * its_half, (its_default, its_half)
    assert err_default <= err_half, (err_default, err_half)


def test_plain_update_error_falls_as_the_data_grow_with_shifted_candidates(case):
    """The plain update with interpolated states (k = 8) stops at fixed points away from the
    solution: with every point's own path in the data its largest error is 0.13 here, above
    the 0.043 of 20 paths. With the admissible nearest of z + 2 J(z - y) among the hull's
    candidates (``shifted_candidates=HISTORY_SHIFT``, the accelerated update's search point
    for history data) it falls strictly with the data and ends below 3.5 % (measured 0.150,
    0.042, 0.0256; with a = 1/2: 0.150, 0.042, 0.0275)."""
    from ddfenics.method.accelerated import HISTORY_SHIFT

    n_points = int((case[3] == 0).sum()), int((case[3] == 1).sum())
    sizes = [2 * (STEPS + 1), 20 * (STEPS + 1), max(n_points) * (STEPS + 1)]
    dd_case = case[0]
    try:
        dd_case.local_convex = history_interpolation(8)
        without = _error(case, sizes[2], "plain", max_iterations=400)
        dd_case.local_convex = history_interpolation(8, shifted_candidates=HISTORY_SHIFT)
        errors = [_error(case, n, "plain", max_iterations=400) for n in sizes]
    finally:
        dd_case.local_convex = history_interpolation(8)
    assert errors[0] > errors[1] > errors[2], errors
    assert errors[2] < 0.035 and without > 2 * errors[2], (errors, without)



def _problems_with_and_without_screening(case):
    """The problem with 20 paths per region, plain update's shifted candidates, k = 8: first
    searching every point every time, then reusing the candidate lists."""
    dd_case, paths, _, region = case
    sets = [strain_path_data(MODELS[r], paths[region == r], SIG0, 20 * (STEPS + 1), seed=r) for r in (0, 1)]
    out = []
    for screening in (False, True):
        dd_case.search_screening = screening
        dd_case.local_convex = history_interpolation(8, shifted_candidates=0.5)
        try:
            out.append(dd_case.problem(dict(zip(dd_case.region_names, sets))))
        finally:
            dd_case.search_screening, dd_case.local_convex = True, history_interpolation(8)
    return out


def test_candidate_lists_give_the_searched_states(case):
    """Reusing the candidate lists between iterations (``search_screening``, the default;
    ddfenics.method.candidates) gives the states of searching every point every time: the same
    projection of queries that converge on the FE states of the first step, then jump to those
    of the last step, then come back; most searches of the converging queries are proven, few
    of the jumped ones."""
    _, paths, stresses, _ = case
    projections = [pb.projection for pb in _problems_with_and_without_screening(case)]
    rng = np.random.default_rng(0)
    eps, sig = paths[:, 1], stresses[0]
    de, ds = rng.normal(size=eps.shape) * np.abs(eps).max(), rng.normal(size=sig.shape) * np.abs(sig).max()
    queries = [(eps + f * de, sig + f * ds) for f in (0.1, 0.03, 0.01, 0.003, 0.001, 0.0)]
    queries += [(paths[:, -1], stresses[-1]), (eps, sig)]
    proven, current = [], [None, None]
    for e, s in queries:
        out = [p.project(e, s, c) for p, c in zip(projections, current)]
        (a, da, _), (b, db, _) = out
        assert np.allclose(a.eps, b.eps, rtol=1e-10, atol=1e-12 * np.abs(a.eps).max())
        assert np.allclose(a.sig, b.sig, rtol=1e-10, atol=1e-12 * np.abs(a.sig).max())
        assert np.allclose(da, db, rtol=1e-10, atol=1e-12 * da.max())
        current = [a, b]
        proven.append(projections[1].stats["proven"] / (2 * eps.shape[0]))
    assert projections[0].stats["proven"] == 0
    assert proven[0] == 0 and max(proven[3:6]) > 0.5 and proven[6] < 0.5, proven


def test_candidate_lists_keep_the_iterates(case):
    """A DD solve (plain update, shifted candidates) with the candidate lists reused has the
    iterations per step and the material states (to round-off) of one that searches every
    point every time."""
    runs = []
    for pb in _problems_with_and_without_screening(case):
        solver = DDSolver(pb, update="plain", max_iterations=400)
        runs.append([(solver.solve_step(t).iterations, solver.sig.copy(), solver.eps.copy()) for t in case[0].times])
    for (it_a, sig_a, eps_a), (it_b, sig_b, eps_b) in zip(*runs):
        assert it_a == it_b
        assert np.allclose(sig_a, sig_b, rtol=1e-10, atol=1e-10 * np.abs(sig_a).max())
        assert np.allclose(eps_a, eps_b, rtol=1e-10, atol=1e-10 * np.abs(eps_a).max())


def test_distance_fraction_ends_sparse_steps_early_and_leaves_dense_ones(case):
    """``LocalConvex.distance_fraction`` (a state moves only if it also changes by more than c
    times the RMS local distance): with 20 paths per region, where the data lie far from the
    constraint set, c = 1 ends the steps in at most 0.6x the iterations with the largest error
    against FE within 10 % of the strict iteration's (measured 9 against 21 iterations, 0.0324
    against 0.0309); with every point's own path in the data the distances are small and the
    iterates are the strict ones (same iterations, same error). c = 2 would be too loose here:
    5 iterations, error 0.065."""
    n_points = int((case[3] == 0).sum()), int((case[3] == 1).sum())
    sparse, dense = 20 * (STEPS + 1), max(n_points) * (STEPS + 1)
    dd_case = case[0]
    out = {}
    try:
        for c in (0.0, 1.0):
            dd_case.local_convex = history_interpolation(8, distance_fraction=c)
            out[c] = [_run(case, n, "accelerated") for n in (sparse, dense)]
    finally:
        dd_case.local_convex = history_interpolation(8)
    (err_s0, its_s0), (err_d0, its_d0) = out[0.0]
    (err_s1, its_s1), (err_d1, its_d1) = out[1.0]
    assert its_s1 <= 0.6 * its_s0 and err_s1 <= 1.1 * err_s0, out
    assert its_d1 == its_d0 and err_d1 == pytest.approx(err_d0, rel=1e-9), out


def test_moved_fraction_ends_the_tail_of_a_step(case):
    """``DDSolver(moved_fraction=phi)`` (approximate): a step ends when the points whose state
    still moves hold at most the volume fraction phi. With 20 paths per region the last
    iterations of the steps move a few points only; phi = 0.02 ends them: fewer iterations,
    with the largest error against FE within 10 % of the strict iteration's."""
    n = 20 * (STEPS + 1)
    err0, its0 = _run(case, n, "accelerated")
    err1, its1 = _run(case, n, "accelerated", moved_fraction=0.02)
    assert its1 < its0 and err1 <= 1.1 * err0, (its0, err0, its1, err1)


@pytest.mark.parametrize("phi", [-0.1, 1.0, np.nan])
def test_moved_fraction_is_validated(case, phi):
    pb = case[0].problem(dict(zip(case[0].region_names, [
        MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1))] * 2)))
    with pytest.raises(ValueError, match="moved_fraction"):
        DDSolver(pb, moved_fraction=phi)
