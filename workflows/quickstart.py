"""Quick start: a data-driven triaxial test on the coarse cylinder (the README example).

Random linear elastic data (E = 100 kPa, nu = 0.3), isotropic compression to 10 kPa, then
axial compression to 15 %; prints the DD solution per step against the exact homogeneous
answer and writes results (HDF5) and ParaView (XDMF) files to --out (a new or empty folder,
or one this script wrote before: docs/reliability.md).

    .venv/bin/python workflows/quickstart.py --out out/quickstart
"""

import argparse
from pathlib import Path

import ddfenics as dd  # first: loads MPI before dolfinx
import numpy as np
from dolfinx import fem
from mpi4py import MPI

from ddfenics.solve.run import prepare_output
from ddfenics.output.runfolder import exit_on_refusal
from meshes import COARSE, create_cylinder

dd.abort_on_error()   # under mpiexec, an exception on one rank ends every rank (ddfenics.abort)

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--out", type=Path, default=Path("out/quickstart"))
ap.add_argument("--points", type=int, default=20000, help="size of the random data set")
args = ap.parse_args()
with exit_on_refusal():                          # a folder of other files is refused, never written into
    prepare_output(args.out, fresh=False)

mesh, cell_tags, facet_tags = create_cylinder(MPI.COMM_WORLD, h_xy=COARSE.h_xy, h_z=COARSE.h_z)
metric = dd.Metric.isotropic(E=100.0, nu=0.3)                      # C of eq. (8), Mandel notation
rng = np.random.default_rng(0)
strain = rng.uniform(-0.2, 0.05, size=(args.points, 6))          # data: sig = C eps, no model used below
data = dd.MaterialDataSet(strain, strain @ metric.C.T)
test = dd.TriaxialTest(height=2.3, top_area=dd.tagged_area(mesh, facet_tags, 2), p0=10.0, eps_a_max=0.15, n_axial=5)
dirichlet, loads = test.conditions()
V = fem.functionspace(mesh, ("Lagrange", 1, (3,)))
problem = dd.DDProblem(V, [dd.Region(data, metric, name="sand")], dirichlet, loads, facet_tags=facet_tags)
solver = dd.DDSolver(problem, seed=0)
with dd.ResultsWriter(args.out / "results.h5", problem) as res, dd.ParaViewWriter(args.out / "paraview.xdmf", problem) as pv:
    for t in test.times():
        info = solver.solve_step(t)
        res.write(solver, info), pv.write(solver, info)
        eps_x, sig_x = test.exact_elastic(100.0, 0.3, t)
        mean_sig = problem.points.average(solver.sig)
        err = np.abs(mean_sig - sig_x).max() / np.abs(sig_x).max()
        if MPI.COMM_WORLD.rank == 0:
            print(f"t={t:.2f}  iterations={info.iterations:3d}  global distance={info.global_distance:.3e}  "
                  f"mean sig_zz={mean_sig[2]:8.3f} (exact {sig_x[2]:8.3f})  rel. error {err:.2e}")
