"""The constrained (history) search against the unconstrained one (paper §2.2, eq. 14 on 17).

History data of N points: strain-controlled random paths of the Drucker-Prager oracle
(vectorised over the paths; every state carries its A and D, the balance of eq. (16) exact
per increment), from the consolidated state at 100 kPa. M material points: each has a
committed state (a random data point) and a mechanical state either near the next state of
its path (scenario "successor", as in a converging DD iteration), or near a random data point
of another path ("elsewhere": the plain nearest neighbour is then usually inadmissible and
the search must widen). Prints, in one process, the time
of the plain projection and of the admissible projection, the candidate rounds and widened
points, and checks the admissible result against a brute-force filter on a sample.

    OMP_NUM_THREADS=1 .venv/bin/python bench/admissible_search.py [--json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ddfenics.method.admissible import Admissibility, AdmissibleProjection
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.materials import DruckerPrager
from ddfenics.materials.driver import isotropic_stress
from ddfenics.method.metric import Metric
from ddfenics.method.projection import DataProjection, Region


def history_data(n_points: int, steps: int = 100, seed: int = 0) -> MaterialDataSet:
    """Random strain-controlled paths (n_points // steps of them), vectorised."""
    model = DruckerPrager()
    n_paths = max(n_points // steps, 1)
    rng = np.random.default_rng(seed)
    state = model.initial_state(n_paths, isotropic_stress(100.0))
    direction = rng.normal(size=(n_paths, 6))
    direction[:, 2] -= 2.0  # mostly compressive, as in a triaxial test
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    eps0 = state.strain.copy()
    out = []
    for k in range(steps):
        wobble = 0.2 * rng.normal(size=(n_paths, 6))
        eps = state.strain + 2e-4 * (direction + wobble)
        _, _, state = model.update(eps, state)
        out.append((state.strain - eps0, state.stress, state.free_energy, state.dissipation))
    eps, sig, A, D = (np.concatenate([o[i] for o in out]) for i in range(4))
    path = np.tile(np.arange(n_paths), steps)
    step = np.repeat(np.arange(steps), n_paths)
    return MaterialDataSet(eps, sig, A, D, path, step)


def run(sizes, M: int, repeat: int = 2, scenarios=("successor", "elsewhere")) -> list[dict]:
    metric = Metric(DruckerPrager().elastic_stiffness(6))
    rows = []
    for N in sizes:
        t0 = time.perf_counter()
        ds = history_data(N)
        t_data = time.perf_counter() - t0
        rng = np.random.default_rng(1)
        # committed state: a random non-final point of a path; mechanical state near the next one
        n_paths = ds.path_id.max() + 1
        region = [Region(ds, metric)]
        for scenario in scenarios:
            cur = rng.integers(0, N - n_paths, size=M)               # rows with a successor (step < last)
            target = cur + n_paths if scenario == "successor" else rng.integers(0, N, size=M)
            z_eps = ds.strain[target] + rng.normal(scale=2e-5, size=(M, 6))
            z_sig = ds.stress[target] + rng.normal(scale=1.0, size=(M, 6))
            rows.append(_measure(ds, metric, region, cur, z_eps, z_sig, repeat, rng, N, M, scenario, t_data))
    return rows


def _measure(ds, metric, region, cur, z_eps, z_sig, repeat, rng, N, M, scenario, t_data) -> dict:
    n_paths, steps = ds.path_id.max() + 1, ds.step.max() + 1
    t0 = time.perf_counter()
    plain = DataProjection(region, np.zeros(M, dtype=int))
    t_plain_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    adm = AdmissibleProjection(region, np.zeros(M, dtype=int), cur, Admissibility())
    t_adm_build = time.perf_counter() - t0
    tp = ta = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        ip = plain.project(z_eps, z_sig, plain.from_index(cur))[0].index
        tp = min(tp, time.perf_counter() - t0)
        t0 = time.perf_counter()
        ya, da, _ = adm.project(z_eps, z_sig, adm.from_index(cur))
        ia = ya.index
        ta = min(ta, time.perf_counter() - t0)
    # correctness on a sample: brute force over all data, filtered by admissibility
    rule, sample = adm.rule, rng.choice(M, size=min(M, 200), replace=False)
    zq = metric.whiten(z_eps[sample], z_sig[sample])
    Z = metric.whiten(ds.strain, ds.stress)
    bad = 0
    for j, q in zip(sample, zq):
        c = cur[j]
        ok = rule.admissible(ds.strain[c], ds.stress[c], ds.free_energy[c], ds.dissipation[c], ds.strain,
                             ds.stress, ds.free_energy, ds.dissipation, adm._s0[0])
        d = np.sqrt(((Z - q) ** 2).sum(axis=1))
        bad += not np.isclose(d[ok].min(), da[j], rtol=1e-9)
    same = float(np.mean(ia == ip))
    row = {"scenario": scenario, "N": N, "M": M, "paths": int(n_paths), "steps": int(steps), "data_s": t_data,
           "plain_build_s": t_plain_build, "admissible_build_s": t_adm_build, "plain_query_s": tp,
           "admissible_query_s": ta, "ratio": ta / tp, "rounds": adm.stats["rounds"],
           "widened_points": adm.stats["widened"], "capped_points": adm.stats["capped"],
           "fraction_same_as_plain": same, "brute_force_mismatches": bad}
    print(f"{scenario:9s} N={N:8d} M={M}: plain {tp:.3f} s, admissible {ta:.3f} s (x{ta / tp:.2f}), rounds "
          f"{row['rounds']}, widened {row['widened_points']}, capped {row['capped_points']}, "
          f"same as plain {same:.2f}, "
          f"brute-force mismatches {bad}/200 (capped points may differ)", flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true", help="N up to 1e5, M = 5e3")
    args = ap.parse_args()
    sizes = [10**4, 10**5] if args.quick else [10**4, 10**5, 10**6]
    rows = run(sizes, 5000 if args.quick else 50000)
    if args.json:
        print(json.dumps({"benchmark": "admissible_search", "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
