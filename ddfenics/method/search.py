"""Nearest-neighbour search in the whitened phase space (projection P_D, paper eq. 14).

The search runs in the space where the local distance of eq. (8) is Euclidean
(:meth:`ddfenics.method.metric.Metric.whiten`). Backends are well-kept k-d trees behind one small
interface, all exact, and one approximate FAISS index (``"faiss-ivf"``) for comparison:
at these dimensions it is no faster than the exact trees (bench/search.py). Warm start: a
query can carry an upper bound on its nearest distance (the distance to the point it was
assigned before), which prunes the tree walk; queries far from the data otherwise cost
10-50x more. Large data sets: ``build_index(..., single=True)`` keeps the points once, in
float32, with exact answers (:class:`SinglePrecisionIndex`; 1e8 points in 12-D take 4.8 GB,
bench/search_scale.py); ``eps`` > 0 asks any backend for (1 + eps)-approximate neighbours
(pykdtree's and cKDTree's own approximate walk), which the DD iteration uses in the first
iterations of a load step only (:class:`ddfenics.method.projection.DataProjection`).
"""

from __future__ import annotations

import os
from typing import Protocol

import numpy as np
import numpy.typing as npt

#: Number of bound buckets used to emulate per-query upper bounds with scalar-bound backends.
_BOUND_BUCKETS = 8
#: rows per bound bucket, at least
_BUCKET_ROWS = 512
#: rows per block when an index is built from a :class:`Rows` table
BLOCK_ROWS = 16384


class NeighbourIndex(Protocol):
    """An exact k-nearest-neighbour index over fixed points (N, dim)."""

    name: str
    n: int

    def query(self, x: np.ndarray, k: int = 1, bound: float = np.inf, eps: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices of the k nearest points of each row of ``x`` (shape (M,) for
        k == 1, (M, k) otherwise). Points farther than ``bound`` may be reported missing:
        distance inf and index ``n``. ``eps > 0`` allows an approximate answer: the j-th
        neighbour returned is no farther than (1 + eps) times the true j-th (backends
        without such a mode answer exactly, which satisfies it)."""
        ...


class CKDTreeIndex:
    """scipy.spatial.cKDTree."""

    name = "ckdtree"

    def __init__(self, points: np.ndarray, workers: int = 1, leafsize: int = 16) -> None:
        from scipy.spatial import cKDTree

        self.n = points.shape[0]
        self.workers = workers
        self._tree = cKDTree(points, leafsize=leafsize, balanced_tree=False, compact_nodes=False)

    def query(self, x: np.ndarray, k: int = 1, bound: float = np.inf, eps: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
        d, i = self._tree.query(x, k=k, eps=eps, distance_upper_bound=bound, workers=self.workers)
        return d, i.astype(np.int64, copy=False)


#: from this many neighbours on, :class:`PyKDTreeIndex` answers with a cKDTree of the same
#: points: pykdtree keeps the k nearest in a sorted array (O(k) per insertion), cKDTree in a
#: heap. One thread, 3 000 queries among 1e5 path-like points in 12-D: pykdtree 1.2x faster at
#: k = 32 and 128, cKDTree 1.6x at k = 512 and 2.8x at k = 1024 (the widened admissible
#: searches, :class:`~ddfenics.method.admissible.AdmissibleProjection`).
LARGE_K = 256


class PyKDTreeIndex:
    """pykdtree (OpenMP-parallel C k-d tree); ``workers`` OpenMP threads per query
    (-1: all cores), enforced with threadpoolctl. Queries of :data:`LARGE_K` or more
    neighbours go to a cKDTree of the same points (built at the first such query; it keeps a
    reference to the points, not a copy), float64 points only: float32 points (which
    pykdtree holds without a copy, cKDTree would convert) stay in pykdtree."""

    name = "pykdtree"

    def __init__(self, points: np.ndarray, workers: int = 1, leafsize: int = 16) -> None:
        from pykdtree.kdtree import KDTree
        from threadpoolctl import ThreadpoolController

        self.n = points.shape[0]
        self.workers = (os.cpu_count() or 1) if workers == -1 else max(1, int(workers))
        self._points = np.ascontiguousarray(points)
        self._leafsize = leafsize
        self._tree = KDTree(self._points, leafsize=leafsize)
        self._large: CKDTreeIndex | None = None
        # the OpenMP runtimes, selected once: a ThreadpoolController.limit per query inspects
        # every loaded library (up to 70 us a query, a third of the search at small sizes)
        self._openmp = ThreadpoolController().select(user_api="openmp").lib_controllers

    def query(self, x: np.ndarray, k: int = 1, bound: float = np.inf, eps: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
        if k >= LARGE_K and self._points.dtype == np.float64:
            if self._large is None:
                self._large = CKDTreeIndex(self._points, self.workers, self._leafsize)
            return self._large.query(x, k=k, bound=bound, eps=eps)
        before = [lib.get_num_threads() for lib in self._openmp]
        for lib in self._openmp:
            lib.set_num_threads(self.workers)
        try:
            d, i = self._tree.query(np.ascontiguousarray(x, dtype=self._points.dtype), k=k, eps=float(eps),
                                    distance_upper_bound=None if not np.isfinite(bound) else float(bound))
        finally:
            for lib, n in zip(self._openmp, before):
                lib.set_num_threads(n)
        i = i.astype(np.int64, copy=False)
        i[~np.isfinite(d)] = self.n
        return d, i


class SklearnKDTreeIndex:
    """sklearn.neighbors.KDTree (no bound support; always a full query)."""

    name = "sklearn"

    def __init__(self, points: np.ndarray, workers: int = 1, leafsize: int = 40) -> None:
        from sklearn.neighbors import KDTree

        self.n = points.shape[0]
        self._tree = KDTree(points, leaf_size=leafsize)

    def query(self, x: np.ndarray, k: int = 1, bound: float = np.inf, eps: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
        d, i = self._tree.query(x, k=k)
        return (d[:, 0], i[:, 0].astype(np.int64)) if k == 1 else (d, i.astype(np.int64))


class FaissIVFIndex:
    """Approximate: FAISS inverted-file index (k-means cells, ``nprobe`` cells searched).

    Not exact: its recall is measured in bench/search.py. Bounds are ignored.
    """

    name = "faiss-ivf"

    def __init__(self, points: np.ndarray, workers: int = 1, nprobe: int = 8, seed: int = 0) -> None:
        import faiss

        faiss.omp_set_num_threads(max(1, workers))
        self.n, d = points.shape
        nlist = max(1, min(int(4 * np.sqrt(self.n)), self.n // 39))
        quantizer = faiss.IndexFlatL2(d)
        self._index = faiss.IndexIVFFlat(quantizer, d, nlist)
        rng = np.random.default_rng(seed)
        train = points[rng.choice(self.n, size=min(self.n, 50 * nlist), replace=False)]
        self._index.train(np.ascontiguousarray(train, dtype=np.float32))
        self._index.add(np.ascontiguousarray(points, dtype=np.float32))
        self._index.nprobe = int(nprobe)
        self._points = points

    def query(self, x: np.ndarray, k: int = 1, bound: float = np.inf, eps: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
        _, i = self._index.search(np.ascontiguousarray(x, dtype=np.float32), k)
        i = i.astype(np.int64)
        i[i < 0] = self.n
        # distances recomputed in double precision from the candidates found
        d = np.sqrt(((x[:, None, :] - self._points[np.minimum(i, self.n - 1)]) ** 2).sum(axis=2))
        d[i >= self.n] = np.inf
        return (d[:, 0], i[:, 0]) if k == 1 else (d, i)


class BruteForceIndex:
    """Exhaustive search in blocks (reference for tests; O(N M))."""

    name = "brute"

    def __init__(self, points: np.ndarray, workers: int = 1, block: int = 2048) -> None:
        self.n = points.shape[0]
        self._p = np.asarray(points, dtype=np.float64)
        self._p2 = (self._p**2).sum(axis=1)
        self._block = block

    def query(self, x: np.ndarray, k: int = 1, bound: float = np.inf, eps: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=np.float64)
        kk = min(k, self.n)
        D = np.empty((x.shape[0], kk))
        I = np.empty((x.shape[0], kk), dtype=np.int64)
        for s in range(0, x.shape[0], self._block):
            xb = x[s:s + self._block]
            d2 = (xb**2).sum(axis=1)[:, None] - 2.0 * xb @ self._p.T + self._p2[None, :]
            part = np.argpartition(d2, kk - 1, axis=1)[:, :kk] if kk < self.n else np.tile(np.arange(self.n), (len(xb), 1))
            pd = np.take_along_axis(d2, part, axis=1)
            o = np.argsort(pd, axis=1, kind="stable")
            I[s:s + self._block] = np.take_along_axis(part, o, axis=1)
            # exact distances of the winners (the expanded form above loses digits)
            diff = xb[:, None, :] - self._p[I[s:s + self._block]]
            D[s:s + self._block] = np.sqrt((diff**2).sum(axis=2))
        return (D[:, 0], I[:, 0]) if k == 1 else (D, I)


BACKENDS: dict[str, type] = {
    "ckdtree": CKDTreeIndex,
    "pykdtree": PyKDTreeIndex,
    "sklearn": SklearnKDTreeIndex,
    "brute": BruteForceIndex,
    "faiss-ivf": FaissIVFIndex,
}

#: Default backend, chosen from bench/search.py (docs/benchmarks.md): pykdtree built and
#: queried 10-35 % faster than cKDTree at N = 1e3..1e6, M = 5e3..5e4, one thread each.
DEFAULT_BACKEND = "pykdtree"


class Rows(Protocol):
    """A read-only (n, dim) table whose rows are made on demand: ``rows[a:b]`` and
    ``rows[index_array]`` return float64 arrays (:class:`ddfenics.method.projection.RowView`), so
    that an index can be built block by block without a full copy of the points."""

    shape: tuple[int, int]

    def __getitem__(self, rows: slice | np.ndarray) -> np.ndarray:
        ...


class PrincipalAxes:
    """Rigid rotation of a point set onto its principal axes: x -> (x - mean) V^T.

    Distances are unchanged, so the search stays exact; but data lying near a low-dimensional
    subspace (elastic-like data in the 12-D whitened phase space lie near the 6-D subspace
    sig = C eps) become axis-aligned, which the k-d tree's axis-parallel cells prune far better
    (about 2x fewer work per query measured on DD states, bench/search.py). The mean and the
    covariance are accumulated block by block: no centred copy of the data.
    """

    def __init__(self, points: np.ndarray | Rows, block: int = BLOCK_ROWS) -> None:
        n, d = points.shape
        total = np.zeros(d)
        for s in range(0, n, block):
            total += points[s:s + block].sum(axis=0)
        self.mean = total / n
        cov = np.zeros((d, d))
        for s in range(0, n, block):
            c = points[s:s + block] - self.mean
            cov += c.T @ c
        w, v = np.linalg.eigh(cov)
        self._rot = np.ascontiguousarray(v[:, np.argsort(w)[::-1]])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.mean) @ self._rot


class RotatedIndex:
    """A neighbour index built in, and queried through, a distance-preserving rotation.

    The rotated points are written block by block into one array that the tree then holds
    (pykdtree and cKDTree keep a reference, not a copy): the only copy of the points."""

    def __init__(self, points: np.ndarray | Rows, backend: str, workers: int, block: int = BLOCK_ROWS) -> None:
        self.rotation = PrincipalAxes(points, block)
        n, d = points.shape
        rotated = np.empty((n, d))
        for s in range(0, n, block):
            rotated[s:s + block] = self.rotation(points[s:s + block])
        self._index = BACKENDS[backend](rotated, workers=workers)
        self.name = self._index.name
        self.n = self._index.n

    def query(self, x: np.ndarray, k: int = 1, bound: float = np.inf, eps: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
        return self._index.query(np.ascontiguousarray(self.rotation(x)), k=k, bound=bound, eps=eps)


#: unit round-off of float32
_U32 = 2.0**-24
#: a :class:`SinglePrecisionIndex` row not certified with this many candidates is scanned
CERTIFY_MAX_K = 256
#: rows per block of that scan
_SCAN_ROWS = 1 << 18


class SinglePrecisionIndex:
    """Exact k nearest neighbours from a tree that holds the points once, in float32.

    The points, on their principal axes (:class:`PrincipalAxes`), are rounded to float32 and
    written block by block into the one array pykdtree holds without a copy: 4 bytes a value,
    so 1e8 points of the 12-D whitened space of eq. (8) take 4.8 GB (9.6 GB in float64). The
    tree's answers are candidates: their distances are computed again in float64 from
    ``points`` (the caller's table, e.g. the whitened data made row by row,
    :class:`ddfenics.method.projection.RowView`, which costs no memory), and the order is
    certified. Asked for k, the tree returns K = k + 1 candidates; every other point lies, in
    the tree's float32 arithmetic, at least the K-th distance d_K away, hence truly at least
    d_K - e (:meth:`_error`: the rounding of both points to float32 and of the float32
    distance). A row whose k-th float64 distance is <= d_K - e is exact; the others are asked
    again with 8x the candidates, and from :data:`CERTIFY_MAX_K` on they are settled by a
    scan of all points (near-ties within about 1e-6 of the data's scale: rare).

    ``eps > 0``: pykdtree's (1 + eps)-approximate search, candidates rescored in float64 and
    not certified (the early iterations of a load step:
    :class:`~ddfenics.method.projection.DataProjection`, ``approximate``).
    """

    name = "pykdtree-f32"

    def __init__(self, points: np.ndarray | Rows, workers: int = 1, block: int = BLOCK_ROWS) -> None:
        self.rotation = PrincipalAxes(points, block)
        self.n, d = points.shape
        self._points = points
        rotated = np.empty((self.n, d), dtype=np.float32)
        rmax = 0.0
        for s in range(0, self.n, block):
            r = self.rotation(points[s:s + block])
            rotated[s:s + block] = r
            rmax = max(rmax, float(np.sqrt((r**2).sum(axis=1).max())))
        #: the largest norm of a rotated point (the scale of the coordinates' rounding)
        self.rmax = rmax
        self._tree = PyKDTreeIndex(rotated, workers=workers)

    def _error(self, scale: np.ndarray, d: np.ndarray) -> np.ndarray:
        """A bound on |float32 distance - true distance| for a query of rotated norm ``scale`` -
        rmax and distance ``d``: each point is rounded by at most u |p| (u = 2^-24), the float32
        sum of squares adds a relative 13 u to d^2, and pruning compares such sums; 16 u covers
        them, 1e-12 the float64 rotation."""
        return 16.0 * _U32 * (scale + d) + 1e-12 * scale

    def _rescore(self, x: np.ndarray, i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """float64 distances of rows ``x`` to candidates ``i`` ((m, K); n = missing), sorted."""
        found = i < self.n
        rows = self._points[np.where(found, i, 0)]
        d = np.sqrt(((x[:, None, :] - rows) ** 2).sum(axis=2))
        d[~found] = np.inf
        o = np.argsort(d, axis=1, kind="stable")
        return np.take_along_axis(d, o, axis=1), np.where(np.take_along_axis(found, o, axis=1),
                                                          np.take_along_axis(i, o, axis=1), self.n)

    def _scan(self, x: np.ndarray, xr: np.ndarray, upper: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Exact k nearest of rows ``x`` (rotated ``xr``) whose true k-th distance is at most
        ``upper``: every point whose rounded coordinates lie within upper + 2 u rmax, rescored."""
        pts = self._tree._points
        slack = 2.0 * _U32 * self.rmax + 1e-12 * (self.rmax + np.sqrt((xr**2).sum(axis=1)))
        cand: list[list[np.ndarray]] = [[] for _ in range(len(x))]
        for s in range(0, self.n, _SCAN_ROWS):
            blk = pts[s:s + _SCAN_ROWS].astype(np.float64)
            for r in range(len(x)):
                d = np.sqrt(((blk - xr[r]) ** 2).sum(axis=1))
                cand[r].append(s + np.flatnonzero(d <= upper[r] + slack[r]))
        D, I = np.full((len(x), k), np.inf), np.full((len(x), k), self.n, dtype=np.int64)
        for r, c in enumerate(cand):
            i = np.concatenate(c)
            d, i = self._rescore(x[r:r + 1], i[None, :])
            m = min(k, i.shape[1])
            D[r, :m], I[r, :m] = d[0, :m], i[0, :m]
        return D, I

    def query(self, x: np.ndarray, k: int = 1, bound: float = np.inf, eps: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
        x = np.ascontiguousarray(x, dtype=np.float64)
        kk = min(k, self.n)
        xr = self.rotation(x)
        scale = np.sqrt((xr**2).sum(axis=1)) + self.rmax
        reach = bound + float(self._error(scale.max(initial=0.0), bound)) if np.isfinite(bound) else np.inf
        D, I = np.full((len(x), k), np.inf), np.full((len(x), k), self.n, dtype=np.int64)
        todo = np.arange(len(x))
        K = kk if eps > 0 else min(kk + 1, self.n)
        while todo.size:
            if K >= CERTIFY_MAX_K and K < self.n:
                upper = D[todo, kk - 1]
                unknown = ~np.isfinite(upper)
                upper[unknown] = reach
                D[todo, :kk], I[todo, :kk] = self._scan(x[todo], xr[todo], upper, kk)
                break
            d32, i = self._tree.query(xr[todo], k=K, bound=reach, eps=eps)
            d32, i = d32.reshape(todo.size, K), i.reshape(todo.size, K)
            d, i = self._rescore(x[todo], i)
            D[todo, :kk], I[todo, :kk] = d[:, :kk], i[:, :kk]
            if eps > 0 or K == self.n:
                break
            last = d32[:, -1].astype(np.float64)
            floor = np.where(np.isfinite(last), last, reach)
            floor = floor - self._error(scale[todo], np.where(np.isfinite(floor), floor, 0.0))
            kth = d[:, kk - 1]
            ok = (kth <= floor) | (~np.isfinite(kth) & ~np.isfinite(last))
            todo = todo[~ok]
            K = min(8 * K, self.n)
        return (D[:, 0], I[:, 0]) if k == 1 else (D, I)


def build_index(points: npt.ArrayLike | Rows, backend: str = DEFAULT_BACKEND, workers: int = 1,
                rotate: bool = True, single: bool = False) -> NeighbourIndex:
    """Build an exact neighbour index of ``points`` (N, dim) with the named backend,
    by default on the principal axes of the points (:class:`PrincipalAxes`). ``points`` may
    be a :class:`Rows` table, read block by block (with ``rotate``). ``single``: the tree
    holds the points in float32 (:class:`SinglePrecisionIndex`, pykdtree; half the memory,
    the same exact answers, ``points`` kept as the reference for the float64 distances)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown search backend {backend!r}; available: {sorted(BACKENDS)}")
    table = hasattr(points, "shape") and not isinstance(points, np.ndarray)   # a Rows table
    p = points if table else np.asarray(points, dtype=np.float64)
    if len(p.shape) != 2 or p.shape[0] == 0:
        raise ValueError(f"cannot build a search index over an array of shape {tuple(p.shape)}: need (N>0, dim)")
    if single:
        if backend != "pykdtree":
            raise ValueError(f"a single-precision index is built with pykdtree, not {backend!r}")
        return SinglePrecisionIndex(p, workers)
    if rotate and p.shape[0] > p.shape[1] and backend != "brute":
        return RotatedIndex(p, backend, workers)
    return BACKENDS[backend](np.ascontiguousarray(p[0:p.shape[0]] if table else p), workers=workers)


def nearest(index: NeighbourIndex, x: np.ndarray, upper: np.ndarray | None = None, k: int = 1,
            eps: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact k nearest neighbours of each row of ``x`` ((M,) arrays for k == 1, else (M, k));
    with ``eps`` > 0, (1 + eps)-approximate ones (:meth:`NeighbourIndex.query`).

    ``upper`` (optional, (M,)): an upper bound on each row's k-th nearest distance (e.g. the
    distance to its previous assignment, for k = 1). Rows are bucketed by bound and each bucket
    is queried with its largest bound; neighbours beyond a row's bound may come back missing
    (distance inf, index ``index.n``). Rows whose nearest neighbour is missing (impossible for
    a true bound, possible for round-off) are re-queried without a bound.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    if upper is None or index.name in ("sklearn", "brute", "faiss-ivf"):
        return index.query(x, k=k, eps=eps)
    m = x.shape[0]
    d = np.empty((m, k)) if k > 1 else np.empty(m)
    i = np.empty(d.shape, dtype=np.int64)
    order = np.argsort(upper, kind="stable")
    # a bucket per _BUCKET_ROWS rows at least: for few rows the calls cost more than the pruning saves
    for chunk in np.array_split(order, max(1, min(_BOUND_BUCKETS, m // _BUCKET_ROWS))):
        if chunk.size == 0:
            continue
        b = float(upper[chunk[-1]]) * (1.0 + 1e-9) + 1e-300
        d[chunk], i[chunk] = index.query(x[chunk], k=k, bound=b, eps=eps)
    miss = (i if k == 1 else i[:, 0]) >= index.n
    if miss.any():
        d[miss], i[miss] = index.query(x[miss], k=k, eps=eps)
    return d, i
