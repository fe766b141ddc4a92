"""Local convex-combination search (locally convex data-driven computing).

The projection P_D of eq. (14) picks, for every material point, the single data point nearest
to its mechanical state z. The local convex variant replaces it by the point nearest to z of
the convex hull of z's k nearest data points (all in the whitened space of the region's
metric, where eq. 8 is Euclidean):

    y = sum_i w_i y_i,   w = argmin |z - sum_i w_i y_i|^2   over  w_i >= 0, sum_i w_i = 1.

The candidates are the k nearest data points of z *and* the data points the current material
state is made of (its support, up to k of them). Then the current state is itself a candidate
combination, the new one is never farther from z, and, with P_C optimal too, the global
distance of the plain iteration never increases (the property a single nearest point has
for free). With the k nearest alone, a point whose k-th neighbour flips between two data
points as z moves can alternate between two combinations for ever.

With a_i = y_i - z and G_ij = a_i . a_j the weights solve min_w w^T G w on the probability
simplex, a small problem per point. :func:`simplex_combination` solves all points at once
by a batched primal active-set method (Lawson-Hanson on the simplex): from a feasible start
(the current weights; the nearest neighbour alone otherwise) each round solves the equality-
constrained problem on the free set (G_FF p = 1, v = p / sum p); if v has a negative weight
it steps back to the boundary and drops the blocking weight, otherwise it frees the candidate
of most negative KKT multiplier (G w)_i - w^T G w, until none is negative. It is exact (up to
a ridge of :data:`RIDGE` max G_ii that keeps G_FF invertible when candidates are affinely
dependent, as elastic data are: they span a 6-D subspace of the 12-D phase space), one compiled loop
over the points (numba): a problem of a few candidates is too small for batched numpy to pay
(6-9x faster than the batched numpy rounds it replaces, on the band cylinder's problems;
compiled at its first call after an install, :mod:`ddfenics.jit`).

The material state of a point is then no data point: it is carried as candidates and weights
(:class:`~ddfenics.method.states.MaterialStates`); a state has moved when it changes by more than
``LocalConvex.tolerance`` times the RMS state norm (and, with ``LocalConvex.distance_fraction``
c, by more than c times the RMS local distance of eq. 8), and the iteration stops when none
moves. Warm start: the k-th nearest
distance of a query is at most its largest distance to the previous k nearest, which bounds
the k-NN tree walk exactly. This projection is for history-independent data (§2.1); the
history-dependent one interpolates admissible states the same way
(:class:`~ddfenics.method.admissible.AdmissibleProjection` with ``local_convex=LocalConvex(k)``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numba
import numpy as np

from .accelerated import checked_shift
from .metric import Metric
from .projection import DataProjection, Region
from .search import DEFAULT_BACKEND
from .states import MaterialStates


#: the ridge of the simplex problems, relative to max G_ii (:func:`_simplex_rows`). Where the
#: candidates are (nearly) affinely dependent the weights along the dependence are set by the
#: ridge alone, and round-off of the query moves them by about round-off / ridge. The parallel
#: solve differs from the serial one by round-off (1e-15), so the free energy and dissipation
#: of interpolated states parted between 1 and 2 ranks: by 1e-8 with a ridge of 1e-10, which
#: parted the inelastic workflows' summaries by 2e-9 (localise); by 1e-11 with 1e-7 and 1e-6,
#: enough for the response error of the homogeneous case (9e-5, a difference of two
#: responses) to part by 5e-10 relative and the localise case to take other steps from its
#: fourth iteration on. With 1e-5 every case of workflows/inelastic_cylinder.py --quick gives
#: the serial summary and results on 2 ranks over all its iterations (issue 37). The weights
#: are optimal to 1e-5 of max G_ii: bench/dd_vs_fe.py (k = 8, accelerated) ends at 0.0988,
#: 0.0451 and 2e-14 at N = 1e3, 1e4, 1e5 against 0.0987, 0.0450 and 2e-14 with 1e-7.
RIDGE = 1e-5

#: the ``tolerance`` for history-dependent problems (interpolated admissible states). Measured
#: on the band cylinder (coarse mesh, N = 1e4, accelerated, steps 2-5): 35, 8, 10, 7 DD
#: iterations and stress errors against FE 0.027-0.032, against 100, 52, 100, 45 iterations
#: and 0.028-0.034 with 1e-4 (a tail of a few points keeps moving by less than 1e-3).
HISTORY_TOLERANCE = 1e-3


def history_interpolation(k: int, *, shifted_candidates: float = 0.0,
                          distance_fraction: float = 0.0) -> "LocalConvex | None":
    """The interpolated admissible states of history-dependent problems from ``k`` data points
    (``LocalConvex(k, tolerance=HISTORY_TOLERANCE, shifted_candidates=..., distance_fraction=...)``),
    or None for ``k = 0`` (the nearest admissible data point): what the workflows' and
    benchmarks' ``--interpolation K`` means."""
    if k < 0:
        raise ValueError(f"the interpolation k must be >= 0, got {k}")
    if not k and (shifted_candidates or distance_fraction):
        raise ValueError("shifted_candidates and distance_fraction need interpolated states (k >= 2)")
    return LocalConvex(k, tolerance=HISTORY_TOLERANCE, shifted_candidates=shifted_candidates,
                       distance_fraction=distance_fraction) if k else None


@dataclass(frozen=True)
class LocalConvex:
    """Options of the local convex-combination search.

    k : nearest neighbours per material point (2 <= k <= 32). Elastic-like data fill a 6-D
        manifold in 3D: about 7 points are needed to surround a state, 8-12 is a good range.
    max_rounds : active-set rounds of :func:`simplex_combination` (default 4 x candidates).
    tolerance : a material state has moved when it changes by more than ``tolerance`` times
        the RMS norm of the material states (both in the metric of eq. 8); the staggered
        iteration stops when no state moves. The default 1e-4 leaves the errors against FE
        unchanged to three digits against 1e-8 (bench/variants.py box).
    distance_fraction : c >= 0. With c > 0 a state has moved only when it also changes by more
        than c times the RMS local distance d(z, y) of eq. (8) of the current iterate: the
        iteration stops once its changes are a fraction c of the distance between the
        constraint set and the data, which bounds how accurate the solution can be from these
        data (sparse data stop early, dense data keep ``tolerance``). 0 (default): off. c = 1
        on the band cylinder of bench/dd_vs_fe.py halves the DD iterations at N = 1e4 and leaves
        N = 1e5 as it was (docs/benchmarks.md); c = 2 is too loose on a coarser mesh
        (tests/test_history_convergence.py).
    shifted_candidates : 0 <= a < 2 sqrt(2). With a > 0 the k nearest admissible data points of the
        shifted point z + a J(z - y) (:func:`ddfenics.method.accelerated.shifted_state`, y the
        current iterate) join the candidates of the plain update's hull, which then reaches
        towards the solution of the step (docs/history.md); the state is still the nearest
        combination to z, so the global distance still never increases. History-dependent
        data only (:class:`~ddfenics.method.admissible.AdmissibleProjection`) and the plain update
        (``DDSolver(update="accelerated")`` refuses it: its search point is already shifted);
        0 (default): none. On plastic data a = 2 (``ddfenics.method.accelerated.HISTORY_SHIFT``)
        reaches farthest (docs/history.md: stress error against FE 0.0123 at N = 1e5 on the
        band cylinder, against 0.071 with a = 1/2).
    """

    k: int = 8
    max_rounds: int | None = None
    tolerance: float = 1e-4
    shifted_candidates: float = 0.0
    distance_fraction: float = 0.0

    def __post_init__(self) -> None:
        if not 2 <= self.k <= 32:
            raise ValueError(f"LocalConvex: k must lie in [2, 32], got {self.k}")
        if self.max_rounds is not None and self.max_rounds < 1:
            raise ValueError(f"LocalConvex: max_rounds must be >= 1, got {self.max_rounds}")
        if not 0.0 < self.tolerance < 1.0:
            raise ValueError(f"LocalConvex: tolerance must lie in (0, 1), got {self.tolerance}")
        if not (0.0 <= self.distance_fraction < np.inf):
            raise ValueError(f"LocalConvex: distance_fraction must be finite and >= 0, got {self.distance_fraction}")
        checked_shift(self.shifted_candidates, "LocalConvex: shifted_candidates", allow_zero=True)

    def radius(self, scale: Callable[[], float], distance: Callable[[], float]) -> float:
        """How far a state must change to count as moved: max(tolerance x scale, distance_fraction
        x distance), with ``scale()`` the RMS norm of the states and ``distance()`` the RMS local
        distance of the iterate (both in the metric of eq. 8; the distance is computed only with
        distance_fraction > 0)."""
        r = self.tolerance * scale()
        return max(r, self.distance_fraction * distance()) if self.distance_fraction else r


def simplex_least_squares(A: np.ndarray, valid: np.ndarray | None = None, start: np.ndarray | None = None,
                          max_rounds: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Batched min_w |sum_i w_i a_i|^2 over the simplex (w >= 0, sum w = 1).

    Parameters
    ----------
    A : (M, m, d) the vectors a_i of each problem (candidate minus query point).
    valid, start, max_rounds : as :func:`simplex_combination`.

    Returns (w (M, m), unfinished (M,) bool): :func:`simplex_combination` of the points
    a_i about the origin.
    """
    A = np.ascontiguousarray(A, dtype=float)
    M, m, d = A.shape
    return simplex_combination(A.reshape(M * m, d), np.arange(M * m).reshape(M, m), np.zeros((M, d)), valid, start,
                               max_rounds)


def simplex_combination(points: np.ndarray, cand: np.ndarray, z: np.ndarray, valid: np.ndarray | None = None,
                        start: np.ndarray | None = None, max_rounds: int | None = None, *,
                        floor: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Batched min_w |sum_i w_i y_i - z|^2 over the simplex (w >= 0, sum w = 1), y_i =
    ``points[cand[., i]]``: the nearest point to each z of the hull of its candidates.

    Parameters
    ----------
    points : (N, d) the points the candidates index (read in place, not gathered).
    cand : (M, m) each problem's candidates (indices into ``points``, also where not valid).
    z : (M, d) each problem's query point.
    valid : (M, m) bool, False for candidates never to use (missing, duplicate).
    start : (M, m) feasible starting weights (non-negative, rows summing to 1, zero where not
        valid); default all weight on column 0 (which must then be valid).
    max_rounds : active-set rounds (default 4 m); rows unfinished then keep their feasible,
        slightly suboptimal weights.
    floor : (M, m) coefficients c_i of one more linear constraint, sum_i w_i c_i >= 0 (e.g.
        c_i = D_i - D_n: the combination dissipates no less than the committed state, the
        second law of eq. 17 for an interpolated state). A start that violates it is replaced
        by the valid candidate of largest c_i; a row whose c_i are all negative is solved
        without it. Default: none.

    Returns (w (M, m), unfinished (M,) bool). One compiled loop over the rows
    (:func:`_simplex_rows`).
    """
    M, m = cand.shape
    if cand.size and (cand.min() < 0 or cand.max() >= len(points)):
        raise ValueError(f"simplex_combination: candidates must index the {len(points)} points, "
                         f"got indices {cand.min()} ... {cand.max()}")
    if z.shape != (M, points.shape[1]):
        raise ValueError(f"simplex_combination: z must be ({M}, {points.shape[1]}), got {z.shape}")
    valid = np.ones((M, m), dtype=bool) if valid is None else np.ascontiguousarray(valid, dtype=bool)
    if valid.shape != (M, m) or (start is not None and np.shape(start) != (M, m)) or \
            (floor is not None and np.shape(floor) != (M, m)):
        raise ValueError(f"simplex_combination: valid, start and floor must be ({M}, {m}) like the candidates")
    if start is None:
        if M and not valid[:, 0].all():
            raise ValueError("simplex_combination: without a start, column 0 of every problem must be valid")
        start = np.zeros((M, m))
        start[:, 0] = 1.0
    elif M and (start.min() < 0 or np.abs(start.sum(axis=1) - 1.0).max() > 1e-9 or np.any(start[~valid] != 0)):
        raise ValueError("simplex_combination: start must be non-negative weights summing to 1, zero where not valid")
    if max_rounds is not None and max_rounds < 1:
        raise ValueError(f"max_rounds must be >= 1, got {max_rounds}")
    rounds = 4 * m if max_rounds is None else int(max_rounds)
    w = np.zeros((M, m))
    unfinished = np.zeros(M, dtype=bool)
    coef = np.zeros((0, 0)) if floor is None else np.ascontiguousarray(floor, dtype=float)
    if M:
        _simplex_rows(np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(cand, dtype=np.int64),
                      np.ascontiguousarray(z, dtype=float), valid, np.ascontiguousarray(start, dtype=float), coef,
                      rounds, w, unfinished)
    return w, unfinished


@numba.njit(cache=True, nogil=True)
def _simplex_rows(points, cand, z, valid, start, coef, max_rounds, w_out, unfinished):  # pragma: no cover (compiled)
    """A primal active-set method on the simplex, row by row (see :func:`simplex_combination`):
    Lawson-Hanson, with the optional constraint c . w >= 0 (``coef`` (M, m), or empty).

    Per row, on its valid columns only, a_i = y_i - z: G = (a_i . a_j) with a ridge of
    :data:`RIDGE` max G_ii (it keeps G_FF invertible when candidates are affinely dependent) and the
    multiplier tolerance 1e-12 max G_ii. Each round solves the equality-constrained problem on
    the free set F: min x.G x with 1.x = 1, and c.x = 0 while that constraint is active
    (2 G x = l1 1 + lc c: x = (l1 G^-1 1 + lc G^-1 c) / 2, a 2 x 2 system for l1, lc). If x has a
    weight <= 0 on F, or leaves c . x < 0 while the constraint is inactive, step from w towards x
    until the first such bound is reached and make it active; otherwise accept x and release
    the most negative multiplier: the column of most negative (G x)_i - (l1 + lc c_i) / 2, or
    the constraint if lc < 0; none below -tolerance: done."""
    M, m = cand.shape
    d = points.shape[1]
    constrained = coef.shape[0] > 0
    cols = np.empty(m, dtype=np.int64)
    diff = np.empty((m, d))
    G = np.empty((m, m))
    w = np.empty(m)
    x = np.zeros(m)
    c = np.zeros(m)
    free = np.empty(m, dtype=np.bool_)
    idx = np.empty(m, dtype=np.int64)
    L = np.empty((m, m))
    u = np.empty(m)
    v = np.empty(m)
    rhs = np.empty(m)
    for row in range(M):
        n = 0
        for col in range(m):
            if valid[row, col]:
                cols[n] = col
                n += 1
        if n == 0:
            continue
        for i in range(n):
            for t in range(d):
                diff[i, t] = points[cand[row, cols[i]], t] - z[row, t]
        scale = 0.0
        for i in range(n):
            for j in range(i + 1):
                s = 0.0
                for t in range(d):
                    s += diff[i, t] * diff[j, t]
                G[i, j] = s
                G[j, i] = s
            scale = max(scale, G[i, i])
        for i in range(n):
            G[i, i] += RIDGE * scale + 1e-300
        tol = 1e-12 * scale + 1e-300
        for i in range(n):
            w[i] = start[row, cols[i]]
            free[i] = w[i] > 0.0
        use_c = constrained
        c_abs = 0.0
        if use_c:
            cw, j_max = 0.0, 0
            for i in range(n):
                c[i] = coef[row, cols[i]]
                cw += c[i] * w[i]
                c_abs = max(c_abs, abs(c[i]))
                if c[i] > c[j_max]:
                    j_max = i
            if c[j_max] < 0.0:
                use_c = False       # no feasible combination: solved without the constraint
            elif cw < 0.0:          # an infeasible start: the vertex of largest c
                for i in range(n):
                    w[i] = 0.0
                    free[i] = False
                w[j_max] = 1.0
                free[j_max] = True
        active = False
        finished = False
        for _ in range(max_rounds):
            nf = 0
            for i in range(n):
                if free[i]:
                    idx[nf] = i
                    nf += 1
            _cholesky(G, idx, nf, L)
            for a in range(nf):
                rhs[a] = 1.0
            _solve(L, nf, rhs, u)
            s11 = 0.0
            for a in range(nf):
                s11 += u[a]
            l1, lc = 2.0 / s11, 0.0
            if active:
                for a in range(nf):
                    rhs[a] = c[idx[a]]
                _solve(L, nf, rhs, v)
                s12, s22 = 0.0, 0.0
                for a in range(nf):
                    s12 += v[a]
                    s22 += c[idx[a]] * v[a]
                det = s11 * s22 - s12 * s12
                if det > 1e-12 * s11 * abs(s22):
                    l1, lc = 2.0 * s22 / det, -2.0 * s12 / det
                else:               # c constant on F: c . x = c_F >= 0 holds by itself
                    active = False
            x[:n] = 0.0
            for a in range(nf):
                x[idx[a]] = 0.5 * (l1 * u[a] + (lc * v[a] if active else 0.0))
            # the first bound (a weight, or c . x >= 0) met on the way from w to x
            alpha = 1.0
            back = False
            by_c = False
            for i in range(n):
                if free[i] and x[i] <= 0.0:
                    back = True
                    alpha = min(alpha, w[i] / max(w[i] - x[i], 1e-300))
            if use_c and not active:
                cx, cw = 0.0, 0.0
                for i in range(n):
                    cx += c[i] * x[i]
                    cw += c[i] * w[i]
                if cx < 0.0:
                    ratio = max(cw, 0.0) / max(cw - cx, 1e-300)
                    if not back or ratio < alpha:
                        by_c = True
                        alpha = ratio
                    back = True
            if back:
                for i in range(n):
                    if not free[i]:
                        w[i] = 0.0
                    elif not by_c and x[i] <= 0.0 and w[i] / max(w[i] - x[i], 1e-300) <= alpha * (1.0 + 1e-12):
                        w[i] = 0.0
                        free[i] = False
                    else:
                        w[i] = max(w[i] + alpha * (x[i] - w[i]), 0.0)
                if by_c:
                    active = True
                continue
            w[:n] = x[:n]
            best, j_best = np.inf, -1
            for i in range(n):
                if not free[i]:
                    gi = 0.0
                    for a in range(nf):
                        gi += G[i, idx[a]] * x[idx[a]]
                    gi -= 0.5 * (l1 + lc * c[i])
                    if gi < best:
                        best, j_best = gi, i
            if active and 0.5 * lc * c_abs < min(best, -tol):
                active = False
                continue
            if j_best >= 0 and best < -tol:
                free[j_best] = True
                continue
            finished = True
            break
        unfinished[row] = not finished
        total = 0.0
        for i in range(n):
            total += w[i]
        for i in range(n):
            w_out[row, cols[i]] = w[i] / total


@numba.njit(cache=True, nogil=True)
def _cholesky(G, idx, nf, L):  # pragma: no cover (compiled)
    """L L^T = G_FF with F = idx[:nf]. G_FF is a Gram matrix plus the ridge r = RIDGE max G_ii,
    so its pivots are at least r less a round-off of about nf 1e-16 max G_ii; a pivot is kept
    at least 5e-11 max_F G_ii (<= r / 2) all the same."""
    floor = 0.0
    for a in range(nf):
        floor = max(floor, G[idx[a], idx[a]])
    floor *= 5e-11
    for a in range(nf):
        for b in range(a + 1):
            s = G[idx[a], idx[b]]
            for c in range(b):
                s -= L[a, c] * L[b, c]
            if a == b:
                L[a, a] = np.sqrt(max(s, floor, 1e-300))
            else:
                L[a, b] = s / L[b, b]


@numba.njit(cache=True, nogil=True)
def _solve(L, nf, rhs, out):  # pragma: no cover (compiled)
    """out[:nf] = (L L^T)^-1 rhs[:nf] (:func:`_cholesky`): L y = rhs, then L^T out = y."""
    for a in range(nf):
        s = rhs[a]
        for c in range(a):
            s -= L[a, c] * out[c]
        out[a] = s / L[a, a]
    for a in range(nf - 1, -1, -1):
        s = out[a]
        for c in range(a + 1, nf):
            s -= L[c, a] * out[c]
        out[a] = s / L[a, a]


class LocalConvexProjection(DataProjection):
    """P_D onto the local convex hulls of the nearest data points (module docstring).

    Parameters
    ----------
    regions, point_region, backend, workers, tie_tolerance : as :class:`DataProjection`
        (its nearest-point search stays available, e.g. for an "elastic" first assignment).
    local_convex : the :class:`LocalConvex` options (``DDProblem(local_convex=...)``).
    """

    def __init__(self, regions: Sequence[Region], point_region: np.ndarray,
                 local_convex: LocalConvex | None = None, *, backend: str = DEFAULT_BACKEND, workers: int = 1,
                 tie_tolerance: float = 1e-8) -> None:
        super().__init__(regions, point_region, backend=backend, workers=workers, tie_tolerance=tie_tolerance)
        self.local_convex = local_convex or LocalConvex()
        if self.local_convex.shifted_candidates:
            raise ValueError("LocalConvex.shifted_candidates is for history-dependent data "
                             "(ddfenics.method.admissible.AdmissibleProjection); use update='accelerated' here")
        #: counters of the last search: points whose active set was cut at max_rounds
        self.stats = {"unfinished": 0}

    def moved(self, new: MaterialStates, old: MaterialStates, scale: Callable[[], float],
              distance: Callable[[], float]) -> np.ndarray:
        """Points whose state changed by more than the radius of :meth:`LocalConvex.radius`."""
        return moved_beyond(self._metric_rows, new, old, self.local_convex.radius(scale, distance))

    def project(self, eps: np.ndarray, sig: np.ndarray, current: MaterialStates | None = None,
                warm_start: bool = True, block: int = 2048) -> tuple[MaterialStates, np.ndarray, np.ndarray]:
        """The nearest convex combination, to each (eps, sig), of its k nearest data points and
        the support of the ``current`` state (module docstring). Returns (states, distance from
        (eps, sig) to them, no tie moves). ``block``: rows processed together."""
        if current is None:
            current = self.from_index(self.project_point(eps, sig))
        M, k = eps.shape[0], self.local_convex.k
        # the current support, heaviest first, at most k points: candidates and the start
        order = np.argsort(-current.weights, axis=1, kind="stable")[:, :k]
        sup = np.take_along_axis(current.neighbours, order, axis=1)
        sup_w = np.take_along_axis(current.weights, order, axis=1)
        sup_w /= sup_w.sum(axis=1, keepdims=True)
        m = k + sup.shape[1]
        nb = np.zeros((M, m), dtype=np.int64)
        wt = np.zeros((M, m))
        eps_s = np.empty((M, self.ncomp))
        sig_s = np.empty((M, self.ncomp))
        dist = np.empty(M)
        bounded = warm_start and current.neighbours.shape[1] >= k
        unfinished = 0
        for r, (reg, sel) in enumerate(zip(self.regions, self._members)):
            zr, n = self._z[r], len(self.regions[r].dataset)
            z = reg.metric.whiten(eps[sel], sig[sel])
            blocks = [slice(b, b + block) for b in range(0, sel.size, block)]
            upper = None
            if bounded:   # the k-th nearest distance is at most the farthest of the last k nearest
                prev = current.neighbours[sel, :k]
                upper = np.concatenate([np.sqrt(((zr[prev[b]] - z[b, None, :]) ** 2).sum(axis=2)).max(axis=1)
                                        for b in blocks] or [np.zeros(0)])
            near = self._nearest(r, z, upper, k=k)[1].reshape(sel.size, k) if sel.size else np.zeros((0, k), int)
            for b in blocks:
                rows = sel[b]
                c, w, dist[rows], cut = self._weights(zr, n, z[b], near[b], sup[rows], sup_w[rows])
                nb[rows], wt[rows] = c, w
                eps_s[rows] = np.einsum("mk,mkc->mc", w, reg.dataset.strain[c])
                sig_s[rows] = np.einsum("mk,mkc->mc", w, reg.dataset.stress[c])
                unfinished += int(cut.sum())
        self.stats = {"unfinished": unfinished}
        return MaterialStates(nb, wt, eps_s, sig_s), dist, np.zeros(M, dtype=bool)

    def project_point(self, eps: np.ndarray, sig: np.ndarray) -> np.ndarray:
        """The nearest data point of every (eps, sig) (eq. 14), as data indices."""
        return DataProjection.project(self, eps, sig)[0].index

    def _weights(self, zr: np.ndarray, n: int, z: np.ndarray, near: np.ndarray, sup: np.ndarray, sup_w: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Candidates (nearest, then support), optimal weights, distances and unfinished rows
        of one block (``n``: the missing index of ``_nearest``)."""
        near_ok = near < n
        near = np.where(near_ok, near, near[:, :1])
        same = (sup[:, :, None] == near[:, None, :]) & near_ok[:, None, :]
        dup = same.any(axis=2)
        start = np.concatenate([(sup_w[:, :, None] * same).sum(axis=1), np.where(dup, 0.0, sup_w)], axis=1)
        cand = np.concatenate([near, sup], axis=1)
        valid = np.concatenate([near_ok, (sup_w > 0) & ~dup], axis=1)
        A = zr[cand] - z[:, None, :]
        w, cut = simplex_least_squares(A, valid, start, self.local_convex.max_rounds)
        d = np.sqrt((np.einsum("mk,mkd->md", w, A) ** 2).sum(axis=1))
        return cand, w, d, cut


def moved_beyond(rows: Sequence[tuple[Metric, slice | np.ndarray]], new: MaterialStates, old: MaterialStates,
                 radius: float) -> np.ndarray:
    """Points whose material state moved farther than ``radius`` in the metric of eq. (8);
    ``rows``: the points of each metric (:func:`~ddfenics.method.metric.metric_rows`)."""
    out = np.empty(new.eps.shape[0], dtype=bool)
    for m, sel in rows:
        out[sel] = m.local_distance_sq(new.eps[sel], new.sig[sel], old.eps[sel], old.sig[sel]) > radius**2
    return out
