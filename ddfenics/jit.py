"""The compiled per-point loops (numba) of the history-dependent search, and their warm-up.

Four modules hold loops compiled by numba at their first call: the simplex solves of the
interpolated states (:func:`ddfenics.method.convex.simplex_combination`), the recall of the candidate
lists (:class:`ddfenics.method.candidates.CandidateLists`) and the admissibility and
path-following tests and the search of listed admissible sets of the constrained search
(:mod:`ddfenics.method.admissible`, :mod:`ddfenics.method.admissible_sets`). The first call
after an install compiles them (about 16 s on a 2-core machine); the machine code is then
cached in ``ddfenics/__pycache__`` and loads in about 1 s. :func:`compile_kernels` makes that
happen up front, e.g. before a timed run, or on one MPI rank before the others start.
"""

from __future__ import annotations

import time

import numpy as np


def compile_kernels() -> float:
    """Compile (or load from the cache) every compiled loop of ddfenics on tiny inputs;
    returns the seconds it took."""
    from .method import admissible
    from .method.candidates import CandidateLists
    from .method.convex import simplex_combination

    t0 = time.perf_counter()
    points = np.random.default_rng(0).normal(size=(6, 12))
    cand = np.array([[0, 1, 2], [3, 4, 5]])
    simplex_combination(points, cand, np.zeros((2, 12)))
    lists = CandidateLists(2, 12, 4)
    lists.keep(np.arange(2), np.zeros((2, 12)), np.zeros((2, 3)), cand, np.ones((2, 3), dtype=bool), np.ones(2, dtype=bool))
    lists.recall(np.zeros((2, 12)), points, 2)
    admissible.compile_loops()
    return time.perf_counter() - t0
