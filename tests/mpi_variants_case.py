"""Solver variants under MPI: ``mpiexec -n K python mpi_variants_case.py OUT.npz``.

Two regions with their own data and metrics, a platen switching from force to displacement
control, traction and pressure; two load steps with (a) the accelerated update and 3 random
restarts, (b) the local convex search (k = 6). Rank 0 writes the fields in global order.
"""

import sys

import ddfenics  # noqa: F401
import numpy as np

from support import two_region_case, vector_space

from ddfenics.method.convex import LocalConvex
from ddfenics.solve.problem import DDProblem
from ddfenics.solve.solver import DDSolver

msh, ft, ct, regions, bcs, loads = two_region_case(5000)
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
