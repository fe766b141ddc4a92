"""Scatter of the drained triaxial response between DEM realisations, against cell size and cost.

The homogeneous consistency case of workflows/sand_cylinder.py compares the DD response with
one realisation of the outside cell's drained triaxial response (300 clumps, void ratio 0.43,
100 kPa). The DEM response of a small cell is itself a random variable: this benchmark
measures how far two realisations lie apart, with the error measure of that case (the
relative L2 difference of the stress-ratio curves sigma_zz / ((sigma_xx + sigma_yy) / 2) at the
case's 10 load steps, eps_a = 1.5 % ... 15 %), for cells of 300, 1000 and 2000 clumps.

Two kinds of realisation, per size:

* packings: cells of the same spec built from different seeds (``--seeds``), each
  consolidated to the void ratio and loaded along the same drained triaxial path;
* paths: the seed-1 cell loaded along the same path with the lateral stresses held 1 % higher
  (101 kPa): the sensitivity of one packing to a small change of its loading path, which is
  what the experiments of the adaptive loop are (their lateral stresses follow the DD
  solution, not exactly 100 kPa).

Prints, per size, the wall times (consolidation, triaxial path), the peak and final stress
ratios and the volumetric strain at 15 % per realisation, and the mean and largest pairwise
stress-ratio difference; with ``--plot DIR`` the curves. Cells and job folders are kept in
``--workdir`` (content-addressed: a second run only reads them back).

    .venv/bin/python bench/cell_scatter.py --json [--sizes 300,1000,2000] [--seeds 1,2,3]
        [--workers 1] [--timeout 3600] [--workdir out/bench_cell_scatter] [--plot out/bench_cell_scatter]
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

from ddfenics.cases.triaxial import monotonic_path
from ddfenics.data.loading_path import LoadingPath
from ddfenics.data.notation import axial_strain, volumetric_strain
from ddfenics.output.runfolder import claim, exit_on_refusal
from ddfenics.cases.triaxial_loading import curve_error
from micro_yade import YadeUnitCellOracle
from micro_yade.campaign import default_executor

P0_KPA, EPS_A, INCREMENTS, VOID_RATIO = 100.0, 0.15, 64, 0.43
#: the load steps of the sand cylinder's default size (10 steps to 15 %)
STEPS = EPS_A * np.arange(1, 11) / 10
#: the path perturbation: lateral stresses held this much (relative) above p0
PERTURBATION = 0.01


def perturbed_triaxial(n: int) -> LoadingPath:
    """The drained triaxial path with the lateral stresses raised by PERTURBATION * p0 in the
    first increment and then held (stresses in kPa, compression negative)."""
    path = monotonic_path("zz", n, -EPS_A)
    inc = path.increments.copy()
    inc[0, 0] = inc[0, 1] = -PERTURBATION * P0_KPA
    return LoadingPath(inc, path.stress_controlled)


def curves(response) -> dict[str, np.ndarray]:
    """Stress ratio and volumetric strain at the axial strains STEPS."""
    ea = axial_strain(response.strain)
    ratio = response.stress[:, 2] / (0.5 * (response.stress[:, 0] + response.stress[:, 1]))
    return {"stress_ratio": np.interp(STEPS, ea, ratio), "volumetric_strain": np.interp(STEPS, ea, volumetric_strain(response.strain)),
            "axial_all": ea, "stress_ratio_all": ratio}


def pairwise(curves_of: list[dict]) -> dict[str, float]:
    """Mean and largest relative L2 difference of the stress-ratio curves over all pairs
    (each pair both ways: curve_error is not symmetric)."""
    errs = [curve_error(a["stress_ratio"], b["stress_ratio"]) for a, b in itertools.permutations(curves_of, 2)]
    return {"pairs": len(errs) // 2, "mean": float(np.mean(errs)), "max": float(np.max(errs))} if errs else {}


def bench_size(n_particles: int, seeds: list[int], workdir: Path, executor, log, *, timeout: float) -> dict:
    cells = [dict(shape="clumps", n_particles=n_particles, p0_Pa=P0_KPA * 1e3, seed=s, void_ratio=VOID_RATIO)
             for s in seeds]
    oracles = [YadeUnitCellOracle(c, workdir=workdir, stress_unit="kPa", executor=executor,
                                  timeout=timeout, name=f"clumps{n_particles}:seed{c['seed']}") for c in cells]
    realisations, responses = [], []
    for seed, oracle in zip(seeds, oracles):
        t0 = time.perf_counter()
        facts = oracle.prepare()
        paths = [monotonic_path("zz", INCREMENTS, -EPS_A)] + ([perturbed_triaxial(INCREMENTS)] if seed == seeds[0] else [])
        results = oracle.results(paths)
        for kind, res in zip(("packing", "path"), results):
            r = res.unwrap()
            c = curves(r)
            responses.append((kind, seed, c))
            peak = int(np.argmax(c["stress_ratio_all"]))
            realisations.append({
                "seed": seed, "kind": kind, "void_ratio": facts["void_ratio"],
                "prepare_s": facts.get("wall_time_s"), "triaxial_s": res.status.get("wall_time_s", res.wall_time_s),
                "peak_stress_ratio": float(c["stress_ratio_all"][peak]),
                "peak_axial_strain": float(c["axial_all"][peak]),
                "stress_ratio_at_15pc": float(c["stress_ratio"][-1]),
                "volumetric_strain_at_15pc": float(c["volumetric_strain"][-1]),
                "stress_ratio": c["stress_ratio"].tolist(), "volumetric_strain": c["volumetric_strain"].tolist()})
            log(f"  {n_particles} clumps, seed {seed}, {kind}: e = {facts['void_ratio']:.3f}, peak "
                f"{realisations[-1]['peak_stress_ratio']:.2f} at {realisations[-1]['peak_axial_strain']:.1%}, "
                f"{realisations[-1]['stress_ratio_at_15pc']:.2f} at 15 %; consolidation "
                f"{realisations[-1]['prepare_s'] or 0:.0f} s, path {realisations[-1]['triaxial_s'] or 0:.0f} s "
                f"({time.perf_counter() - t0:.0f} s here)")
    packings = [c for kind, _, c in responses if kind == "packing"]
    same_cell = [c for kind, s, c in responses if s == seeds[0]]
    row = {"n_particles": n_particles, "realisations": realisations,
           "scatter_packings": pairwise(packings), "scatter_paths": pairwise(same_cell),
           "cost_s": float(np.mean([(r["prepare_s"] or 0) + (r["triaxial_s"] or 0)
                                    for r in realisations if r["kind"] == "packing"]))}
    log(f"{n_particles} clumps: stress-ratio difference between packings {row['scatter_packings'].get('mean', np.nan):.4f} "
        f"(max {row['scatter_packings'].get('max', np.nan):.4f}), between paths of one packing "
        f"{row['scatter_paths'].get('mean', np.nan):.4f}; {row['cost_s']:.0f} s per realisation")
    return row


def plot(rows: list[dict], out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    colours = dict(zip([r["n_particles"] for r in rows], plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for row in rows:
        for r in row["realisations"]:
            style = "-" if r["kind"] == "packing" else "--"
            lab = f"{row['n_particles']} clumps" if r is row["realisations"][0] else None
            axes[0].plot(STEPS, r["stress_ratio"], style, color=colours[row["n_particles"]], label=lab, marker=".")
    axes[0].set_xlabel(r"$\epsilon_a$")
    axes[0].set_ylabel(r"$\sigma_{zz} / ((\sigma_{xx}+\sigma_{yy})/2)$")
    axes[0].legend()
    axes[0].set_title("realisations (dashed: the seed-1 packing, lateral stress +1 %)", fontsize=9)
    n = [row["n_particles"] for row in rows]
    for key, lab in (("scatter_packings", "between packings"), ("scatter_paths", "one packing, perturbed path")):
        axes[1].plot([row["cost_s"] for row in rows], [row[key].get("mean", np.nan) for row in rows], "o-", label=lab)
    for x, y, k in zip([row["cost_s"] for row in rows], [row["scatter_packings"].get("mean", np.nan) for row in rows], n):
        axes[1].annotate(f"{k}", (x, y))
    axes[1].axhline(0.02, color="k", lw=0.8, ls=":", label="issue bar 0.02")
    axes[1].set_xscale("log")
    axes[1].set_xlabel("wall time per realisation (s)")
    axes[1].set_ylabel("stress-ratio difference (relative L2)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "cell_scatter.png", dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the results as JSON at the end")
    ap.add_argument("--sizes", default="300,1000,2000", help="comma-separated numbers of clumps")
    ap.add_argument("--seeds", default="1,2,3", help="comma-separated packing seeds (the first also runs "
                                                     "the perturbed path)")
    ap.add_argument("--workers", type=int, default=1, help="parallel YADE jobs")
    ap.add_argument("--workdir", type=Path, default=Path("out/bench_cell_scatter"))
    ap.add_argument("--timeout", type=float, default=3600.0,
                    help="wall-clock limit of each YADE job (s); a 2000-clump consolidation took 26 min here, its path 31-33 min")
    ap.add_argument("--plot", type=Path, help="folder for cell_scatter.png")
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    seeds = [int(x) for x in args.seeds.split(",")]
    if not sizes or not seeds or len(set(seeds)) != len(seeds):
        raise SystemExit("--sizes and --seeds need one or more values, the seeds distinct")
    if args.plot:                               # before hours of YADE: a folder of other files is refused
        with exit_on_refusal():
            claim(args.plot)
    executor = default_executor(args.workers)
    rows = []
    try:
        for n in sizes:
            rows.append(bench_size(n, seeds, args.workdir, executor, lambda m: print(m, flush=True),
                                   timeout=args.timeout))
            if args.plot:
                plot(rows, args.plot)
    finally:
        executor.shutdown()
    if args.json:
        print(json.dumps({"benchmark": "cell_scatter", "steps_axial_strain": STEPS.tolist(),
                          "perturbation": PERTURBATION, "results": rows}, indent=1))


if __name__ == "__main__":
    main()
