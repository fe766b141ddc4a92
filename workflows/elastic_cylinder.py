"""Adaptive goal-oriented sampling for the linear elastic cylinder (paper §4.1, Figs. 5-7).

A cylinder (D = 1 cm, H = 2.3 cm, linear hexahedra, 2x2x2 Gauss points) is compressed
isotropically to 10 kPa, then axially to eps_a = 15 % at constant 10 kPa cell pressure. The
material is linear elastic (E = 100 kPa, nu = 0.3) but the DD solver only sees data; the
lower-scale "experiment" is the analytic elastic law. The initial data set has 100 points
that do not cover the phase space continuously: four groups of 25 strain states, each a
Gaussian cloud (standard deviation 0.005 in every strain component, seed 0) around the exact
state of the test at eps_a = 0, 5.25 %, 9 % and 13.5 % of the axial stage; the stress of each
point follows the elastic law.

For every adaptive iteration the DD solution is compared with the dolfinx linear elastic FE
solution (the exact answer), and DD is also run with two baseline data sets of the same size
over the strain box spanned by the exact solution: uniform random, and a regular grid.

    .venv/bin/python workflows/elastic_cylinder.py --quick --out out/elastic   # ~1-2 min
    .venv/bin/python workflows/elastic_cylinder.py --full --out out/elastic_full

Outputs in --out: fig5_initial_data.png, fig6_datasets.png, fig7a_distances.png,
fig7b_global_distance.png, response_*.png, error_vs_size.png, summary.json, and per iteration
iterations/NNN/ (data sets, DD results, ParaView files of every DD simulation; the last
one is the final DD simulation). An interrupted run resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import ddfenics  # noqa: F401  (loads MPI before dolfinx)
import numpy as np
from dolfinx import fem
from mpi4py import MPI

from ddfenics.output import plotting
from ddfenics.data.dataset import MaterialDataSet, load_datasets
from ddfenics.fem.fem_utils import tagged_area
from ddfenics.method.metric import Metric
from ddfenics.data.notation import axial_strain, volumetric_strain
from ddfenics.oracle import LinearElasticOracle
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region
from ddfenics.solve.reference import ErrorHistory, LinearElasticFE
from ddfenics.output.results import DDResults
from ddfenics.solve.run import prepare_output, run_dd
from ddfenics.output.runfolder import options_of, run_cli
from ddfenics.sampling.clustering import Clustering
from ddfenics.sampling.consistency import add_consistency_option, consistency_check
from ddfenics.sampling.experiments import control_mask
from ddfenics.sampling.orchestrator import AdaptiveSampling, RegionSampling, SamplingOptions
from ddfenics.solve.solver import DDSolver
from ddfenics.cases.triaxial_loading import TriaxialTest
from meshes import COARSE, PAPER, create_cylinder

E, NU, P0, H, EPS_A = 100.0, 0.3, 10.0, 2.3, 0.15
REGION = "elastic"
SIZES = {"quick": dict(mesh=COARSE, n_axial=8, iterations=12),
         "full": dict(mesh=PAPER, n_axial=15, iterations=12)}


def initial_data(test: TriaxialTest, C: np.ndarray, n_groups: int = 4, per_group: int = 25, seed: int = 0
                 ) -> MaterialDataSet:
    """The scarce initial data set (see the module docstring)."""
    rng = np.random.default_rng(seed)
    t_centres = 1.0 + np.array([0.0, 0.35, 0.6, 0.9])[:n_groups]
    spread = 0.005
    eps = np.concatenate([test.exact_elastic(E, NU, t)[0] + rng.normal(scale=spread, size=(per_group, 6))
                          for t in t_centres])
    return MaterialDataSet(eps, eps @ C.T, provenance=[{"batch": 0, "n_points": len(eps), "iteration": None,
                                                        "source": "initial", "produced_by": "elastic_cylinder.py",
                                                        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                                        "recipe": "4 Gaussian groups of 25 (std 0.005) around "
                                                                  "exact states at eps_a=0, .0525, .09, .135"}])


def strain_box(exact: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    e = np.array([x[0] for x in exact])
    return e.min(axis=0), e.max(axis=0)


def random_baseline(n: int, lo: np.ndarray, hi: np.ndarray, C: np.ndarray, seed: int) -> MaterialDataSet:
    eps = lo + (hi - lo) * np.random.default_rng(seed).random((n, 6))
    return MaterialDataSet(eps, eps @ C.T)


def grid_baseline(n: int, lo: np.ndarray, hi: np.ndarray, C: np.ndarray) -> MaterialDataSet:
    """The largest regular grid of at most n points over the box (equal spacing in the
    components the box spans; degenerate components take their single value)."""
    ext = hi - lo
    live = ext > 1e-14 * max(ext.max(), 1e-300)

    def counts(h: float) -> np.ndarray:
        return np.where(live, np.floor(ext / h + 1e-9).astype(int) + 1, 1)

    h_lo, h_hi = 1e-12 * ext.max(), ext.max() * 2
    for _ in range(200):  # bisection on the spacing
        h = np.sqrt(h_lo * h_hi)
        if np.prod(counts(h)) > n:
            h_lo = h
        else:
            h_hi = h
    c = counts(h_hi)
    axes = [np.linspace(lo[i], hi[i], c[i]) if live[i] else np.array([lo[i]]) for i in range(6)]
    eps = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 6)
    return MaterialDataSet(eps, eps @ C.T)


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="coarse mesh (default)")
    size.add_argument("--full", action="store_true", help="the paper's mesh and 12 iterations")
    ap.add_argument("--out", type=Path, default=Path("out/elastic_cylinder"))
    ap.add_argument("--iterations", type=int, help="override the number of DD simulations")
    ap.add_argument("--fresh", action="store_true", help="delete --out first instead of resuming")
    ap.add_argument("--no-baselines", action="store_true", help="skip the random/grid comparison")
    add_consistency_option(ap, 4)
    ap.add_argument("--max-baseline-size", type=int, default=40000,
                    help="largest baseline data set of the data-efficiency comparison after the loop "
                         "(it does not change the loop: not an option a resume checks)")
    ap.add_argument("--radius-factor", type=float, default=0.3,
                    help="DBSCAN radius / mean distance of the poorly covered set (paper §4.2.4: 0.1)")
    ap.add_argument("--min-samples-fraction", type=float, default=0.05,
                    help="DBSCAN s_min / n_p (paper §4.2.4: 0.1)")
    ap.add_argument("--noise", choices=["ignore", "sample"], default="ignore", help="DBSCAN noise policy")
    ap.add_argument("--control", default="zz",
                    help="strain-controlled components of the experiments in the axial stage, the others "
                         "stress-controlled ('zz': the triaxial experiment, §4.2.5; 'all': pure strain control); "
                         "in the isotropic stage every component is stress-controlled, as in the specimen")
    return ap.parse_args()


class ElasticCylinder:
    """The §4.1 problem: the cylinder under the triaxial test, its exact answer per step (the
    FE solution of the same problem), and the callbacks of the adaptive loop."""

    def __init__(self, cfg: dict, comm, log) -> None:
        self.comm, self.log = comm, log
        mesh, _, self.facet_tags = create_cylinder(comm, h_xy=cfg["mesh"].h_xy, h_z=cfg["mesh"].h_z)
        self.V = fem.functionspace(mesh, ("Lagrange", 1, (3,)))
        self.metric = Metric.isotropic(E, NU)
        self.test = TriaxialTest(H, tagged_area(mesh, self.facet_tags, 2), P0, EPS_A, n_isotropic=1,
                                 n_axial=cfg["n_axial"])
        self.times = self.test.times()
        self.dirichlet, self.loads = self.test.conditions()
        self.exact = [self.test.exact_elastic(E, NU, t) for t in self.times]
        self.lo, self.hi = strain_box(self.exact)
        fe = LinearElasticFE(self.problem(initial_data(self.test, self.metric.C)), self.metric.C)
        self.reference = []
        for t in self.times:
            _, sig_fe = fe.solve(t)
            self.reference.append((fe.u.x.array.copy(), sig_fe))

    def problem(self, data: MaterialDataSet) -> DDProblem:
        return DDProblem(self.V, [Region(data, self.metric, name=REGION)], self.dirichlet, self.loads,
                         facet_tags=self.facet_tags)

    def simulate(self, datasets, k, out_dir):
        """The DD run of iteration k, with its errors against the exact answer (errors.json)."""
        pb = self.problem(datasets[REGION])
        err = ErrorHistory(pb, self.reference.__getitem__)
        path = run_dd(pb, self.times, out_dir, seed=0, log=self.log, label=f"[it {k}] ",
                      metadata={"workflow": "elastic_cylinder", "iteration": k}, writers=[err])
        if self.comm.rank == 0:
            (Path(out_dir) / "errors.json").write_text(json.dumps(err.summary()))
        return path

    def baseline(self, data: MaterialDataSet) -> dict:
        """A DD run with a non-adaptive data set: its size, global distance and errors."""
        pb = self.problem(data)
        err = ErrorHistory(pb, self.reference.__getitem__)
        hist = DDSolver(pb, seed=0).run(self.times, writers=[err])
        e = err.summary()
        return {"database_size": len(data), "global_distance": hist[-1].global_distance,
                "displacement_error": e["displacement_error"], "stress_error": e["stress_error"]}

    def random_run(self, n: int, seed: int) -> dict:
        return self.baseline(random_baseline(n, self.lo, self.hi, self.metric.C, seed=seed))

    def grid_run(self, n: int) -> dict:
        return self.baseline(grid_baseline(n, self.lo, self.hi, self.metric.C))

    def evaluation(self, baselines: bool):
        """The ``evaluate`` callback: the iteration's errors, and the random and grid
        baselines of the same size."""
        def evaluate(k, results: DDResults, datasets) -> dict:
            d = Path(results.path).parent
            out = self.comm.bcast(json.loads((d / "errors.json").read_text()) if self.comm.rank == 0 else None)
            n = len(datasets[REGION])
            if baselines:
                out["baselines"] = {"random": self.random_run(n, k), "grid": self.grid_run(n)}
            return out
        return evaluate

    def control(self, axial: str):
        """Experiments follow the loading of the specimen: stress control while it is
        compressed isotropically, then the mixed control ``axial`` (§4.2.5)."""
        axial_mask, stress_only = control_mask(axial), np.ones(6, dtype=bool)

        def control(iteration: int, step: int) -> np.ndarray:
            return stress_only if self.times[step] <= 1.0 else axial_mask
        return control


def main() -> None:
    # configure
    args = parse_args()
    consistency = consistency_check(args)   # the options checked before any work
    cfg = SIZES["full" if args.full else "quick"]
    comm = MPI.COMM_WORLD
    log = prepare_output(args.out, args.fresh, comm)
    case = ElasticCylinder(cfg, comm, log)
    clustering = Clustering(radius_factor=args.radius_factor, min_samples_fraction=args.min_samples_fraction,
                            noise=args.noise)
    options = SamplingOptions(mode="state", max_iterations=args.iterations or cfg["iterations"],
                              clustering=clustering, consistency_tol=args.consistency_tol)
    sampling = {REGION: RegionSampling(LinearElasticOracle(E, NU), case.metric, case.control(args.control))}

    # call the library: the adaptive loop, then the data efficiency of the baselines
    loop = AdaptiveSampling(args.out, case.simulate, sampling, {REGION: initial_data(case.test, case.metric.C)},
                            options, case.evaluation(not args.no_baselines), log,
                            run_options=options_of(args, ignore=("out", "fresh", "max_baseline_size", "consistency_sample",
                                                                 "consistency_tol")),
                            comm=comm, consistency=consistency)
    t0 = time.perf_counter()
    records = loop.run()
    efficiency = None if args.no_baselines else data_efficiency(
        records[-1], lambda n, s: case.random_run(n, 1000 + s), case.grid_run, log, max_size=args.max_baseline_size)

    # record and plot
    if comm.rank == 0:
        loop.write_summary(records, data_efficiency=efficiency, error_definition=(
            "relative L2 error over the whole load history: sqrt(sum_k ||e_k||^2 / sum_k ||ref_k||^2), against "
            "the dolfinx linear elastic FE solution"))
        figures(args.out, loop, records, case.test, case.exact, efficiency)
        log(f"elastic cylinder: {len(records)} iterations in {time.perf_counter() - t0:.1f} s; "
            f"final global distance {records[-1]['global_distance']:.4e}, displacement error "
            f"{records[-1]['displacement_error']:.3e}, stress error {records[-1]['stress_error']:.3e}; "
            f"figures and summary.json in {args.out}")


def data_efficiency(final: dict, random_run, grid_run, log, max_size: int = 40000, seeds: int = 3) -> dict:
    """How many baseline points reach the adaptive run's final displacement error: sizes
    doubling from the adaptive final size (random: mean over ``seeds`` data sets)."""
    target = final["displacement_error"]
    out = {"target_displacement_error": target, "adaptive_size": final["database_size"],
           "random": [], "grid": [], "random_points_needed": None, "grid_points_needed": None}
    n = final["database_size"]
    while n <= max_size and (out["random_points_needed"] is None or out["grid_points_needed"] is None):
        if out["random_points_needed"] is None:
            runs = [random_run(n, s) for s in range(seeds)]
            err = float(np.mean([r["displacement_error"] for r in runs]))
            out["random"].append({"database_size": n, "displacement_error": err})
            if err <= target:
                out["random_points_needed"] = n
        if out["grid_points_needed"] is None:
            g = grid_run(n)
            out["grid"].append({"database_size": g["database_size"], "displacement_error": g["displacement_error"]})
            if g["displacement_error"] <= target:
                out["grid_points_needed"] = g["database_size"]
        log(f"data efficiency: N={n}: random {out['random'][-1]['displacement_error'] if out['random'] else '-'}, "
            f"grid {out['grid'][-1]['displacement_error']:.3e} (target {target:.3e})")
        n *= 2
    return out


def figures(out: Path, loop: AdaptiveSampling, records: list[dict], test: TriaxialTest, exact,
            efficiency: dict | None) -> None:
    its = [r["iteration"] for r in records]
    sets = [load_datasets(loop.iteration_dir(k) / "datasets.h5")[REGION] for k in its]
    path = MaterialDataSet(np.array([e for e, _ in exact]), np.array([s for _, s in exact]))
    plotting.plot_dataset(sets[0], out / "fig5_initial_data.png", reference=path)
    plotting.plot_datasets_per_iteration(sets, out / "fig6_datasets.png", reference=path)
    res = [DDResults(loop.iteration_dir(k) / "results.h5") for k in its]
    plotting.plot_distance_distributions([r.field("cell_distance").reshape(-1) for r in res],
                                         out / "fig7a_distances.png")
    plotting.plot_global_distance(its, [r["global_distance"] for r in records], out / "fig7b_global_distance.png")
    ax_exact = np.array([axial_strain(e) for e, _ in exact])
    curves_s, curves_v = {}, {}
    for k, r in zip(its, res):
        w = r.weight / r.weight.sum()
        sig = np.einsum("m,smc->sc", w, r.field("sig"))
        eps = np.einsum("m,smc->sc", w, r.field("eps"))
        curves_s[f"iteration {k + 1}"] = (axial_strain(eps), -sig[:, 2])
        curves_v[f"iteration {k + 1}"] = (axial_strain(eps), volumetric_strain(eps))
    plotting.plot_curves(curves_s, out / "response_stress.png", r"$\epsilon_a$", r"$-\sigma_{zz}$ (kPa)",
                         (ax_exact, np.array([-s[2] for _, s in exact])))
    plotting.plot_curves(curves_v, out / "response_volumetric.png", r"$\epsilon_a$", r"$\epsilon_V$",
                         (ax_exact, np.array([volumetric_strain(e) for e, _ in exact])))
    series = {"adaptive": (np.array([r["database_size"] for r in records]),
                           np.array([r["displacement_error"] for r in records]))}
    if "baselines" in records[0]:
        for b in ("random", "grid"):
            pts = [(r["baselines"][b]["database_size"], r["baselines"][b]["displacement_error"]) for r in records]
            pts += [(e["database_size"], e["displacement_error"]) for e in (efficiency or {}).get(b, [])]
            pts.sort()
            series[b] = (np.array([p[0] for p in pts]), np.array([p[1] for p in pts]))
    plotting.plot_error_vs_size(series, out / "error_vs_size.png", "relative L2 displacement error")


if __name__ == "__main__":
    run_cli(main)
