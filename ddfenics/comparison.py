"""Do two runs give the same answer? Their outputs compared leaf by leaf (serial against MPI).

A run under ``mpiexec`` must give the serial answer. :func:`run_differences` compares two
output folders: ``summary.json`` leaf by leaf (numbers within a relative tolerance or both
below :data:`ZERO`, everything else exactly, measured wall times left out: :func:`is_wall_time`), and every ``results.h5``
of the first folder with the file at the same place in the second (:func:`results_differences`:
per-step records and point fields, the data indices exactly). Differences are listed as
``key: recorded A, now B`` with A from the first folder, B from the second. ::

    .venv/bin/python -m ddfenics.comparison out/serial out/mpi2       # exit status 1 if they differ

This module imports neither MPI nor dolfinx.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

import numpy as np

from .output.results import DDResults
from .output.runfolder import differences

#: relative tolerance of the comparison (round-off of reductions in another order)
RTOL = 1e-10
#: summary numbers both at most this in magnitude agree: round-off of a vanishing quantity
#: (a global distance or a consistency error of 1e-14 where the data hold the solution), which
#: no relative tolerance can compare
ZERO = 1e-12
_WALL_TIME = re.compile(r"(^|_)(wall|seconds)(_|$)")


def is_wall_time(key: str) -> bool:
    """Whether a summary key holds a measured time (``wall_time_s``, ``total_wall_time_s``,
    ``wall_s``), which differs between any two runs."""
    return bool(_WALL_TIME.search(key))


def summary_differences(a: str | os.PathLike, b: str | os.PathLike, rtol: float = RTOL,
                        zero: float = ZERO) -> list[str]:
    """Differences between two ``summary.json`` files, leaf by leaf, wall times aside; numbers
    within ``rtol`` (relative) or both at most ``zero`` in magnitude agree."""
    first, second = (json.loads(Path(p).read_text()) for p in (a, b))
    return differences(first, second, rel_tol=rtol, skip=is_wall_time, zero=zero)


def results_differences(a: str | os.PathLike, b: str | os.PathLike, rtol: float = RTOL) -> list[str]:
    """Differences between two results files: completeness, per-step records (iterations and
    convergence exactly), the points, and every stored field (integers exactly, floats within
    ``rtol`` of the field's largest magnitude)."""
    ra, rb = DDResults(a), DDResults(b)
    out = [f"{name}: recorded {getattr(ra, name)}, now {getattr(rb, name)}"
           for name in ("complete", "n_steps", "region_names") if getattr(ra, name) != getattr(rb, name)]
    if out:
        return out
    arrays = {name: (getattr(ra, name), getattr(rb, name))
              for name in ("t", "iterations", "converged", "global_distance", "reactions", "platens", "weight",
                           "region", "cell", "x", "cell_volume", "node_x")}
    arrays |= {f"field {name}": (ra.field(name), rb.field(name)) for name in _field_names(ra)}
    return [d for name, (x, y) in arrays.items() if (d := _array_difference(name, x, y, rtol))]


def run_differences(a: str | os.PathLike, b: str | os.PathLike, rtol: float = RTOL) -> list[str]:
    """Differences between two output folders: ``summary.json`` (if the first has one) and
    every ``results.h5`` of the first, each against the file at the same place in the second."""
    a, b = Path(a), Path(b)
    out = []
    if (a / "summary.json").exists():
        out += [f"summary.json {d}" for d in _paired(a, b, "summary.json", summary_differences, rtol)]
    for path in sorted(a.rglob("results.h5")):
        rel = path.relative_to(a)
        out += [f"{rel} {d}" for d in _paired(a, b, rel, results_differences, rtol)]
    return out


def _paired(a: Path, b: Path, rel: str | os.PathLike, compare, rtol: float) -> list[str]:
    if not (b / rel).exists():
        return [f"missing in {b}"]
    return compare(a / rel, b / rel, rtol)


def _field_names(results: DDResults) -> list[str]:
    import h5py

    with h5py.File(results.path, "r") as f:
        return sorted(f["fields"].keys())


def _array_difference(name: str, x: np.ndarray, y: np.ndarray, rtol: float) -> str | None:
    """None if the arrays agree, else what differs and where the worst entry is."""
    x, y = np.asarray(x), np.asarray(y)
    if x.shape != y.shape:
        return f"{name}: shape {x.shape} against {y.shape}"
    if x.dtype.kind in "biu" or y.dtype.kind in "biu":
        bad = np.flatnonzero(x.reshape(-1) != y.reshape(-1))
        return None if bad.size == 0 else f"{name}: {bad.size} of {x.size} entries differ, first at flat index {bad[0]}"
    dev = np.abs(x - y)
    scale = max(float(np.abs(x).max(initial=0.0)), float(np.abs(y).max(initial=0.0)))
    if not dev.size or dev.max() <= rtol * scale:
        return None
    i = int(np.argmax(dev))
    return (f"{name}: largest difference {dev.reshape(-1)[i]:.3e} (relative to the largest entry "
            f"{dev.reshape(-1)[i] / scale:.3e}) at flat index {i}: {x.reshape(-1)[i]!r} against {y.reshape(-1)[i]!r}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Compare two runs' outputs (e.g. serial against mpiexec), leaf by leaf.")
    ap.add_argument("first", type=Path, help="output folder (or summary.json / results.h5) of one run")
    ap.add_argument("second", type=Path, help="the same of the other run")
    ap.add_argument("--rtol", type=float, default=RTOL, help=f"relative tolerance (default {RTOL:g})")
    args = ap.parse_args(argv)
    if args.first.is_dir():
        diffs = run_differences(args.first, args.second, args.rtol)
    elif args.first.suffix == ".json":
        diffs = summary_differences(args.first, args.second, args.rtol)
    else:
        diffs = results_differences(args.first, args.second, args.rtol)
    for d in diffs:
        print(d)
    print(f"{len(diffs)} difference(s) between {args.first} and {args.second} (rtol {args.rtol:g})")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
