"""History-dependent DD converges as its data grow (convergence issue, docs/history.md).

A small band cylinder (Drucker-Prager 35° outside, 30° in the band, 3 axial steps of 1 %)
with ideal data: the responses along the FE strain paths of its Gauss points, N data points
per region. At the smallest N the data hold few of the points' paths; at the largest they
hold all of them, so the DD material states must tend to the direct FE solution.
"""

import numpy as np
import pytest
from mpi4py import MPI

from ddfenics.admissible import Admissibility
from ddfenics.convex import history_interpolation
from ddfenics.dataset import MaterialDataSet
from ddfenics.materials import DruckerPrager, isotropic_stress
from ddfenics.materials.fe import ConstitutiveFE
from ddfenics.materials.ideal_data import strain_path_data
from ddfenics.metric import Metric
from ddfenics.reference import relative_l2_point_error
from ddfenics.cases.triaxial import TriaxialCase
from ddfenics.solver import DDSolver
from meshes import BandSpec, create_cylinder

P0, H, STEPS, EPS_A = 100.0, 2.3, 3, 0.03
MODELS = [DruckerPrager(friction_angle=35.0), DruckerPrager(friction_angle=30.0)]
SIG0 = isotropic_stress(P0)


@pytest.fixture(scope="module")
def case():
    msh, ct, ft = create_cylinder(MPI.COMM_WORLD, h_xy=0.5, h_z=0.5, band=BandSpec())
    case = TriaxialCase(msh, ct, ft, ["outside", "inside"], Metric(MODELS[0].elastic_stiffness(6)), P0, EPS_A, H,
                        STEPS, admissibility=Admissibility(), interpolation=history_interpolation(8))
    dummy = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1))
    pb0 = case.problem(dict(zip(case.region_names, [dummy, dummy])))
    fe = ConstitutiveFE.from_problem(pb0, MODELS, initial_stress=SIG0)
    eps0, strains, stresses = fe.strain.copy(), [], []
    for t in case.times:
        fe.solve(t)   # raises if Newton fails
        strains.append(fe.strain - eps0)
        stresses.append(fe.stress.copy())
    return case, np.array(strains).transpose(1, 0, 2), stresses, pb0.points.region


def _error(case, n_per_region: int, update: str, max_iterations: int = 100) -> float:
    case, paths, stresses, region = case
    sets = [strain_path_data(MODELS[r], paths[region == r], SIG0, n_per_region, seed=r) for r in (0, 1)]
    pb = case.problem(dict(zip(case.region_names, sets)))
    solver = DDSolver(pb, update=update, max_iterations=max_iterations)
    errors = []
    for t, ref in zip(case.times, stresses):
        solver.solve_step(t)
        errors.append(relative_l2_point_error(pb, solver.sig, ref))
    return max(errors)


def test_history_dd_error_falls_as_the_data_grow(case):
    """Interpolated admissible states (k = 8) with the accelerated update: the largest stress
    error against FE over the steps falls strictly from 2 to 20 paths to the paths of every
    point, and ends below 2 %."""
    n_points = int((case[3] == 0).sum()), int((case[3] == 1).sum())
    sizes = [2 * (STEPS + 1), 20 * (STEPS + 1), max(n_points) * (STEPS + 1)]
    errors = [_error(case, n, "accelerated") for n in sizes]
    assert errors[0] > errors[1] > errors[2], errors
    assert errors[2] < 0.02, errors


def test_plain_update_error_falls_as_the_data_grow_with_shifted_candidates(case):
    """The plain update with interpolated states (k = 8) stops at fixed points away from the
    solution: with every point's own path in the data its largest error is 0.13 here, above
    the 0.043 of 20 paths. With the admissible nearest of z + J(z - y)/2 among the hull's
    candidates (``shifted_candidates=0.5``) it falls strictly with the data and ends below
    3.5 % (measured 0.145, 0.042, 0.0275)."""
    n_points = int((case[3] == 0).sum()), int((case[3] == 1).sum())
    sizes = [2 * (STEPS + 1), 20 * (STEPS + 1), max(n_points) * (STEPS + 1)]
    dd_case = case[0]
    try:
        dd_case.interpolation = history_interpolation(8)
        without = _error(case, sizes[2], "plain", max_iterations=400)
        dd_case.interpolation = history_interpolation(8, shifted_candidates=0.5)
        errors = [_error(case, n, "plain", max_iterations=400) for n in sizes]
    finally:
        dd_case.interpolation = history_interpolation(8)
    assert errors[0] > errors[1] > errors[2], errors
    assert errors[2] < 0.035 and without > 2 * errors[2], (errors, without)
