"""Random-path sampling: the baseline goal-oriented sampling is measured against (paper §4.1,
here for history-dependent data, §4.2).

A random-path campaign does not follow the boundary value problem: every path is a
monotonic strain history from the consolidated state,

    eps_k = (k / n) * eps_f,   k = 0 .. n,   eps_f uniform in the box [lo, hi] (Mandel
    components),

with the box the strains of the problem span (as the random baseline of the elastic case
spans the strains of the exact solution, workflows/elastic_cylinder.py): the campaign knows
how far the material points go, not where. Adaptive sampling (:mod:`ddfenics.sampling.orchestrator`)
must reach the same error against the direct FE solution with far fewer data points (the
§4.1 result: 10x fewer).

Strain paths in six components rarely pass near the states of a boundary value problem (the
lateral stresses of a triaxial test stay near the cell pressure, while random lateral strains
load them far from it), so :func:`mixed_control_paths` offers the baseline under the control of
the loop's own experiments: straight paths of the controlled quantities (the strain-controlled
components' strain, the others' stress) from the initial state to end points spread by a Latin
hypercube over the box of their changes in the problem (``scipy.stats.qmc.LatinHypercube``),

    X_k = X_0 + (k / n) * Delta_f,   Delta_f = lo + (hi - lo) * u,   u in [0, 1)^ncomp (LHS).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.stats import qmc

from ..data.loading_path import LoadingPath


def random_strain_paths(n_paths: int, n_steps: int, lo: npt.ArrayLike, hi: npt.ArrayLike, *, seed: int = 0
                        ) -> np.ndarray:
    """(n_paths, n_steps, ncomp) monotonic strain histories relative to the initial state:
    step ``k`` (1-based) is ``k / n_steps * eps_f`` with ``eps_f`` drawn uniformly in the box
    ``[lo, hi]`` (module docstring)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if n_paths < 1 or n_steps < 1:
        raise ValueError(f"need n_paths >= 1 and n_steps >= 1, got {n_paths} and {n_steps}")
    if lo.ndim != 1 or lo.shape != hi.shape or not np.all(hi >= lo):
        raise ValueError(f"lo and hi must be vectors of one length with hi >= lo, got {lo} and {hi}")
    final = np.random.default_rng(seed).uniform(lo, hi, (n_paths, lo.size))
    ramp = np.arange(1, n_steps + 1) / n_steps
    return ramp[None, :, None] * final[:, None, :]


def mixed_control_paths(n_paths: int, n_steps: int, lo: npt.ArrayLike, hi: npt.ArrayLike,
                        stress_controlled: npt.ArrayLike, *, seed: int = 0,
                        metadata: Mapping[str, Any] | None = None) -> list[LoadingPath]:
    """``n_paths`` loading paths of ``n_steps`` equal increments under the control
    ``stress_controlled`` (ncomp bools, True: stress controlled), whose controlled quantities
    change by end points of a Latin hypercube over the box ``[lo, hi]`` of their changes
    (strain changes where strain controlled, stress changes where stress controlled; module
    docstring). Each path's metadata holds ``baseline: "mixed-control LHS"`` and its number."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    mask = np.asarray(stress_controlled, dtype=bool)
    if n_paths < 1 or n_steps < 1:
        raise ValueError(f"need n_paths >= 1 and n_steps >= 1, got {n_paths} and {n_steps}")
    if lo.ndim != 1 or lo.shape != hi.shape or not np.all(hi >= lo):
        raise ValueError(f"lo and hi must be vectors of one length with hi >= lo, got {lo} and {hi}")
    if mask.shape != lo.shape:
        raise ValueError(f"stress_controlled must have {lo.size} entries, got shape {mask.shape}")
    u = qmc.LatinHypercube(d=lo.size, seed=seed).random(n_paths)
    final = lo + (hi - lo) * u
    zero = np.zeros(lo.size)
    return [LoadingPath(np.repeat(f[None] / n_steps, n_steps, axis=0), mask, zero, zero,
                        {**dict(metadata or {}), "baseline": "mixed-control LHS", "path": i})
            for i, f in enumerate(final)]
