"""Random-path sampling: the baseline goal-oriented sampling is measured against (paper §4.1,
here for history-dependent data, §4.2).

A random-path campaign knows nothing of the boundary value problem: every path is a
monotonic strain history from the consolidated state,

    eps_k = (k / n) * r * d,   k = 0 .. n,   d uniform on the unit sphere of Mandel strain
    space,  r = ``final_norm``,

so the campaign covers all loading directions alike, the ones the problem follows and the
others. Adaptive sampling (:mod:`ddfenics.sampling.orchestrator`) must reach the same error
against the direct FE solution with far fewer data points (the §4.1 result: 10x fewer).
"""

from __future__ import annotations

import numpy as np


def random_strain_paths(n_paths: int, n_steps: int, final_norm: float, *, ncomp: int = 6, seed: int = 0
                        ) -> np.ndarray:
    """(n_paths, n_steps, ncomp) monotonic strain histories relative to the initial state:
    step ``k`` (1-based) is ``k / n_steps * final_norm * d`` with ``d`` a direction drawn
    uniformly on the unit sphere of R^ncomp (Mandel components; module docstring)."""
    if n_paths < 1 or n_steps < 1:
        raise ValueError(f"need n_paths >= 1 and n_steps >= 1, got {n_paths} and {n_steps}")
    if not final_norm > 0:
        raise ValueError(f"final_norm must be positive, got {final_norm}")
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((n_paths, ncomp))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ramp = np.arange(1, n_steps + 1) / n_steps
    return final_norm * ramp[None, :, None] * d[:, None, :]
