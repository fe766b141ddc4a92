"""The admissible set of every material point for one load step, listed (paper eq. 17).

Within a load step the admissible set D_{e,k+1} of a material point depends on its committed
state y_n only (eq. 16-17: the mid-point stress power, dA and dD are taken from y_n), not on
the iterate. A point whose nearest admissible data point the k-d tree does not find among
its first candidates (the tree orders the data by distance alone, and where most of the
data near a point are inadmissible it must list many of them) has its admissible set listed
once, by the rule over all distinct data states, and is searched in that list, by brute
force, for the rest of the step: exact, with no cap on the candidates. The lists are
dropped when the admissible sets change (:meth:`AdmissibleSets.clear`, at every committed
step). They hold at most :data:`LIST_ENTRIES` data indices per region (128 MB); points past
that are searched by the tree with widening candidate lists.

On the cyclic benchmark's data (bench/dd_cyclic.py, 30 % of the paths) a point's admissible
set holds 3-20 % of the distinct data states, so listing it costs one evaluation of the rule
per distinct state and every later search a few hundred distances.
"""

from __future__ import annotations

import numba
import numpy as np

#: (rows x distinct states) evaluations of the rule per block when the sets are listed
LIST_BLOCK = 1 << 18
#: the most members the lists of one region hold (8 bytes each): points beyond it are searched
#: by the tree (:class:`~ddfenics.method.admissible.AdmissibleProjection`)
LIST_ENTRIES = 1 << 24


class AdmissibleSets:
    """Per material point of one region, its listed admissible set for the current step
    (distinct data states, data indices), or none yet.

    Parameters
    ----------
    n_rows : the material points of the region (the rows of the lists).
    """

    def __init__(self, n_rows: int) -> None:
        self.listed = np.zeros(n_rows, dtype=bool)
        self._lists: dict[int, np.ndarray] = {}
        self._indptr = np.zeros(n_rows + 1, dtype=np.int64)
        self._indices = np.zeros(0, dtype=np.int64)
        self._stale = False
        self._entries = 0

    @property
    def full(self) -> bool:
        """Whether the lists hold :data:`LIST_ENTRIES` members or more."""
        return self._entries >= LIST_ENTRIES

    def clear(self) -> None:
        """Forget every list (the admissible sets changed)."""
        self.listed[:] = False
        self._lists.clear()
        self._entries = 0
        self._stale = True

    def add(self, rows: np.ndarray, admissible: np.ndarray, states: np.ndarray) -> None:
        """List ``states[admissible[i]]`` as the admissible set of row ``rows[i]``."""
        for i, row in enumerate(rows.tolist()):
            self._lists[row] = states[admissible[i]]
            self._entries += self._lists[row].size
        self.listed[rows] = True
        self._stale = True

    def nearest(self, rows: np.ndarray, z: np.ndarray, points: np.ndarray, bound: np.ndarray, k: int
                ) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest members of the listed sets of ``rows`` to the queries ``z``
        (whitened, as ``points``), nearer than ``bound``: distances (n, k) in increasing order
        and data indices, inf and ``len(points)`` where fewer qualify."""
        if self._stale:
            n = self.listed.size
            sizes = np.zeros(n, dtype=np.int64)
            for row, members in self._lists.items():
                sizes[row] = members.size
            self._indptr = np.concatenate([[0], np.cumsum(sizes)])
            self._indices = (np.concatenate([self._lists[row] for row in sorted(self._lists)])
                             if self._lists else np.zeros(0, dtype=np.int64)).astype(np.int64)
            self._stale = False
        d = np.empty((rows.size, k))
        i = np.empty((rows.size, k), dtype=np.int64)
        _nearest_listed(np.ascontiguousarray(z, dtype=float), points, self._indptr, self._indices,
                        np.ascontiguousarray(rows, dtype=np.int64), np.ascontiguousarray(bound, dtype=float),
                        len(points), d, i)
        return d, i


@numba.njit(cache=True, nogil=True)
def _nearest_listed(z, points, indptr, indices, rows, bound, missing, out_d, out_i):  # pragma: no cover (compiled)
    """Brute force over the listed members of each row: the k nearest within the bound, by
    insertion into the sorted (out_d, out_i) row."""
    n, k = out_d.shape
    dim = z.shape[1]
    for q in range(n):
        for c in range(k):
            out_d[q, c] = np.inf
            out_i[q, c] = missing
        limit = bound[q] * bound[q]
        row = rows[q]
        for p in range(indptr[row], indptr[row + 1]):
            j = indices[p]
            s = 0.0
            for t in range(dim):
                diff = z[q, t] - points[j, t]
                s += diff * diff
            if s > limit or s >= out_d[q, k - 1]:
                continue
            c = k - 1
            while c > 0 and out_d[q, c - 1] > s:
                out_d[q, c] = out_d[q, c - 1]
                out_i[q, c] = out_i[q, c - 1]
                c -= 1
            out_d[q, c] = s
            out_i[q, c] = j
        for c in range(k):
            out_d[q, c] = np.sqrt(out_d[q, c])
