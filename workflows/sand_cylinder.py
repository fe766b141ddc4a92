"""Sand cylinder (paper §4.2): the adaptive loop closed with YADE unit cells.

The §4.2 triaxial test on the cylinder with a band of elements at 48° (Fig. 8b): consolidated
at 100 kPa, then compressed axially to 15 % at constant cell pressure. Two periodic YADE unit
cells play the lower-scale model: one outside the band (target void ratio 0.43) and one
inside (0.41), each consolidated once to 100 kPa and reused by every experiment
(:mod:`micro_yade`). The initial database: per cell, two loading histories from the
consolidated state, drained triaxial compression (eps_zz controlled, other stresses held) and
simple shear (eps_xz controlled, other stresses held) to 15 %, with their free energy and
dissipation (64 increments each: 2 x 2 x 65 = 260 points with the default and full sizes, 52
with --smoke).

Adaptive iterations (§4.2.4-4.2.6): history-dependent DD, path distances, DBSCAN with the path
metric of eq. (25), one experiment per cluster (plus the most poorly covered noise paths) in
the region's cell, with mixed control: eps_zz and the other stresses outside, eps_xz and the
other stresses inside (``--control-outside``, ``--control-inside``; ``--control-change
4:outside=xx`` changes a region's control from an iteration on). Data sets are restricted to
their region in the first iterations and shared by all points in the last ones
(``--shared-from``; §4.2.6, Fig. 14), the initial material state still informed by region.
Unit-cell jobs run in parallel through the campaign executor (a local pool, one job
per core; ``--dask local`` for a Dask cluster in this process, ``--dask ADDRESS`` for a running
one: docs/micro_yade.md, "Running on a cluster"). An interrupted run resumes. Under
``mpiexec -n R`` the DD simulations run on all R ranks and the unit cells from rank 0 alone
(its executor; docs/parallel.md).

``--case homogeneous``: the consistency reference: one region (the outside cell), and the DD
response must match the cell's own triaxial response (its initial triaxial history, the same
realisation of the DEM response, interpolated at the DD steps).

Sizes: ``--smoke`` (CI: 200-sphere cells, coarse mesh, 6 steps, 2 iterations, a few minutes),
default (300-clump cells at the target void ratios, coarse mesh, 10 steps, 5 iterations,
well under an hour on 2 cores), ``--full`` (1000-clump cells, the paper's mesh, 15 steps,
7 iterations). ``--mesh paper`` puts a size on the paper's mesh, and ``--void-ratio
inside=0.5`` consolidates a region's cell to another void ratio (a looser
band); summary.json then records per iteration ``localisation_ratio_dd``, the band/outside ratio
of the deviatoric strain at the last step (Fig. 8b's measure).

    .venv/bin/python workflows/sand_cylinder.py --smoke --out out/sand_smoke
    .venv/bin/python workflows/sand_cylinder.py --out out/sand

Outputs in --out: summary.json (per iteration database_size, global_distance, n_clusters,
unit_cell_jobs, wall_time_s, the mechanical and material response curves), fig8b, fig10-13
PNGs, calibration_*.png (the initial histories of the cells), iterations/NNN/ (data sets, DD
results, ParaView files, unit-cell responses) and yade/ (cells and job folders; see
--yade-workdir).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import ddfenics  # noqa: F401  (loads MPI before dolfinx)
import numpy as np
from mpi4py import MPI

from ddfenics.output import plotting
from ddfenics.method.admissible import Admissibility
from ddfenics.collective import on_root
from ddfenics.method.convex import history_interpolation
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.method.metric import Metric, isotropic_stiffness
from ddfenics.data.notation import axial_strain, volumetric_strain
from ddfenics.solve.run import prepare_output
from ddfenics.output.runfolder import options_of, run_cli
from ddfenics.sampling.clustering import Clustering
from ddfenics.sampling.consistency import add_consistency_option, consistency_check
from ddfenics.sampling.experiments import add_control_options, control_rules
from ddfenics.sampling.orchestrator import AdaptiveSampling, RegionSampling, SamplingOptions
from ddfenics.cases.triaxial import (ADDED_OPTIONS, TriaxialCase, add_solver_options, dataset_from_responses,
                                     monotonic_path)
from meshes import COARSE, PAPER, BandSpec, create_cylinder
from micro_yade import YadeUnitCellOracle
from micro_yade.cluster import add_arguments, close_executor, executor_from_args
from micro_yade.errors import ClusterError

P0_KPA, H, EPS_A = 100.0, 2.3, 0.15
MESHES = {"coarse": COARSE, "paper": PAPER}
SIZES = {
    "smoke": dict(mesh=COARSE, n_steps=6, iterations=2, increments=12, max_experiments=2,
                  cell=dict(shape="spheres", n_particles=200), void_ratio={"outside": None, "inside": None}),
    "default": dict(mesh=COARSE, n_steps=10, iterations=5, increments=64, max_experiments=8,
                    cell=dict(shape="clumps", n_particles=300), void_ratio={"outside": 0.43, "inside": 0.41}),
    "full": dict(mesh=PAPER, n_steps=15, iterations=7, increments=64, max_experiments=6,
                 cell=dict(shape="clumps", n_particles=1000), void_ratio={"outside": 0.43, "inside": 0.41}),
}


def elastic_metric(triaxial: MaterialDataSet) -> Metric:
    """Isotropic metric fitted to the first increment of a drained triaxial history:
    E = d sig_zz / d eps_zz, nu = -d eps_xx / d eps_zz (clipped to [0.05, 0.45])."""
    d_eps = triaxial.strain[1] - triaxial.strain[0]
    d_sig = triaxial.stress[1] - triaxial.stress[0]
    E = d_sig[2] / d_eps[2]
    nu = float(np.clip(-0.5 * (d_eps[0] + d_eps[1]) / d_eps[2], 0.05, 0.45))
    if not E > 0:
        raise RuntimeError(f"the triaxial history gives a non-positive stiffness E = {E:g}")
    return Metric(isotropic_stiffness(E, nu))


def parse_void_ratios(items: list[str], regions: list[str]) -> dict[str, float]:
    """``REGION=E`` -> {region: E}, for the regions of the case; E in [0.2, 2] (the cell spec's range)."""
    out = {}
    for item in items:
        region, _, value = item.partition("=")
        region = region.strip()
        try:
            e = float(value)
        except ValueError:
            raise SystemExit(f"--void-ratio expects REGION=E (e.g. inside=0.5), got {item!r}") from None
        if region not in regions:
            raise SystemExit(f"--void-ratio {item!r}: no region {region!r} in this case (regions: {', '.join(regions)})")
        if not 0.2 <= e <= 2.0:
            raise SystemExit(f"--void-ratio {item!r}: the void ratio must lie in [0.2, 2], got {e:g}")
        out[region] = e
    return out


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--smoke", action="store_true", help="CI size: a few minutes")
    size.add_argument("--full", action="store_true", help="the paper's mesh, 1000-clump cells, 7 iterations")
    ap.add_argument("--case", choices=["band", "homogeneous"], default="band")
    ap.add_argument("--out", type=Path, default=Path("out/sand_cylinder"))
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--fresh", action="store_true", help="delete --out first instead of resuming")
    ap.add_argument("--yade-workdir", type=Path,
                    help="folder of the saved cells and unit-cell job folders (default: OUT/yade); runs that "
                         "share it share their cells and read back each other's finished experiments")
    ap.add_argument("--void-ratio", action="append", default=[], metavar="REGION=E",
                    help="target void ratio of a region's cell after consolidation (default: the size's, "
                         "outside 0.43 and inside 0.41), e.g. inside=0.5 for a looser band")
    ap.add_argument("--mesh", choices=sorted(MESHES), help="the cylinder mesh (default: the size's; coarse "
                                                          "except --full)")
    add_control_options(ap, outside="zz", inside="xz")
    add_consistency_option(ap, 0)
    ap.add_argument("--shared-from", type=int, help="iteration (numbered from 0) from which all points use all "
                                                    "data sets (default: the last two iterations, at least from 1; "
                                                    "never with --smoke)")
    ap.add_argument("--max-experiments", type=int, help="unit-cell jobs per region and iteration")
    ap.add_argument("--workers", type=int, default=2, help="parallel unit-cell jobs")
    ap.add_argument("--energy-tolerance", type=float, default=0.25,
                    help="tau_E of the admissible set (docs/history.md); DEM data need more than the 5 %% "
                         "default: the mid-point rule of eq. (16) over the experiments' 1.5 %% increments "
                         "misses their balance by up to 0.19 (0.37 across the first), while the cells' own "
                         "account closes to 0.14 %% (bench/energy_balance.py)")
    add_solver_options(ap)
    ap.add_argument("--update", choices=["plain", "accelerated"], default="plain",
                    help="DD update; docs/history.md compares the two on history-dependent problems")
    ap.add_argument("--interpolation", type=int, default=0, metavar="K",
                    help="interpolated admissible states from K data points (0: the nearest admissible data "
                         "point); docs/history.md: with --update accelerated the error falls with N")
    add_arguments(ap)                           # --dask [ADDRESS], --insecure, --tls-*
    return ap.parse_args()


def unit_cells(cfg: dict, regions: list[str], args: argparse.Namespace, executor) -> dict[str, YadeUnitCellOracle]:
    """One YADE cell per region (seeds 1, 2, ...), not yet consolidated (:func:`prepare_cells`)."""
    oracles = {}
    for seed, region in enumerate(regions, start=1):
        cell = dict(cfg["cell"], p0_Pa=P0_KPA * 1e3, seed=seed, void_ratio=cfg["void_ratio"][region])
        oracles[region] = YadeUnitCellOracle(cell, workdir=args.yade_workdir or args.out / "yade",
                                             stress_unit="kPa", executor=executor,
                                             name=f"yade:{region}")
    return oracles


def prepare_cells(oracles: dict[str, YadeUnitCellOracle], log) -> dict[str, dict]:
    """Consolidate every cell to p0 once (§4.2.2-4.2.3); returns per region the cell spec and
    its facts (for summary.json)."""
    for region, oracle in oracles.items():
        facts = oracle.prepare()
        log(f"unit cell {region}: {oracle.cell['n_particles']} {oracle.cell['shape']}, void ratio "
            f"{facts.get('void_ratio', float('nan')):.3f}, consolidated at {P0_KPA:g} kPa")
    return {r: {"spec": o.cell, "facts": o.cell_info} for r, o in oracles.items()}


def initial_database(oracles: dict[str, YadeUnitCellOracle], n: int, out: Path):
    """Per cell, drained triaxial compression and simple shear from the consolidated state in
    ``n`` increments each, run in parallel: the initial data sets and the triaxial responses."""
    histories = {"triaxial": monotonic_path("zz", n, -EPS_A), "simple shear": monotonic_path("xz", n, np.sqrt(2) * EPS_A)}
    initial, triaxial_responses = {}, {}
    for region, oracle in oracles.items():
        outcomes = oracle.run_many(list(histories.values()))
        triaxial_responses[region] = outcomes[0]
        failed = [f"{h}: {o}" for h, o in zip(histories, outcomes) if isinstance(o, Exception)]
        if failed:
            raise SystemExit(f"the initial histories of the {region} cell failed: {failed}")
        initial[region] = dataset_from_responses(outcomes, [f"{h} history ({region} cell)" for h in histories])
        plot_history(outcomes, list(histories), out / f"calibration_{region}.png", region)
    return initial, triaxial_responses


def cell_curve(response, axial: np.ndarray) -> dict[str, np.ndarray]:
    """A cell's own triaxial response (stress ratio, volumetric strain) at the axial strains
    ``axial`` of the DD steps: the consistency reference of the homogeneous case."""
    ea = axial_strain(response.strain)
    ratio = response.stress[:, 2] / (0.5 * (response.stress[:, 0] + response.stress[:, 1]))
    return {"stress_ratio": np.interp(axial, ea, ratio),
            "volumetric_strain": np.interp(axial, ea, volumetric_strain(response.strain))}


def main() -> None:
    # configure
    args = parse_args()
    consistency = consistency_check(args)   # the options checked before any work
    name = "smoke" if args.smoke else "full" if args.full else "default"
    band = args.case == "band"
    regions = ["outside", "inside"] if band else ["outside"]
    cfg = dict(SIZES[name], mesh=MESHES[args.mesh] if args.mesh else SIZES[name]["mesh"])
    cfg["void_ratio"] = cfg["void_ratio"] | parse_void_ratios(args.void_ratio, regions)
    comm = MPI.COMM_WORLD   # under mpiexec: DD on every rank, the unit cells from rank 0 (on_root)
    log = prepare_output(args.out, args.fresh, comm)
    iterations = args.iterations or cfg["iterations"]
    shared_from = args.shared_from if args.shared_from is not None else (
        iterations if args.smoke else max(iterations - 2, 1))
    if shared_from < 0:
        raise SystemExit(f"--shared-from must be >= 0 (an iteration, numbered from 0), got {shared_from}")
    if band:
        own = "none" if shared_from == 0 else f"0-{min(shared_from, iterations) - 1}"
        beyond = " (beyond the last)" if shared_from >= iterations else ""
        log(f"data sets (--shared-from; iterations numbered from 0): each region's own in iterations {own}, "
            f"all regions' from iteration {shared_from} on{beyond}")
    try:   # the campaign executor lives on rank 0 (None on the other ranks)
        executor = on_root(comm, executor_from_args, args, args.workers, broadcast=False)
    except ClusterError as exc:
        raise SystemExit(f"sand_cylinder.py: {exc}") from None
    max_exp = args.max_experiments or cfg["max_experiments"]

    # call the library: the cells, the initial database, the case and the adaptive loop
    t_start = time.perf_counter()
    oracles = unit_cells(cfg, regions, args, executor)   # experiments run on rank 0 only
    cells = on_root(comm, prepare_cells, oracles, log)
    initial, triaxial_responses = on_root(comm, initial_database, oracles, cfg["increments"], args.out)
    log(f"initial database: {sum(len(d) for d in initial.values())} points "
        f"({', '.join(f'{r}: {len(d)}' for r, d in initial.items())}), {time.perf_counter() - t_start:.0f} s")
    mesh, cell_tags, facet_tags = create_cylinder(comm, h_xy=cfg["mesh"].h_xy, h_z=cfg["mesh"].h_z,
                                                  band=BandSpec() if band else None)
    metric = elastic_metric(initial["outside"])
    case = TriaxialCase(mesh, cell_tags, facet_tags, regions, metric, P0_KPA, EPS_A, H, cfg["n_steps"],
                        Admissibility(energy_tolerance=args.energy_tolerance),
                        shared=lambda k: band and k >= shared_from, update=args.update,
                        local_convex=history_interpolation(args.interpolation),
                        moved_fraction=args.moved_fraction)
    outside_curve = cell_curve(triaxial_responses["outside"], EPS_A * case.times)
    reference = None if band else outside_curve
    control = control_rules(args, regions)
    sampling = {r: RegionSampling(oracles[r], metric, control[r], max_experiments=max_exp) for r in regions}
    options = SamplingOptions(mode="path", max_iterations=iterations,
                              clustering=Clustering(noise="sample", max_noise_samples=max_exp),
                              consistency_tol=args.consistency_tol)
    loop = AdaptiveSampling(args.out, case.simulation(log, "sand_cylinder"), sampling, initial, options,
                            case.evaluation(reference, (lambda k, res: case.localisation(res)) if band else None), log,
                            run_options=options_of(args, ignore=("out", "fresh", "workers", "dask", "yade_workdir",
                                                                 "consistency_sample", "consistency_tol"),
                                                 added=ADDED_OPTIONS),
                            comm=comm, consistency=consistency)
    records = loop.run()

    # record and plot
    loop.write_summary([rec | {"unit_cell_jobs": rec["n_experiments"]} for rec in records],
                       size=name, case=args.case, shared_from=shared_from,
                       cells=cells,
                       metric={"C": metric.C.tolist()}, reference=None if reference is None else
                       {k: v.tolist() for k, v in reference.items()},
                       outside_cell_triaxial={k: v.tolist() for k, v in outside_curve.items()},
                       axial_strain=(EPS_A * case.times).tolist(), total_wall_time_s=time.perf_counter() - t_start)
    if comm.rank == 0:
        case.figures(args.out, loop, records, outside_curve,
                     "outside cell, homogeneous triaxial" if band else "unit cell (reference)")
    last = records[-1]
    msg = (f"sand cylinder ({name}, {args.case}): {len(records)} iterations, "
           f"{sum(r['n_experiments'] for r in records)} unit-cell jobs, database {records[0]['database_size']} -> "
           f"{last['database_size']} points, global distance {records[0]['global_distance']:.3e} -> "
           f"{last['global_distance']:.3e}")
    if band:
        msg += f", band/outside deviatoric strain {last['localisation_ratio_dd']:.2f}"
    if reference is not None:
        msg += f", response error {records[0]['response_error']:.3e} -> {last['response_error']:.3e}"
    log(msg + f"; {time.perf_counter() - t_start:.0f} s in all")
    if executor is not None:
        close_executor(executor)


def plot_history(responses, labels, path: Path, region: str) -> None:
    """Stress ratio and volumetric strain of the initial histories of a cell."""
    curves_q = {lab: (np.maximum(axial_strain(r.strain), 0.0) if "triax" in lab else
                      np.sqrt(2) * np.abs(r.strain[:, 4]), -r.stress[:, 2] / (-0.5 * (r.stress[:, 0] + r.stress[:, 1])))
                for lab, r in zip(labels, responses)}
    plotting.plot_curves(curves_q, path, "axial strain (triaxial) / shear strain (simple shear)",
                         r"$\sigma_{zz} / ((\sigma_{xx}+\sigma_{yy})/2)$")
    curves_v = {lab: (np.maximum(axial_strain(r.strain), 0.0) if "triax" in lab else np.sqrt(2) * np.abs(r.strain[:, 4]),
                      volumetric_strain(r.strain)) for lab, r in zip(labels, responses)}
    plotting.plot_curves(curves_v, path.with_name(path.stem + "_volumetric.png"),
                         "axial strain (triaxial) / shear strain (simple shear)", r"$\epsilon_V$")


if __name__ == "__main__":
    run_cli(main)
