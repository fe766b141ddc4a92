"""Calibration run of the YADE unit cell: drained triaxial compression at p0 = 100 kPa.

A consolidated cell of angular grains (clumps) at the void ratio of the cell outside the
shear band (paper §4.2.3, e = 0.43) is compressed axially (eps_zz strain-controlled) with
all other stress components held (sigma_xx = sigma_yy = -p0, shear stresses zero), as the
unit cells of paper §4.2.5. The plot shows the stress ratio sigma_1/sigma_3 and the
volumetric strain (dilation positive) against the axial strain eps_a = -eps_zz: a dense
sand shows a peak of the stress ratio, softening, and dilatancy.

    .venv/bin/python workflows/calibrate_unit_cell.py --out out/calibration
    .venv/bin/python workflows/calibrate_unit_cell.py --out out/cal --grains 1000 --strain 0.15
    .venv/bin/python workflows/calibrate_unit_cell.py --dask tls://head:8786 --tls-ca-file ca.pem \
        --tls-cert me.pem --tls-key me.key        # on a running cluster (docs/micro_yade.md)

Writes ``calibration.png``, ``calibration.json`` (peak and residual friction angles,
dilatancy, energies, costs) and ``response.npz`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ddfenics.data.loading_path import LoadingPath
from ddfenics.data.notation import to_tensor, volumetric_strain
from ddfenics.output.runfolder import claim, exit_on_refusal
from micro_yade import JobError, YadeUnitCellOracle
from micro_yade.cluster import add_arguments, close_executor, executor_from_args
from micro_yade.errors import ClusterError


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/calibration"))
    ap.add_argument("--shape", choices=("clumps", "spheres", "level_sets"), default="clumps")
    ap.add_argument("--grains", type=int, default=300, help="number of grains (quick: 300)")
    ap.add_argument("--void-ratio", type=float, default=0.43,
                    help="target void ratio after consolidation (<= 0: as compacted)")
    ap.add_argument("--p0", type=float, default=100.0, help="confining pressure, kPa")
    ap.add_argument("--friction", type=float, default=0.5, help="contact friction coefficient")
    ap.add_argument("--strain", type=float, default=0.10, help="final axial strain")
    ap.add_argument("--increments", type=int, default=50)
    ap.add_argument("--inertial-number", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=7200.0, help="seconds per YADE job")
    add_arguments(ap)                           # --dask [ADDRESS], --insecure, --tls-*
    return ap.parse_args(argv)


def principal_ratio(stress: np.ndarray) -> np.ndarray:
    """sigma_1 / sigma_3 (most over least compressive principal stress)."""
    ev = np.linalg.eigvalsh(to_tensor(stress))
    return ev[:, 0] / ev[:, 2]


def summary(r, cell: dict) -> dict:
    ea = -r.strain[:, 2]
    ratio = principal_ratio(r.stress)
    ev = volumetric_strain(r.strain)
    k = int(np.argmax(ratio))
    phi = lambda R: math.degrees(math.asin((R - 1) / (R + 1)))   # noqa: E731
    tail = ratio[int(0.8 * len(ratio)):]
    dil = np.gradient(ev, ea)
    diag = r.metadata["diagnostics"]
    return {
        "cell": {k2: cell[k2] for k2 in ("shape", "n_grains", "n_bodies", "void_ratio",
                                          "coordination", "d_mean_m", "dt_s", "wall_time_s")},
        "peak_stress_ratio": float(ratio[k]), "axial_strain_at_peak": float(ea[k]),
        "peak_friction_angle_deg": phi(ratio[k]),
        "final_stress_ratio": float(tail.mean()),
        "final_friction_angle_deg": phi(tail.mean()),
        "max_dilatancy_rate": float(dil[1:].max()),       # d eps_v / d eps_a
        "final_volumetric_strain": float(ev[-1]),
        "min_volumetric_strain": float(ev.min()),
        "dissipation_kJ_m3": float(r.dissipation[-1]),
        "frictional_share": float(r.diagnostics["frictional_dissipation"][-1] / r.dissipation[-1]),
        "max_energy_residual": float(np.abs(diag["energy_residual"]).max()),
        "max_stress_error": float(max(diag["stress_error"])),
        "max_inertial_number": float(r.diagnostics["inertial_number"].max()),
        "void_ratio_final": float(diag["void_ratio"][-1]),
        "yade_wall_time_s": r.metadata["wall_time_s"], "steps": int(diag["steps"][-1]),
        "steps_per_s": r.metadata["steps_per_s"],
        "dense_sand_like": bool(ratio[k] > 1.1 * tail.mean() and ev[-1] > 0.02),
    }


def plot(r, out: Path, title: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ea = -r.strain[:, 2] * 100
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(ea, principal_ratio(r.stress), "-o", ms=2.5)
    a.set_xlabel(r"axial strain $\epsilon_a$ (%)")
    a.set_ylabel(r"stress ratio $\sigma_1/\sigma_3$")
    a.grid(alpha=0.3)
    b.plot(ea, volumetric_strain(r.strain) * 100, "-o", ms=2.5, color="C1")
    b.axhline(0, color="k", lw=0.5)
    b.set_xlabel(r"axial strain $\epsilon_a$ (%)")
    b.set_ylabel(r"volumetric strain $\epsilon_V$ (%), dilation > 0")
    b.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path = out / "calibration.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    out = args.out
    with exit_on_refusal():                     # a new or empty folder, or one ddfenics wrote
        claim(out)
    cell = {"shape": args.shape, "n_particles": args.grains, "seed": args.seed,
            "p0_Pa": args.p0 * 1e3, "friction": args.friction,
            "void_ratio": args.void_ratio if args.void_ratio > 0 else None}
    try:
        executor = executor_from_args(args, 1)
    except ClusterError as exc:
        print(f"calibration failed: {exc}", file=sys.stderr)
        return 2
    oracle = YadeUnitCellOracle(cell, workdir=out / "work", stress_unit="kPa",
                                control={"inertial_number": args.inertial_number},
                                timeout=args.timeout, executor=executor)
    t0 = time.time()
    try:
        facts = oracle.prepare()
        print(f"cell: {facts['n_grains']} {args.shape}, e = {facts['void_ratio']:.4f}, "
              f"p = {facts['pressure_Pa'] / 1e3:.2f} kPa, Z = {facts['coordination']:.2f} "
              f"({facts['wall_time_s']:.0f} s)", flush=True)
        n = args.increments
        inc = np.zeros((n, 6))
        inc[:, 2] = -args.strain / n                 # compression: eps_zz decreases
        path = LoadingPath(inc, [True, True, False, True, True, True],
                           metadata={"workflow": "calibrate_unit_cell", "test": "drained triaxial"})
        r = oracle.run(path)
    except (JobError, ClusterError) as exc:
        print(f"calibration failed: {exc}", file=sys.stderr)
        return 1
    finally:
        close_executor(executor)
    r.save(out / "response.npz")
    s = summary(r, facts)
    s["total_wall_time_s"] = time.time() - t0
    (out / "calibration.json").write_text(json.dumps(s, indent=1))
    title = (f"{facts['n_grains']} {args.shape}, e0 = {facts['void_ratio']:.3f}, "
             f"p0 = {args.p0:g} kPa, mu = {args.friction:g}")
    png = plot(r, out, title)
    print(f"peak sigma1/sigma3 = {s['peak_stress_ratio']:.2f} (phi = "
          f"{s['peak_friction_angle_deg']:.1f} deg) at eps_a = "
          f"{100 * s['axial_strain_at_peak']:.2f} %; final {s['final_stress_ratio']:.2f} "
          f"(phi = {s['final_friction_angle_deg']:.1f} deg); eps_V final "
          f"{100 * s['final_volumetric_strain']:.2f} %; energy residual "
          f"{s['max_energy_residual']:.1e}")
    print(f"wrote {png}, {out / 'calibration.json'}, {out / 'response.npz'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
