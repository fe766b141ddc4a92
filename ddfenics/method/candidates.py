"""Candidate lists kept between DD iterations: the k nearest admissible data points of a
moved query, proven without a tree search (exact).

Within a load step the committed states, and so the admissible set D_{e,k+1} of eq. (17),
do not change; only the queries z of the points move from one iteration to the next. A
widening search from q saw every data point within R of q (R: the distance of the farthest
point it returned, infinite if it returned every data point) and kept the admissible ones
in distance order, at most ``width`` of them. It therefore knows every admissible data
point within

    R' = min(R, distance from q of the first admissible point it did not keep).

From a query z with |z - q| = delta, every admissible point it does not know is farther
than R' - delta from z (triangle inequality). So if the k-th nearest known admissible point
of z is within R' - delta of z, the known list, ordered by the distance to z, gives exactly
the k nearest admissible data points that a new search of z would give. A margin covers
the round-off of the distances. Not every known point needs its distance to z: if the k
known points nearest to q are all within U of z, a known point farther than U + delta from q
is farther than U from z, behind those k. The lists are dropped when the committed states change
(:meth:`CandidateLists.clear`, at every ``advance``). Memory: a data index and a distance
per kept point, 16 x width bytes per material point and query (width 4k; k = 8 on 42 240
points: 22 MB per query).
"""

from __future__ import annotations

import numba
import numpy as np


#: relative margin on the proof (round-off of distances computed in different coordinates)
ROUND_OFF = 1e-10


class CandidateLists:
    """Per material point, the admissible data points found by its last search.

    n : material points; dim : the whitened dimension; width : admissible points kept per
    point (at least the k asked for later).
    """

    def __init__(self, n: int, dim: int, width: int) -> None:
        if width < 1:
            raise ValueError(f"width must be >= 1, got {width}")
        self.query = np.zeros((n, dim))
        self.index = np.full((n, width), -1, dtype=np.int64)
        #: their distances from the query (inf where no point is kept)
        self.distance = np.full((n, width), np.inf)
        #: R' per point; -inf: nothing proven (no list, or a search cut at its widest)
        self.radius = np.full(n, -np.inf)
        #: per point, the candidates of the search round that answered it last (0: none yet);
        #: a new search of the point starts there
        self.reach = np.zeros(n, dtype=np.int64)

    @property
    def width(self) -> int:
        return self.index.shape[1]

    def clear(self) -> None:
        """Forget every list (the admissible set changed)."""
        self.radius[:] = -np.inf
        self.reach[:] = 0

    def keep(self, rows: np.ndarray, z: np.ndarray, d: np.ndarray, index: np.ndarray, admissible: np.ndarray,
             complete: np.ndarray) -> None:
        """Record a search round of the points ``rows`` from the queries ``z``: distances
        ``d`` and data indices ``index`` (n, m) in distance order, their admissibility, and
        whether the round ``complete``-ly answered each row (otherwise nothing is proven for it
        until a wider round answers it). Keeps the first ``width`` admissible points of each
        row; R' is the round's farthest distance, or the distance of the first admissible
        point not kept. One compiled loop over the rows (:func:`_keep_rows`)."""
        if len(rows):
            _keep_rows(np.ascontiguousarray(rows, dtype=np.int64), np.ascontiguousarray(z, dtype=float),
                       np.ascontiguousarray(d, dtype=float), np.ascontiguousarray(index, dtype=np.int64),
                       np.ascontiguousarray(admissible, dtype=np.bool_), np.ascontiguousarray(complete, dtype=np.bool_),
                       self.query, self.index, self.distance, self.radius, self.reach)

    def recall(self, z: np.ndarray, points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """For queries ``z`` of all points, which lists prove the k nearest admissible data
        points (module docstring), and those points, (n_proven, k), in distance order (-1
        where fewer than k admissible points exist). ``points``: the whitened data points,
        (N, dim), indexed by data index. One compiled loop over the points
        (:func:`_recall_rows`)."""
        if k > self.width:
            raise ValueError(f"k = {k} exceeds the width {self.width} of the candidate lists")
        n = z.shape[0]
        if z.shape != self.query.shape:
            raise ValueError(f"recall needs one query per point, {self.query.shape}; got {z.shape}")
        proven = np.zeros(n, dtype=bool)
        chosen = np.full((n, k), -1, dtype=np.int64)
        if n:
            _recall_rows(np.ascontiguousarray(z, dtype=float), self.query, self.index, self.distance, self.radius,
                         np.ascontiguousarray(points, dtype=float), k, ROUND_OFF, proven, chosen)
        return proven, chosen[proven]


@numba.njit(cache=True, nogil=True)
def _recall_rows(z, query, index, distance, radius, points, k, round_off, proven, chosen):  # pragma: no cover
    """:meth:`CandidateLists.recall`, point by point. With delta = |z - q|: the distances to z
    of the k kept points nearest to q, then of the kept points that can come nearer (kept at
    most their largest + delta from q); the k nearest of those, in distance order (ties: the
    list's order); proven if the k-th is nearer than R' - delta, with a margin of
    ``round_off`` (|z| + R')."""
    n, width = index.shape
    dim = z.shape[1]
    d = np.empty(width)
    for row in range(n):
        R = radius[row]
        if R == -np.inf:
            continue
        delta, zz = 0.0, 0.0
        for t in range(dim):
            delta += (z[row, t] - query[row, t]) ** 2
            zz += z[row, t] ** 2
        delta = np.sqrt(delta)
        margin = round_off * (np.sqrt(zz) + (R if np.isfinite(R) else 0.0))
        d[:] = np.inf
        largest = -np.inf
        for c in range(k):
            j = index[row, c]
            if j >= 0:
                s = 0.0
                for t in range(dim):
                    s += (points[j, t] - z[row, t]) ** 2
                d[c] = np.sqrt(s)
            largest = max(largest, d[c])
        bound = largest + delta + margin
        for c in range(k, width):
            j = index[row, c]
            if j >= 0 and distance[row, c] <= bound:
                s = 0.0
                for t in range(dim):
                    s += (points[j, t] - z[row, t]) ** 2
                d[c] = np.sqrt(s)
        order = np.argsort(d, kind="mergesort")
        if np.isposinf(R) or d[order[k - 1]] + delta + margin < R:
            proven[row] = True
            for c in range(k):
                chosen[row, c] = index[row, order[c]]


@numba.njit(cache=True, nogil=True)
def _keep_rows(rows, z, d, index, admissible, complete, query, kept_index, kept_distance, radius,
               reach):  # pragma: no cover (compiled)
    """:meth:`CandidateLists.keep`, row by row: the first ``width`` admissible columns, in
    column (distance) order, and R'."""
    n, m = d.shape
    width = kept_index.shape[1]
    for a in range(n):
        row = rows[a]
        query[row, :] = z[a, :]
        kept_index[row, :] = -1
        kept_distance[row, :] = np.inf
        R = d[a, m - 1]   # inf where the round ran out of data points
        kept = 0
        for c in range(m):
            if admissible[a, c]:
                if kept == width:   # the first admissible point not kept bounds what is known
                    R = min(R, d[a, c])
                    break
                kept_index[row, kept] = index[a, c]
                kept_distance[row, kept] = d[a, c]
                kept += 1
        radius[row] = R if complete[a] else -np.inf
        reach[row] = m
