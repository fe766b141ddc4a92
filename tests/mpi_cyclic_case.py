"""The cyclic cases of tests/test_cyclic.py with 30 % of the paths and the solver's defaults,
for the MPI agreement test: ``mpiexec -n K python mpi_cyclic_case.py OUT.h5 [block|band|block-interpolated|plate]``.
``block`` (default): the J2 block; ``band``: the band cylinder loaded and reversed
(``test_cyclic._band_reversal``, the first 10 steps of bench/dd_cyclic.py's band reversal);
``block-interpolated``: the J2 block with interpolated states of 8 data points and the
accelerated update (bench/dd_cyclic.py's ``interpolated`` configuration); ``plate``: the
plane-strain plate of tests/test_plane_strain_history.py."""

import sys

import ddfenics as dd  # noqa: F401  (MPI before dolfinx)
import numpy as np

import test_cyclic as case
from ddfenics.materials import isotropic_stress
from ddfenics.materials.fe import ConstitutiveFE
from ddfenics.materials.ideal_data import global_strain_paths, strain_path_data
from ddfenics.output.results_writer import ResultsWriter


def _block(**kw) -> tuple[dd.DDProblem, np.ndarray]:
    V, ft, ct, paths, _, region = case._block()
    sets = [strain_path_data(case.MODELS[r], paths[region == r], np.zeros(6),
                             max(1, round(0.3 * int((region == r).sum()))) * (len(case.TIMES) + 1), seed=r)
            for r in (0, 1)]
    return case._problem(V, ft, ct, sets, **kw), case.TIMES


def _band() -> tuple[dd.DDProblem, np.ndarray]:
    times, models, problem = case._band_reversal()
    dummy = dd.MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1))
    pb0 = problem([dummy, dummy])
    sig0 = isotropic_stress(100.0)
    fe = ConstitutiveFE.from_problem(pb0, models(), initial_stress=sig0)
    strains = []
    for t in times:
        fe.solve(t)
        strains.append(fe.strain - fe.initial_strain)
    paths, region = global_strain_paths(pb0.points, strains)   # all ranks' points, global order
    sets = [strain_path_data(models()[r], paths[region == r], sig0,
                             max(1, round(0.3 * int((region == r).sum()))) * (len(times) + 1), seed=r)
            for r in (0, 1)]
    return problem(sets), times


def _plate() -> tuple[dd.DDProblem, np.ndarray]:
    from test_plane_strain_history import plate, plate_problem

    V, facets, cells, dirichlet, models, times, paths, region, _, _ = plate()
    sets = [strain_path_data(m, paths[region == r], np.zeros(6),
                             max(1, round(0.3 * int((region == r).sum()))) * (len(times) + 1), seed=r)
            for r, m in enumerate(models)]
    return plate_problem(V, facets, cells, dirichlet, sets), times


#: per case: (problem, load times, DDSolver options)
CASES = {"block": lambda: (*_block(), {}),
         "band": lambda: (*_band(), {}),
         "block-interpolated": lambda: (*_block(local_convex=dd.history_interpolation(8)), {"update": "accelerated"}),
         "plate": lambda: (*_plate(), {})}

pb, times, options = CASES[sys.argv[2] if len(sys.argv) > 2 else "block"]()
solver = dd.DDSolver(pb, **options)
with ResultsWriter(sys.argv[1], pb) as w:
    solver.run(times, writers=[w])
