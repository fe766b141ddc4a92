"""History-dependent DD localises where the direct FE solution does (convergence issue, item 3).

The softening band of ``--case localise`` of workflows/inelastic_cylinder.py at a small size:
the coarse band mesh, 15 % axial strain in 5 steps. The direct FE solution localises in the
band (tests/test_fe_newton.py). With ideal data (the responses along every Gauss point's own
FE strain path, and three copies of each path scaled componentwise by factors in [0.9, 1.1]:
4 x 6 states per point) DD must localise with it: the same band/outside ratio of the
deviatoric strain (:func:`ddfenics.cases.triaxial_loading.localisation_ratio`) at every step, within 10 %.
Measured (a = 1/2, k = 8): FE 2.91, 3.59, 3.62, 3.58, 3.55; DD 3.05, 3.80, 3.83, 3.78, 3.74
(+5 %), stress error against FE 0.040 -> 0.141. With the paths alone (1 x) DD falls 12-16 %
short (2.54 ... 3.11, stress error 0.10 -> 0.24; a = 2: 2.62 ... 3.24; k = 16: 2.60 ... 3.23):
the softening band needs data around its paths, as the sampled data of the localise case do
(docs/history.md). This test pins the solver's side.
"""

import numpy as np
import pytest
from mpi4py import MPI

from support import workflow_module
from ddfenics.method.accelerated import SHIFT
from ddfenics.method.admissible import Admissibility
from ddfenics.method.convex import history_interpolation
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.materials import isotropic_stress
from ddfenics.materials.fe import ConstitutiveFE
from ddfenics.materials.ideal_data import strain_path_data
from ddfenics.method.metric import Metric
from ddfenics.cases.triaxial_loading import localisation_ratio
from ddfenics.cases.triaxial import TriaxialCase
from ddfenics.solve.solver import DDSolver
from meshes import COARSE, BandSpec, create_cylinder

P0, H, STEPS, EPS_A = 100.0, 2.3, 5, 0.15
SIG0 = isotropic_stress(P0)


def test_history_dd_localises_with_the_fe_solution():
    materials = workflow_module("inelastic_cylinder").MATERIALS["localise"]
    models = [materials["outside"], materials["inside"]]
    msh, ct, ft = create_cylinder(MPI.COMM_WORLD, h_xy=COARSE.h_xy, h_z=COARSE.h_z, band=BandSpec())
    case = TriaxialCase(msh, ct, ft, ["outside", "inside"], Metric(models[0].elastic_stiffness(6)), P0, EPS_A, H,
                        STEPS, admissibility=Admissibility(), local_convex=history_interpolation(8))
    dummy = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1))
    pb0 = case.problem(dict(zip(case.region_names, [dummy, dummy])))
    fe = ConstitutiveFE.from_problem(pb0, models, initial_stress=SIG0, max_halvings=8)
    region, w = pb0.points.region, pb0.points.weights
    eps0, strains, fe_ratio = fe.strain.copy(), [], []
    for t in case.times:
        fe.solve(t)
        strains.append(fe.strain - eps0)
        fe_ratio.append(localisation_ratio(strains[-1], w, region == 1))
    paths = np.array(strains).transpose(1, 0, 2)
    sets = [strain_path_data(models[r], paths[region == r], SIG0, 4 * int((region == r).sum()) * (STEPS + 1),
                             seed=r)
            for r in (0, 1)]
    pb = case.problem(dict(zip(case.region_names, sets)))
    solver = DDSolver(pb, update="accelerated", shift=SHIFT, max_iterations=200)
    dd_ratio = []
    for t in case.times:
        solver.solve_step(t)
        dd_ratio.append(localisation_ratio(solver.eps, w, region == 1))
    print("\nlocalisation ratio per step: FE", np.round(fe_ratio, 3), "DD", np.round(dd_ratio, 3))
    assert fe_ratio[-1] >= 2.0
    assert np.allclose(dd_ratio, fe_ratio, rtol=0.10)
