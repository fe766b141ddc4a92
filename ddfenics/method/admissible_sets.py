"""The admissible set of every material point for one load step, listed (paper eq. 17).

Within a load step the admissible set D_{e,k+1} of a material point depends on its committed
state y_n only (eq. 16-17: the mid-point stress power, dA and dD are taken from y_n), not on
the iterate. A point whose nearest admissible data point the k-d tree does not find among
its first candidates (the tree orders the data by distance alone, and where most of the
data near a point are inadmissible it must list many of them) has its admissible set listed
once, by the rule over all distinct data states, and is searched in that list, by brute
force, for the rest of the step: exact, with no cap on the candidates. The lists are
dropped when the admissible sets change (:meth:`AdmissibleSets.clear`, at every committed
step). They hold at most :data:`LIST_ENTRIES` members per region (256 MB); points past
that are answered by a scan of the same states within their bound, in distance order, each
time they are searched (exact too).

On the cyclic benchmark's data (bench/dd_cyclic.py, 30 % of the paths) a point's admissible
set holds 3-20 % of the distinct data states. Listing it costs one evaluation of the rule per
distinct state of dissipation D >= D_n - tau_D s_max (the others break the second law for
any transition; :meth:`~ddfenics.method.admissible.AdmissibleProjection._list_sets`). Every
member keeps its distance to the point's query when it was listed (the anchor q0), and a
search from z within the bound b computes the distance only to the members whose anchor
distance lies in [|z - q0| - b, |z - q0| + b] (triangle inequality: nothing outside that
annulus is within b of z).
"""

from __future__ import annotations

import numba
import numpy as np

#: (rows x distinct states) evaluations of the rule per block when the sets are listed
LIST_BLOCK = 1 << 18
#: the most members the lists of one region hold (16 bytes each): points beyond it are scanned
#: (:meth:`~ddfenics.method.admissible.AdmissibleProjection._scan`)
LIST_ENTRIES = 1 << 24


class AdmissibleSets:
    """Per material point of one region, its listed admissible set for the current step
    (distinct data states, data indices, with their distances to the point's anchor), or none
    yet. The members of all lists are appended to one buffer.

    Parameters
    ----------
    n_rows : the material points of the region (the rows of the lists).
    dim : the dimension of the whitened phase space.
    """

    def __init__(self, n_rows: int, dim: int) -> None:
        self.listed = np.zeros(n_rows, dtype=bool)
        self._anchors = np.zeros((n_rows, dim))
        self._start = np.zeros(n_rows, dtype=np.int64)
        self._stop = np.zeros(n_rows, dtype=np.int64)
        self._indices = np.zeros(1024, dtype=np.int64)
        self._pivot = np.zeros(1024)
        self._entries = 0

    @property
    def full(self) -> bool:
        """Whether the lists hold :data:`LIST_ENTRIES` members or more."""
        return self._entries >= LIST_ENTRIES

    def clear(self) -> None:
        """Forget every list (the admissible sets changed)."""
        self.listed[:] = False
        self._start[:] = self._stop[:] = 0
        self._entries = 0

    def add(self, rows: np.ndarray, candidates: np.ndarray, admissible: np.ndarray, anchors: np.ndarray,
            points: np.ndarray) -> None:
        """List ``candidates[admissible[i]]`` (data indices) as the admissible set of row
        ``rows[i]``, with their distances to the anchor ``anchors[i]`` (whitened, as the
        candidates' points ``points``, one row per candidate)."""
        need = self._entries + int(np.count_nonzero(admissible))
        if need > self._indices.size:
            size = max(need, 2 * self._indices.size)
            for name in ("_indices", "_pivot"):
                old = getattr(self, name)
                grown = np.empty(size, dtype=old.dtype)
                grown[:self._entries] = old[:self._entries]
                setattr(self, name, grown)
        self._entries = _append(np.ascontiguousarray(admissible), np.ascontiguousarray(candidates, dtype=np.int64),
                                points, np.ascontiguousarray(anchors, dtype=float),
                                np.ascontiguousarray(rows, dtype=np.int64), self._entries, self._indices, self._pivot,
                                self._start, self._stop)
        self._anchors[rows] = anchors
        self.listed[rows] = True

    def nearest(self, rows: np.ndarray, z: np.ndarray, points: np.ndarray, bound: np.ndarray, k: int
                ) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest members of the listed sets of ``rows`` to the queries ``z``
        (whitened, as ``points``), nearer than ``bound``: distances (n, k) in increasing order
        and data indices, inf and ``len(points)`` where fewer qualify."""
        d = np.empty((rows.size, k))
        i = np.empty((rows.size, k), dtype=np.int64)
        _nearest_listed(np.ascontiguousarray(z, dtype=float), points, self._anchors, self._start, self._stop,
                        self._indices, self._pivot, np.ascontiguousarray(rows, dtype=np.int64),
                        np.ascontiguousarray(bound, dtype=float), len(points), d, i)
        return d, i


@numba.njit(cache=True, nogil=True)
def _append(admissible, candidates, points, anchors, rows, offset, indices, pivot, start, stop
            ):  # pragma: no cover (compiled)
    """Append the admissible candidates of every row to (indices, pivot), with their distances
    to the row's anchor (``points[c]``: candidate c's whitened point); returns the new end of
    the buffer."""
    dim = points.shape[1]
    p = offset
    for i in range(admissible.shape[0]):
        start[rows[i]] = p
        for c in range(admissible.shape[1]):
            if admissible[i, c]:
                s = 0.0
                for t in range(dim):
                    diff = points[c, t] - anchors[i, t]
                    s += diff * diff
                indices[p] = candidates[c]
                pivot[p] = np.sqrt(s)
                p += 1
        stop[rows[i]] = p
    return p


@numba.njit(cache=True, nogil=True)
def _nearest_listed(z, points, anchors, start, stop, indices, pivot, rows, bound, missing, out_d, out_i
                    ):  # pragma: no cover (compiled)
    """The k nearest listed members of each row within its bound, by insertion into the sorted
    (out_d, out_i) row; the distance is computed only for the members whose anchor distance
    ``pivot`` lies within the bound of the query's own anchor distance (module docstring)."""
    n, k = out_d.shape
    dim = z.shape[1]
    for q in range(n):
        for c in range(k):
            out_d[q, c] = np.inf
            out_i[q, c] = missing
        row = rows[q]
        r0 = 0.0
        for t in range(dim):
            diff = z[q, t] - anchors[row, t]
            r0 += diff * diff
        r0 = np.sqrt(r0)
        b = bound[q]
        limit = b * b
        for p in range(start[row], stop[row]):
            if abs(pivot[p] - r0) > b:
                continue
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
