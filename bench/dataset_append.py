"""Benchmark of appends to a material data set file (ddfenics.data.dataset.append_batch).

For data sets of N = 1e3 and 1e6 points (strain, stress, free energy, dissipation), prints the
wall time of a 10-point append (median and best of ``--repeat``), and the bytes the process
read and wrote during it (``/proc/self/io`` rchar/wchar: every read and write call, page cache
included). Then the file size after 59 such appends against the same data saved fresh. All
in one process, alternating the two sizes, so that the ratio holds on a noisy machine; the
fsyncs of the journal and the file make the time depend on the disk.

    .venv/bin/python bench/dataset_append.py [--json] [--repeat 15] [--dir /tmp]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from ddfenics.data.dataset import MaterialDataSet, append_batch, load_dataset

SIZES = (1_000, 1_000_000)
BATCH = 10


def _data(n: int, rng: np.random.Generator) -> MaterialDataSet:
    eps = rng.normal(size=(n, 6))
    return MaterialDataSet(eps, rng.normal(size=(n, 6)), rng.random(n), rng.random(n))


def _append(path: Path, rng: np.random.Generator, i: int) -> tuple[float, int, int]:
    b = _data(BATCH, rng)
    io0 = psutil.Process().io_counters()
    t0 = time.perf_counter()
    append_batch(path, "d", b.strain, b.stress, b.free_energy, b.dissipation, iteration=i)
    dt = time.perf_counter() - t0
    io1 = psutil.Process().io_counters()
    return dt, io1.read_chars - io0.read_chars, io1.write_chars - io0.write_chars


def run(folder: Path, repeat: int) -> dict:
    rng = np.random.default_rng(0)
    files = {}
    for n in SIZES:
        files[n] = folder / f"data_{n}.h5"
        _data(n, rng).save(files[n], "d")
    timings: dict[int, list[tuple[float, int, int]]] = {n: [] for n in SIZES}
    for i in range(repeat):
        for n in SIZES:
            timings[n].append(_append(files[n], rng, i))
    out: dict = {"batch_points": BATCH, "repeat": repeat, "append": {}}
    for n in SIZES:
        t = np.array([x[0] for x in timings[n]])
        out["append"][str(n)] = {"median_s": float(np.median(t)), "best_s": float(t.min()),
                                 "read_bytes": int(np.median([x[1] for x in timings[n]])),
                                 "written_bytes": int(np.median([x[2] for x in timings[n]]))}
    small, large = (out["append"][str(n)] for n in SIZES)
    out["ratio_median_1e6_over_1e3"] = large["median_s"] / small["median_s"]
    # the file after 59 appends against the same data saved fresh
    grown = folder / "grown.h5"
    shutil.copyfile(files[SIZES[-1]], grown)
    for i in range(59 - repeat):
        append_batch(grown, "d", *(lambda b: (b.strain, b.stress, b.free_energy, b.dissipation))(_data(BATCH, rng)))
    ds = load_dataset(grown, "d")
    fresh = folder / "fresh.h5"
    ds.save(fresh, "d")
    out["after_59_appends"] = {"points": len(ds), "batches": len(ds.provenance),
                               "file_bytes": grown.stat().st_size, "fresh_bytes": fresh.stat().st_size,
                               "ratio": grown.stat().st_size / fresh.stat().st_size}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the results as JSON at the end")
    ap.add_argument("--repeat", type=int, default=15, help="appends per size (at most 59)")
    ap.add_argument("--dir", type=Path, help="where to put the files (default: a temporary folder)")
    args = ap.parse_args()
    if not 1 <= args.repeat <= 59:
        raise SystemExit("--repeat must lie in [1, 59]")
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        out = run(Path(tmp), args.repeat)
    for n, r in out["append"].items():
        print(f"N = {int(n):>9,}: {BATCH}-point append median {1e3 * r['median_s']:.1f} ms (best "
              f"{1e3 * r['best_s']:.1f} ms), read {r['read_bytes'] / 1e3:.0f} kB, wrote {r['written_bytes'] / 1e3:.0f} kB")
    print(f"ratio 1e6 / 1e3: {out['ratio_median_1e6_over_1e3']:.2f}")
    a = out["after_59_appends"]
    print(f"after 59 appends: {a['file_bytes'] / 1e6:.2f} MB, saved fresh {a['fresh_bytes'] / 1e6:.2f} MB "
          f"(ratio {a['ratio']:.4f})")
    if args.json:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
