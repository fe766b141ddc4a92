"""DD solver variants against the plain Kirchdoerfer-Ortiz scheme (issue 8).

Every variant solves the same problem with the same data as the plain scheme (eq. 9-14,
random first assignment, seed 0) and is compared with the direct linear elastic FE solution
(:class:`ddfenics.solve.reference.LinearElasticFE`): relative L2 errors of the displacement and of
the stress at the material points, the global distance (eq. 7), iterations and solve time.

Cases:

* ``box``: the shear-compression box of tests/test_dd_solver.py (3x3x6 hexahedra, 432
  material points, bottom fixed, top traction (3, 0, -5)), random linear elastic data
  (E = 100, nu = 0.3) over the strain box of the FE solution; N = 300, 3000, 30000, data
  seeds 0, 1, 2 (means over the seeds).
* ``box-anisotropic``: the same box, data from a transversely isotropic law (E_z = 2.5 E_x)
  with 2 % stress noise, N = 3000 and 30000; the plain scheme uses the isotropic metric
  (E = 100, nu = 0.3) as a user would guess it, the metric variants estimate C from the data
  (:func:`ddfenics.method.metric.metric_from_data`); FE reference with the true law.
* ``metric-choice``: that box and data (N = 3000, seed 0) with isotropic metrics of several
  moduli, the true law and both estimates, plain and accelerated updates.
* ``cylinder``: the README triaxial on the coarse O-grid cylinder (2048 material points),
  20000 random elastic states, isotropic compression to 10 kPa then 5 axial steps to 15 %;
  errors over the whole load history, iterations summed over the steps.
* ``search``: the cost of one local convex search (k = 8) against one nearest-point search,
  N = 1e5 data points, M = 5e4 material points, cold and warm.

    OMP_NUM_THREADS=1 .venv/bin/python bench/variants.py [--json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import ddfenics  # noqa: F401  (MPI before dolfinx)
import numpy as np
from dolfinx import fem
from mpi4py import MPI

from ddfenics.fem.bcs import Dirichlet, Traction
from ddfenics.method.convex import LocalConvex, LocalConvexProjection
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.fem.fem_utils import tagged_area
from ddfenics.method.metric import Metric, metric_from_data, transversely_isotropic_stiffness
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import DataProjection, Region
from ddfenics.solve.reference import ErrorHistory, LinearElasticFE, relative_l2_displacement_error, relative_l2_point_error
from ddfenics.solve.solver import ConvergenceWarning, DDSolver
from ddfenics.cases.triaxial_loading import TriaxialTest
from meshes import COARSE, create_box, create_cylinder

E, NU, H = 100.0, 0.3, 2.3
METRIC = Metric.isotropic(E, NU)

#: name -> (DDProblem options, DDSolver options, metric estimated from the data or None)
VARIANTS: dict[str, tuple[dict, dict, str | None]] = {
    "plain": ({}, {}, None),
    "accelerated": ({}, {"update": "accelerated"}, None),
    "restarts-8": ({}, {"restarts": 8}, None),
    "convex-k8": ({"local_convex": LocalConvex(8)}, {}, None),
    "convex-k12": ({"local_convex": LocalConvex(12)}, {}, None),
    "convex-k8+accelerated": ({"local_convex": LocalConvex(8)}, {"update": "accelerated"}, None),
    "metric-lstsq": ({}, {}, "lstsq"),
    "metric-covariance": ({}, {}, "covariance"),
}


def _solve(pb: DDProblem, solver_kw: dict, times) -> tuple[DDSolver, list, float]:
    solver = DDSolver(pb, max_iterations=500, **solver_kw)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        infos = [solver.solve_step(t) for t in times]
    return solver, infos, time.perf_counter() - t0


def _variant_metric(method: str | None, data: MaterialDataSet, guess: Metric) -> Metric:
    return guess if method is None else metric_from_data(data, method)


# ---------------------------------------------------------------------- box
def _box(C_true: np.ndarray, N: int, seed: int, noise: float):
    """The shear-compression box, its FE solution under ``C_true``, and N random data of that
    law over the FE strain box (+10 %), with ``noise`` x the stress spread of Gaussian noise."""
    msh, _, ft = create_box(MPI.COMM_WORLD, 1.0, 1.0, H, 3, 3, 6)
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    bcs = [Dirichlet(1, 0.0)]
    loads = [Traction(2, lambda t: t * np.array([3.0, 0.0, -5.0]))]
    empty = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)))
    fe = LinearElasticFE(DDProblem(V, [Region(empty, METRIC)], bcs, loads, facet_tags=ft), C_true)
    _, sig_fe = fe.solve(1.0)
    eps_fe = fe.eps
    lo, hi = eps_fe.min(axis=0), eps_fe.max(axis=0)
    pad = 0.1 * (hi - lo)
    rng = np.random.default_rng(seed)
    e = rng.uniform(lo - pad, hi + pad, size=(N, 6))
    s = e @ C_true.T
    s = s + noise * s.std(axis=0) * rng.standard_normal(s.shape)
    return V, ft, bcs, loads, fe, sig_fe, MaterialDataSet(e, s)


def box_case(C_true: np.ndarray, N: int, seed: int, noise: float, variants) -> dict[str, dict]:
    V, ft, bcs, loads, fe, sig_fe, data = _box(C_true, N, seed, noise)
    out = {}
    for name in variants:
        pkw, skw, method = VARIANTS[name]
        pb = DDProblem(V, [Region(data, _variant_metric(method, data, METRIC))], bcs, loads, facet_tags=ft, **pkw)
        solver, (info,), dt = _solve(pb, skw, [1.0])
        out[name] = {"u_error": relative_l2_displacement_error(pb.constraint.u, fe.u),
                     "sig_error": relative_l2_point_error(pb, solver.sig, sig_fe),
                     "global_distance": info.global_distance, "iterations": info.iterations,
                     "iterations_all_starts": sum(i for i, _ in info.restarts) or info.iterations,
                     "converged": info.converged, "time_s": dt}
    return out


def metric_study(N: int, seed: int) -> dict[str, dict]:
    """The box with transversely isotropic data (2 % noise): plain and accelerated updates with
    isotropic metrics of several moduli, the true law, and the two estimates from the data."""
    C_ti = transversely_isotropic_stiffness(E, 2.5 * E, NU, 30.0)
    V, ft, bcs, loads, fe, sig_fe, data = _box(C_ti, N, seed, 0.02)
    metrics = {f"isotropic E={Em:g}": Metric.isotropic(Em, NU) for Em in (50.0, 100.0, 200.0, 400.0)}
    metrics |= {"true law": Metric(C_ti), "lstsq": metric_from_data(data, "lstsq"),
                "covariance": metric_from_data(data, "covariance")}
    out = {}
    for name, m in metrics.items():
        pb = DDProblem(V, [Region(data, m)], bcs, loads, facet_tags=ft)
        for update in ("plain", "accelerated"):
            solver, (info,), dt = _solve(pb, {"update": update}, [1.0])
            out[f"{name}, {update}"] = {
                "u_error": relative_l2_displacement_error(pb.constraint.u, fe.u),
                "sig_error": relative_l2_point_error(pb, solver.sig, sig_fe), "global_distance": info.global_distance,
                "iterations": info.iterations, "converged": info.converged, "time_s": dt,
                "metric_error": float(np.abs(m.C - C_ti).max() / np.abs(C_ti).max())}
    return out


# ---------------------------------------------------------------------- cylinder
def cylinder_case(N: int, seed: int, variants) -> dict[str, dict]:
    msh, _, ft = create_cylinder(MPI.COMM_WORLD, h_xy=COARSE.h_xy, h_z=COARSE.h_z)
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    test = TriaxialTest(height=H, top_area=tagged_area(msh, ft, 2), p0=10.0, eps_a_max=0.15, n_axial=5)
    bcs, loads = test.conditions()
    times = test.times()
    eps = np.random.default_rng(seed).uniform(-0.2, 0.05, size=(N, 6))
    data = MaterialDataSet(eps, eps @ METRIC.C.T)
    fe = LinearElasticFE(DDProblem(V, [Region(data, METRIC)], bcs, loads, facet_tags=ft), METRIC.C)
    ref = []
    for t in times:
        _, sig = fe.solve(t)
        ref.append((fe.u.x.array.copy(), sig))
    out = {}
    for name in variants:
        pkw, skw, method = VARIANTS[name]
        pb = DDProblem(V, [Region(data, _variant_metric(method, data, METRIC))], bcs, loads, facet_tags=ft, **pkw)
        errors = ErrorHistory(pb, lambda step: ref[step])
        solver = DDSolver(pb, max_iterations=500, **skw)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            infos = solver.run(times, writers=[errors])
        dt = time.perf_counter() - t0
        summ = errors.summary()
        out[name] = {"u_error": summ["displacement_error"], "sig_error": summ["stress_error"],
                     "global_distance": float(np.sqrt(np.mean([i.global_distance**2 for i in infos]))),
                     "iterations": sum(i.iterations for i in infos),
                     "iterations_all_starts": sum(sum(j for j, _ in i.restarts) or i.iterations for i in infos),
                     "converged": all(i.converged for i in infos), "time_s": dt}
    return out


# ---------------------------------------------------------------------- search cost
def search_cost(N: int = 100_000, M: int = 50_000, k: int = 8, seed: int = 0) -> dict[str, float]:
    """One nearest-point and one local convex search over random elastic data, from states near
    the data manifold: cold (no bound) and warm (after a first search, queries moved by 1 %)."""
    rng = np.random.default_rng(seed)
    e = rng.uniform(-0.05, 0.05, size=(N, 6))
    data = MaterialDataSet(e, e @ METRIC.C.T)
    region = np.zeros(M, dtype=np.int64)
    q_eps = rng.uniform(-0.045, 0.045, size=(M, 6))
    q_sig = q_eps @ METRIC.C.T + 0.2 * rng.standard_normal((M, 6))
    moved = (q_eps * 1.01, q_sig * 1.01)
    out: dict[str, float] = {"N": N, "M": M, "k": k}
    t0 = time.perf_counter()
    plain = DataProjection([Region(data, METRIC)], region)
    out["nearest_build_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    nearest = plain.project(q_eps, q_sig)[0]
    out["nearest_cold_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    plain.project(*moved, nearest)
    out["nearest_warm_s"] = time.perf_counter() - t0
    convex = LocalConvexProjection([Region(data, METRIC)], region, LocalConvex(k))
    t0 = time.perf_counter()
    state = convex.project(q_eps, q_sig, nearest)[0]
    out["convex_cold_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    convex.project(*moved, state)
    out["convex_warm_s"] = time.perf_counter() - t0
    out["unfinished"] = convex.stats["unfinished"]
    return out


# ---------------------------------------------------------------------- report
def _mean_rows(runs: list[dict[str, dict]]) -> dict[str, dict]:
    out = {}
    for name in runs[0]:
        rows = [r[name] for r in runs]
        out[name] = {k: float(np.mean([row[k] for row in rows])) for k in rows[0] if k != "converged"}
        out[name]["converged"] = f"{sum(row['converged'] for row in rows)}/{len(rows)}"
    return out


def _print_table(title: str, rows: dict[str, dict]) -> None:
    ref = rows["plain"]
    print(f"\n{title}")
    print(f"  {'variant':24s} {'u error':>9s} {'sig error':>9s} {'distance':>9s} {'iter':>6s} {'iter*':>6s} "
          f"{'conv':>5s} {'time s':>7s} {'u/plain':>8s} {'t/plain':>8s}")
    for name, r in rows.items():
        print(f"  {name:24s} {r['u_error']:9.4f} {r['sig_error']:9.4f} {r['global_distance']:9.4f} "
              f"{r['iterations']:6.1f} {r['iterations_all_starts']:6.1f} {r['converged']:>5s} {r['time_s']:7.3f} "
              f"{r['u_error'] / ref['u_error']:8.3f} {r['time_s'] / ref['time_s']:8.2f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the results as JSON at the end")
    ap.add_argument("--quick", action="store_true", help="one data seed, N up to 3000, no cylinder")
    args = ap.parse_args()
    seeds = [0] if args.quick else [0, 1, 2]
    sizes = [300, 3000] if args.quick else [300, 3000, 30000]
    elastic = [v for v, (_, _, m) in VARIANTS.items() if m is None]
    results: dict[str, object] = {"benchmark": "variants", "variants": list(VARIANTS), "box": {},
                                  "box-anisotropic": {}, "cylinder": {}}
    print("iter = iterations of the run kept; iter* = of all starts; times include every start.")
    for N in sizes:
        rows = _mean_rows([box_case(METRIC.C, N, s, 0.0, list(VARIANTS)) for s in seeds])
        results["box"][N] = rows
        _print_table(f"box, random elastic data, N = {N} (mean of {len(seeds)} data seeds)", rows)
    C_ti = transversely_isotropic_stiffness(E, 2.5 * E, NU, 30.0)
    for N in sizes[1:]:
        rows = _mean_rows([box_case(C_ti, N, s, 0.02, ["plain", "accelerated", "metric-lstsq", "metric-covariance",
                                                        "convex-k8"]) for s in seeds])
        results["box-anisotropic"][N] = rows
        _print_table(f"box, transversely isotropic data + 2 % noise, isotropic guess metric, N = {N}", rows)
    study = metric_study(3000, 0)
    results["metric-choice"] = study
    print("\nmetric choice: box, transversely isotropic data + 2 % noise, N = 3000, data seed 0")
    print(f"  {'metric, update':34s} {'|C-Ct|/|Ct|':>11s} {'u error':>8s} {'sig error':>9s} {'distance':>9s} {'iter':>5s}")
    for name, r in study.items():
        print(f"  {name:34s} {r['metric_error']:11.3f} {r['u_error']:8.4f} {r['sig_error']:9.4f} "
              f"{r['global_distance']:9.4f} {r['iterations']:5d}{'' if r['converged'] else ' (not converged)'}")
    if not args.quick:
        rows = _mean_rows([cylinder_case(20000, 0, elastic)])
        results["cylinder"][20000] = rows
        _print_table("coarse cylinder triaxial (README), N = 20000, 6 load steps", rows)
    cost = search_cost(N=10_000 if args.quick else 100_000, M=5_000 if args.quick else 50_000)
    results["search"] = cost
    print(f"\nsearch, N = {cost['N']}, M = {cost['M']}: nearest cold {cost['nearest_cold_s']:.3f} s, warm "
          f"{cost['nearest_warm_s']:.3f} s; convex k = {cost['k']} cold {cost['convex_cold_s']:.3f} s, warm "
          f"{cost['convex_warm_s']:.3f} s ({cost['unfinished']} unfinished)")
    if args.json:
        print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
