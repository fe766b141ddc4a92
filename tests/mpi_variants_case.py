"""Solver variants under MPI: ``mpiexec -n K python mpi_variants_case.py OUT.npz``.

Two regions with their own data and metrics, a platen switching from force to displacement
control, traction and pressure; two load steps with (a) the accelerated update and 3 random
restarts, (b) the local convex search (k = 6). Rank 0 writes the fields in global order.
"""

import sys

import ddfenics  # noqa: F401
import numpy as np
from dolfinx import mesh

from support import BOTTOM, LATERAL, TOP, tagged_box, vector_space

from ddfenics.bcs import Dirichlet, Platen, Pressure, Traction
from ddfenics.convex import LocalConvex
from ddfenics.dataset import MaterialDataSet
from ddfenics.metric import Metric
from ddfenics.problem import DDProblem
from ddfenics.projection import Region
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
    e = rng.uniform(-0.08, 0.08, size=(5000, 6))
    regions.append(Region(MaterialDataSet(e, e @ m.C.T), m, tag=tag, name=f"r{tag}"))
bcs = [Dirichlet(BOTTOM, 0.0),
       Platen(TOP, 2, value=lambda t: -4.0 if t < 0.5 else -0.05 * t,
              mode=lambda t: "force" if t < 0.5 else "displacement")]
loads = [Traction(TOP, lambda t: [2.0 * t, 0.0, 0.0]), Pressure(LATERAL, 3.0)]
out = {}
for name, pkw, skw in (("accelerated", {}, {"update": "accelerated", "restarts": 3}),
                       ("convex", {"local_convex": LocalConvex(6)}, {})):
    pb = DDProblem(vector_space(msh), regions, bcs, loads, facet_tags=ft, cell_tags=ct, **pkw)
    solver = DDSolver(pb, seed=7, **skw)
    infos = [solver.solve_step(t) for t in (0.25, 1.0)]
    pts = pb.points
    for field in ("eps", "sig", "eps_star", "sig_star", "distance", "index"):
        out[f"{name}_{field}"] = pts.gather_points(getattr(solver, field))
    out[f"{name}_global_distance"] = np.array([i.global_distance for i in infos])
    out[f"{name}_iterations"] = np.array([i.iterations for i in infos])
    out[f"{name}_reactions"] = np.array([i.reactions for i in infos])
    if name == "accelerated":
        out["accelerated_restart_distances"] = np.array([g for _, g in infos[0].restarts])
if msh.comm.rank == 0:
    np.savez(sys.argv[1], **out)
