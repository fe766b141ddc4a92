"""DD iterations with data sets of up to 1e8 points (issue 35, item 1): exact and approximate search.

The 8x8x18 box of linear hexahedra (9 216 Gauss points) between rough platens (bottom fixed,
top moved down by 5 %) under 10 kPa lateral pressure, one load step of the plain DD
iteration (eq. 9-14) from a seeded random assignment, with N data points in the 12-D whitened
phase space of eq. (8). The data are made, not stored: point i is a fixed function of i
(a counter-based hash gives its strain, uniform over the strains of the FE solution and 10 %
beyond; its stress is C eps, ``elastic``, or (1 + 0.47 |eps| / |eps|_max) C eps, ``nonlinear``:
up to 47 % from C eps, so the queries lie far from the data in the first iterations). The
search index (``ddfenics.method.search``) is built block by block from these rows, so it holds
the only copy of the data: float64 (``pykdtree``, today's default) or float32
(``pykdtree-f32``, :class:`~ddfenics.method.search.SinglePrecisionIndex`, exact by float64
rescoring and certification). The float32 index runs the step twice: exact search in every
iteration, then ``approximate``: pykdtree's (1 + eps)-approximate search until an iteration
moves no point (or after ``--approximate-iterations``), then the exact search until no point
moves (the step ends at an exact fixed point).

Every size runs in a fresh subprocess (its peak RSS is that size's alone). Per row: ``N``,
``law``, ``backend``, ``s_per_iteration`` (the whole DD iteration: two solves, right-hand
sides, evaluations, search; the step's time over its iterations), ``search_s_per_iteration``,
``iterations``, ``recall`` (share of the approximate searches that returned an exact nearest
point, over a sample of :data:`RECALL_SAMPLE` queries per iteration; 1 for the exact search),
``build_s`` (index build from the rows), ``peak_rss_mb``,
``same_assignment_as_exact`` (final assignment equal to the float32 exact run's; for that run,
to the float64 run's where there is one), ``global_distance`` (eq. 7).

    OMP_NUM_THREADS=1 .venv/bin/python bench/search_scale.py [--json] [--quick] [--sizes 1e6,1e8]
        [--laws elastic,nonlinear] [--approximate 2] [--figure docs/figures/search_scale.png]
    .venv/bin/python bench/search_scale.py --plot results.json --figure docs/figures/search_scale.png
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

E, NU, H = 100.0, 0.3, 2.3
#: the nonlinear law's largest relative departure from C eps (at the corner of the data box)
NONLINEAR = 0.47
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
#: queries per approximate iteration whose answer is checked against the exact search (the
#: recall; its standard error is below 0.016, and 0.003 at a recall of 0.99)
RECALL_SAMPLE = 1000


def uniform(i: np.ndarray, ncol: int, seed: int = 0) -> np.ndarray:
    """(len(i), ncol) uniforms in [0, 1), a fixed function of the row numbers ``i``
    (splitmix64 of the counter 64-bit hash: any row can be made again alone)."""
    with np.errstate(over="ignore"):
        z = (np.asarray(i, dtype=np.uint64)[:, None] * np.uint64(ncol) + np.arange(ncol, dtype=np.uint64)
             + np.uint64(seed) * _GOLDEN) + _GOLDEN
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z ^= z >> np.uint64(31)
    return (z >> np.uint64(11)).astype(np.float64) * 2.0**-53


class MadeData:
    """N strain-stress points made from their numbers: ``states(i)`` and the whitened rows
    ``self[i]`` (a :class:`ddfenics.method.search.Rows` table, so that the index is built block
    by block and rescored from it without a stored copy)."""

    def __init__(self, n: int, lo: np.ndarray, hi: np.ndarray, metric, law: str) -> None:
        self.shape = (int(n), 12)
        self.lo, self.hi, self.metric, self.law = lo, hi, metric, law
        self.e_max = float(np.linalg.norm(np.maximum(np.abs(lo), np.abs(hi))))

    def states(self, i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        eps = self.lo + (self.hi - self.lo) * uniform(i, 6)
        sig = eps @ self.metric.C.T
        if self.law == "nonlinear":
            sig *= 1.0 + NONLINEAR * np.linalg.norm(eps, axis=1, keepdims=True) / self.e_max
        return eps, sig

    def __getitem__(self, rows: slice | np.ndarray) -> np.ndarray:
        i = np.arange(*rows.indices(self.shape[0])) if isinstance(rows, slice) else np.asarray(rows)
        return self.metric.whiten(*self.states(i.reshape(-1))).reshape(*i.shape, 12)


def _box():
    import ddfenics  # noqa: F401  (MPI before dolfinx)
    from dolfinx import fem
    from mpi4py import MPI

    from ddfenics.data.dataset import MaterialDataSet
    from ddfenics.fem.bcs import Dirichlet, Pressure
    from ddfenics.method.metric import Metric
    from ddfenics.method.projection import Region
    from ddfenics.solve.problem import DDProblem
    from ddfenics.solve.reference import LinearElasticFE
    from meshes import create_box

    msh, _, ft = create_box(MPI.COMM_WORLD, lx=1.0, ly=1.0, lz=H, nx=8, ny=8, nz=18)
    metric = Metric.isotropic(E, NU)
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    bcs = [Dirichlet(1, 0.0), Dirichlet(2, lambda t: [0.0, 0.0, -0.05 * H * t])]
    pb = DDProblem(V, [Region(MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6))), metric)], bcs,
                   [Pressure(3, 10.0)], facet_tags=ft)
    fe = LinearElasticFE(pb, metric.C)
    fe.solve(1.0)
    lo, hi = fe.eps.min(axis=0), fe.eps.max(axis=0)
    pad = 0.1 * (hi - lo)
    return pb, metric, lo - pad, hi + pad


def dd_step(pb, data: MadeData, index, start: np.ndarray, approximate: float = 0.0, approximate_iterations: int = 10,
            max_iterations: int = 100) -> dict:
    """One load step of the plain DD iteration from the assignment ``start``; a point moves
    only to a strictly nearer data point. With ``approximate`` > 0: (1 + approximate)-
    approximate searches first, the exact one from the first approximate iteration that
    moves nothing (or after ``approximate_iterations``) until no point moves."""
    from ddfenics.method.search import nearest

    cs, metric = pb.constraint, data.metric
    cs.set_time(1.0)
    idx = start.copy()
    eps_s, sig_s = data.states(idx)
    t_all = t_search = 0.0
    recall, phase_exact, it, per = [], approximate <= 0, 0, []
    sample = np.sort(np.random.default_rng(1).choice(start.size, size=min(start.size, RECALL_SAMPLE), replace=False))
    for it in range(1, max_iterations + 1):
        t0 = time.perf_counter()
        eps, sig = cs.project(eps_s, sig_s)
        ts = time.perf_counter()
        z = metric.whiten(eps, sig)
        d_cur = np.sqrt(((z - data[idx]) ** 2).sum(axis=1))
        bound = d_cur * (1.0 + 1e-9)
        new, exact_now = idx, phase_exact
        if not phase_exact:
            d, i = nearest(index, z, bound, eps=approximate)
            new = np.where(d < d_cur * (1.0 - 1e-12), i, idx)
            moved = np.any(new != idx)
            ta = time.perf_counter()   # the recall's reference, not timed: the exact search of a sample
            d_ex, _ = nearest(index, z[sample], bound[sample])
            recall.append(float(np.mean(d[sample] <= d_ex * (1.0 + 1e-9))))
            t0 += time.perf_counter() - ta
            ts += time.perf_counter() - ta
            phase_exact = not moved or it >= approximate_iterations
            exact_now = not moved        # settled: the exact search certifies (or moves on) at once
        if exact_now:
            d, i = nearest(index, z, bound)
            new = np.where(d < d_cur * (1.0 - 1e-12), i, idx)
        t_search += time.perf_counter() - ts
        per.append(round(time.perf_counter() - ts, 4))
        done = exact_now and not np.any(new != idx)
        idx = new
        if not done:
            eps_s, sig_s = data.states(idx)
        t_all += time.perf_counter() - t0
        if done:
            break
    dist = np.sqrt(((metric.whiten(eps, sig) - data[idx]) ** 2).sum(axis=1))
    return {"iterations": it, "converged": bool(done), "s_per_iteration": t_all / it,
            "search_s_per_iteration": t_search / it, "recall": float(np.mean(recall)) if recall else 1.0,
            "recall_per_iteration": recall, "search_s_each": per,
            "global_distance": float(np.sqrt(pb.points.integral(dist**2))),
            "index": idx}


def child(N: int, law: str, mode: str, approximate: list[float], approximate_iterations: int, exact: bool,
          out: Path) -> None:
    """One size in this process: build, the DD step(s), one JSON line per run."""
    from ddfenics.method.search import build_index

    pb, metric, lo, hi = _box()
    data = MadeData(N, lo, hi, metric, law)
    start = np.random.default_rng(0).integers(0, N, size=pb.points.M)
    t0 = time.perf_counter()
    index = build_index(data, "pykdtree", single=(mode == "f32"))
    build = time.perf_counter() - t0
    runs = [("pykdtree" if mode == "f64" else "pykdtree-f32", 0.0)] if exact else []
    if mode == "f32":
        runs += [(f"pykdtree-f32 eps={a:g}", a) for a in approximate if a > 0]
    for name, a in runs:
        r = dd_step(pb, data, index, start, a, approximate_iterations)
        np.save(out / f"{N}-{law}-{name}.npy", r.pop("index"))
        row = {"N": N, "law": law, "backend": name, "build_s": build,
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0} | r
        print("RESULT " + json.dumps(row), flush=True)


def run(sizes: list[int], laws: list[str], approximate: list[float], approximate_iterations: int,
        f64_max: int, exact_max: int) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for law in laws:
            for N in sizes:
                for mode in (["f64"] if N <= f64_max else []) + ["f32"]:
                    cmd = [sys.executable, __file__, "--child", str(N), law, mode,
                           ",".join(str(a) for a in approximate), str(approximate_iterations),
                           str(int(N <= exact_max)), tmp]
                    res = subprocess.run(cmd, capture_output=True, text=True)
                    if res.returncode:
                        sys.stderr.write(res.stderr)
                        raise SystemExit(f"size {N} ({law}, {mode}) failed")
                    got = [json.loads(ln[7:]) for ln in res.stdout.splitlines() if ln.startswith("RESULT ")]
                    for row in got:
                        a = np.load(Path(tmp) / f"{N}-{law}-{row['backend']}.npy")
                        ref = "pykdtree-f32" if row["backend"] != "pykdtree-f32" else "pykdtree"
                        f = Path(tmp) / f"{N}-{law}-{ref}.npy"
                        row["same_assignment_as_exact"] = bool(np.array_equal(a, np.load(f))) if f.exists() \
                            else None
                        rows.append(row)
                        print(f"{law:9s} N={N:.0e} {row['backend']:22s} build {row['build_s']:7.1f} s  "
                              f"{row['s_per_iteration']:7.3f} s/it (search {row['search_s_per_iteration']:7.3f}) "
                              f"x{row['iterations']:3d}  recall {row['recall']:.4f}  RSS {row['peak_rss_mb']:7.0f} MB"
                              f"  same {row['same_assignment_as_exact']}  dist {row['global_distance']:.5g}\n"
                              f"    search per iteration {row['search_s_each']}\n    recall per approximate "
                              f"iteration {[round(x, 4) for x in row['recall_per_iteration']]}", flush=True)
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    backends = sorted({r["backend"] for r in rows})
    for (law, style) in (("elastic", "-"), ("nonlinear", "--")):
        for c, backend in enumerate(backends):
            pts = sorted((r["N"], r["s_per_iteration"]) for r in rows if r["law"] == law and r["backend"] == backend)
            if pts:
                ax.loglog(*zip(*pts), style, marker="o", color=f"C{c}", label=f"{law}: {backend}")
    ax.axhline(2.0, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("data points N")
    ax.set_ylabel("s per DD iteration (box, 9 216 points)")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        N, law, mode, a, ai, exact, out = sys.argv[2:9]
        child(int(N), law, mode, [float(x) for x in a.split(",")], int(ai), exact == "1", Path(out))
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the results as JSON at the end")
    ap.add_argument("--quick", action="store_true", help="N = 1e3, 1e4, 1e5 only")
    ap.add_argument("--sizes", help="comma-separated data set sizes (default 1e4,1e5,1e6,1e7,1e8)")
    ap.add_argument("--laws", default="elastic,nonlinear")
    ap.add_argument("--approximate", default="0.25", help="comma-separated eps of the approximate search (0: none)")
    ap.add_argument("--approximate-iterations", type=int, default=10)
    ap.add_argument("--f64-max", type=float, default=1e7, help="largest N also run with the float64 index")
    ap.add_argument("--exact-max", type=float, default=1e8, help="largest N run with the exact search throughout")
    ap.add_argument("--figure", help="write the figure of s/iteration against N here")
    ap.add_argument("--plot", help="only plot the rows of this JSON output (with --figure)")
    args = ap.parse_args()
    if args.plot:
        plot(json.loads(Path(args.plot).read_text())["rows"], Path(args.figure))
        return
    sizes = [10**3, 10**4, 10**5] if args.quick else [10**4, 10**5, 10**6, 10**7, 10**8]
    if args.sizes:
        sizes = [int(float(x)) for x in args.sizes.split(",")]
    approximate = [float(a) for a in args.approximate.split(",")]
    rows = run(sizes, args.laws.split(","), approximate, args.approximate_iterations, int(args.f64_max),
               int(args.exact_max))
    if args.figure:
        plot(rows, Path(args.figure))
    if args.json:
        print(json.dumps({"benchmark": "search_scale", "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
                          "approximate": approximate, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
