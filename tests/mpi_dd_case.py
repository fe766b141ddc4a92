"""A DD run used by the MPI agreement test: ``mpiexec -n K python mpi_dd_case.py OUT.h5``.

Two regions with their own data sets and metrics, Dirichlet, a platen switching from force to
displacement control, traction and pressure loads,
three load steps; results written with ResultsWriter (global, partition-independent order).
"""

import sys

import ddfenics  # noqa: F401
import numpy as np
from dolfinx import mesh

from support import BOTTOM, LATERAL, TOP, tagged_box, vector_space

from ddfenics.bcs import Dirichlet, Platen, Pressure, Traction
from ddfenics.dataset import MaterialDataSet
from ddfenics.metric import Metric
from ddfenics.problem import DDProblem
from ddfenics.projection import Region
from ddfenics.results import ResultsWriter
from ddfenics.solver import DDSolver

msh, ft = tagged_box((4, 4, 8))
tdim = msh.topology.dim
cells = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
mid = mesh.compute_midpoints(msh, tdim, cells)
ct = mesh.meshtags(msh, tdim, cells, np.where(mid[:, 2] > 1.2, 2, 1).astype(np.int32))
rng = np.random.default_rng(0)
regions = []
for tag, E in ((1, 100.0), (2, 150.0)):
    m = Metric.isotropic(E, 0.3)
    e = rng.uniform(-0.08, 0.08, size=(20000, 6))
    regions.append(Region(MaterialDataSet(e, e @ m.C.T), m, tag=tag, name=f"r{tag}"))
bcs = [Dirichlet(BOTTOM, 0.0),
       Platen(TOP, 2, value=lambda t: -4.0 if t < 0.5 else -0.05 * t, mode=lambda t: "force" if t < 0.5 else "displacement")]
loads = [Traction(TOP, lambda t: [2.0 * t, 0.0, 0.0]), Pressure(LATERAL, 3.0)]
pb = DDProblem(vector_space(msh), regions, bcs, loads, facet_tags=ft, cell_tags=ct)
solver = DDSolver(pb, seed=7)
with ResultsWriter(sys.argv[1], pb) as w:
    solver.run([0.3, 0.6, 1.0], writers=[w])
