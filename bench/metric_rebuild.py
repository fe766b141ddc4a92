"""Cost of rebuilding a DD problem with a new metric against a rebuild with the same metric.

The metric C of eq. (8) is the stiffness of K (ddfenics.fem.constraint). Trying several metrics
(``metric_from_data`` with both methods, scaled guesses) means one DDProblem per metric. If C
were compiled into the forms as literals, every new metric would be a new form to generate,
compile and load (FFCx + the C compiler); with C a ``fem.Constant`` a new metric reuses the
kernels compiled for the first. This script builds the problem once (warming the caches),
then ``--repeats`` times with that same metric and ``--repeats`` times with a metric never
seen before (E and nu drawn from an unseeded generator, so not even the disk cache of an
earlier run holds them), and prints the median build times and their ratio (new / same).

    OMP_NUM_THREADS=1 .venv/bin/python bench/metric_rebuild.py [--json] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import time

import ddfenics  # noqa: F401  (MPI before dolfinx)
import numpy as np
from dolfinx import fem
from mpi4py import MPI

from ddfenics.fem.bcs import Dirichlet, Pressure
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.method.metric import Metric
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region
from meshes import COARSE, create_cylinder


def build_seconds(V, ft, metric: Metric) -> float:
    """Wall time of one DDProblem set-up (forms, expressions, K assembled and factorised)."""
    data = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)))
    bcs = [Dirichlet(1, 0.0), Dirichlet(2, lambda t: [0.0, 0.0, -0.1 * t])]
    t0 = time.perf_counter()
    pb = DDProblem(V, [Region(data, metric)], bcs, [Pressure(3, 10.0)], facet_tags=ft)
    dt = time.perf_counter() - t0
    pb.constraint.destroy()
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the results as JSON at the end")
    ap.add_argument("--repeats", type=int, default=5, help="builds per case (median reported)")
    args = ap.parse_args()
    msh, _, ft = create_cylinder(MPI.COMM_WORLD, h_xy=COARSE.h_xy, h_z=COARSE.h_z)
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    first = Metric.isotropic(100.0, 0.3)
    warmup = build_seconds(V, ft, first)
    same = [build_seconds(V, ft, first) for _ in range(args.repeats)]
    rng = np.random.default_rng()
    new = [build_seconds(V, ft, Metric.isotropic(float(rng.uniform(10.0, 1000.0)), float(rng.uniform(0.1, 0.45))))
           for _ in range(args.repeats)]
    res = {"benchmark": "metric_rebuild", "cells": msh.topology.index_map(3).size_global,
           "first_build_s": warmup, "same_metric_s": same, "new_metric_s": new,
           "same_metric_median_s": float(np.median(same)), "new_metric_median_s": float(np.median(new))}
    res["ratio_new_over_same"] = res["new_metric_median_s"] / res["same_metric_median_s"]
    if MPI.COMM_WORLD.rank == 0:
        print(f"first build {warmup:.3f} s; rebuild, same metric {res['same_metric_median_s']:.3f} s, "
              f"new metric {res['new_metric_median_s']:.3f} s (median of {args.repeats}); "
              f"ratio new/same {res['ratio_new_over_same']:.2f}")
        if args.json:
            print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
