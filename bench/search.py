"""Benchmark of the exact search backends in the 12-D whitened phase space (paper eq. 14).

For data sets of N random linear elastic states and M query states (mechanical states near
the data, as in a DD iteration), prints build time, cold query time and warm query time
(bounded by the distance to a previous assignment: the nearest point of a slightly
perturbed query), per backend, all in one process so that ratios hold on a noisy machine.
For the approximate backend (FAISS IVF) it prints the recall (fraction of exact nearest
neighbours found); ``--dd`` also runs the DD benchmark problem (bench/dd_iteration.py,
refined-2x mesh, N = 1e5) with the exact and the approximate search and prints both errors
against the FE solution.

    OMP_NUM_THREADS=1 .venv/bin/python bench/search.py [--json] [--quick] [--dd]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from ddfenics.method.metric import Metric
from ddfenics.method.search import build_index, nearest


def _states(n: int, metric: Metric, rng: np.random.Generator, scale: float = 0.05) -> np.ndarray:
    eps = rng.uniform(-scale, scale, size=(n, 6))
    return metric.whiten(eps, eps @ metric.C.T)


def run(sizes_N, sizes_M, backends, repeat: int = 3) -> list[dict]:
    metric = Metric.isotropic(100.0, 0.3)
    rng = np.random.default_rng(0)
    rows = []
    for N in sizes_N:
        data = _states(N, metric, rng)
        for M in sizes_M:
            # queries: mechanical states = data-like states plus an off-data perturbation
            q = _states(M, metric, rng) + rng.normal(scale=0.02, size=(M, 12))
            q_prev = q + rng.normal(scale=0.002, size=q.shape)
            exact = None
            for b in backends:
                t0 = time.perf_counter()
                index = build_index(data, b)
                t_build = time.perf_counter() - t0
                t_cold, t_warm = np.inf, np.inf
                _, i_prev = index.query(q_prev)
                upper = np.sqrt(((q - data[i_prev]) ** 2).sum(axis=1))
                for _ in range(repeat):
                    t0 = time.perf_counter()
                    d, i = index.query(q)
                    t_cold = min(t_cold, time.perf_counter() - t0)
                    t0 = time.perf_counter()
                    d2, i2 = nearest(index, q, upper)
                    t_warm = min(t_warm, time.perf_counter() - t0)
                if exact is None and b != "faiss-ivf":
                    exact = i
                recall = float(np.mean(i == exact)) if exact is not None else float("nan")
                rows.append({"backend": b, "N": N, "M": M, "build_s": t_build, "query_cold_s": t_cold,
                             "query_warm_s": t_warm, "recall": recall})
                print(f"{b:9s} N={N:8d} M={M:6d} build {t_build:8.4f} s  cold {t_cold:8.4f} s  "
                      f"warm {t_warm:8.4f} s  recall {recall:.4f}", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the results as JSON at the end")
    ap.add_argument("--quick", action="store_true", help="N up to 1e5, M = 5e3 only")
    ap.add_argument("--backends", nargs="+", default=["ckdtree", "pykdtree", "sklearn", "faiss-ivf"])
    ap.add_argument("--dd", action="store_true", help="effect of the approximate search on a DD solution")
    args = ap.parse_args()
    N = [10**3, 10**4, 10**5] if args.quick else [10**3, 10**4, 10**5, 10**6]
    M = [5000] if args.quick else [5000, 50000]
    rows = run(N, M, args.backends)
    out = {"benchmark": "search", "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "rows": rows}
    if args.dd:
        out["dd_effect"] = dd_effect()
    if args.json:
        print(json.dumps(out, indent=1))


def dd_effect(N: int = 10**5) -> list[dict]:
    """DD error against the FE solution with the exact and the approximate search."""
    import ddfenics  # noqa: F401  (MPI before dolfinx)
    from mpi4py import MPI

    from dd_iteration import METRIC, _problem
    from ddfenics.data.dataset import MaterialDataSet
    from ddfenics.solve.reference import LinearElasticFE, relative_l2_displacement_error, relative_l2_point_error
    from ddfenics.solve.solver import DDSolver
    from meshes import create_cylinder

    msh, _, ft = create_cylinder(MPI.COMM_WORLD, h_xy=0.075, h_z=0.07)
    pb0 = _problem(msh, ft, MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6))))
    fe = LinearElasticFE(pb0, METRIC.C)
    _, sig_fe = fe.solve(1.0)
    eps_fe = fe.eps
    lo, hi = eps_fe.min(axis=0), eps_fe.max(axis=0)
    e = np.random.default_rng(0).uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), size=(N, 6))
    data = MaterialDataSet(e, e @ METRIC.C.T)
    out = []
    for backend in ("pykdtree", "faiss-ivf"):
        pb = _problem(msh, ft, data, backend)
        s = DDSolver(pb, max_iterations=100)
        t0 = time.perf_counter()
        info = s.solve_step(1.0)
        row = {"backend": backend, "N": N, "iterations": info.iterations, "converged": info.converged,
               "time_s": time.perf_counter() - t0, "global_distance": info.global_distance,
               "displacement_error": relative_l2_displacement_error(pb.constraint.u, fe.u),
               "stress_error": relative_l2_point_error(pb, s.sig, sig_fe)}
        out.append(row)
        print(f"DD with {backend:9s}: {row['iterations']} iterations, {row['time_s']:.2f} s, u-error "
              f"{row['displacement_error']:.4e}, sig-error {row['stress_error']:.4e}", flush=True)
    return out


if __name__ == "__main__":
    main()
