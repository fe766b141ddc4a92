"""The projection P_D onto the data set (paper eq. 14): nearest material states.

Every material point searches only the data set of its region (D = D_1 x ... x D_M, §2.1),
in the whitened space of its region's metric, where eq. (8) is Euclidean. The search is
warm-started with the distance to each point's previous assignment, an upper bound of its
nearest distance that prunes the tree walk.

Ties. With the elastic metric, a displacement-driven step from a homogeneous state puts the
mechanical state at exactly equal distance from the previous and the next data point (in 1D:
z = (eps_1, sig_0) is E(eps_1 - eps_0)^2/2 from both). Round-off then decides point by point
and splits a homogeneous state into a mixed local fixed point. Ties within a relative
``tie_tolerance`` are therefore broken the same way everywhere: away from the current
assignment (to a distinct state), so the iteration does not stop at a tie. Such moves never
increase the global distance; the solver stops when only tie moves remain and the global
distance no longer falls (two data points tied for good would otherwise alternate). Ties
need the second neighbour (a k = 2 query, about 1.5x the cost of k = 1); they arise not only
when the loads change but inside the iterations too (a random start passes through nearly
homogeneous states), so every search checks them; ``tie_tolerance = 0`` turns this off.
Duplicate data points (the same state, :mod:`ddfenics.method.states`, at different indices) are
never a change of assignment, and never a tie to move to. Of two data points whose distances
differ by round-off (:data:`ROUND_OFF_TIE` of the query's norm and distance) the lower data index is the
nearest: the partition of an MPI run changes the round-off, and it chose among the points of a
grid equally near the exact solution (issue 37).

Screening (``screening=True``, the default). A point whose search from q0 found the
nearest distinct state a at d1 and every other state at least d2 away keeps a, untied, as
long as its query z satisfies (2 + tol) |z - q0| < d2 - (1 + tol) d1 (triangle inequality,
:meth:`DataProjection._proven`): such points are not searched, and get exactly the result the
search would give. The proof may come from either of the point's last two searches
(:mod:`ddfenics.method.screening`): the queries of points that cycle between two states
come back to where they were two iterations before. The second distance comes with the k = 2 query the ties need anyway; a
search bounded by the distance to the current assignment may not reach the second state, so
the bound is extended by a few times the point's last step (:data:`GAP_REACH`), enough to
learn the gap of a point about to settle. In a DD step the points settle one by one and the
last iterations search only the few that still move.

Approximate early iterations (``approximate`` = eps > 0). The first iterations of a load
step move the queries far (several times the gap between data points), and an exact search
of queries far from the data visits much of the tree. Until an iteration moves no point
(or :data:`APPROXIMATE_ITERATIONS` have passed), each point takes the (1 + eps)-approximate
nearest data point (:meth:`~ddfenics.method.search.NeighbourIndex.query`) if it is nearer
than its current one; from the call where that moves nothing, the exact search (screened as
above) runs until the end of the load step, so every step ends at a fixed point that the
exact search certifies (eq. 14 exactly). With ``single``, the tree holds the whitened data
once in float32 (:class:`~ddfenics.method.search.SinglePrecisionIndex`: exact answers, half
the memory).

Memory. The whitened data are not stored: :class:`RowView` makes the rows asked for (the
whitening is row by row, so they are the same numbers); the search tree holds the only copy,
rotated onto the principal axes and written block by block (:mod:`ddfenics.method.search`). The
history-dependent projection (:class:`~ddfenics.method.admissible.AdmissibleProjection`), whose data
sets are small and read many times per iteration, keeps a whitened copy.

Every projection of the package (this one, :class:`~ddfenics.method.convex.LocalConvexProjection`,
:class:`~ddfenics.method.admissible.AdmissibleProjection`) has the interface of
:class:`DataProjection`: :meth:`~DataProjection.project` maps mechanical states and the current
:class:`~ddfenics.method.states.MaterialStates` to new ones, :meth:`~DataProjection.moved` tells which
points changed, :meth:`~DataProjection.predict` gives the start of a load step and
:meth:`~DataProjection.advance` commits a converged one; :class:`~ddfenics.solve.solver.DDSolver`
runs one iteration loop over all of them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..data.dataset import MaterialDataSet
from .metric import Metric, metric_rows
from .screening import ScreeningMemory
from .search import BLOCK_ROWS, DEFAULT_BACKEND, build_index, nearest
from .states import MaterialStates, StateKey, same_state_radius

#: distances of two data points from a query that differ by at most this fraction of the
#: query's norm plus the distance are equal (round-off; the nearest is then the lower data index)
ROUND_OFF_TIE = 1e-12


@dataclass
class Region:
    """A material region: its data set, its metric and the cell tag of its cells.

    ``tag = None`` means every cell (single-region problems only).
    """

    dataset: MaterialDataSet
    metric: Metric
    tag: int | None = None
    name: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.dataset, MaterialDataSet):
            raise TypeError(f"region {self.name!r}: dataset must be a MaterialDataSet, got {type(self.dataset).__name__}")
        if not isinstance(self.metric, Metric):
            raise TypeError(f"region {self.name!r}: metric must be a ddfenics.Metric, got {type(self.metric).__name__}")
        if len(self.dataset) == 0:
            raise ValueError(f"region {self.name!r}: the data set is empty")
        if self.dataset.ncomp != self.metric.ncomp:
            raise ValueError(f"region {self.name!r}: data set has {self.dataset.ncomp} components, "
                             f"the metric {self.metric.ncomp}")


#: approximate searches per load step at most (then the exact search, module docstring)
APPROXIMATE_ITERATIONS = 10

#: screening: a search bounded by the distance u to the current assignment is extended by
#: GAP_REACH times the point's last step (at most GAP_REACH_CAP u), so that it finds the
#: second-nearest state of a point about to settle, and the gap that proves it settled
GAP_REACH, GAP_REACH_CAP = 4.0, 0.25


class RowView:
    """A read-only (n, dim) table of rows made on demand: ``view[rows]`` is
    ``fn(data_index[rows])`` for an integer array, a slice or an integer, so a derived
    table (the whitened data, the state keys) costs no memory until rows are read.

    fn : maps an (m,) array of data indices to an (m, dim) array, row by row (its rows must
        not depend on which other rows are asked with them: the whitening is).
    n, dim : the shape; data_index : the data index of every row (default 0 ... n-1).
    """

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], n: int, dim: int,
                 data_index: np.ndarray | None = None) -> None:
        self._fn = fn
        self.shape = (int(n), int(dim))
        self._data_index = data_index

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, rows: slice | int | np.ndarray) -> np.ndarray:
        if isinstance(rows, slice):
            idx = np.arange(*rows.indices(self.shape[0])) if self._data_index is None else self._data_index[rows]
            return self._fn(idx)
        rows = np.asarray(rows, dtype=np.int64)
        flat = rows.reshape(-1)   # always 2-D through fn: the same rounding for every shape asked
        if self._data_index is not None:
            flat = self._data_index[flat]
        return self._fn(flat).reshape(*rows.shape, self.shape[1])


def row_groups(key: np.ndarray | RowView, tol: float, block: int = BLOCK_ROWS) -> np.ndarray:
    """For every row, the index of the first row equal to it after rounding to ``tol``.

    Rows are hashed block by block (64-bit random projection of the rounded row), so the
    memory beyond the input is a few bytes per row; rows whose hash collides with a different
    row's are compared exactly and keep a group of their own."""
    n = key.shape[0]
    if tol <= 0 or n < 2:
        return np.arange(n)
    mult = np.random.default_rng(12345).integers(1, 2**62, size=key.shape[1], dtype=np.int64) | 1
    h = np.empty(n, dtype=np.int64)
    for s in range(0, n, block):
        q = np.round(key[s:s + block] / tol).astype(np.int64)
        with np.errstate(over="ignore"):
            h[s:s + block] = (q * mult).sum(axis=1)
    _, first, inverse, counts = np.unique(h, return_index=True, return_inverse=True, return_counts=True)
    group = first[inverse]
    shared = np.flatnonzero(counts[inverse] > 1)
    if shared.size:
        differ = np.any(np.round(key[shared] / tol) != np.round(key[group[shared]] / tol), axis=1)
        group[shared[differ]] = shared[differ]
    return group


class DataProjection:
    """Nearest-neighbour projection of the mechanical states onto the regions' data sets.

    Parameters
    ----------
    regions : the material regions.
    point_region : (M,) region index of every material point of this rank.
    backend : search backend (:data:`ddfenics.method.search.BACKENDS`).
    workers : threads per query (keep 1 under MPI).
    tie_tolerance : relative distance within which two data points count as equally near.
    screening : search only the points not proven to keep their nearest data point
        (:meth:`_proven`; exact, the same results as without).
    approximate : eps of the approximate search of the first iterations of every load step
        (module docstring); 0: exact throughout.
    single : the search tree holds the points in float32 (pykdtree; exact answers).
    """

    def __init__(self, regions: Sequence[Region], point_region: np.ndarray, *,
                 backend: str = DEFAULT_BACKEND, workers: int = 1, tie_tolerance: float = 1e-8,
                 screening: bool = True, approximate: float = 0.0, single: bool = False) -> None:
        if not 0.0 <= tie_tolerance < 1e-2:
            raise ValueError(f"tie_tolerance must lie in [0, 0.01), got {tie_tolerance}")
        if not approximate >= 0.0:
            raise ValueError(f"approximate must be >= 0 (the eps of a (1 + eps)-approximate search), got {approximate}")
        self.approximate = float(approximate)
        #: approximate searches made in this load step; -1 once the exact search took over
        self._approximate_calls = 0 if self.approximate > 0 else -1
        self.tie_tolerance = float(tie_tolerance)
        self.regions = list(regions)
        self.point_region = np.asarray(point_region)
        self.ncomp = self.regions[0].metric.ncomp
        self._members = [np.flatnonzero(self.point_region == r) for r in range(len(self.regions))]
        self._state_key = [self._key_of(r) for r in self.regions]
        #: per region: the same-state radius, the group (first equal data point) of every data
        #: point, and the data indices of the distinct states (duplicates are searched once)
        self._same, self._group = [], []
        for r in range(len(self.regions)):
            key = self._keys(r)
            self._same.append(same_state_radius(key, block=BLOCK_ROWS))
            self._group.append(row_groups(key, self._same[-1]))
        self._rep = [np.unique(g) for g in self._group]
        self.screening = bool(screening)
        self._search_options = {"backend": backend, "workers": workers, "single": single}
        self._metric_state()

    def _metric_state(self) -> None:
        """Make what the regions' metrics define: the points of each metric, the whitened data,
        the screening's memory and the search trees."""
        #: the points of each metric (:func:`~ddfenics.method.metric.metric_rows`), for the moved states
        self._metric_rows = metric_rows([r.metric for r in self.regions], self.point_region)
        #: per region: the whitened data points (eq. 8 Euclidean), made row by row when read
        self._z = [RowView(self._whitener(r), len(r.dataset), 2 * self.ncomp) for r in self.regions]
        #: points searched by the last :meth:`project` (the others were proven unchanged)
        self.searched = 0
        M, dim = self.point_region.shape[0], 2 * self.ncomp
        #: per point, for the screening: what its last searches proved
        #: (:class:`~ddfenics.method.screening.ScreeningMemory`), and the query of the last call
        self._screen = ScreeningMemory(M, dim)
        self._seen = np.full((M, dim), np.nan)
        self._index = [build_index(RowView(self._whitener(reg), rep.size, 2 * self.ncomp, rep), **self._search_options)
                       for reg, rep in zip(self.regions, self._rep)]

    def _scaled_metric(self, scale: float) -> None:
        """Make this projection (a fresh copy of another) search under the metric ``scale`` C
        of every region: what the metric defines is made anew (:meth:`_metric_state`); what it
        does not is kept (the groups of equal states, their radius: a state is the same state
        under any metric, and this is where the original decided it). Subclasses add what they
        derive from the whitened data."""
        self.regions = [Region(r.dataset, Metric(scale * r.metric.C), r.tag, r.name) for r in self.regions]
        self._metric_state()

    # ------------------------------------------------------------------ same states
    def _key_of(self, region: Region) -> StateKey:
        """What makes two data points the same state: (eps, sig) (:mod:`ddfenics.method.states`)."""
        return StateKey(region.metric)

    @staticmethod
    def _whitener(region: Region) -> Callable[[np.ndarray], np.ndarray]:
        """Data indices -> whitened data points of ``region``."""
        ds, metric = region.dataset, region.metric
        return lambda i: metric.whiten(ds.strain[i], ds.stress[i])

    def _keys(self, r: int) -> RowView:
        """The state keys of region ``r``'s data points (made when read)."""
        key, ds = self._state_key[r], self.regions[r].dataset
        return RowView(lambda i: key.of_dataset(ds, i), len(ds), key.of_dataset(ds, slice(0, 1)).shape[1])

    def _key_distance_sq(self, r: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Squared key distance between data points ``a`` and ``b`` of region ``r``."""
        return ((self._z[r][a] - self._z[r][b]) ** 2).sum(axis=-1)

    def distinct(self, r: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether data points ``a`` and ``b`` of region ``r`` hold different states."""
        return self._key_distance_sq(r, a, b) > self._same[r] ** 2

    def changed(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Points whose assigned material state differs between data indices ``a`` and ``b``
        (a different index holding the same state is no change)."""
        out = a != b
        for r, sel in enumerate(self._members):
            s = sel[out[sel]]
            if s.size:
                out[s] = self.distinct(r, a[s], b[s])
        return out

    # ------------------------------------------------------------------ states
    def _nearest(self, r: int, z: np.ndarray, upper: np.ndarray | None = None, k: int = 1, eps: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray]:
        """k nearest distinct data points (data indices; ``len(dataset)`` where missing);
        (1 + eps)-approximate ones with ``eps`` > 0."""
        rep = self._rep[r]
        d, i = nearest(self._index[r], z, upper, k=min(k, rep.size), eps=eps)
        n = len(self.regions[r].dataset)
        out = np.where(i < rep.size, rep[np.minimum(i, rep.size - 1)], n)
        if k > rep.size:  # fewer distinct states than asked: pad as missing
            pad = k - rep.size
            d = np.concatenate([d.reshape(len(z), -1), np.full((len(z), pad), np.inf)], axis=1)
            out = np.concatenate([out.reshape(len(z), -1), np.full((len(z), pad), n)], axis=1)
        return d, out

    def states(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Material states (eps*, sig*) of per-point data indices."""
        M = self.point_region.shape[0]
        eps = np.empty((M, self.ncomp))
        sig = np.empty((M, self.ncomp))
        for r, sel in zip(self.regions, self._members):
            eps[sel] = r.dataset.strain[index[sel]]
            sig[sel] = r.dataset.stress[index[sel]]
        return eps, sig

    def from_index(self, index: np.ndarray) -> MaterialStates:
        """The material states of per-point data indices (one data point each)."""
        index = np.asarray(index, dtype=np.int64)
        eps, sig = self.states(index)
        return MaterialStates(index[:, None].copy(), np.ones((index.size, 1)), eps, sig)

    def random_assignment(self, global_index: np.ndarray, n_global: int, seed: int) -> np.ndarray:
        """Seeded random data indices (paper §2.1, first step), independent of the partition:
        the draw of a point depends only on its global number."""
        u = np.random.default_rng(seed).random(n_global)[global_index]
        idx = np.empty(self.point_region.shape[0], dtype=np.int64)
        for r, sel in zip(self.regions, self._members):
            idx[sel] = np.minimum((u[sel] * len(r.dataset)).astype(np.int64), len(r.dataset) - 1)
        return idx

    # ------------------------------------------------------------------ the interface
    def project(self, eps: np.ndarray, sig: np.ndarray, current: MaterialStates | None = None,
                warm_start: bool = True) -> tuple[MaterialStates, np.ndarray, np.ndarray]:
        """Eq. (14): per-point nearest data point and local distance d_e (eq. 8).

        ``current`` (optional): the current material states; their data points bound the
        search (if ``warm_start``) and lose ties (see the module docstring). With
        ``screening``, points proven to keep their nearest data point are not searched
        (:meth:`_proven`).
        Returns (states, d_e, tie_move), ``tie_move`` marking points that left a tied
        current assignment. With ``approximate``, the first calls of a load step search
        approximately (module docstring).
        """
        if self._approximate_calls >= 0 and current is not None:
            self._approximate_calls += 1
            states, dist = self._approximate_states(eps, sig, current.index)
            if self._approximate_calls < APPROXIMATE_ITERATIONS and self.changed(states.index, current.index).any():
                return states, dist, np.zeros(eps.shape[0], dtype=bool)
            self._approximate_calls = -1   # settled: the exact search certifies the rest of the step
        M = eps.shape[0]
        idx = np.empty(M, dtype=np.int64)
        dist = np.empty(M)
        tie_move = np.zeros(M, dtype=bool)
        previous = None if current is None else current.index
        self.searched = 0
        for r, (reg, sel) in enumerate(zip(self.regions, self._members)):
            if sel.size == 0:
                continue
            z = reg.metric.whiten(eps[sel], sig[sel])
            self.searched += sel.size
            k = 2 if self.tie_tolerance > 0 and self._rep[r].size > 1 else 1
            if previous is None or k == 1:
                upper = None if previous is None or not warm_start else \
                    self._distance(r, z, previous[sel]) * (1.0 + 2.0 * self.tie_tolerance)
                dist[sel], idx[sel] = self._nearest(r, z, upper)
                continue
            rows = np.arange(sel.size)
            if self.screening:
                keep, first = self._proven(r, sel, z)
                idx[sel[keep]], dist[sel[keep]] = first, self._distance(r, z[keep], first)
                rows = rows[~keep]
                self.searched -= int(keep.sum())
            pts, zs, prev = sel[rows], z[rows], previous[sel[rows]]
            upper = self._distance(r, zs, prev) * (1.0 + 2.0 * self.tie_tolerance) if warm_start else None
            bound = upper
            if self.screening and warm_start:   # a little farther: learn the gap to the second
                step = np.nan_to_num(np.sqrt(((zs - self._seen[pts]) ** 2).sum(axis=1)), nan=0.0)
                bound = upper + np.minimum(GAP_REACH * step, GAP_REACH_CAP * upper)
            d, i = self._nearest(r, zs, bound, k=2)
            n = len(reg.dataset)
            # the two nearest as near as round-off: the lower data index first, whatever the round-off
            level = ROUND_OFF_TIE * (np.sqrt((zs**2).sum(axis=1)) + d[:, 0]) + 1e-300
            swap = (i[:, 1] < n) & (d[:, 1] <= d[:, 0] + level) & (i[:, 1] < i[:, 0])
            d[swap], i[swap] = d[swap][:, ::-1], i[swap][:, ::-1]
            first = np.minimum(i[:, 0], n - 1)
            on_prev = first == prev
            on_prev[~on_prev] = ~self.distinct(r, first[~on_prev], prev[~on_prev])
            pick_second = on_prev & (i[:, 1] < n) & (d[:, 1] <= d[:, 0] * (1.0 + self.tie_tolerance) + level)
            col = pick_second.astype(np.int64)
            at = np.arange(rows.size)
            dist[pts], idx[pts] = d[at, col], i[at, col]
            tie_move[pts] = pick_second
            if self.screening:
                self._screen.record(pts, zs, first, d[:, 0],
                                    d[:, 1] if bound is None else np.where(i[:, 1] < n, d[:, 1], bound))
            self._seen[sel] = z
        return self.from_index(idx), dist, tie_move

    def _approximate_states(self, eps: np.ndarray, sig: np.ndarray, current: np.ndarray
                            ) -> tuple[MaterialStates, np.ndarray]:
        """Every point's (1 + eps)-approximate nearest data point where it is nearer than its
        current one ``current`` (data indices), and the distances. Nothing is proven for the
        screening (:meth:`_proven`) until the next exact search."""
        idx, dist = current.copy(), np.empty(eps.shape[0])
        for r, (reg, sel) in enumerate(zip(self.regions, self._members)):
            if sel.size == 0:
                continue
            z = reg.metric.whiten(eps[sel], sig[sel])
            d_cur = self._distance(r, z, current[sel])
            d, i = self._nearest(r, z, d_cur * (1.0 + 1e-9) + 1e-300, eps=self.approximate)
            better = d < d_cur * (1.0 - 1e-12)
            idx[sel], dist[sel] = np.where(better, i, current[sel]), np.where(better, d, d_cur)
            self._screen.forget(sel)
            self._seen[sel] = z
        return self.from_index(idx), dist

    def _distance(self, r: int, z: np.ndarray, index: np.ndarray) -> np.ndarray:
        """Distances (eq. 8) of whitened states ``z`` of region ``r`` to data points ``index``."""
        return np.sqrt(((z - self._z[r][index]) ** 2).sum(axis=1))

    def _proven(self, r: int, sel: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which points ``sel`` of region ``r`` (whitened queries ``z``) provably keep the
        nearest data point of one of their last searches, with no tie (exact, by the triangle
        inequality: :mod:`ddfenics.method.screening`), and that data point for each of them.

        At a search from q0, the nearest distinct state a was at d1 and every other at least
        d2 away. From z, |z - q0| = delta: |z - a| <= d1 + delta and every other b has
        |z - b| >= d2 - delta. So if (2 + tol) delta < d2 - (1 + tol) d1, every other state is
        farther than (1 + tol) |z - a|: a is the nearest, and untied (tol: the tie tolerance),
        whatever the current assignment; the search of z would return a. A margin covers the
        round-off of the distances."""
        return self._screen.proven(sel, z, self.tie_tolerance, self._same[r])

    def moved(self, new: MaterialStates, old: MaterialStates, scale: Callable[[], float],
              distance: Callable[[], float]) -> np.ndarray:
        """Points whose material state changed: here, to another data state (exact; ``scale()``,
        the RMS norm of the states in the metric of eq. 8, and ``distance()``, the RMS local
        distance of the iterate, are for continuous projections: :meth:`LocalConvex.radius`)."""
        return self.changed(new.index, old.index)

    def predict(self, states: MaterialStates,
                mechanical: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None) -> MaterialStates:
        """The start of the next load step from the converged ``states`` of the last: the
        same states (history-dependent projections follow the data paths instead, and may
        ask for the mechanical state P_C(states) through ``mechanical``)."""
        return states

    def vertices(self) -> "DataProjection | None":
        """For a projection whose states are convex combinations of data points, the
        projection onto single data points that a load step may end on (the solver's polish,
        :class:`~ddfenics.solve.solver.DDSolver`); None here, where every state is a data point."""
        return None

    def advance(self, states: MaterialStates) -> None:
        """Commit the states of a converged load step (nothing to keep without history; with
        ``approximate``, the next step starts with approximate searches again)."""
        self._approximate_calls = 0 if self.approximate > 0 else -1
