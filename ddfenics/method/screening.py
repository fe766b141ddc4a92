"""What the searches of a load step have proven about each material point: the screening of
the nearest-point projections (:class:`~ddfenics.method.projection.DataProjection`,
:class:`~ddfenics.method.admissible.AdmissibleProjection`).

A search from the query q0 that found the nearest distinct state a at d1 and every other
state at least d2 away proves, by the triangle inequality, that a stays the nearest, untied
within the relative tolerance tol, for every query z with

    (2 + tol) |z - q0| < d2 - (1 + tol) d1,

since |z - a| <= d1 + |z - q0| and |z - b| >= d2 - |z - q0| for every other state b. Such a
point need not be searched: it gets exactly the answer the search would give.

The memory keeps the last :data:`SLOTS` searches of every point, not only the last one. Near
the fixed point of an accelerated step (:mod:`ddfenics.method.accelerated`, point 4) the
points that still move alternate between two states, and their queries alternate with them:
the query of an iteration is near the one of two iterations before and far from the last
(on the cyclic benchmark's sparse cases, 80-93 % of the moved points are back at the state of
two iterations before). A proof from either of the last two searches holds; each of them is
the answer of an exact search, so the projection's answers do not change.
"""

from __future__ import annotations

import numpy as np

#: the searches remembered per point
SLOTS = 2


class ScreeningMemory:
    """The last :data:`SLOTS` searches of each of ``M`` material points (whitened queries of
    dimension ``dim``): the query, the nearest distinct state found (a data index), its distance
    d1 and a lower bound d2 of the distance of every other state."""

    def __init__(self, M: int, dim: int, slots: int | None = None) -> None:
        slots = SLOTS if slots is None else slots
        if slots < 1:
            raise ValueError(f"slots must be >= 1, got {slots}")
        self.query = np.zeros((slots, M, dim))
        self.first = np.zeros((slots, M), dtype=np.int64)
        self.d1 = np.full((slots, M), np.inf)
        self.d2 = np.zeros((slots, M))
        #: per point, the slot its next search is written to (the oldest)
        self._next = np.zeros(M, dtype=np.int64)

    def proven(self, points: np.ndarray, z: np.ndarray, tol: float, same: float
               ) -> tuple[np.ndarray, np.ndarray]:
        """Which of ``points`` (queries ``z``) provably keep the nearest state of one of their
        remembered searches, untied within ``tol`` (module docstring), and that state (data
        indices, for the proven ones; the latest proving search wins). ``same``: the region's
        same-state radius, added to the margin that covers the round-off of the distances."""
        slots = self.query.shape[0]
        proven = np.zeros(points.size, dtype=bool)
        first = np.zeros(points.size, dtype=np.int64)
        norm = np.sqrt((z**2).sum(axis=1))
        # the latest search first: slot _next - 1, then the older ones
        for back in range(1, slots + 1):
            s = (self._next[points] - back) % slots
            delta = np.sqrt(((z - self.query[s, points]) ** 2).sum(axis=1))
            d1, d2 = self.d1[s, points], self.d2[s, points]
            margin = 1e-10 * (norm + d2) + same
            new = ~proven & ((2.0 + tol) * delta + margin < d2 - (1.0 + tol) * d1)
            first[new] = self.first[s[new], points[new]]
            proven |= new
        return proven, first[proven]

    def record(self, points: np.ndarray, z: np.ndarray, first: np.ndarray, d1: np.ndarray,
               d2: np.ndarray) -> None:
        """Remember the searches of ``points`` from the queries ``z``: nearest state ``first``
        at ``d1``, every other at least ``d2`` away (over their oldest remembered search)."""
        s = self._next[points]
        self.query[s, points], self.first[s, points], self.d1[s, points], self.d2[s, points] = z, first, d1, d2
        self._next[points] = (s + 1) % self.query.shape[0]

    def forget(self, points: np.ndarray | slice = slice(None)) -> None:
        """Nothing proven for ``points`` (all by default): the searched set changed (a new load
        step's admissible sets) or the last answers were not exact."""
        self.d1[:, points] = np.inf
        self.d2[:, points] = 0.0
