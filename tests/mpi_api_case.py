"""The user-facing helpers under MPI: ``mpiexec -n K python mpi_api_case.py OUT.json``.

Tags the facets and cells of a 2D rectangle and a 3D box with ddfenics.tag_facets/tag_cells
and writes the tagged lengths, areas and volumes (sums over all ranks) as JSON on rank 0;
then matches a shuffled global list of the Gauss points (another code's, as every rank
would read it) to each rank's material points and records whether the values came back
to the right points.
"""

import json
import sys

import ddfenics as dd

import numpy as np
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI

from ddfenics.fem.fem_utils import tagged_area

comm = MPI.COMM_WORLD
out = {}
for name, msh in (("2d", mesh.create_rectangle(comm, [[0, 0], [2, 1]], [8, 4], mesh.CellType.triangle)),
                  ("3d", mesh.create_box(comm, [[0, 0, 0], [1, 1, 2]], [3, 3, 6], mesh.CellType.hexahedron))):
    top = msh.geometry.x[:, msh.geometry.dim - 1].max()
    top = comm.allreduce(top, op=MPI.MAX)
    ax = msh.geometry.dim - 1
    ft = dd.tag_facets(msh, {1: lambda x: np.isclose(x[ax], 0.0), 2: lambda x: np.isclose(x[ax], top)})
    ct = dd.tag_cells(msh, {7: lambda x: x[ax] < top / 2}, default=8)
    dx = ufl.Measure("dx", domain=msh, subdomain_data=ct)
    vol = {t: comm.allreduce(fem.assemble_scalar(fem.form(1.0 * dx(t))), op=MPI.SUM) for t in (7, 8)}
    out[name] = {"bottom": tagged_area(msh, ft, 1), "top": tagged_area(msh, ft, 2), "lower": vol[7], "upper": vol[8]}
    d = msh.geometry.dim
    m = dd.Metric(dd.isotropic_stiffness(100.0, 0.3, d))
    pts = dd.DDProblem(fem.functionspace(msh, ("Lagrange", 1, (d,))),
                       [dd.Region(dd.MaterialDataSet(np.zeros((1, m.ncomp)), np.zeros((1, m.ncomp))), m)],
                       [dd.Dirichlet(lambda x: np.ones(x.shape[1], dtype=bool), 0.0)]).points
    theirs = comm.bcast(pts.gather_points(pts.coordinates), root=0)
    theirs = theirs[np.random.default_rng(0).permutation(len(theirs))]
    got = pts.values_from(theirs, theirs.sum(axis=1))
    out[name]["matched"] = comm.allreduce(float(np.abs(got - pts.coordinates.sum(axis=1)).max(initial=0.0)),
                                          op=MPI.MAX)
if comm.rank == 0:
    with open(sys.argv[1], "w") as f:
        json.dump(out, f)
