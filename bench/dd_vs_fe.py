"""DD against the conventional FE solve of the same inelastic problem (issue: performance).

The §4.2 triaxial test on the cylinder with a 48° band (Drucker-Prager, friction angle 35°
outside, 30° inside; consolidated at 100 kPa; 15 % axial strain in 15 steps), solved

(a) conventionally: Newton with return mapping at the Gauss points, tangent re-assembled and
    re-factorised (MUMPS LU) every iteration (:class:`ddfenics.materials.fe.ConstitutiveFE`);
(b) by history-dependent DD with a data set of N points of the same material: the material
    responses along the strain paths of the Gauss points of the FE solution (the paths an
    ideal adaptive campaign would have sampled), thinned or completed with perturbed paths
    to N points per region, every path starting at the consolidated state.

with the plain (eq. 9-14) and the accelerated update (shift factor ``--shift``, default the
solver's: 2 for history data, ddfenics.method.accelerated point 5), and nearest admissible data points
(``--interpolation 0``) or interpolated admissible states of k points (``--interpolation k``,
default 8; docs/history.md). Both on the same mesh and load steps, in one process; prints the
wall times, their ratio and the DD errors against (a), and per step (``per_step``) the DD
iterations and the stress error (and, as it goes, one line per load step on stderr).

    OMP_NUM_THREADS=1 .venv/bin/python bench/dd_vs_fe.py [--json] [--quick]
        [--meshes coarse,paper,refined-2x] [--sizes 1e4,1e5] [--updates plain,accelerated]
        [--interpolation 0,8] [--max-iterations 100] [--shifted-candidates 0.5] [--screening on,off]
        [--shift 0.5,2] [--metric-scale 1] [--distance-fraction 0] [--moved-fraction 0] [--repeat 3]
        [--dd-steps K]

Under ``mpiexec -n R`` the data sets are drawn from all ranks' FE paths in the global point
order (:func:`global_paths`), so every rank count gives the serial data and iterates.
``--dd-steps K`` solves only the first K load steps by DD (data and FE as for all 15; the
displacement error, of the last step, is then NaN): a timing of the first history steps.

``--repeat R`` runs every DD case R times (the same iterates each time), each time just after a
Newton FE run of its own. ``ratio_dd_over_fe`` is the median of the R ratios of these pairs: on
a shared machine whose speed drifts over minutes, a DD run and the FE run next to it see the
same machine. ``ratio_fastest`` is the ratio of the fastest times; ``fe_pair_times_s``,
``dd_times_s`` and ``ratio_pairs`` hold them all.

``--metric-scale S`` takes S times the outside material's elasticity matrix as the metric C of
eq. (8), a numerical parameter (paper §2.1); ``--distance-fraction C`` also ends a step when no
state moves by more than C times the RMS local distance (``LocalConvex.distance_fraction``);
``--moved-fraction PHI`` ends a step when the points that still move hold at most the volume
fraction PHI (``DDSolver(moved_fraction=PHI)``; approximate, its error is in the output).
The speed figures of docs/benchmarks.md use ``--interpolation 4 --metric-scale 0.35
--distance-fraction 1 --moved-fraction 1e-3``; the defaults (8, 1, 0, 0) are those of the
convergence figures.

``--screening off`` searches every point at every iteration; ``on`` (the default, as
``DDProblem``'s) reuses the candidate lists that prove a point's k nearest admissible data
points unchanged (:mod:`ddfenics.method.candidates`; interpolated states only). Both give the same
iterates; ``on,off`` runs both in turn, for their time ratio in one run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import ddfenics  # noqa: F401  (MPI before dolfinx)
import numpy as np
from dolfinx import fem
from mpi4py import MPI

from ddfenics.data.dataset import MaterialDataSet
from ddfenics.materials import DruckerPrager
from ddfenics.materials.driver import isotropic_stress
from ddfenics.materials.fe import ConstitutiveFE
from ddfenics.materials.ideal_data import global_strain_paths, strain_path_data
from ddfenics.method.metric import Metric
from ddfenics.method.convex import LocalConvex, history_interpolation
from ddfenics.jit import compile_kernels
from ddfenics.solve.reference import relative_l2_displacement_error, relative_l2_point_error
from ddfenics.cases.triaxial import TriaxialCase
from ddfenics.solve.solver import DDSolver, checked_moved_fraction
from meshes import BandSpec, create_cylinder

P0, H, EPS_A, STEPS = 100.0, 2.3, 0.15, 15
MODELS = [DruckerPrager(friction_angle=35.0), DruckerPrager(friction_angle=30.0)]
SIG0 = isotropic_stress(P0)
#: print on rank 0 only (under mpiexec every rank runs the benchmark)
say = print if MPI.COMM_WORLD.rank == 0 else (lambda *a, **k: None)
MESHES = {"coarse": (0.3, 0.28), "paper": (0.15, 0.14), "refined-2x": (0.075, 0.07)}


def bench(name: str, h_xy: float, h_z: float, sizes, updates=("plain",), interpolations=(8,), *,
          max_iterations: int = 100, shifted_candidates: float = 0.0, screenings=(True,),
          shifts=(None,), repeat: int = 1, metric_scale: float = 1.0,
          distance_fraction: float = 0.0, moved_fraction: float = 0.0, dd_steps: int | None = None) -> dict:
    msh, ct, ft = create_cylinder(MPI.COMM_WORLD, h_xy=h_xy, h_z=h_z, band=BandSpec())
    metric = Metric(metric_scale * MODELS[0].elastic_stiffness(6))
    case = TriaxialCase(msh, ct, ft, ["outside", "inside"], metric, P0, EPS_A, H, STEPS)
    V, times = case.V, case.times
    dummy = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.zeros(1))

    def problem(sets):
        return case.problem(dict(zip(case.region_names, sets)))

    pb0 = problem([dummy, dummy])

    def run_fe() -> tuple[float, ConstitutiveFE, list[np.ndarray], list[np.ndarray], int]:
        """(a) conventional Newton FE over the load steps: (wall time, solver, strains from the
        initial state and stresses per step, Newton iterations)."""
        t0 = time.perf_counter()
        fe = ConstitutiveFE.from_problem(pb0, MODELS, initial_stress=SIG0)
        eps0 = fe.strain.copy()
        fe_eps, fe_sig, newton = [], [], 0
        for t in times:
            step = fe.solve(t)
            newton += step.iterations
            fe_eps.append(fe.strain - eps0)
            fe_sig.append(fe.stress.copy())
        return time.perf_counter() - t0, fe, fe_eps, fe_sig, newton

    t_first, fe, fe_eps, fe_sig, newton = run_fe()
    fe_times = [t_first]
    u_fe = fe.u.x.array.copy()
    paths, region = global_strain_paths(pb0.points, fe_eps)    # (points, steps, 6) of all ranks, global order
    out = {"mesh": name, "ranks": msh.comm.size, "dofs": V.dofmap.index_map.size_global * 3, "material_points": pb0.points.n_global,
           "steps": STEPS, "metric_scale": metric_scale, "distance_fraction": distance_fraction,
           "moved_fraction": moved_fraction, "fe_time_s": t_first, "fe_times_s": fe_times,
           "fe_newton_iterations": newton, "fe_timings": fe.timings, "dd": []}
    say(f"\n{name}: {out['dofs']} dofs, {out['material_points']} points; Newton FE {t_first:.2f} s "
          f"({newton} iterations)", flush=True)
    runs = [(N, u, k, s, a) for N in sizes for u in updates for k in interpolations for s in screenings
            for a in (shifts if u == "accelerated" else (None,))]
    for N, update, k, screening, shift in runs:
        sets = [strain_path_data(MODELS[r], paths[region == r], SIG0, N // 2, seed=r) for r in (0, 1)]
        a = shifted_candidates if k and update == "plain" else 0.0   # the plain update's hull only
        case.local_convex = history_interpolation(k, shifted_candidates=a,
                                                   distance_fraction=distance_fraction if k else 0.0)
        case.search_screening = screening
        dd_times, pair_fe = [], []
        for _ in range(repeat):   # the same iterates every time; an FE run just before each DD run
            pair_fe.append(run_fe()[0])
            t0 = time.perf_counter()
            pb = problem(sets)
            solver = DDSolver(pb, max_iterations=max_iterations, update=update, shift=shift,
                              moved_fraction=moved_fraction)
            per_step = []
            for j, t in enumerate(times[:dd_steps]):
                info = solver.solve_step(t)
                per_step.append({"iterations": info.iterations, "converged": info.converged,
                                 "stress_error": relative_l2_point_error(pb, solver.sig, fe_sig[j])})
                say(f"    step {j + 1}/{len(times)}: {info.iterations} iterations"
                      f"{'' if info.converged else ' (not converged)'}, stress error vs FE "
                      f"{per_step[-1]['stress_error']:.3e}, {time.perf_counter() - t0:.0f} s", file=sys.stderr,
                      flush=True)
            dd_times.append(time.perf_counter() - t0)
        its = sum(s["iterations"] for s in per_step)
        t_dd = min(dd_times)
        fe_times += pair_fe
        pairs = [d / f for d, f in zip(dd_times, pair_fe)]
        err = relative_l2_point_error(pb, solver.sig, fe_sig[len(per_step) - 1])
        u_ref = fem.Function(V)
        u_ref.x.array[:] = u_fe
        u_err = relative_l2_displacement_error(pb.constraint.u, u_ref) if len(per_step) == len(times) else float("nan")
        row = {"N": sum(len(s) for s in sets), "update": update, "interpolation": k,
               "shifted_candidates": a, "screening": screening,
               "shift": solver.shift if update == "accelerated" else None, "dd_time_s": t_dd, "dd_times_s": dd_times,
               "dd_iterations": its, "fe_pair_times_s": pair_fe, "ratio_pairs": pairs,
               "ratio_dd_over_fe": float(np.median(pairs)), "ratio_fastest": t_dd / min(pair_fe),
               "dd_steps": len(per_step), "stress_error_final": err,
               "displacement_error_final": u_err, "global_distance_final": solver.steps[-1].global_distance,
               "max_iterations": max_iterations, "per_step": per_step,
               "timings": {k: sum(h.timings[k] for h in solver.steps) for k in solver.steps[0].timings}}
        out["dd"].append(row)
        label = f"{update} a={solver.shift:g}" if update == "accelerated" else update
        say(f"  DD N={row['N']:7d} {label:>17s} k={k}{'' if screening else ' (no screening)'}: {t_dd:.2f} s"
              f"{_of(dd_times)} ({its} iterations), DD/FE = {row['ratio_dd_over_fe']:.2f}"
              f"{'' if repeat < 2 else ' (median of ' + ', '.join(f'{x:.2f}' for x in pairs) + ')'}, "
              f"stress error vs FE {err:.3e}, displacement error {u_err:.3e}; "
              f"search {row['timings']['search']:.2f} s, solves {row['timings']['solve']:.2f} s", flush=True)
    return out


def _of(times: list[float]) -> str:
    """', fastest of: t1, t2, ...' for repeated timings (nothing for one)."""
    return "" if len(times) < 2 else ", fastest of " + ", ".join(f"{t:.2f}" for t in times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true", help="paper mesh, N = 1e4 only")
    ap.add_argument("--meshes", default=",".join(MESHES), help=f"comma-separated, of {sorted(MESHES)}")
    ap.add_argument("--sizes", default="1e4,1e5", help="data set sizes N (comma-separated)")
    ap.add_argument("--updates", default="plain,accelerated", help="DD updates to run (comma-separated)")
    ap.add_argument("--max-iterations", type=int, default=100, help="DD iterations per load step at most")
    ap.add_argument("--interpolation", default="8", help="k of the interpolated admissible states "
                    "(comma-separated; 0: nearest admissible data points)")
    ap.add_argument("--shifted-candidates", type=float, default=0.0, metavar="A",
                    help="with interpolated states: the nearest admissible data of z + A J(z - y) join the hull "
                         "candidates of the plain update (LocalConvex.shifted_candidates; 0: none)")
    ap.add_argument("--screening", default="on", choices=("on", "off", "on,off", "off,on"),
                    help="reuse the proven candidate lists (on, DDProblem's default) or search every point "
                         "every iteration (off); both: one row each, in this order")
    ap.add_argument("--shift", default=None, help="shift factor(s) a of the accelerated update (comma-separated; "
                    "default: the solver's, 2 for history data)")
    ap.add_argument("--metric-scale", type=float, default=1.0, metavar="S",
                    help="the metric C of eq. (8) is S times the outside material's elasticity matrix (a numerical "
                         "parameter of the same form, paper §2.1; S < 1 weighs stress deviations more)")
    ap.add_argument("--distance-fraction", type=float, default=0.0, metavar="C",
                    help="with interpolated states: a step ends when no state changes by more than C times the RMS "
                         "local distance either (LocalConvex.distance_fraction; 0: the tolerance alone)")
    ap.add_argument("--moved-fraction", type=float, default=0.0, metavar="PHI",
                    help="a step ends when the points whose state still moves hold at most this volume fraction "
                         "(DDSolver.moved_fraction; 0: when none moves)")
    ap.add_argument("--dd-steps", type=int, default=None, metavar="K",
                    help="DD solves only the first K load steps (the data and the FE run as for all; for timings)")
    ap.add_argument("--repeat", type=int, default=1, help="run every DD case this many times, each after a Newton FE "
                    "run of its own; DD/FE is the median of the pair ratios")
    args = ap.parse_args()
    if args.repeat < 1:
        raise SystemExit(f"--repeat must be >= 1, got {args.repeat}")
    if not args.metric_scale > 0:
        raise SystemExit(f"--metric-scale must be > 0, got {args.metric_scale}")
    for option, check in (("--distance-fraction", lambda: LocalConvex(2, distance_fraction=args.distance_fraction)),
                          ("--moved-fraction", lambda: checked_moved_fraction(args.moved_fraction))):
        try:   # the library's own checks, before the first FE run
            check()
        except ValueError as exc:
            raise SystemExit(f"{option}: {exc}") from None
    names = ["paper"] if args.quick else args.meshes.split(",")
    unknown = sorted(set(names) - set(MESHES))
    if unknown:
        raise SystemExit(f"unknown mesh(es) {unknown}; choose from {sorted(MESHES)}")
    sizes = [10**4] if args.quick else [int(float(n)) for n in args.sizes.split(",")]
    updates = tuple(args.updates.split(","))
    ks = tuple(int(k) for k in args.interpolation.split(","))
    t_jit = compile_kernels()
    say(f"compiled loops ready in {t_jit:.1f} s (compiled at the first run after an install; not in the DD times)",
          flush=True)
    res = [bench(n, *MESHES[n], sizes, updates, ks, max_iterations=args.max_iterations,
                 shifted_candidates=args.shifted_candidates,
                 screenings=tuple(x == "on" for x in args.screening.split(",")),
                 shifts=(None,) if args.shift is None else tuple(float(a) for a in args.shift.split(",")),
                 repeat=args.repeat, metric_scale=args.metric_scale,
                 distance_fraction=args.distance_fraction, moved_fraction=args.moved_fraction,
                 dd_steps=args.dd_steps) for n in names]
    if args.json:
        say(json.dumps({"benchmark": "dd_vs_fe", "kernels_s": t_jit, "results": res}, indent=1))


if __name__ == "__main__":
    main()
