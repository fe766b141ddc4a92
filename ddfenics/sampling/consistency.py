"""The consistency check of a DD solution: is it a material response? (issue 33, item 1)

A converged DD solution pairs every element's strain path eps_e(t_k) with stresses
sigma_e(t_k) (the element averages of the mechanical states, as the loop's experiments take
them). Driven along eps_e under full strain control, the lower-scale model (the oracle) answers
with its own stresses sigma^o_e(t_k); where the data hold the material's response along that
path, the two agree. Over a sample E of elements,

    e_k = sqrt( sum_{e in E} |sigma^o_{e,k} - sigma_{e,k}|^2 / sum_{e in E} |sigma^o_{e,k}|^2 )
          per stored step k,
    e   = the same with the sums over all steps too (``error``),

in Mandel norms. The check needs no reference solution, only the oracle: it is the one a user
of an expensive oracle can run, and it costs one experiment per element of the sample (a YADE
unit cell in the sand workflow). The sample is a fixed random draw of ``sample_size`` elements
per region (seeded: the same elements at every iteration of a loop), plus the elements the
caller names (e.g. the loop's cluster representatives).

The path of an element starts at its initial material state where the results file stores one
(history-dependent problems), as the loop's path experiments do, and at the zero state
otherwise (as its state experiments); the comparison runs over the stored steps.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..data.loading_path import LoadingPath
from ..oracle import Oracle
from ..output.results import DDResults


@dataclass(frozen=True)
class ConsistencyCheck:
    """How a DD solution is checked (module docstring).

    sample_size : random elements per region (0: only the ``cells`` named at each check).
    seed : of the draw; the same seed draws the same elements from the same mesh.
    """

    sample_size: int = 8
    seed: int = 0

    def __post_init__(self) -> None:
        if int(self.sample_size) != self.sample_size or self.sample_size < 0:
            raise ValueError(f"sample_size must be a non-negative integer, got {self.sample_size!r}")

    def sample(self, results: DDResults, region: str, cells: Sequence[int] = ()) -> np.ndarray:
        """The elements of ``region`` the check drives: ``cells`` and ``sample_size`` more drawn
        at random among the region's elements (all of them if it has fewer), sorted."""
        r = results.region_names.index(region)
        own = np.flatnonzero(results.cell_region == r)
        named = np.asarray(cells, dtype=np.int64)
        if named.size and not np.isin(named, own).all():
            raise ValueError(f"cells {sorted(set(named.tolist()) - set(own.tolist()))} are not in region {region!r}")
        rng = np.random.default_rng([self.seed, r])
        drawn = rng.choice(own, min(self.sample_size, own.size), replace=False) if own.size else own
        return np.unique(np.concatenate([named, drawn]))

    def run(self, results: DDResults, oracles: Mapping[str, Oracle],
            cells: Mapping[str, Sequence[int]] | None = None) -> "Consistency":
        """The check of the DD solution in ``results`` with one oracle per region (regions
        without an oracle are left out); ``cells``: elements per region to check besides the
        random sample."""
        unknown = sorted(set(oracles) - set(results.region_names))
        if unknown:
            raise ValueError(f"oracles for regions {unknown} that {results.path} does not have "
                             f"(its regions: {results.region_names})")
        eps, sig = results.cell_field("eps"), results.cell_field("sig")     # (steps, cells, ncomp)
        if results.initial_eps is not None:
            e0, s0 = results.cell_average(results.initial_eps), results.cell_average(results.initial_sig)
        else:   # history-free data: from the zero state, as the loop's state experiments
            e0 = s0 = np.zeros(eps.shape[1:])
        sq_diff = np.zeros(results.n_steps)
        sq_ref = np.zeros(results.n_steps)
        per_region: dict[str, dict[str, Any]] = {}
        failed: list[dict[str, Any]] = []
        n_runs = 0
        for name, oracle in oracles.items():
            sample = self.sample(results, name, (cells or {}).get(name, ()))
            paths = []
            for c in sample:
                e, s = np.concatenate([e0[c][None], eps[:, c]]), np.concatenate([s0[c][None], sig[:, c]])
                paths.append(LoadingPath.from_states(e, s, np.zeros(e.shape[1], dtype=bool),
                                                     {"check": "consistency", "region": name, "cell": int(c)}))
            outcomes = oracle.run_many(paths) if paths else []
            n_runs += len(paths)
            d_r, s_r, used = np.zeros(results.n_steps), np.zeros(results.n_steps), []
            for c, out in zip(sample, outcomes):
                if isinstance(out, BaseException):
                    failed.append({"region": name, "cell": int(c), "error": f"{type(out).__name__}: {out}"})
                    continue
                resp = np.asarray(out.stress)[1:]        # the stored steps (row 0: the start)
                d_r += ((resp - sig[:, c]) ** 2).sum(axis=1)
                s_r += (resp ** 2).sum(axis=1)
                used.append(int(c))
            sq_diff += d_r
            sq_ref += s_r
            per_region[name] = {"error": _ratio(d_r.sum(), s_r.sum()), "per_step": _ratios(d_r, s_r),
                                "cells": used}
        return Consistency(_ratio(sq_diff.sum(), sq_ref.sum()), _ratios(sq_diff, sq_ref), per_region, n_runs, failed)


@dataclass(frozen=True)
class Consistency:
    """The outcome of a :class:`ConsistencyCheck`: ``error`` (e over all steps and sampled
    elements), ``per_step`` (e_k), per region the same and the elements checked,
    ``n_experiments`` (oracle runs), ``failed`` (runs that failed, skipped)."""

    error: float
    per_step: list[float]
    per_region: dict[str, dict[str, Any]]
    n_experiments: int
    failed: list[dict[str, Any]] = field(default_factory=list)

    def record(self) -> dict[str, Any]:
        """The fields of a sampling loop's iteration record."""
        return {"consistency_error": self.error, "consistency_error_per_step": self.per_step,
                "consistency_error_per_region": {n: r["error"] for n, r in self.per_region.items()},
                "consistency_cells": {n: r["cells"] for n, r in self.per_region.items()},
                "consistency_experiments": self.n_experiments, "consistency_failed": self.failed}


def consistency_error(results: DDResults, oracles: Mapping[str, Oracle], *, sample_size: int = 8, seed: int = 0,
                      cells: Mapping[str, Sequence[int]] | None = None) -> Consistency:
    """The consistency check of any DD result (module docstring):
    ``ConsistencyCheck(sample_size, seed).run(results, oracles, cells)``."""
    return ConsistencyCheck(sample_size, seed).run(results, oracles, cells)


def _ratio(num: float, den: float) -> float:
    return float(np.sqrt(num / den)) if den > 0 else float("nan")


def _ratios(num: np.ndarray, den: np.ndarray) -> list[float]:
    return [_ratio(a, b) for a, b in zip(num, den)]


def add_consistency_option(parser: argparse.ArgumentParser, default: int) -> None:
    """A workflow's ``--consistency-sample N``: the random elements per region of the
    consistency check of every iteration (the cluster representatives besides; 0: no check),
    and ``--consistency-tol E``: stop the loop once the check's error is at most E
    (``SamplingOptions.consistency_tol``, recorded by the loop; 0: never)."""
    parser.add_argument("--consistency-sample", type=int, default=default, metavar="N",
                        help="consistency check of every DD solution: the oracle along the DD strain paths of "
                             f"N random elements per region and of the representatives (0: none; default {default})")
    parser.add_argument("--consistency-tol", type=float, default=0.0, metavar="E",
                        help="stop the loop once the consistency error is at most E, before that iteration's "
                             "experiments (0: never)")


def consistency_check(args: argparse.Namespace) -> ConsistencyCheck | None:
    """The :class:`ConsistencyCheck` of ``--consistency-sample`` (None for 0); a SystemExit
    for a negative size, a negative or non-finite ``--consistency-tol``, or a tolerance
    without a check."""
    n, tol = args.consistency_sample, args.consistency_tol
    if n < 0:
        raise SystemExit(f"--consistency-sample must be >= 0, got {n}")
    if not (np.isfinite(tol) and tol >= 0):
        raise SystemExit(f"--consistency-tol must be a non-negative number, got {tol}")
    if tol > 0 and n == 0:
        raise SystemExit("--consistency-tol stops on the consistency check: give --consistency-sample N > 0")
    return ConsistencyCheck(n) if n else None
