"""Why DEM data need an energy tolerance tau_E of about 0.25 (docs/history.md).

Reads every unit-cell response of a YADE workdir (``runs/*/response.npz``, docs/formats.md)
and compares, increment by increment, two energy balances:

* the cell's own: dD = dW - dA - dK, with the external work W the cell accounts over every
  DEM step (eq. 23) and the kinetic energy K (the response's diagnostics);
* eq. (16) as the admissible set evaluates it between two data states
  (:meth:`ddfenics.method.admissible.Admissibility.balance_residual`): the work is the mid-point rule
  over the end states only, for transitions spanning ``m`` increments of a path.

Prints, per kind of response (number of increments), the percentiles of |r / s| for the
first transition (from the consolidated state) and for the later ones.

    .venv/bin/python bench/energy_balance.py --workdir out/sand/yade [--spans 1,2,4,6] [--json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ddfenics.method.admissible import Admissibility
from ddfenics.data.response import ResponsePath

PERCENTILES = (50, 90, 100)


def cell_balance(r: ResponsePath) -> np.ndarray | None:
    """|dD - (dW - dA - dK)| / s per increment from the cell's own work account (None without it)."""
    if "external_work" not in r.diagnostics or r.free_energy is None:
        return None
    dW, dA, dD = np.diff(r.diagnostics["external_work"]), np.diff(r.free_energy), np.diff(r.dissipation)
    dK = np.diff(r.diagnostics["kinetic_energy"]) if "kinetic_energy" in r.diagnostics else 0.0
    return np.abs(dD - (dW - dA - dK)) / (np.abs(dW) + np.abs(dA) + np.abs(dD))


def midpoint_residual(r: ResponsePath, m: int) -> np.ndarray:
    """|r / s| of eq. (16) for the transitions from state i to state i + m of the path."""
    i = np.arange(r.n_states - m)
    return np.abs(Admissibility().balance_residual(r.strain[i], r.stress[i], r.free_energy[i], r.dissipation[i],
                                                   r.strain[i + m], r.stress[i + m], r.free_energy[i + m],
                                                   r.dissipation[i + m]))


def stats(x: np.ndarray) -> dict[str, float]:
    return {f"p{p}": float(v) for p, v in zip(PERCENTILES, np.percentile(x, PERCENTILES))} if len(x) else {}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workdir", type=Path, required=True, help="a YADE workdir (holding runs/)")
    ap.add_argument("--spans", default="1,2,4,6", help="transition spans, in increments of a path")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    files = sorted(args.workdir.glob("runs/*/response.npz"))
    if not files:
        raise SystemExit(f"{args.workdir}: no runs/*/response.npz (not a YADE workdir, or no finished job)")
    spans = [int(x) for x in args.spans.split(",")]
    groups: dict[int, list[ResponsePath]] = {}
    for f in files:
        r = ResponsePath.load(f)
        if r.free_energy is not None and r.n_states > 1:
            groups.setdefault(r.n_states - 1, []).append(r)
    out = []
    for n, rs in sorted(groups.items()):
        cell = [c for c in map(cell_balance, rs) if c is not None]
        row = {"increments": n, "responses": len(rs),
               "strain_per_increment": float(np.median([np.abs(np.diff(r.strain, axis=0)).max() for r in rs])),
               "cell_balance": stats(np.concatenate(cell)) if cell else {}, "midpoint": {}}
        print(f"{len(rs)} responses of {n} increments (largest strain increment {row['strain_per_increment']:.2%}):")
        print("  the cell's own balance |r/s|: " + ", ".join(f"{k} {v:.4f}" for k, v in row["cell_balance"].items()))
        for m in spans:
            if m >= n:
                continue
            res = [midpoint_residual(r, m) for r in rs]
            first, later = np.array([x[0] for x in res]), np.concatenate([x[1:] for x in res])
            row["midpoint"][m] = {"first": stats(first), "later": stats(later)}
            print(f"  eq. (16), span {m}: from the consolidated state " +
                  ", ".join(f"{k} {v:.3f}" for k, v in row["midpoint"][m]["first"].items()) + "; later " +
                  ", ".join(f"{k} {v:.3f}" for k, v in row["midpoint"][m]["later"].items()))
        out.append(row)
    if args.json:
        print(json.dumps({"benchmark": "energy_balance", "workdir": str(args.workdir), "results": out}, indent=1))


if __name__ == "__main__":
    main()
