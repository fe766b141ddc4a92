"""A DD run used by the MPI agreement test: ``mpiexec -n K python mpi_dd_case.py OUT.h5 STRAIN``.

Two regions with their own data sets and metrics, Dirichlet, a platen switching from force to
displacement control, traction and pressure loads,
three load steps, with the strain operator STRAIN ("standard" or "b-bar"); results written with ResultsWriter (global, partition-independent order).
"""

import sys

import ddfenics  # noqa: F401

from support import two_region_case, vector_space

from ddfenics.output.results_writer import ResultsWriter
from ddfenics.solve.problem import DDProblem
from ddfenics.solve.solver import DDSolver

msh, ft, ct, regions, bcs, loads = two_region_case(20000)
pb = DDProblem(vector_space(msh), regions, bcs, loads, facet_tags=ft, cell_tags=ct, strain=sys.argv[2])
solver = DDSolver(pb, seed=7)
with ResultsWriter(sys.argv[1], pb) as w:
    solver.run([0.3, 0.6, 1.0], writers=[w])
