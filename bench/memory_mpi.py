"""Peak memory of a DD solve at N = 1e6, and the DD solve at 1 and 2 MPI ranks.

``--memory``: runs the bench/dd_iteration.py problem (refined-2x cylinder, 42k material
points) to convergence in fresh processes with N = 1e3 and N = 1e6 data points and prints
their peak resident set sizes (``ru_maxrss``) against the size of the data arrays.

``--mpi``: the same problem with N = 1e5 under ``mpiexec -n 1`` and ``-n 2`` (one thread per
rank), best of three alternating runs: wall time of the solve, speed-up, and whether both give
the same assignment, global distance and iteration count.

    .venv/bin/python bench/memory_mpi.py --memory --mpi [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"

_CASE = r"""
import json, resource, sys, time
sys.path.insert(0, {here!r})
import ddfenics
import numpy as np
from mpi4py import MPI
from dd_iteration import METRIC, _problem
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.solve.solver import DDSolver
from meshes import create_cylinder
N = int(sys.argv[1])
msh, _, ft = create_cylinder(MPI.COMM_WORLD, h_xy=0.075, h_z=0.07)
rng = np.random.default_rng(0)
e = rng.uniform(-0.03, 0.03, size=(N, 6)) + np.array([0, 0, -0.05, 0, 0, 0])
pb = _problem(msh, ft, MaterialDataSet(e, e @ METRIC.C.T))
t0 = time.perf_counter()
s = DDSolver(pb, max_iterations=60, seed=0)
info = s.solve_step(1.0)
t = time.perf_counter() - t0
idx = pb.points.gather_points(s.index)
rss = MPI.COMM_WORLD.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, op=MPI.MAX)
if MPI.COMM_WORLD.rank == 0:
    print(json.dumps({{"N": N, "ranks": MPI.COMM_WORLD.size, "time_s": t, "iterations": info.iterations,
                      "global_distance": info.global_distance, "peak_rss_mb_max_rank": rss / 1024,
                      "index_checksum": int((idx * np.arange(len(idx))).sum() % 1000000007),
                      "timings": info.timings}}))
"""


def _run(n_data: int, ranks: int | None = None) -> dict:
    script = HERE / ".memory_mpi_case.py"
    script.write_text(_CASE.format(here=str(HERE)))
    env = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": str(HERE.parent)}
    cmd = ([str(MPIEXEC), "-n", str(ranks)] if ranks else []) + [sys.executable, str(script), str(n_data)]
    try:
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3600)
    finally:
        script.unlink(missing_ok=True)
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-3000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--memory", action="store_true")
    ap.add_argument("--mpi", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = {"benchmark": "memory_mpi"}
    if args.memory:
        small, big = _run(10**3), _run(10**6)
        data_mb = 10**6 * 12 * 8 / 2**20
        out["memory"] = {"N=1e3": small, "N=1e6": big, "data_arrays_mb": data_mb,
                         "extra_rss_mb": big["peak_rss_mb_max_rank"] - small["peak_rss_mb_max_rank"]}
        print(f"peak RSS: N=1e3 {small['peak_rss_mb_max_rank']:.0f} MB, N=1e6 {big['peak_rss_mb_max_rank']:.0f} MB "
              f"(+{out['memory']['extra_rss_mb']:.0f} MB for {data_mb:.0f} MB of strain/stress data)", flush=True)
    if args.mpi:  # best of 3 alternating runs: the machine is shared
        runs = [(_run(10**5, 1), _run(10**5, 2)) for _ in range(3)]
        one = min((r[0] for r in runs), key=lambda r: r["time_s"])
        two = min((r[1] for r in runs), key=lambda r: r["time_s"])
        same = one["index_checksum"] == two["index_checksum"] and one["iterations"] == two["iterations"]
        out["mpi"] = {"1": one, "2": two, "speedup": one["time_s"] / two["time_s"], "same_result": same,
                      "global_distance_rel_diff": abs(one["global_distance"] - two["global_distance"]) / one["global_distance"]}
        print(f"MPI timings 1 rank {one['timings']}, 2 ranks {two['timings']}")
        print(f"MPI: 1 rank {one['time_s']:.2f} s, 2 ranks {two['time_s']:.2f} s, speed-up {out['mpi']['speedup']:.2f}, "
              f"same assignment and iterations: {same}", flush=True)
    if args.json:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
