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
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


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
