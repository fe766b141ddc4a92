"""The cyclic block of tests/test_cyclic.py with 30 % of the paths and the solver's defaults,
for the MPI agreement test: ``mpiexec -n K python mpi_cyclic_case.py OUT.h5``."""

import sys

import ddfenics as dd  # noqa: F401  (MPI before dolfinx)
import numpy as np

import test_cyclic as case
from ddfenics.materials.ideal_data import strain_path_data
from ddfenics.output.results_writer import ResultsWriter

V, ft, ct, paths, _, region = case._block()
sets = [strain_path_data(case.MODELS[r], paths[region == r], np.zeros(6),
                         max(1, round(0.3 * int((region == r).sum()))) * (len(case.TIMES) + 1), seed=r)
        for r in (0, 1)]
pb = case._problem(V, ft, ct, sets)
solver = dd.DDSolver(pb)
with ResultsWriter(sys.argv[1], pb) as w:
    solver.run(case.TIMES, writers=[w])
