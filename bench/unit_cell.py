"""Benchmark of the YADE unit cells (micro_yade): speed, wrapper overhead, campaign throughput.

* ``steps_per_s``: DEM steps per second vs number of grains for spheres, clumps and level
  sets, on consolidated cells, three ways inside one YADE process: YADE alone with a
  constant velocity gradient (no control at all), YADE's own ``Peri3dController`` doing the
  mixed control of a triaxial path (the "bare YADE script" way), and micro_yade's driver
  (servo + step-by-step work and energy accounts) doing the same path;
* ``wrapper``: wall time of a job run through :func:`micro_yade.run_job` (spec, subprocess,
  validation) against the same job run by calling ``yade`` directly (target < 5 %; the
  difference of two multi-second runs is within the machine's drift, so the host-side work
  of ``run_job`` is also timed alone: ``host_side_s``);
* ``campaign``: jobs per minute of distinct paths with 1 and 2 workers on the local pool
  and on a real 2-worker Dask cluster (scheduler and workers as separate processes, jobs
  shipped as bytes), and the efficiency per worker against the 1-worker pool.

    .venv/bin/python bench/unit_cell.py --json            # full (prepares cells: minutes)
    .venv/bin/python bench/unit_cell.py --json --quick    # small sizes

Prepared cells are cached in ``--workdir`` (default out/bench_unit_cell), so a second run
only measures. One YADE process per core at most (2 cores here).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ddfenics.data.loading_path import LoadingPath
from micro_yade import YadeUnitCellOracle, run_job
from micro_yade.campaign import default_executor, run_jobs
from micro_yade.jobs import HOOK, yade_command, yade_environment, yade_executable

FREE = [True, True, False, True, True, True]

# Runs inside YADE: argv = cell file, number of steps, output JSON file.
BARE = r'''
import json, sys, time
from yade import O, Matrix3, Peri3dController, utils
from micro_yade.cell.driver import Driver
from micro_yade.cell.spec import normalise_control
cell, n, rounds, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
rate = -5.0
mask = [True, True, False, True, True, True]
rates = [0, 0, rate, 0, 0, 0]

def start():
    O.load(cell)
    O.trackEnergy = True

def no_control():
    start()
    O.cell.velGrad = Matrix3(0, 0, 0, 0, 0, 0, 0, 0, rate)
    O.run(20, True)
    t = time.perf_counter(); O.run(n, True); return time.perf_counter() - t

def peri3d():
    start()
    p3 = Peri3dController(goal=(0, 0, rate * n * O.dt, 0, 0, 0), stressMask=0b111011,
                          nSteps=n, maxStrainRate=1e3)
    O.engines = O.engines[:-1] + [p3] + O.engines[-1:]      # keep the collider instance
    O.run(20, True)
    t = time.perf_counter(); O.run(n, True); return time.perf_counter() - t

def driver():
    start()
    d = Driver(-utils.getStress().trace() / 3, normalise_control({}))
    tau = list(d.sig)
    for _ in range(20):
        d.step(d.rates(mask, rates, tau, abs(rate)))
    t = time.perf_counter()
    for _ in range(n):
        d.step(d.rates(mask, rates, tau, abs(rate)))
    return time.perf_counter() - t

res = {"bare": [], "peri3d": [], "driver": []}
for _ in range(rounds):                      # interleaved: drifts of the machine cancel
    res["bare"].append(n / no_control())
    res["peri3d"].append(n / peri3d())
    res["driver"].append(n / driver())
res["bodies"] = len(O.bodies); res["dt"] = O.dt
json.dump(res, open(out, "w"))
'''


def triaxial(n: int, de: float = -0.002) -> LoadingPath:
    inc = np.zeros((n, 6))
    inc[:, 2] = de
    return LoadingPath(inc, FREE)


def run_bare(cell_file: Path, steps: int, rounds: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        script, out = Path(tmp) / "bare.py", Path(tmp) / "out.json"
        script.write_text(BARE)
        cmd = [yade_executable(), "-j1", "-n", "-x", "-L", HOOK, str(script), str(cell_file),
               str(steps), str(rounds), str(out)]
        subprocess.run(cmd, env=yade_environment(), check=True, capture_output=True, timeout=3600)
        return json.loads(out.read_text())


def bench_speed(workdir: Path, sizes: dict[str, list[int]], steps: dict[str, int],
                rounds: int) -> list[dict]:
    """Best of ``rounds`` interleaved repetitions (this machine's speed drifts by 2x)."""
    rows = []
    for shape, ns in sizes.items():
        for n in ns:
            o = YadeUnitCellOracle({"shape": shape, "n_particles": n, "seed": 1},
                                   workdir=workdir, timeout=7200, retries=0)
            fresh = not o.cell_file.exists()
            t0 = time.time()
            facts = o.prepare()
            r = run_bare(o.cell_file, steps[shape], rounds)
            best = {k: max(r[k]) for k in ("bare", "peri3d", "driver")}
            med = {k: float(np.median(r[k])) for k in ("bare", "peri3d", "driver")}
            rows.append({
                "shape": shape, "grains": n, "bodies": r["bodies"], "dt_s": r["dt"],
                "void_ratio": facts["void_ratio"],
                "prepare_wall_s": (time.time() - t0) if fresh else facts["wall_time_s"],
                "steps_per_s_yade_no_control": best["bare"],
                "steps_per_s_yade_peri3d": best["peri3d"],
                "steps_per_s_micro_yade_driver": best["driver"],
                "driver_cost_vs_no_control_pct": 100 * (best["bare"] / best["driver"] - 1),
                "driver_cost_vs_peri3d_pct": 100 * (best["peri3d"] / best["driver"] - 1),
                "median_driver_cost_vs_no_control_pct": 100 * (med["bare"] / med["driver"] - 1),
                "grain_steps_per_s": n * best["driver"], "rounds": rounds,
            })
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def bench_wrapper(workdir: Path, n: int, increments: int, repeat: int) -> dict:
    o = YadeUnitCellOracle({"shape": "spheres", "n_particles": n, "seed": 1}, workdir=workdir,
                           retries=0)
    o.prepare()
    wrapped, direct, inner = [], [], []
    for _ in range(repeat):
        [job] = o.job_files([triaxial(increments)])
        t0 = time.perf_counter()
        res = run_job(job, retries=0)
        wrapped.append(time.perf_counter() - t0)
        assert res.ok, res.error
        inner.append(res.status["wall_time_s"])
        [job] = o.job_files([triaxial(increments)])
        t0 = time.perf_counter()
        subprocess.run(yade_command(job), cwd=job.parent, env=yade_environment(), check=True,
                       capture_output=True)
        direct.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "empty.py").write_text("pass\n")
        subprocess.run([yade_executable(), "-j1", "-n", "-x", "-L", HOOK, "empty.py"], cwd=tmp,
                       env=yade_environment(), check=True, capture_output=True)
    startup = time.perf_counter() - t0
    # the host-side work of run_job alone (spec, paths, validation), free of the machine's
    # drift that dominates the end-to-end difference of two multi-second runs
    from micro_yade.jobs import check_response, job_paths, read_job
    from ddfenics.data.response import ResponsePath
    host = []
    for _ in range(20):
        t0 = time.perf_counter()
        spec = read_job(job)
        paths = job_paths(job, spec)
        resp = ResponsePath.load(paths["response"], spec["control"]["energy_tolerance"])
        check_response(resp, spec["control"], str(job))
        host.append(time.perf_counter() - t0)
    w, d = min(wrapped), min(direct)
    return {"grains": n, "increments": increments, "repeat": repeat,
            "run_job_wall_s": w, "direct_yade_wall_s": d,
            "wrapper_overhead_pct": 100 * (w / d - 1), "target_pct": 5.0,
            "host_side_s": min(host), "host_side_pct": 100 * min(host) / d,
            "yade_startup_s": startup, "yade_job_internal_s": min(inner)}


def bench_campaign(workdir: Path, n: int, jobs: int, increments: int) -> dict:
    """Jobs per minute of one campaign of ``jobs`` distinct paths (identical ones would share
    a folder and measure its lock) on the local pool with 1 and 2 workers and on a real
    2-worker Dask cluster (``dask scheduler`` + 2 ``dask worker`` processes on 127.0.0.1,
    the jobs shipped as bytes); ``efficiency_per_worker`` = jobs/min / (workers x jobs/min
    of the 1-worker pool). The cluster is started before the clock runs."""
    from micro_yade.cluster import cli_cluster, close_executor, connect
    o = YadeUnitCellOracle({"shape": "spheres", "n_particles": n, "seed": 1}, workdir=workdir,
                           retries=0)
    o.prepare()
    rows = []

    def measure(label: str, workers: int, executor) -> None:
        todo = []
        for i in range(jobs):
            inc = np.zeros((increments, 6))
            inc[:, 2] = -0.002 * (1 + 0.05 * i)
            todo.append(LoadingPath(inc, FREE, metadata={"bench": label, "job": i,
                                                         "stamp": time.time()}))
        files = o.job_files(todo)
        assert len(set(files)) == jobs
        t0 = time.perf_counter()
        res = run_jobs(files, executor, retries=0)
        wall = time.perf_counter() - t0
        assert all(r.ok for r in res), [r.error for r in res if not r.ok]
        rows.append({"executor": label, "workers": workers, "jobs": jobs, "wall_s": wall,
                     "jobs_per_min": 60 * jobs / wall})
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)

    for w in (1, 2):
        with default_executor(w) as ex:
            measure(f"local_pool_{w}", w, ex)
    with tempfile.TemporaryDirectory() as tmp, cli_cluster(tmp, n_workers=2) as cl:
        client = connect(cl.address)
        try:
            client.wait_for_workers(2, timeout=60)
            measure("cluster_2", 2, client)
        finally:
            close_executor(client)
    base = rows[0]["jobs_per_min"]
    by = {r["executor"]: r for r in rows}
    return {"grains": n, "increments": increments, "rows": rows,
            "jobs_per_min": {k: r["jobs_per_min"] for k, r in by.items()},
            "efficiency_per_worker": {k: r["jobs_per_min"] / (r["workers"] * base)
                                      for k, r in by.items()},
            "cluster_vs_local_pool_2": by["cluster_2"]["jobs_per_min"]
            / by["local_pool_2"]["jobs_per_min"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON document")
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--workdir", type=Path, default=Path("out/bench_unit_cell"))
    ap.add_argument("--skip", nargs="*", default=[], choices=("speed", "wrapper", "campaign"))
    ap.add_argument("--shapes", nargs="*", default=["spheres", "clumps", "level_sets"],
                    choices=("spheres", "clumps", "level_sets"))
    a = ap.parse_args(argv)
    work = a.workdir.resolve()
    if a.quick:
        sizes = {"spheres": [250, 500], "clumps": [250], "level_sets": [150]}
    else:
        sizes = {"spheres": [250, 500, 1000, 2000], "clumps": [250, 500, 1000],
                 "level_sets": [150, 250]}
    sizes = {k: v for k, v in sizes.items() if k in a.shapes}
    steps = {"spheres": 3000, "clumps": 1500, "level_sets": 100}
    out: dict = {"benchmark": "micro_yade unit cell", "cpu_count": os.cpu_count(),
                 "yade": yade_executable(), "quick": a.quick}
    if "speed" not in a.skip:
        out["steps_per_s"] = bench_speed(work, sizes, steps, 2 if a.quick else 3)
    if "wrapper" not in a.skip:
        out["wrapper"] = bench_wrapper(work, 500, 10 if a.quick else 25, 2 if a.quick else 3)
    if "campaign" not in a.skip:
        out["campaign"] = bench_campaign(work, 250, 4 if a.quick else 8, 4 if a.quick else 8)
    if a.json:
        print(json.dumps(out, indent=1))
    else:
        for k, v in out.items():
            print(f"{k}: {json.dumps(v, indent=1) if isinstance(v, (list, dict)) else v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
