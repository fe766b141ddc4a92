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

import numpy as np

from .search import BLOCK_ROWS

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
             order: np.ndarray, complete: np.ndarray) -> None:
        """Record a search round of the points ``rows`` from the queries ``z``: distances
        ``d`` and data indices ``index`` (n, m) in distance order, their admissibility, the
        columns of each row with the admissible ones first (``argsort(~admissible,
        kind="stable")``, which the caller has already), and whether the round
        ``complete``-ly answered each row (otherwise nothing is proven for it until a wider
        round answers it)."""
        w = min(self.width, order.shape[1])
        first = order[:, :w]
        kept = np.take_along_axis(admissible, first, axis=1)
        self.index[rows] = -1
        self.index[rows, :w] = np.where(kept, np.take_along_axis(index, first, axis=1), -1)
        self.distance[rows] = np.inf
        self.distance[rows, :w] = np.where(kept, np.take_along_axis(d, first, axis=1), np.inf)
        radius = d[:, -1].copy()   # inf where the round ran out of data points
        n_adm = admissible.sum(axis=1)
        dropped = np.flatnonzero(n_adm > self.width)
        if dropped.size:
            radius[dropped] = np.minimum(radius[dropped], d[dropped, order[dropped, self.width]])
        self.query[rows] = z
        self.radius[rows] = np.where(complete, radius, -np.inf)
        self.reach[rows] = d.shape[1]

    def recall(self, z: np.ndarray, points, k: int) -> tuple[np.ndarray, np.ndarray]:
        """For queries ``z`` of all points, which lists prove the k nearest admissible data
        points (module docstring), and those points, (n_proven, k), in distance order (-1
        where fewer than k admissible points exist). ``points`` maps data indices to whitened
        data points (e.g. a :class:`~ddfenics.projection.RowView`)."""
        if k > self.width:
            raise ValueError(f"k = {k} exceeds the width {self.width} of the candidate lists")
        n = z.shape[0]
        proven = np.zeros(n, dtype=bool)
        chosen = []
        have = np.flatnonzero(self.radius > -np.inf)
        block = max(1, BLOCK_ROWS // self.width)
        for s in range(0, have.size, block):
            rows = have[s:s + block]
            ids = self.index[rows]
            delta = np.sqrt(((z[rows] - self.query[rows]) ** 2).sum(axis=1))
            radius = self.radius[rows]
            margin = ROUND_OFF * (np.sqrt((z[rows] ** 2).sum(axis=1)) + np.where(np.isfinite(radius), radius, 0.0))
            # the k kept nearest to q first; then only the kept points that can come nearer
            d = np.full(ids.shape, np.inf)
            near = (ids >= 0) & (np.arange(self.width) < k)
            self._distances(d, near, ids, rows, z, points)
            bound = d[:, :k].max(axis=1) + delta + margin
            self._distances(d, (ids >= 0) & ~near & (self.distance[rows] <= bound[:, None]), ids, rows, z, points)
            order = np.argsort(d, axis=1, kind="stable")[:, :k]
            dk = np.take_along_axis(d, order[:, -1:], axis=1)[:, 0]
            good = np.isposinf(radius) | (dk + delta + margin < radius)
            proven[rows[good]] = True
            chosen.append(np.take_along_axis(ids[good], order[good], axis=1))
        out = np.concatenate(chosen, axis=0) if chosen else np.zeros((0, k), dtype=np.int64)
        return proven, out

    @staticmethod
    def _distances(d: np.ndarray, mask: np.ndarray, ids: np.ndarray, rows: np.ndarray, z: np.ndarray,
                   points) -> None:
        """Fill ``d`` where ``mask``: the distances of the kept points ``ids`` to ``z[rows]``."""
        r, c = np.nonzero(mask)
        d[r, c] = np.sqrt(((points[ids[r, c]] - z[rows[r]]) ** 2).sum(axis=1))
