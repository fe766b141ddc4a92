"""Cost of one DD iteration against one linear elastic solve (issue: foundation benchmark).

For three cylinder meshes (paper sizes, and refined 2x and 4x) and data sets of 1e3 ... 1e6
random linear elastic states spanning the strains of the problem, prints the time of one DD
iteration split into right-hand-side assembly, the two solves, quadrature evaluation and the
search, for the first iteration (from the random assignment: cold search) and the mean of
the following ones (warm), and the time of one conventional linear elastic assemble +
factorise + solve on the same mesh. The problem: cylinder between rough platens (all
displacements fixed at the bottom, top moved down by 5 % with no lateral slip) under 10 kPa
cell pressure, so that the stress field is heterogeneous.

    OMP_NUM_THREADS=1 .venv/bin/python bench/dd_iteration.py [--json] [--quick] [--meshes refined-2x]
        [--sizes 1e4,1e5] [--no-screening] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import ddfenics  # noqa: F401  (MPI before dolfinx)
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from ddfenics.fem.bcs import Dirichlet, Pressure
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.method.metric import Metric
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region
from ddfenics.solve.reference import LinearElasticFE
from ddfenics.solve.solver import ConvergenceWarning, DDSolver
from meshes import create_cylinder

E, NU, H = 100.0, 0.3, 2.3
METRIC = Metric.isotropic(E, NU)
MESHES = {"paper": (0.15, 0.14), "refined-2x": (0.075, 0.07), "refined-4x": (0.0375, 0.035)}


def _problem(msh, ft, data, backend: str = "pykdtree", **options):
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    bcs = [Dirichlet(1, 0.0), Dirichlet(2, lambda t: [0.0, 0.0, -0.05 * H * t])]
    return DDProblem(V, [Region(data, METRIC)], bcs, [Pressure(3, 10.0)], facet_tags=ft, search_backend=backend,
                     **options)


def bench_mesh(name: str, h_xy: float, h_z: float, sizes_N, warm_iterations: int, *, update: str = "plain",
               **options) -> dict:
    msh, _, ft = create_cylinder(MPI.COMM_WORLD, h_xy=h_xy, h_z=h_z)
    dummy = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)))
    t0 = time.perf_counter()
    pb0 = _problem(msh, ft, dummy)
    t_setup_dd = time.perf_counter() - t0
    # conventional linear elastic FE: assemble + factorise + solve (independent code path)
    t0 = time.perf_counter()
    fe = LinearElasticFE(pb0, METRIC.C)
    t1 = time.perf_counter()
    fe.solve(1.0)
    eps_fe = fe.eps
    t2 = time.perf_counter()
    elastic = {"assemble_s": t1 - t0, "factorise_solve_s": t2 - t1, "total_s": t2 - t0}
    lo, hi = eps_fe.min(axis=0), eps_fe.max(axis=0)
    pad = 0.1 * (hi - lo)
    out = {"mesh": name, "h_xy": h_xy, "h_z": h_z, "cells": pb0.points.n_global_cells,
           "dofs": pb0.V.dofmap.index_map.size_global * 3, "material_points": pb0.points.n_global,
           "dd_setup": pb0.constraint.setup_timings | {"problem_total_s": t_setup_dd},
           "elastic_solve": elastic, "data": []}
    print(f"\n{name}: {out['cells']} cells, {out['dofs']} dofs, {out['material_points']} material points; "
          f"elastic assemble+factorise+solve {elastic['total_s']:.3f} s", flush=True)
    for N in sizes_N:
        e = np.random.default_rng(0).uniform(lo - pad, hi + pad, size=(N, 6))
        pb = _problem(msh, ft, MaterialDataSet(e, e @ METRIC.C.T), **options)
        solver = DDSolver(pb, max_iterations=1, seed=0, update=update)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            cold = solver.solve_step(1.0)
            solver.max_iterations = warm_iterations
            warm = solver.solve_step(1.0)
        per = {k: v / warm.iterations for k, v in warm.timings.items()}
        row = {"N": N, "cold": cold.timings | {"total_s": sum(cold.timings.values())},
               "warm_mean": per | {"total_s": sum(per.values())}, "warm_iterations": warm.iterations,
               "warm_converged": warm.converged}
        row["warm_over_elastic"] = row["warm_mean"]["total_s"] / elastic["total_s"]
        out["data"].append(row)
        w = row["warm_mean"]
        print(f"  N={N:8d}: cold {row['cold']['total_s']:.3f} s (search {cold.timings['search']:.3f}); warm/iter "
              f"{w['total_s']:.4f} s = rhs {w['rhs']:.4f} + solve {w['solve']:.4f} + eval {w['evaluate']:.4f} "
              f"+ search {w['search']:.4f}  [{warm.iterations} it]  ratio to elastic {row['warm_over_elastic']:.3f}",
              flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the results as JSON at the end")
    ap.add_argument("--quick", action="store_true", help="two meshes, N up to 1e5")
    ap.add_argument("--warm-iterations", type=int, default=10)
    ap.add_argument("--meshes", help=f"comma-separated subset of {','.join(MESHES)}")
    ap.add_argument("--sizes", help="comma-separated data set sizes, e.g. 1e4,1e5")
    ap.add_argument("--no-screening", action="store_true", help="search every point (DDProblem(search_screening=False))")
    ap.add_argument("--workers", type=int, help="search threads (DDProblem search_workers; default: its default)")
    ap.add_argument("--update", default="plain", choices=("plain", "accelerated"), help="the DD update (DDSolver)")
    args = ap.parse_args()
    meshes = dict(list(MESHES.items())[:2]) if args.quick else MESHES
    if args.meshes:
        meshes = {n: MESHES[n] for n in args.meshes.split(",")}
    sizes = [10**3, 10**4, 10**5] if args.quick else [10**3, 10**4, 10**5, 10**6]
    if args.sizes:
        sizes = [int(float(x)) for x in args.sizes.split(",")]
    options = {"search_screening": not args.no_screening} | ({} if args.workers is None else
                                                              {"search_workers": args.workers})
    res = [bench_mesh(n, *h, sizes, args.warm_iterations, update=args.update, **options) for n, h in meshes.items()]
    for r in res:
        Ns = [d["N"] for d in r["data"]]
        s = [d["warm_mean"]["search"] for d in r["data"]]
        r["search_growth_vs_logN"] = {"search_ratio_last_first": s[-1] / s[0],
                                      "logN_ratio_last_first": np.log(Ns[-1]) / np.log(Ns[0])}
    if args.json:
        print(json.dumps({"benchmark": "dd_iteration", "results": res}, indent=1))


if __name__ == "__main__":
    main()
