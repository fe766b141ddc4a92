"""History-dependent data: the admissible set and the constrained projection (paper §2.2).

Every data point carries its free energy A and dissipation D (eq. 15-16), and every material
point keeps its *current material state* y_n = (eps_n, sig_n, A_n, D_n): the state it was
assigned at the last converged load step. At the next step only data states y' reachable
from y_n are admissible (eq. 17). With

    d_eps = eps' - eps_n,   W = (sig_n + sig')/2 . d_eps   (mid-point stress power, eq. 16),
    dA = A' - A_n,   dD = D' - D_n,   r = dD - (W - dA),

and an energy scale s (below), the rules implemented (:class:`Admissibility`) are

* ``mode="balance"`` (default): dD >= -tau_D s - s_0  and  |r| <= tau_E s + e_0. The second law
  (dissipation never decreases) and the discrete energy balance of eq. (16): the data
  point's own dissipation increment must be the one the transition would dissipate. This is
  what tells loading, unloading and reloading apart: unloading along a loading path would
  lower D; a jump to another path with a different history breaks the balance.
* ``mode="second_law"`` (the relaxation of Fig. 2): dD >= -tau_D s - s_0  and  W - dA >= -tau_E s - e_0.

The energy scale. ``scale="transition"``: s = |W| + |dA| + |dD| + s_0, the energy the
transition moves; ``scale="state"``: s also includes |A_n| + |D_n|, the energy the current
state holds; ``scale="dissipation"``: s = |W - dA| + |dD| + s_0, the dissipation the
transition involves, so that the balance holds to tau_E of the dissipation itself, however
much elastic energy the transition moves. The default (``scale=None``) is the projection's
(:data:`DEFAULT_SCALES`): "dissipation" for the nearest admissible data point,
"transition" for interpolated states; direct calls of the rule take "dissipation".
Which one is right depends on how a state is represented (docs/history.md). With the
transition scale an elastic transition (W = dA) to another path's state of higher D is
admissible while dD <= tau_E (|W| + |dA|): a nearest-point assignment whose own path is not
in the data unloads onto neighbouring paths of higher D (the cyclic benchmark's block, 30 %
of the paths: D grows by 2.2 % of FE's while FE unloads elastically, 0.64 % with the
dissipation scale). A
nearest-point assignment represents a point's history by a data history near it, and between
two neighbouring histories A and D differ by the representation error, which grows with the
energy accumulated: on the band cylinder with every Gauss point's own path in the data
(bench/dd_vs_fe.py, N = 1e5), the transition to a point's *own* path misses the balance by
0.8-1.0 x the transition scale (median) but by 0.5-0.8 % of the state scale, so the
transition scale locks nearest-point assignments on the path taken at the first step.
Interpolated states (``local_convex=LocalConvex(k)``) carry interpolated energies, and the
transition scale suits them: on the same cylinder (coarse mesh, N = 1e4, five steps) the
stress error against FE ends at 0.030 against 0.032 with the state scale, and in the
homogeneous triaxial case of workflows/inelastic_cylinder.py the state scale admits
transitions between paths of different histories (response error 0.034 after 3 iterations,
against 0.0037 with the transition scale).
s_0 = 1e-12 x the energy scale of the data set keeps the test meaningful for transitions
that do not move. In the second law it stands for the round-off of D: data made from the FE
paths of another partition differ by 1e-15 relative, which puts a data point of the current
state's D (a mirror-symmetric path) on either side of D_n, and tau_D s (1e-21 there) decided
whether it was admissible (issue 37). e_0 = 1e-10 (|A_n| + |A'| + |W|)
(:data:`BALANCE_ROUND_OFF`) is the round-off of the balance: an elastic transition balances
exactly, so its residual is the data's round-off, which the dissipation scale alone held to
tau_E s_0 and the partition's round-off decided. Staying at the current state
(d_eps = dA = dD = 0) is always admissible.

Paths. With ``follow_paths=True`` (default) the states further along a path through the
current state (the same path id at a later step, or any path through a state equal to it:
every path that starts at the consolidated state, for a point still there) are admissible
too: the material passed through them, and eq. (16) holds along the path summed over its
increments, whereas the mid-point rule over several increments at once (a DD step coarser
than the data, across the onset of yield) can miss the balance.

Two projections onto the admissible set (:class:`AdmissibleProjection`):

* the nearest admissible data point (``local_convex=None``): eq. (14) over eq. (17).
  Staying and the next few states of the own path are tried first (always admissible); the
  ``k0`` nearest candidates nearer than the best of them come from the k-d tree and are
  filtered by admissibility in one vectorised pass (then 4 ``k0`` for the points none of them
  answered whose admissible sets are large, :data:`LARGE_LIST`). A point for which none qualified while
  nearer data may remain has its admissible set listed for the rest of the step, and is
  searched in its list (:mod:`ddfenics.method.admissible_sets`): exact, with no cap
  (``stats["listed"]`` counts the points searched so; where the lists are full, the tree's
  candidates widen x4 up to ``k_max``, and the points still without an admissible one have
  the data within their bound scanned in distance order, ``stats["scanned"]``). On the cyclic benchmark's band at 30 %
  of the paths, 3-20 % of the data are admissible from a point; the widening tree search that
  this replaces (x4 candidates per round, up to ``k_max``) spent 40 % of the DD time in its
  wider rounds, proving the nearest admissible state among inadmissible ones, and left 1 043
  point-searches capped, unproven. The admissible set of a point does not change within a
  load step, so a point whose search from q0 in this step found its nearest admissible state
  at d1 and the next one at least d2 away keeps it, untied, while its query stays within
  about (d2 - d1) / 2 of q0 (the screening of :class:`~ddfenics.method.projection.DataProjection`,
  ``stats["proven"]``, from either of the point's last two searches,
  :mod:`ddfenics.method.screening`: a third of the point-searches of the band at 30 % on the
  paper mesh with the last search alone; the block's unload-reload at 30 % has 10 % fewer
  tree queries with two, the same iterates).
  The sets are listed by one compiled loop over blocks of points and states
  (:func:`_admissible_block`: 2 ns a transition, against 21 ns for the gathered candidates of
  the tree; the listing took 5.4 of the 12.6 s of that case's searches before).
* the nearest convex combination of admissible data points (``local_convex=LocalConvex(k)``,
  ``DDProblem(..., local_convex=LocalConvex(k))``; with the accelerated update it is the
  configuration whose error falls as the data grow, docs/history.md): the candidates are the k nearest
  admissible data points, the successors along their paths of the points the current state
  is made of, and the current iterate's support; the weights solve the simplex least-squares
  problem of :mod:`ddfenics.method.convex`, and the material state carries the combined free energy
  and dissipation. Within a load step the admissible set does not change, so every point
  keeps its admissible candidates and is searched again only when they no longer prove its k
  nearest (``screening``, :mod:`ddfenics.method.candidates`; exact). The next load step starts from
  the same combination of the successors (:meth:`AdmissibleProjection.predict`): the
  interpolated path. With discrete path data a
  nearest-point assignment can only follow data paths, so its error is the spacing of the
  paths; interpolated states follow the path between them, and the error falls as the
  paths refine (docs/history.md).

The prediction of a load step (:meth:`AdmissibleProjection.predict`) is the next state of
each point's path. A point at a state that several paths share (the consolidated state at
the first step) has no history to choose among them: all such points of a region start from
the same successor, the one nearest to their mean mechanical state, and the iteration then lets
each point find its own. (Starting each from its own nearest successor, or staying, leaves
the weaker band of the cylinder at the consolidated state: docs/history.md.) This holds for
the nearest-point projection only. Interpolated states start from the successors of their
support, with the same weights, even at a shared state: the combination search leaves that
start at once, and the shared start slows it (band cylinder, coarse mesh, N = 1e5, first
step: 91 DD iterations and stress error 0.0037 against FE, against 189 and 0.017 with it).
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numba
import numpy as np
from scipy.spatial import cKDTree

from .accelerated import shifted_state
from .admissible_sets import LIST_BLOCK, AdmissibleSets
from .candidates import CandidateLists
from .convex import LocalConvex, moved_beyond, simplex_combination
from .projection import GAP_REACH, GAP_REACH_CAP, ROUND_OFF_TIE, DataProjection, Region
from .search import DEFAULT_BACKEND
from .states import MaterialStates, StateKey, same_state_radius

#: The counters of the widening candidate search (``stats`` of the projections): search rounds,
#: rows searched again with more candidates, rows left at ``k_max``.
WIDENING_COUNTERS = ("rounds", "widened", "capped")
#: the listing size above which a point the tree's ``k0`` candidates do not answer is searched
#: by a second round of 4 ``k0`` first (and listed only if that does not answer it either):
#: the states its admissible set would list (those of D at least its floor). A listed set is
#: listed once a step, but searched at every iteration in time that grows with its size: on the
#: cyclic benchmark's band with perturbed copies of every path (x4, 311 296 data points, the
#: floors near 0 at the first steps) the second round halves the DD time (DD/FE 3.1 -> 1.7); at
#: 30 % of the paths (22 000 states), where every point is listed, it took 18-24 % longer
LARGE_LIST = 1 << 16
#: the round-off of the dissipation of an interpolated state, relative to the largest |D| of its
#: region's data, that the second law of the next combination allows it (D >= D_n - this). D_n
#: is a combination itself: where every candidate has the D of the committed support (an
#: elastic step), round-off put all of them below D_n, the constraint was dropped as infeasible
#: and D fell (a 2-rank cyclic run: by 1e-4 of the largest D). Below the 1e-12 within which
#: the polish and the benchmarks count no decrease (:meth:`VertexProjection.keeps_second_law`)
COMBINED_D_ROUND_OFF = 1e-13
#: the round-off of the energy balance of a transition, relative to the free energies of its
#: two states and its stress power (|A_n| + |A| + |W|), that the rule allows the balance on top
#: of tau_E s. An elastic transition balances exactly in exact arithmetic (the mid-point rule is
#: exact for a quadratic A), so its residual is the round-off of the data, and with the
#: dissipation scale s = |W - dA| + |dD| + s_0 it was held to tau_E s_0, 3e-14 on the cyclic
#: benchmark's block: a committed peak state revisited after an elastic loop carries its first
#: visit's values, 2.5e-13 of A from the revisit (FE round-off), and the transition from it to an
#: elastic state of another path had a residual of -3.147e-14 against a bound of 3.160e-14, which
#: the data of a 2-rank run put on the other side (issue 37: the run parted at step 13). Far above
#: the data's round-off (1e-15 to 1e-12 relative), far below any balance tau_E judges
BALANCE_ROUND_OFF = 1e-10
#: candidates a listed admissible set answers with (the nearest and its ties, :class:`AdmissibleSets`)
LISTED_CANDIDATES = 4
#: the nearest of a scanned point's data within its bound the rule decides first (then 4x as
#: many, until one is admissible: :meth:`AdmissibleProjection._scan`)
SCAN_CANDIDATES = 64

ADMISSIBILITY_MODES = ("balance", "second_law")
ENERGY_SCALES = ("transition", "state", "dissipation")
#: the energy scale an :class:`Admissibility` with ``scale=None`` takes, per projection
#: (module docstring): the nearest admissible data point, interpolated states
DEFAULT_SCALES = {"nearest": "dissipation", "interpolated": "transition"}


@dataclass(frozen=True)
class Admissibility:
    """The admissible set of eq. (17); see the module docstring for the inequalities.

    mode : "balance" (eq. 16 within tau_E) or "second_law" (its relaxation, Fig. 2).
    follow_paths : states later on a path through the current state are admissible.
    energy_tolerance : tau_E, relative to the energy scale s.
    dissipation_tolerance : tau_D, relative to s.
    scale : "transition", "state" or "dissipation": what s includes; None (default): the
        projection's (:data:`DEFAULT_SCALES`; module docstring).
    """

    mode: str = "balance"
    follow_paths: bool = True
    energy_tolerance: float = 5e-2
    dissipation_tolerance: float = 1e-9
    scale: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in ADMISSIBILITY_MODES:
            raise ValueError(f"admissibility mode must be one of {ADMISSIBILITY_MODES}, got {self.mode!r}")
        if self.scale is not None and self.scale not in ENERGY_SCALES:
            raise ValueError(f"admissibility scale must be None or one of {ENERGY_SCALES}, got {self.scale!r}")
        if not (self.energy_tolerance >= 0 and self.dissipation_tolerance >= 0):
            raise ValueError("admissibility tolerances must be non-negative")

    def for_projection(self, interpolated: bool) -> "Admissibility":
        """This rule with its energy scale resolved for a projection onto interpolated states
        or onto data points (:data:`DEFAULT_SCALES`, where ``scale`` is None)."""
        if self.scale is not None:
            return self
        return replace(self, scale=DEFAULT_SCALES["interpolated" if interpolated else "nearest"])

    def balance_residual(self, eps_n: np.ndarray, sig_n: np.ndarray, A_n: np.ndarray, D_n: np.ndarray,
                         eps: np.ndarray, sig: np.ndarray, A: np.ndarray, D: np.ndarray,
                         s0: float = 0.0) -> np.ndarray:
        """The relative residual r / s of the discrete energy balance (eq. 16) of the
        transitions from the current states to the candidates: "balance" admits
        ``|r / s| <= tau_E``. Broadcasting as :meth:`admissible`; the terms are those of
        the rule (:func:`_admissible_rows`)."""
        shape, rows = self._broadcast(eps_n, sig_n, A_n, D_n, eps, sig, A, D)
        out = np.empty((math.prod(shape), 1))
        self._decide(*rows, s0, residual=out)
        return out.reshape(shape)

    def admissible(self, eps_n: np.ndarray, sig_n: np.ndarray, A_n: np.ndarray, D_n: np.ndarray,
                   eps: np.ndarray, sig: np.ndarray, A: np.ndarray, D: np.ndarray, s0: float) -> np.ndarray:
        """Broadcasting test: current states (..., ncomp)/(...), candidates (..., ncomp)/(...).
        The transitions are broadcast to rows and decided by the same compiled loop as
        :meth:`admissible_candidates`."""
        shape, rows = self._broadcast(eps_n, sig_n, A_n, D_n, eps, sig, A, D)
        return self._decide(*rows, s0).reshape(shape)

    @staticmethod
    def _broadcast(eps_n, sig_n, A_n, D_n, eps, sig, A, D) -> tuple[tuple[int, ...], tuple[np.ndarray, ...]]:
        """The transitions of broadcast current states and candidates as rows: the broadcast
        shape, and (eps_n, sig_n, A_n, D_n, eps, sig, A, D, cand) for the compiled loops (row i
        against candidate row i)."""
        eps_n, sig_n, eps, sig = (np.asarray(x, dtype=float) for x in (eps_n, sig_n, eps, sig))
        shape = np.broadcast_shapes(eps_n.shape[:-1], sig_n.shape[:-1], np.shape(A_n), np.shape(D_n),
                                    eps.shape[:-1], sig.shape[:-1], np.shape(A), np.shape(D))
        vec = (eps.shape[-1],)
        n = math.prod(shape)

        def rows(x, tail=()):
            return np.broadcast_to(x, shape + tail).reshape((n,) + tail)   # made contiguous floats by _decide

        return shape, (
            rows(eps_n, vec), rows(sig_n, vec), rows(A_n), rows(D_n), rows(eps, vec), rows(sig, vec), rows(A), rows(D),
            np.arange(n).reshape(n, 1))

    def admissible_candidates(self, eps_n: np.ndarray, sig_n: np.ndarray, A_n: np.ndarray, D_n: np.ndarray,
                              dataset, cand: np.ndarray, s0: float, *, combined: bool = False) -> np.ndarray:
        """(n, k) :meth:`admissible` of the data points ``cand`` (n, k) of ``dataset`` from
        the current states (eps_n, sig_n (n, ncomp); A_n, D_n (n,)), without gathering the
        candidates' states. ``combined``: the candidates of a convex combination, whose own
        dissipation is held to D >= D_n (:func:`ddfenics.method.convex.simplex_combination`'s
        ``floor``); a candidate may then fall short of D_n by tau_E s, the balance's tolerance,
        instead of tau_D s (the committed D of an interpolated state carries the interpolation
        error of its support)."""
        if cand.size and (cand.min() < 0 or cand.max() >= len(dataset)):
            raise ValueError(f"admissible_candidates: candidates must index the {len(dataset)} data points, "
                             f"got indices {cand.min()} ... {cand.max()}")
        if cand.size and not (eps_n.shape[0] == sig_n.shape[0] == len(A_n) == len(D_n) == cand.shape[0]):
            raise ValueError("admissible_candidates: one current state per row of the candidates")
        return self._decide(eps_n, sig_n, A_n, D_n, dataset.strain, dataset.stress, dataset.free_energy,
                            dataset.dissipation, cand, s0, combined=combined)

    def admissible_block(self, eps_n: np.ndarray, sig_n: np.ndarray, A_n: np.ndarray, D_n: np.ndarray,
                         columns: "StateColumns", s0: float, start: int = 0) -> np.ndarray:
        """(n, m - start) :meth:`admissible` of the data states ``start:`` of ``columns``
        (:class:`StateColumns`, m states) from every current state (eps_n, sig_n (n, ncomp);
        A_n, D_n (n,)): the candidates shared by all rows, as when an admissible set is listed
        (one compiled loop over the block, :func:`_admissible_block`; the same rule as
        :meth:`admissible_candidates`)."""
        if not 0 <= start <= columns.index.size:
            raise ValueError(f"admissible_block: start {start} outside the {columns.index.size} states")
        out = np.empty((len(A_n), columns.index.size - start), dtype=bool)
        if out.size:
            c = (np.ascontiguousarray(x, dtype=float) for x in (eps_n, sig_n, A_n, D_n))
            _admissible_block(*c, columns.strain_t, columns.stress_t, columns.free_energy, columns.dissipation,
                              int(start), float(s0), self.energy_tolerance, self.dissipation_tolerance,
                              self.mode == "balance", ENERGY_SCALES.index(self.scale or DEFAULT_SCALES["nearest"]), out)
        return out

    def _decide(self, eps_n, sig_n, A_n, D_n, strain, stress, A, D, cand: np.ndarray, s0: float,
                residual: np.ndarray | None = None, *, combined: bool = False) -> np.ndarray:
        """(n, k): the rule for the transitions from row i of the current states to the
        candidate rows ``cand[i]`` of (strain, stress, A, D) (:func:`_admissible_rows`), and
        their r / s into ``residual`` (n, k) if given."""
        out = np.empty(cand.shape, dtype=bool)
        if cand.size:
            c = (np.ascontiguousarray(x, dtype=float) for x in (eps_n, sig_n, A_n, D_n, strain, stress, A, D))
            _admissible_rows(*c, np.ascontiguousarray(cand, dtype=np.int64), float(s0), self.energy_tolerance,
                             max(self.dissipation_tolerance, self.energy_tolerance) if combined else
                             self.dissipation_tolerance, self.mode == "balance",
                             ENERGY_SCALES.index(self.scale or DEFAULT_SCALES["nearest"]), out,
                             np.empty((0, 0)) if residual is None else residual)
        return out


@numba.njit(cache=True, nogil=True)
def _within_rows(z, points, states, bound, counts, found, d_found):  # pragma: no cover (compiled)
    """Per query row q of ``z``, the ``states`` whose whitened ``points`` lie within its
    ``bound``, nearest first, and their distances: ``found[q, :counts[q]]``,
    ``d_found[q, :counts[q]]``."""
    dim = z.shape[1]
    for q in range(z.shape[0]):
        limit = bound[q] * bound[q]
        n = 0
        for c in range(states.size):
            j = states[c]
            s = 0.0
            for t in range(dim):
                diff = z[q, t] - points[j, t]
                s += diff * diff
                if s > limit:
                    break
            if s <= limit:
                found[q, n] = j
                d_found[q, n] = np.sqrt(s)
                n += 1
        order = np.argsort(d_found[q, :n], kind="mergesort")
        found[q, :n] = found[q, :n][order]
        d_found[q, :n] = d_found[q, :n][order]
        counts[q] = n


@numba.njit(cache=True, nogil=True)
def _row_distances(z, points, index, out):  # pragma: no cover (compiled)
    """out[q, c] = |z[q] - points[index[q, c]]| (whitened: eq. 8)."""
    dim = z.shape[1]
    for q in range(index.shape[0]):
        for c in range(index.shape[1]):
            j = index[q, c]
            s = 0.0
            for t in range(dim):
                diff = z[q, t] - points[j, t]
                s += diff * diff
            out[q, c] = np.sqrt(s)


@numba.njit(cache=True, nogil=True)
def _pairs_within(key, a, b, limit, out):  # pragma: no cover (compiled)
    """out[i] = |key[a[i]] - key[b[i]]|^2 <= limit."""
    dim = key.shape[1]
    for i in range(a.size):
        s = 0.0
        for t in range(dim):
            diff = key[a[i], t] - key[b[i], t]
            s += diff * diff
        out[i] = s <= limit


@numba.njit(cache=True, nogil=True)
def _largest_fall(D, path):  # pragma: no cover (compiled)
    """The largest fall of D below its running maximum along a path (data sorted by path and
    step)."""
    fall, top = 0.0, -np.inf
    for i in range(D.size):
        if i == 0 or path[i] != path[i - 1]:
            top = D[i]
        top = max(top, D[i])
        fall = max(fall, top - D[i])
    return fall


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _transition(W, dA, dD, A_n, D_n, s0, tau_E, tau_D, balance, scale):  # pragma: no cover (compiled)
    """The rule of :class:`Admissibility` for one transition, from the terms of eq. (16): the
    mid-point stress power W, dA and dD, and the energy scale s (``scale``: its index in
    ENERGY_SCALES; module docstring). Returns (admissible, r / s = (dD - (W - dA)) / s)."""
    if scale == 2:     # "dissipation"
        s = abs(W - dA) + abs(dD) + s0
    else:              # "transition", "state"
        s = abs(W) + abs(dA) + abs(dD) + s0
        if scale == 1:
            s = s + abs(A_n) + abs(D_n)
    ok = dD >= -tau_D * s - s0   # a D lower by round-off (s0) is not a decrease
    e0 = BALANCE_ROUND_OFF * (abs(A_n) + abs(A_n + dA) + abs(W))   # the balance's round-off
    if balance:
        ok = ok and abs(dD - (W - dA)) <= tau_E * s + e0
    else:
        ok = ok and W - dA >= -tau_E * s - e0
    return ok, (dD - (W - dA)) / s


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _admissible_rows(eps_n, sig_n, A_n, D_n, strain, stress, A, D, cand, s0, tau_E, tau_D, balance, scale,
                     out, residual):  # pragma: no cover (compiled)
    """The rule (:func:`_transition`), transition by transition from current state ``row``
    to data row ``j = cand[row, c]`` into ``out``, and, if ``residual`` is not empty, r / s
    into it (:meth:`Admissibility.balance_residual`; nan where s = 0)."""
    n, k = cand.shape
    ncomp = eps_n.shape[1]
    want_residual = residual.size > 0
    for row in range(n):
        for c in range(k):
            j = cand[row, c]
            W = 0.0
            for t in range(ncomp):
                W += (sig_n[row, t] + stress[j, t]) * (strain[j, t] - eps_n[row, t])
            ok, rs = _transition(0.5 * W, A[j] - A_n[row], D[j] - D_n[row], A_n[row], D_n[row], s0, tau_E, tau_D,
                                 balance, scale)
            out[row, c] = ok
            if want_residual:
                residual[row, c] = rs


#: columns of a tile of :func:`_admissible_block` (their 2 ncomp + 2 columns fit the L1 cache)
BLOCK_TILE = 256


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _admissible_block(eps_n, sig_n, A_n, D_n, strain_t, stress_t, A, D, start, s0, tau_E, tau_D, balance, scale, out
                      ):  # pragma: no cover (compiled)
    """The rule (:func:`_transition`) from every current state ``row`` to every one of the
    candidates ``start:`` of a block given by columns (``strain_t``, ``stress_t``: (ncomp, m);
    ``A``, ``D``: (m,)), into ``out`` (n, m - start): the stress power accumulated component by
    component over the contiguous columns, so that the loops run on vector registers, a tile of
    :data:`BLOCK_TILE` columns for all rows at a time, so that the columns are read from the
    cache (the listing of admissible sets, :meth:`Admissibility.admissible_block`)."""
    n, w = out.shape
    ncomp = strain_t.shape[0]
    W = np.empty(BLOCK_TILE)
    for c0 in range(0, w, BLOCK_TILE):
        width = min(BLOCK_TILE, w - c0)
        first = start + c0
        A_c, D_c = A[first:first + width], D[first:first + width]
        for row in range(n):
            W[:width] = 0.0
            for t in range(ncomp):
                e, sg = eps_n[row, t], sig_n[row, t]
                strain_c, stress_c = strain_t[t, first:first + width], stress_t[t, first:first + width]
                for c in range(width):
                    W[c] += (sg + stress_c[c]) * (strain_c[c] - e)
            a_n, d_n = A_n[row], D_n[row]
            out_c = out[row, c0:c0 + width]
            for c in range(width):
                out_c[c] = _transition(0.5 * W[c], A_c[c] - a_n, D_c[c] - d_n, a_n, d_n, s0, tau_E, tau_D, balance,
                                       scale)[0]


@numba.njit(cache=True, nogil=True)
def _path_followers(support, weights, cand_path, cand_step, path_id, step, window, group, shared, keys, first_step,
                    last_step, n_paths, out):  # pragma: no cover (compiled)
    """:meth:`AdmissibleProjection._on_paths_of_support`, point by point: candidate j (its path
    and step ``cand_path``, ``cand_step``, (n, k)) follows support point c if it has c's path
    at a step from c's up to the end of c's window (``window``: :func:`_window_ends`), or,
    where c's state is shared, if j's path passes through that state (``keys``: sorted
    group * n_paths + path) at a step no later than j's and j lies within the window of that
    passage (``first_step`` ... ``last_step``)."""
    n, k = cand_path.shape
    for row in range(n):
        for col in range(support.shape[1]):
            if weights[row, col] <= 0.0:
                continue
            c = support[row, col]
            p_c, s_c, w_c = path_id[c], step[c], window[c]
            through = shared[c] and keys.size > 0
            for t in range(k):
                if out[row, t]:
                    continue
                p, s = cand_path[row, t], cand_step[row, t]
                if p == p_c and s_c <= s <= w_c:
                    out[row, t] = True
                elif through:
                    key = group[c] * n_paths + p
                    pos = min(np.searchsorted(keys, key), keys.size - 1)
                    out[row, t] = keys[pos] == key and first_step[pos] <= s <= last_step[pos]


@numba.njit(cache=True, nogil=True)
def _block_followers(support, weights, path_t, step_t, path_id, step, window, group, shared, keys, first_step,
                     last_step, n_paths, out):  # pragma: no cover (compiled)
    """:func:`_path_followers` for a block of candidates shared by every row (their paths and
    steps ``path_t``, ``step_t``, (m,)): the passages of the paths through a shared state (the
    entries of its group in ``keys``) are spread once over per-path arrays (first and last step;
    empty: first > last), so that each candidate costs a lookup instead of a binary search.
    Rows sorted by the group of their support fill them once per group."""
    n, m = out.shape
    lo = np.ones(n_paths, dtype=np.int64)
    hi = np.zeros(n_paths, dtype=np.int64)
    filled, a, b = -1, 0, 0
    for row in range(n):
        for col in range(support.shape[1]):
            if weights[row, col] <= 0.0:
                continue
            c = support[row, col]
            p_c, s_c, w_c = path_id[c], step[c], window[c]
            if shared[c] and keys.size > 0:
                g = group[c]
                if g != filled:
                    for e in range(a, b):
                        lo[keys[e] - filled * n_paths], hi[keys[e] - filled * n_paths] = 1, 0
                    a, b = np.searchsorted(keys, g * n_paths), np.searchsorted(keys, (g + 1) * n_paths)
                    for e in range(a, b):
                        lo[keys[e] - g * n_paths], hi[keys[e] - g * n_paths] = first_step[e], last_step[e]
                    filled = g
                for t in range(m):
                    p, s = path_t[t], step_t[t]
                    out[row, t] |= (p == p_c and s_c <= s <= w_c) or (lo[p] <= s <= hi[p])
            else:
                for t in range(m):
                    out[row, t] |= path_t[t] == p_c and s_c <= step_t[t] <= w_c


def _successors(ds) -> np.ndarray:
    """For every data point, the index of the next step of its path (itself at a path's end)."""
    order = np.lexsort((ds.step, ds.path_id))
    nxt = np.arange(len(ds))
    same = ds.path_id[order[1:]] == ds.path_id[order[:-1]]
    nxt[order[:-1][same]] = order[1:][same]
    return nxt


def _window_ends(ds, C: np.ndarray) -> np.ndarray:
    """For every data point, the last step of its path that the material reaches from it
    without a reversal of the loading: the end of the monotone stretch that the path's next
    increment starts (its own step at a path's end).

    Increment k of a path is eps_k - eps_{k-1}; increment k reverses the loading when
    (eps_k - eps_{k-1}) . C (eps_{k-1} - eps_{k-2}) < 0 (the metric's energy product). From
    step s the path continues with increment s + 1 up to the state before the next reversing
    increment: the states of an unloading that follows are reachable from the peak, those of
    the reloading after it are not (they lie beyond a closed or open loop of the path).
    """
    order = np.lexsort((ds.step, ds.path_id))
    pid = ds.path_id[order]
    inc = np.diff(ds.strain[order], axis=0)                      # increment ending at row i + 1
    within = pid[1:] == pid[:-1]                                 # rows i, i + 1 on one path
    turn = np.zeros(len(order), dtype=bool)                      # the increment into row i reverses
    if len(order) > 2:
        prod = np.einsum("ij,jk,ik->i", inc[1:], C, inc[:-1])
        turn[2:] = within[1:] & within[:-1] & (prod < 0)
    # stretch id of the increment into every row: a new one at every path start and reversal
    sid = np.cumsum(np.concatenate([[True], ~within]) | turn) - 1
    last = np.zeros(sid[-1] + 1 if len(order) else 0, dtype=np.int64)
    np.maximum.at(last, sid, np.arange(len(order)))
    end_row = np.arange(len(order))
    nxt = np.flatnonzero(within)                                # rows followed by a row of their path
    end_row[nxt] = last[sid[nxt + 1]]
    out = np.empty(len(ds), dtype=np.int64)
    out[order] = ds.step[order][end_row]
    return out


#: data points of one path whose states agree within this fraction of the RMS state-key norm
#: (:mod:`ddfenics.method.states`) and whose dissipation is the same are two visits of one state (the
#: peak before and after a closed elastic loop): :meth:`AdmissibleProjection.advance` labels a
#: state with the visit that continues its own history
VISIT_TOLERANCE = 1e-6


def _revisits(ds, key, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (a, b), both ways and sorted by a, of data points of the same path whose state
    keys lie within ``radius`` and whose dissipation agrees (to 1e-12 of the largest): the
    visits of one state by one path. Candidates are the runs of one path whose dissipation
    agrees (sorted by path and D; where D changes by more than the tolerance between
    neighbours no pair can straddle it), compared pairwise; runs longer than
    :data:`REVISIT_RUN` (long elastic stretches) go to one k-d tree over the keys with the path
    id as an extra coordinate that keeps the paths apart."""
    n = len(ds)
    none = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if n < 2 or radius <= 0:
        return none
    tol = 1e-12 * max(np.abs(ds.dissipation).max(), 1e-300)
    order = np.lexsort((ds.dissipation, ds.path_id))
    pid, D = ds.path_id[order], ds.dissipation[order]
    new_run = np.concatenate([[True], (pid[1:] != pid[:-1]) | (np.diff(D) > tol)])
    run = np.cumsum(new_run) - 1
    size = np.bincount(run)
    long_rows = order[size[run] > REVISIT_RUN]
    pairs = [_pairs_by_tree(ds, key, radius, long_rows)] if long_rows.size else []
    starts = np.flatnonzero(new_run)
    for length in range(2, min(int(size.max(initial=0)), REVISIT_RUN) + 1):
        first = starts[size == length]
        if first.size == 0:
            continue
        i, j = np.triu_indices(length, 1)
        a, b = order[first[:, None] + i], order[first[:, None] + j]
        pairs.append(np.column_stack([a.ravel(), b.ravel()]))
    if not pairs:
        return none
    pairs = np.concatenate(pairs)
    a, b = pairs[:, 0], pairs[:, 1]
    keep = (np.abs(ds.dissipation[a] - ds.dissipation[b]) <= tol) & (ds.path_id[a] == ds.path_id[b])
    a, b = a[keep], b[keep]
    keep = np.empty(a.size, dtype=bool)
    _pairs_within(np.ascontiguousarray(key, dtype=float), a.astype(np.int64), b.astype(np.int64), radius**2, keep)
    a, b = a[keep], b[keep]
    a, b = np.concatenate([a, b]).astype(np.int64), np.concatenate([b, a]).astype(np.int64)
    order = np.lexsort((b, a))
    return a[order], b[order]


#: runs of one path and one dissipation longer than this are searched for revisits by a tree
REVISIT_RUN = 32


def _pairs_by_tree(ds, key, radius: float, rows: np.ndarray) -> np.ndarray:
    """Candidate pairs (m, 2) among data points ``rows``: keys within ``radius``, one k-d tree
    over the keys with the path id as an extra coordinate that keeps the paths apart."""
    k = np.column_stack([key[rows], ds.path_id[rows] * (4.0 * radius)])
    pairs = cKDTree(k).query_pairs(radius, output_type="ndarray")
    return rows[pairs] if pairs.size else np.zeros((0, 2), np.int64)



@dataclass(frozen=True)
class StateColumns:
    """Data states ``index`` of a data set as contiguous columns: strain and stress (ncomp, m),
    free energy, dissipation, path and step (m,), for the block loops of the listing
    (:meth:`Admissibility.admissible_block`), and the whitened points (m, 2 ncomp) if given."""

    index: np.ndarray
    strain_t: np.ndarray
    stress_t: np.ndarray
    free_energy: np.ndarray
    dissipation: np.ndarray
    path_id: np.ndarray
    step: np.ndarray
    z: np.ndarray | None = None

    @classmethod
    def of(cls, dataset, index: np.ndarray, z: np.ndarray | None = None) -> "StateColumns":
        """The columns of the data points ``index`` of ``dataset`` (``z``: their whitened points)."""
        index = np.ascontiguousarray(index, dtype=np.int64)
        return cls(index, np.ascontiguousarray(dataset.strain[index].T), np.ascontiguousarray(dataset.stress[index].T),
                   np.ascontiguousarray(dataset.free_energy[index], dtype=float),
                   np.ascontiguousarray(dataset.dissipation[index], dtype=float),
                   np.ascontiguousarray(dataset.path_id[index], dtype=np.int64),
                   np.ascontiguousarray(dataset.step[index], dtype=np.int64), None if z is None else np.ascontiguousarray(z))


class _PathEntries(NamedTuple):
    """Where the paths of a data set pass through states that several data points share."""

    keys: np.ndarray        #: sorted ``group * n_paths + path_id`` of every (shared state, path)
    first_step: np.ndarray  #: the first step of that path at that state
    last_step: np.ndarray   #: the end of the window of that first passage (:func:`_window_ends`)
    n_paths: int            #: the number of paths
    shared: np.ndarray      #: per data point, whether its state is shared


def _path_entries(ds, group: np.ndarray, window: np.ndarray) -> _PathEntries:
    """The :class:`_PathEntries` of data set ``ds`` whose data points have the state groups
    ``group`` (the first data point of the same state) and the windows ``window``."""
    n_paths = int(ds.path_id.max()) + 1 if len(ds) else 1
    _, inverse, counts = np.unique(group, return_inverse=True, return_counts=True)
    shared = counts[inverse] > 1
    multi = np.flatnonzero(shared)
    if multi.size == 0:
        none = np.zeros(0, np.int64)
        return _PathEntries(none, none, none, n_paths, shared)
    key = group[multi] * n_paths + ds.path_id[multi]
    order = np.lexsort((ds.step[multi], key))
    key, step, end = key[order], ds.step[multi][order], window[multi][order]
    first = np.concatenate([[True], key[1:] != key[:-1]])
    return _PathEntries(key[first], step[first], end[first], n_paths, shared)


class _GroupMembers(NamedTuple):
    """The data points of every state group (:func:`row_groups`), for the prediction at
    shared states: ``order[start[g]:start[g + 1]]`` are the members of the g-th group in data
    order; ``choice`` per data point, whether the paths through its state move on to two
    distinct states or more (else a point there has no successor to choose)."""

    groups: np.ndarray      #: the sorted distinct groups
    order: np.ndarray
    start: np.ndarray
    choice: np.ndarray


class AdmissibleProjection(DataProjection):
    """The projection onto the admissible data set D_{e,k+1} of eq. (17).

    Parameters
    ----------
    regions, point_region : as :class:`DataProjection`.
    initial_state : (M,) region-local data indices of the initial material state of every
        point (e.g. the consolidated state every response path starts from).
    rule : the :class:`Admissibility` rule.
    local_convex : None (the nearest admissible data point) or a
        :class:`~ddfenics.method.convex.LocalConvex` (the nearest convex combination of admissible
        data points; module docstring).
    backend, workers, tie_tolerance : as :class:`DataProjection`.
    k0 : candidates of the k-d tree's first round of the nearest-point search (a point none of
        them answers has its admissible set listed, after a second round of 4 k0 where that
        set is large: :data:`LARGE_LIST`).
    k_max : the widest candidate list of the widening search of interpolated states.
    lookahead : the next ``lookahead`` states of the own path are tried first (nearest-point
        search); the nearest of them (or staying) bounds the tree search.
    screening : search only the points whose last search of the load step does not prove the
        answer (exact, the same states). Nearest admissible point: the gap to the
        second-nearest admissible state and the triangle inequality, as
        :meth:`DataProjection._proven`; with interpolation, every point keeps its admissible
        candidates between the iterations of a load step and is searched when its list no
        longer proves its k nearest admissible data points (:mod:`ddfenics.method.candidates`).
    comm : the communicator of the material points (an mpi4py communicator; None: one
        process). The prediction at shared states (:meth:`predict`) takes its means over all
        ranks, so that the answer does not depend on the partition.
    """

    def __init__(self, regions: Sequence[Region], point_region: np.ndarray, initial_state: np.ndarray,
                 rule: Admissibility | None = None, local_convex: LocalConvex | None = None, *,
                 backend: str = DEFAULT_BACKEND, workers: int = 1, tie_tolerance: float = 1e-8, k0: int = 4,
                 k_max: int = 1024, lookahead: int = 4, screening: bool = True, comm: Any = None) -> None:
        for r in regions:
            if not r.dataset.has_history:
                raise ValueError(f"region {r.name!r}: history-dependent DD needs data with free energy and "
                                 "dissipation (MaterialDataSet.free_energy / .dissipation)")
        if local_convex is not None and not isinstance(local_convex, LocalConvex):
            raise TypeError(f"local_convex must be None or a ddfenics.LocalConvex, got {type(local_convex).__name__}")
        super().__init__(regions, point_region, backend=backend, workers=workers, tie_tolerance=tie_tolerance,
                         screening=screening)
        self.rule = (rule or Admissibility()).for_projection(local_convex is not None)
        self.local_convex = local_convex
        self.comm = comm
        if not 2 <= k0 <= k_max:
            raise ValueError(f"need 2 <= k0 <= k_max, got k0={k0}, k_max={k_max}")
        self.k0, self.k_max = int(k0), int(k_max)
        if lookahead < 0:
            raise ValueError(f"lookahead must be >= 0, got {lookahead}")
        self.lookahead = int(lookahead)
        self._next = [_successors(r.dataset) for r in self.regions]
        #: per region and data point: the last step of its path reachable without a reversal
        self._window = [_window_ends(r.dataset, r.metric.C) for r in self.regions]
        self._entries = [_path_entries(r.dataset, g, w) for r, g, w in zip(self.regions, self._group, self._window)]
        self._group_members = [self._members_of_groups(r) for r in range(len(self.regions))]
        #: per region: the revisits of a state by its path (:func:`_revisits`)
        # the state keys made once (the revisits read them for many pairs)
        keys = [self._keys(i)[0:len(r.dataset)] for i, r in enumerate(self.regions)]
        self._visits = [_revisits(r.dataset, k, same_state_radius(k, VISIT_TOLERANCE))
                        for r, k in zip(self.regions, keys)]
        #: per region: the largest |D| of its data (the scale of the round-off of D)
        self._d_max = [max(float(np.abs(r.dataset.dissipation).max(initial=0.0)), 1e-300) for r in self.regions]
        self._s0 = [1e-12 * max(np.abs(r.dataset.free_energy).max(), d_max) for r, d_max in zip(self.regions, self._d_max)]
        #: per region: the distinct states by increasing D, their D, and the slack below D_n
        #: within which the second law can admit one (None: D falls along a path, no filter)
        self._by_dissipation = [self._dissipation_order(r) for r in range(len(self.regions))]
        self._whitened_tables()
        self._commit(self.from_index(self._checked_index(initial_state)))
        #: counters of the last projection: candidate rounds, widened and capped points
        self.stats = {"rounds": 0, "widened": 0, "capped": 0}
        #: per (region, query): the candidate lists of the interpolated search (screening)
        self._lists: dict[tuple[int, int], CandidateLists] = {}
        #: the share of all material points (all ranks) that the last :meth:`predict` started
        #: from a state several paths share (0 with interpolated states: they start from their support)
        self.shared_start = 0.0
        #: per metric scale, this projection under the scaled metric (:meth:`softened`)
        self._softened: dict[float, AdmissibleProjection] = {}

    # ------------------------------------------------------------------ states and paths
    def _members_of_groups(self, r: int) -> _GroupMembers:
        """The :class:`_GroupMembers` of region ``r``: a group has a choice if the successors
        of its members that move away from its state (:meth:`distinct`, as
        :meth:`_shared_starts` filters them) hold two distinct states or more (the successors
        a prediction considers are a subset of them). Where they are one state (twin paths of
        mirror-symmetric points, a peak its own path revisits) each point moves on along its
        own path, to that same state."""
        group, nxt = self._group[r], self._next[r]
        groups, inverse = np.unique(group, return_inverse=True)
        order = np.argsort(inverse, kind="stable")
        start = np.searchsorted(inverse[order], np.arange(groups.size + 1))
        moving = np.flatnonzero(self.distinct(r, nxt, group))
        # per group, its first moving successor; a choice where another one is a distinct state
        first = np.full(groups.size, -1, dtype=np.int64)
        first[inverse[moving[::-1]]] = nxt[moving[::-1]]
        other = self.distinct(r, nxt[moving], first[inverse[moving]])
        choice = np.zeros(groups.size, dtype=bool)
        choice[inverse[moving[other]]] = True
        return _GroupMembers(groups, order, start, choice[inverse])

    def _key_of(self, region: Region) -> StateKey:
        """Two data points are the same material state if (eps, sig, A, D) agree."""
        return StateKey.of(region.dataset, region.metric)

    def _key_distance_sq(self, r: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ds, e = self.regions[r].dataset, self._state_key[r].energy_scale
        dA = ds.free_energy[a] - ds.free_energy[b]
        dD = ds.dissipation[a] - ds.dissipation[b]
        return super()._key_distance_sq(r, a, b) + (dA**2 + dD**2) / e

    def _checked_index(self, index: np.ndarray) -> np.ndarray:
        idx = np.asarray(index, dtype=np.int64)
        if idx.shape != self.point_region.shape:
            raise ValueError(f"initial_state must have one data index per material point ({self.point_region.size})")
        for r, sel in zip(self.regions, self._members):
            if sel.size and (idx[sel].min() < 0 or idx[sel].max() >= len(r.dataset)):
                raise ValueError(f"initial_state out of range for region {r.name!r}")
        return idx.copy()

    def energies(self, states: MaterialStates) -> tuple[np.ndarray, np.ndarray]:
        """Free energy and dissipation of material states (combined with their weights)."""
        M = states.eps.shape[0]
        A, D = np.empty(M), np.empty(M)
        for r, sel in zip(self.regions, self._members):
            A[sel] = states.combine(r.dataset.free_energy, sel)
            D[sel] = states.combine(r.dataset.dissipation, sel)
        return A, D

    def _on_paths_of_support(self, r: int, support: np.ndarray, weights: np.ndarray, cand: np.ndarray,
                             out: np.ndarray) -> None:
        """Set ``out`` (n, k) where data point ``cand`` lies further along a path that passes
        through (a state equal to) a data point of the point's support (``support`` with
        ``weights`` > 0, (n, width)): its own path, or any path through a duplicate of it
        (e.g. every path starting at the consolidated state). One compiled loop
        (:func:`_path_followers`)."""
        ds = self.regions[r].dataset
        keys, first_step, last_step, n_paths, shared = self._entries[r]
        _path_followers(np.ascontiguousarray(support), np.ascontiguousarray(weights),
                        np.require(ds.path_id[cand], np.int64, ["C", "W"]), np.require(ds.step[cand], np.int64, ["C", "W"]),
                        ds.path_id, ds.step, self._window[r], self._group[r], shared, keys, first_step, last_step,
                        n_paths, out)

    def _reachable(self, r: int, sel: np.ndarray, cand: np.ndarray, combined: bool) -> np.ndarray:
        """(n, k) admissibility of candidate data points ``cand`` from the committed states of
        the points ``sel`` of region ``r`` (eq. 17, and the paths through their support);
        ``combined``: as candidates of a convex combination
        (:meth:`Admissibility.admissible_candidates`)."""
        committed, (A, D) = self.current, self._current_energies
        ok = self.rule.admissible_candidates(committed.eps[sel], committed.sig[sel], A[sel], D[sel],
                                             self.regions[r].dataset, cand, self._s0[r], combined=combined)
        if self.rule.follow_paths:
            self._on_paths_of_support(r, committed.neighbours[sel], committed.weights[sel], cand, ok)
        return ok

    def _reachable_block(self, r: int, sel: np.ndarray, start: int) -> np.ndarray:
        """(n, m) :meth:`_reachable` of every one of the states ``start:`` of the region's
        state table (:meth:`_state_table`, m of them) from every committed state of the points
        ``sel`` (:meth:`Admissibility.admissible_block`)."""
        committed, (A, D) = self.current, self._current_energies
        table = self._tables[r]
        ok = self.rule.admissible_block(committed.eps[sel], committed.sig[sel], A[sel], D[sel], table, self._s0[r],
                                        start)
        if self.rule.follow_paths:
            # the paths through a support do not depend on the point: once per distinct support
            # (at the first steps every point is at the consolidated state, shared by every path)
            support = np.where(committed.weights[sel] > 0, committed.neighbours[sel], -1)
            distinct, inverse = np.unique(support, axis=0, return_inverse=True)
            order = np.argsort(self._group[r][np.maximum(distinct[:, 0], 0)], kind="stable")   # groups together
            follows = np.zeros((distinct.shape[0], ok.shape[1]), dtype=bool)
            ds = self.regions[r].dataset
            keys, first_step, last_step, n_paths, shared = self._entries[r]
            _block_followers(np.ascontiguousarray(np.maximum(distinct[order], 0)),
                             np.ascontiguousarray((distinct[order] >= 0).astype(float)), table.path_id[start:],
                             table.step[start:], ds.path_id, ds.step, self._window[r], self._group[r], shared, keys,
                             first_step, last_step, n_paths, follows)
            rows = np.empty_like(order)
            rows[order] = np.arange(order.size)
            ok |= follows[rows[inverse.ravel()]]
        return ok

    # ------------------------------------------------------------------ the interface
    def advance(self, states: MaterialStates) -> None:
        """Commit the material states of a converged load step as the current states (the
        admissible set changes: the candidate lists are dropped). A data point of a state that
        its path visits more than once (the peak before and after a closed elastic loop) is
        labelled with the visit that continues the committed history (:meth:`_continued`)."""
        self._commit(MaterialStates(self._continued(states.neighbours, states.weights), states.weights.copy(),
                                    states.eps.copy(), states.sig.copy()))
        self._forget_lists()

    def _forget_lists(self) -> None:
        """Drop the candidate lists and the listed admissible sets (the admissible sets changed)."""
        for lists in self._lists.values():
            lists.clear()
        for sets in self._sets:
            sets.clear()

    def softened(self, scale: float) -> "AdmissibleProjection":
        """This projection under the metric ``scale`` C of every region (eq. 8; the same data,
        rule and options), committed to this one's current states: the admissible sets are
        the same (eq. 16-17 do not involve C), the nearest admissible state is that of the
        scaled distance d^2 = 1/2 (scale de.C de + ds.C^-1 ds / scale). C is a numerical
        parameter of the method (paper §2.1): where the data hold the solution it is a fixed
        point under every C, but the staggered iteration takes another way to it, and stops at
        other spurious fixed points (:class:`~ddfenics.solve.solver.DDSolver`, crowded steps).
        Made at the first call for a scale and kept: its own whitened data, search trees and
        lists (as much memory again as those of this projection), this projection's paths and
        groups of equal states. Collective."""
        scale = float(scale)
        if not (scale > 0.0 and np.isfinite(scale)):
            raise ValueError(f"the metric scale must be a positive number, got {scale}")
        twin = self._softened.get(scale)
        if twin is None:
            twin = copy.copy(self)
            twin._scaled_metric(scale)
            self._softened[scale] = twin
        twin._commit(self.current)
        twin._forget_lists()
        return twin

    def _whitened_tables(self) -> None:
        """Make what this projection derives from the whitened data points: the points
        themselves kept in memory (the search, the candidate lists and the hulls read them many
        times per iteration: made on demand they cost a tenth of the DD time; 8 x 2 ncomp bytes
        per data point, 9.6 MB for 1e5 points in 3D: history data sets are small, every point
        stands for a step of a response path), the state tables of the listing and the empty
        listed admissible sets."""
        self._z = [z[0:len(z)] for z in self._z]
        #: per region: the listed admissible sets of its points for the step (nearest-point search)
        self._sets = [AdmissibleSets(sel.size, 2 * self.ncomp) for sel in self._members]
        #: per region: the distinct states by increasing D, as columns (the listing's blocks)
        self._tables = [self._state_table(r) for r in range(len(self.regions))]

    def _scaled_metric(self, scale: float) -> None:
        super()._scaled_metric(scale)
        # the paths, windows, successors, revisits and the dissipation order stay (no metric in them)
        self._whitened_tables()
        # the copy's own containers, not the original's
        self._lists = {}
        self._softened = {}
        self.shared_start = 0.0
        self.stats = {"rounds": 0, "widened": 0, "capped": 0}

    def _continued(self, neighbours: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """``neighbours`` with every data point that has other visits on its path (the same
        state, :func:`_revisits`) replaced by the visit that continues the committed history:
        the earliest one at or after the step of a committed support point on that path. The
        two visits are one state (same strain, stress, A and D); which one a point holds
        decides its successor (the unloading after the first visit of a peak, the loading on
        past it after the second) and the window of its path (:func:`_window_ends`)."""
        out = neighbours.copy()
        old_nb, old_w = self.current.neighbours, self.current.weights
        for r, sel in enumerate(self._members):
            a, b = self._visits[r]
            if a.size == 0 or sel.size == 0:
                continue
            ds = self.regions[r].dataset
            rows, cols = np.nonzero(np.isin(out[sel], a) & (weights[sel] > 0))
            for i, c in zip(rows.tolist(), cols.tolist()):
                j = out[sel[i], c]
                lo, hi = np.searchsorted(a, [j, j + 1])
                visits = np.concatenate([[j], b[lo:hi]])
                mine = old_nb[sel[i]][(old_w[sel[i]] > 0) & (ds.path_id[old_nb[sel[i]]] == ds.path_id[j])]
                if mine.size == 0:
                    continue
                later = visits[ds.step[visits] >= ds.step[mine].min()]
                if later.size:
                    out[sel[i], c] = later[np.argmin(ds.step[later])]
        return out

    def _commit(self, states: MaterialStates) -> None:
        """Make ``states`` the committed ones, with their free energy and dissipation (read by
        every search round of the next load step)."""
        #: the committed material states (the initial state until the first advance)
        self.current = states
        self._current_energies = self.energies(states)
        self._screen.forget()   # the admissible sets change: nothing the screening learnt holds

    def successor(self, index: np.ndarray) -> np.ndarray:
        """The next state on each point's own data path (the same state at a path's end)."""
        out = np.asarray(index, dtype=np.int64).copy()
        for r, sel in enumerate(self._members):
            out[sel] = self._next[r][out[sel]]
        return out

    def predict(self, states: MaterialStates,
                mechanical: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None) -> MaterialStates:
        """The start of the next load step: every data point of the committed ``states`` moved
        on to the next state of its path, with the same weights (the interpolated path). With
        the nearest-point projection, points at a state that several paths share start, per
        region, from the successor nearest to their mean mechanical state ``mechanical()``
        (module docstring); :attr:`shared_start` is then their share of all points. Collective."""
        nb = states.neighbours.copy()
        for r, sel in enumerate(self._members):
            nb[sel] = self._next[r][nb[sel]]
        shared = self._shared_starts(states, mechanical) if self.local_convex is None else []
        for rows, j in shared:
            nb[rows] = j
        counts = np.array([sum(rows.size for rows, _ in shared), self.point_region.shape[0]], dtype=float)
        if self.comm is not None and self.comm.size > 1:
            counts = self.comm.allreduce(counts)
        self.shared_start = float(counts[0] / max(counts[1], 1.0))
        eps = np.empty_like(states.eps)
        sig = np.empty_like(states.sig)
        out = MaterialStates(nb, states.weights.copy(), eps, sig)
        for r, sel in zip(self.regions, self._members):
            eps[sel] = out.combine(r.dataset.strain, sel)
            sig[sel] = out.combine(r.dataset.stress, sel)
        return out

    def _shared_starts(self, states: MaterialStates, mechanical) -> list[tuple[np.ndarray, int]]:
        """(rows, successor) for the points whose state is one data point that several paths
        share: all of them, per region, state and step, start from the successor nearest to
        their mean mechanical state (over all ranks; of successors tied within
        ``tie_tolerance``, the lowest data index). The successors are those of the visits that
        continue a point's history: on every path of the state, its earliest visit at or after
        the committed step (a path that comes back to the state later, after a closed loop,
        continues from the later visit only once it is there, :meth:`_continued`). Collective:
        ``mechanical()`` is called on every rank if any rank holds such a point."""
        if not states.single or mechanical is None:
            return []
        comm = self.comm
        # per region with such points: (region, successors, their key, local rows, their key, keys)
        found = []
        for r, sel in enumerate(self._members):
            ds, g = self.regions[r].dataset, self._group[r]
            committed = states.neighbours[sel, 0]
            # a state whose paths all move on to one state (twin paths, a peak revisited by its
            # own path after a closed loop) leaves no successor to choose
            shared = self._entries[r].shared[committed] & self._group_members[r].choice[committed]
            # a (state group, step) key as one number, ordered as the pairs are
            span = int(ds.step.max(initial=0)) + 1
            codes = g[committed[shared]] * span + ds.step[committed[shared]]
            keys = np.unique(codes)
            if comm is not None and comm.size > 1:
                keys = np.unique(np.concatenate([keys, *comm.allgather(keys)]))
            if keys.size == 0:
                continue
            succ, owner = self._successor_sets(r, keys // span, keys % span)
            choice = np.bincount(owner, minlength=keys.size) >= 2
            keys, renumber = keys[choice], np.cumsum(choice) - 1
            if keys.size == 0:
                continue
            keep = choice[owner]
            succ, owner = succ[keep], renumber[owner[keep]]
            at = np.minimum(np.searchsorted(keys, codes), keys.size - 1)
            mine = keys[at] == codes
            found.append((r, succ, owner, sel[shared][mine], at[mine], keys.size))
        if not found:
            return []
        z_mech = mechanical()
        sums = np.zeros((sum(f[-1] for f in found), 2 * self.ncomp + 1))
        offset = 0
        for r, _, _, rows, key_of_row, n_keys in found:
            part = sums[offset:offset + n_keys]
            np.add.at(part[:, :-1], key_of_row, self.regions[r].metric.whiten(z_mech[0][rows], z_mech[1][rows]))
            part[:, -1] = np.bincount(key_of_row, minlength=n_keys)
            offset += n_keys
        if comm is not None and comm.size > 1:
            sums = comm.allreduce(sums)
        out = []
        offset = 0
        for r, succ, owner, rows, key_of_row, n_keys in found:
            part = sums[offset:offset + n_keys]
            offset += n_keys
            mean = part[owner, :-1] / part[owner, -1:]
            d = np.sqrt(((self._z[r][succ] - mean) ** 2).sum(axis=1))
            first = np.flatnonzero(np.concatenate([[True], owner[1:] != owner[:-1]]))
            d_min = np.minimum.reduceat(d, first)
            # ties (within tie_tolerance, e.g. mirror-symmetric successors about a symmetric
            # mean) go to the lowest data index (successors are sorted per key), not to round-off
            tied = np.flatnonzero(d <= d_min[owner] * (1.0 + self.tie_tolerance) + 1e-300)
            chosen = succ[tied[np.unique(owner[tied], return_index=True)[1]]]
            order = np.argsort(key_of_row, kind="stable")
            keys_here, starts = np.unique(key_of_row[order], return_index=True)
            for k, part_rows in zip(keys_here, np.split(rows[order], starts[1:])):
                out.append((part_rows, int(chosen[k])))
        return out

    def _successor_sets(self, r: int, groups: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For every key (state group ``groups[k]`` at step ``steps[k]``) of region ``r``, the
        successors of the visits that continue a history there: on every path through the
        state, its earliest visit at or after the step, moved on by one step, if that is
        another state. Returns (successors, key) sorted by key and data index."""
        ds, members_of = self.regions[r].dataset, self._group_members[r]
        at = np.searchsorted(members_of.groups, groups)
        lo, size = members_of.start[at], members_of.start[at + 1] - members_of.start[at]
        owner = np.repeat(np.arange(groups.size), size)
        members = members_of.order[np.arange(size.sum()) - np.repeat(np.cumsum(size) - size - lo, size)]
        keep = ds.step[members] >= steps[owner]
        members, owner = members[keep], owner[keep]
        # per key and path, the earliest such visit
        order = np.lexsort((ds.step[members], ds.path_id[members], owner))
        members, owner = members[order], owner[order]
        path = ds.path_id[members]
        first = np.concatenate([[True], (owner[1:] != owner[:-1]) | (path[1:] != path[:-1])])
        succ, owner = self._next[r][members[first]], owner[first]
        order = np.lexsort((succ, owner))
        succ, owner = succ[order], owner[order]
        unique = np.concatenate([[True], (owner[1:] != owner[:-1]) | (succ[1:] != succ[:-1])])
        succ, owner = succ[unique], owner[unique]
        moving = self.distinct(r, succ, groups[owner])
        return succ[moving], owner[moving]

    def moved(self, new: MaterialStates, old: MaterialStates, scale: Callable[[], float],
              distance: Callable[[], float]) -> np.ndarray:
        if self.local_convex is None:
            return self.changed(new.index, old.index)
        return moved_beyond(self._metric_rows, new, old, self.local_convex.radius(scale, distance))

    def project(self, eps: np.ndarray, sig: np.ndarray, current: MaterialStates | None = None,
                warm_start: bool = True) -> tuple[MaterialStates, np.ndarray, np.ndarray]:
        """Nearest *admissible* material state of every material point (eq. 14 on eq. 17):
        a data point, or with ``local_convex`` a convex combination of admissible data
        points. ``current``: the current iterate (its data points lose ties, and with
        interpolation they are candidates and the start of the weights)."""
        if self.local_convex is None:
            return self._point_states(eps, sig, current)
        return self._nearest_combination(eps, sig, self.current if current is None else current)

    def _point_states(self, eps: np.ndarray, sig: np.ndarray, current: MaterialStates | None
                      ) -> tuple[MaterialStates, np.ndarray, np.ndarray]:
        """The nearest admissible data points as material states (states, distances, tie moves)."""
        idx, dist, tie = self._nearest_point(eps, sig, None if current is None else current.index)
        return self.from_index(idx), dist, tie

    def vertices(self) -> "VertexProjection | None":
        """With interpolated states, the nearest admissible data points of the same admissible
        sets (:class:`VertexProjection`); None for the nearest-point projection itself."""
        return None if self.local_convex is None else VertexProjection(self)

    # ------------------------------------------------------------------ the widening candidate search
    def _widening_search(self, r: int, sel: np.ndarray, z: np.ndarray, k: int,
                         take: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray],
                         bound: np.ndarray | None = None, *, combined: bool) -> np.ndarray:
        """The k nearest data points of the queries ``z`` of the points ``sel`` of region ``r``
        (nearer than ``bound``, if given), with their admissibility from the committed states, handed
        to ``take(todo, d, i, adm)`` (rows ``todo`` of ``sel``; distances, data indices and
        valid-and-admissible masks, (n, k)), which consumes them and returns the rows that
        need more candidates. Those rows are searched again with 4k candidates, up to
        ``k_max``; rows that still need more when every candidate was seen are done. Returns
        the counters of :data:`WIDENING_COUNTERS`."""
        N, n_distinct = len(self.regions[r].dataset), self._rep[r].size
        todo = np.arange(sel.size)
        rounds = widened = capped = 0
        while todo.size:
            rounds += 1
            b = None if bound is None else bound[todo]
            d, i = self._nearest(r, z[todo], b, k=k)
            d, i = d.reshape(todo.size, -1), i.reshape(todo.size, -1)
            valid = (i < N) if b is None else (i < N) & (d <= b[:, None])
            ic = np.minimum(i, N - 1)
            adm = self._reachable(r, sel[todo], ic, combined) & valid
            more = take(todo, d, ic, adm) & valid[:, -1] & (k < n_distinct)   # nearer candidates may remain unseen
            if k >= self.k_max:
                capped += int(more.sum())
                break
            todo = todo[more]
            widened += todo.size
            k = min(4 * k, n_distinct, self.k_max)
        return np.array([rounds, widened, capped])

    # ------------------------------------------------------------------ nearest admissible point
    def _nearest_point(self, eps: np.ndarray, sig: np.ndarray, previous: np.ndarray | None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        M = eps.shape[0]
        cur_all = self.current.index
        idx = cur_all.copy()
        dist = np.empty(M)
        tie_move = np.zeros(M, dtype=bool)
        counts = np.zeros(6, dtype=np.int64)
        for r, (reg, sel) in enumerate(zip(self.regions, self._members)):
            if sel.size == 0:
                continue
            n_distinct = self._rep[r].size
            z = reg.metric.whiten(eps[sel], sig[sel])
            cur = cur_all[sel]
            # staying, or moving on along the own path: always admissible; the nearest of these
            # bounds the tree search (only nearer candidates can win)
            own = [cur]
            if self.rule.follow_paths:   # within the window of the own path (no reversal)
                end, step = self._window[r][cur], reg.dataset.step
                for _ in range(self.lookahead):
                    nxt = self._next[r][own[-1]]
                    own.append(np.where(step[nxt] <= end, nxt, own[-1]))
            own = np.stack(own, axis=1)
            d_own = np.empty(own.shape)
            _row_distances(z, self._z[r], own, d_own)
            j = np.argmin(d_own, axis=1)
            rows_all = np.arange(sel.size)
            idx[sel] = own[rows_all, j]
            d_best = d_own[rows_all, j]
            # an own state at round-off distance (1e-12 of the state norm): no distinct data point
            # can be nearer, and the tree search is skipped (the steps where the data hold the
            # solution: one iteration each, the search its whole cost)
            search = d_best > 1e-3 * self._same[r]
            if self.screening:
                # the points whose last search of the step proves the answer (triangle
                # inequality, DataProjection._proven; the admissible set is the step's): not searched
                proven = np.flatnonzero(search)
                keep, first = self._proven(r, sel[proven], z[proven])
                proven = proven[keep]
                idx[sel[proven]] = first
                search[proven] = False
                counts[5] += proven.size
            sel_s, pos = sel[search], np.flatnonzero(search)
            prev = (cur if previous is None else previous[sel])[search]
            bound = d_best[search] * (1.0 + 1e-9) + 1e-300
            z_s = z[search]
            # the search reaches a little past the bound (GAP_REACH times the query's last step):
            # far enough to see the second-nearest admissible state of a point about to settle
            # (own[.] at the bound is admissible: the answer is the same)
            horizon = bound
            gap = np.zeros(sel_s.size)   # a lower bound of the second-nearest admissible state's distance
            if self.screening:
                step_z = np.nan_to_num(np.sqrt(((z_s - self._seen[sel_s]) ** 2).sum(axis=1)), nan=0.0)
                horizon = bound + np.minimum(GAP_REACH * step_z, GAP_REACH_CAP * bound)

            # admissible data points as near as round-off (:data:`ROUND_OFF_TIE`; the same strain and
            # stress on two paths of different dissipation, a coarse and a fine step to one state)
            # are equally near, whatever the round-off of the partition's solve (issue 37)
            z_norm = np.sqrt((z_s ** 2).sum(axis=1))

            def lowest(adm, d, ic, col, level):
                """Per row, of the admissible columns as near as column ``col`` to round-off
                (within ``level`` of it, ROUND_OFF_TIE), the one of the lowest data index."""
                at = np.arange(len(col))
                alike = adm & (d <= (d[at, col] + level)[:, None])
                return np.argmin(np.where(alike, ic, np.iinfo(np.int64).max), axis=1)

            def take(todo, d, ic, adm, unseen=None):
                """The nearest admissible candidate (of candidates as near as round-off, the lowest
                data index; ties: not the previous one); more where none. ``unseen``: per row, a
                lower bound of the distance of the states not among the candidates (the gap to
                the second-nearest admissible state is kept for the screening)."""
                has = adm.any(axis=1)
                rows = np.flatnonzero(has)
                nearest = np.argmax(adm, axis=1)[rows]
                level = ROUND_OFF_TIE * (z_norm[todo[rows]] + d[rows, nearest])
                first = lowest(adm[rows], d[rows], ic[rows], nearest, level)
                pick = first.copy()
                if self.tie_tolerance > 0 and rows.size:
                    # ties: leave the previous assignment for an equally near admissible state;
                    # only rows with another admissible candidate within the tie tolerance (or
                    # round-off, at distances of round-off) can tie
                    d1 = d[rows, first]
                    reach = d1 * (1 + self.tie_tolerance) + level
                    near = adm[rows] & (d[rows] <= reach[:, None])
                    near[np.arange(rows.size), first] = False
                    t = np.flatnonzero(near.any(axis=1))
                    tie = np.zeros(rows.size, dtype=bool)
                    if t.size:
                        rt, best = rows[t], ic[rows[t], first[t]]
                        adm2 = adm[rt] & self.distinct(r, ic[rt], best[:, None])
                        second = lowest(adm2, d[rt], ic[rt], np.argmax(adm2, axis=1), level[t])
                        tie[t] = (adm2.any(axis=1) & ~self.distinct(r, best, prev[todo[rt]])
                                  & (d[rt, second] <= reach[t]))
                        pick[t] = np.where(tie[t], second, first[t])
                    tie_move[sel_s[todo[rows]]] = tie
                idx[sel_s[todo[rows]]] = ic[rows, pick]
                if unseen is not None and rows.size:
                    others = adm[rows].copy()
                    others[np.arange(rows.size), pick] = False
                    gap[todo[rows]] = np.minimum(np.where(others, d[rows], np.inf).min(axis=1), unseen[rows])
                return ~has

            # points whose admissible set is listed: searched in the list; the others by the
            # tree, and listed where its first candidates hold no admissible one while nearer
            # data may remain (AdmissibleSets: exact, no cap)
            sets, k0 = self._sets[r], min(self.k0, n_distinct)
            listed = np.flatnonzero(sets.listed[pos])
            unlisted = np.flatnonzero(~sets.listed[pos])
            found = [np.zeros(0, dtype=np.int64)]

            def tree_round(todo, d, ic, adm):
                rows = unlisted[todo]
                more = take(rows, d, ic, adm, np.minimum(d[:, -1], horizon[rows])) & (d[:, -1] <= bound[rows]) \
                    & (d.shape[1] < n_distinct)
                again = np.zeros(todo.size, dtype=bool)
                if d.shape[1] == k0:     # the points of large lists: a second round first
                    again[more] = self._list_size(r, pos[rows[more]]) > LARGE_LIST
                found.append(rows[more & ~again])
                return again
            if unlisted.size:
                counts[:3] += self._widening_search(r, sel_s[unlisted], z_s[unlisted], k0, tree_round, horizon[unlisted],
                                                    combined=False)
            new_rows = np.concatenate(found)
            kept = self._list_sets(r, pos[new_rows], z_s[new_rows])
            if not kept.all():
                # the lists are full: the tree with 4x wider rounds up to k_max, and for the
                # points still without an admissible candidate, a scan of the data within the bound
                rest = new_rows[~kept]
                k_last = min(self.k_max, n_distinct)
                capped = [np.zeros(0, dtype=np.int64)]

                def widened(todo, d, ic, adm):
                    need = take(rest[todo], d, ic, adm)
                    if d.shape[1] >= k_last:
                        capped.append(rest[todo[need & (d[:, -1] <= bound[rest[todo]])]])
                    return need
                counts[:3] += self._widening_search(r, sel_s[rest], z_s[rest], min(4 * k0, k_last), widened,
                                                    bound[rest], combined=False)
                scan = np.concatenate(capped)
                self._scan(r, pos[scan], z_s[scan], bound[scan], lambda todo, d, ic, adm: take(scan[todo], d, ic, adm))
                counts[2] -= scan.size
                counts[4] += scan.size
                new_rows = new_rows[kept]
                gap[rest] = 0.0   # no gap learnt: searched again next time
            for rows in (listed, new_rows):
                if rows.size:
                    d, ic = sets.nearest(pos[rows], z_s[rows], self._z[r], horizon[rows], LISTED_CANDIDATES)
                    take(rows, d, np.minimum(ic, len(reg.dataset) - 1), np.isfinite(d), np.minimum(d[:, -1], horizon[rows]))
            counts[3] += listed.size + new_rows.size
            # one formula for every point's distance, whichever search (or proof) found its state
            dist[sel] = self._distance(r, z, idx[sel])
            if self.screening:
                # the own states are admissible: the gap is at most the nearest one of another state
                win = idx[sel_s]
                other = own[search] != win[:, None]   # a duplicate of the winner: a gap of 0, safe
                gap = np.minimum(gap, np.where(other, d_own[search], np.inf).min(axis=1))
                self._screen.record(sel_s, z_s, win, dist[sel_s], gap)
                self._seen[sel] = z
        self.stats = dict(zip(WIDENING_COUNTERS + ("listed", "scanned", "proven"), counts.tolist()))
        return idx, dist, tie_move

    def _admissible_floor(self, r: int, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per point ``rows`` (positions among the members of region ``r``), the least D an
        admissible state can have (:meth:`_dissipation_order`; -inf where D is not filtered),
        and the rows ordered by it."""
        members, by_d = self._members[r], self._by_dissipation[r]
        if by_d is None:
            return np.full(rows.size, -np.inf), np.arange(rows.size)
        # D_n less the slack by the rule, and a support point's D on the paths through it (an
        # interpolated committed state, VertexProjection)
        nb, w = self.current.neighbours[members[rows]], self.current.weights[members[rows]]
        D = self.regions[r].dataset.dissipation
        floor = np.minimum(self._current_energies[1][members[rows]], np.where(w > 0, D[nb], np.inf).min(axis=1))
        floor = floor - by_d[2]
        return floor, np.argsort(floor, kind="stable")

    def _first_admitted(self, r: int, floor: np.ndarray) -> np.ndarray:
        """Per admissible floor (:meth:`_admissible_floor`), the first of the states of region
        ``r``'s table (:meth:`_state_table`) it admits: the table from there holds every
        distinct state of D at least that floor (all of them if D is not filtered)."""
        by_d = self._by_dissipation[r]
        if by_d is None:
            return np.zeros(np.shape(floor), dtype=np.int64)
        return np.where(np.isfinite(floor), np.searchsorted(by_d[1], floor), 0)

    def _list_size(self, r: int, rows: np.ndarray) -> np.ndarray:
        """The number of states the admissible set of each of the points ``rows`` (positions
        among the members of region ``r``) would list: those of D at least its floor."""
        return self._tables[r].index.size - self._first_admitted(r, self._admissible_floor(r, rows)[0])

    def _blocks_by_floor(self, r: int, rows: np.ndarray) -> Iterator[tuple[np.ndarray, int]]:
        """The points ``rows`` (positions among the members of region ``r``) in blocks of
        similar admissible floor (:meth:`_admissible_floor`), each with the first of the states
        of its region's table that its lowest floor admits (:meth:`_first_admitted`). At most
        :data:`~ddfenics.method.admissible_sets.LIST_BLOCK` (points x states) a block:
        (positions in ``rows``, first state)."""
        m = self._tables[r].index.size
        floor, order = self._admissible_floor(r, rows)
        start = 0
        while start < rows.size:
            first = int(self._first_admitted(r, floor[order[start]]))
            part = order[start:start + max(1, LIST_BLOCK // max(m - first, 1))]
            start += part.size
            yield part, first

    def _scan(self, r: int, rows: np.ndarray, z: np.ndarray, bound: np.ndarray,
              take: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]) -> None:
        """The exact nearest admissible state of the points ``rows`` (positions among the
        members of region ``r``; queries ``z``, answers within ``bound``) where their sets cannot
        be listed: every distinct state the second law does not exclude by D, within the
        bound, in distance order (compiled, :func:`_within_rows`), handed to
        ``take(todo, d, i, adm)`` as the tree's candidates are (``todo`` indexes ``rows``): the
        nearest :data:`SCAN_CANDIDATES` first, then 4x as many for the points with none
        admissible among them."""
        Z, members, table = self._z[r], self._members[r], self._tables[r]
        for part, first in self._blocks_by_floor(r, rows):
            states = table.index[first:]
            # row q's states within its bound, nearest first, at found[q, :counts[q]]
            counts = np.zeros(part.size, dtype=np.int64)
            found = np.empty((part.size, states.size), dtype=np.int64)
            d_found = np.empty((part.size, states.size))
            _within_rows(np.ascontiguousarray(z[part]), Z, states, np.ascontiguousarray(bound[part], dtype=float),
                         counts, found, d_found)
            todo, k = np.flatnonzero(counts > 0), SCAN_CANDIDATES
            while todo.size:
                width = int(min(k, counts[todo].max()))
                valid = np.arange(width)[None, :] < counts[todo, None]
                ic = np.where(valid, found[todo, :width], states[0])
                dd = np.where(valid, d_found[todo, :width], np.inf)
                adm = self._reachable(r, members[rows[part[todo]]], ic, False) & valid
                need = take(part[todo], dd, ic, adm)
                todo = todo[need & (counts[todo] > width)]
                k *= 4

    def _dissipation_order(self, r: int) -> tuple[np.ndarray, np.ndarray, float] | None:
        """The distinct states of region ``r`` by increasing dissipation, their D, and the
        slack: a transition from D_n to D < D_n - slack breaks dD >= -tau_D s - s_0 for every
        energy scale s of the rule (s_max bounds |W| + |dA| + |dD| + |A_n| + |D_n| + s_0 over
        the data), and a state further along a path through a point's support (admissible
        whatever its D) has at least the D of that support point less the largest fall of D
        along a path (round-off of the data). None where D falls along a path by more than
        1e-9 of the data's energy scale."""
        ds, states = self.regions[r].dataset, self._rep[r]
        order = np.lexsort((ds.step, ds.path_id))
        e = max(np.abs(ds.free_energy).max(), np.abs(ds.dissipation).max(), 1e-300)
        fall = _largest_fall(ds.dissipation[order], ds.path_id[order])
        if fall > 1e-9 * e:
            return None
        s_max = (2.0 * ds.ncomp * np.abs(ds.stress).max() * np.abs(ds.strain).max()
                 + 4.0 * np.abs(ds.free_energy).max() + 4.0 * np.abs(ds.dissipation).max() + self._s0[r])
        slack = 2.0 * (self.rule.dissipation_tolerance * s_max + self._s0[r] + fall) + 1e-12 * e
        by_d = states[np.argsort(ds.dissipation[states], kind="stable")]
        return by_d, ds.dissipation[by_d], slack

    def _list_sets(self, r: int, rows: np.ndarray, anchors: np.ndarray) -> np.ndarray:
        """List the admissible sets of the points ``rows`` (positions among the members of
        region ``r``), with the distances of their members to the queries ``anchors``
        (:class:`AdmissibleSets`): the rule over every distinct data state that the second law
        does not exclude by its D alone (:meth:`_dissipation_order`), in blocks of points of
        similar D_n, until the lists hold
        :data:`~ddfenics.method.admissible_sets.LIST_ENTRIES`. Returns which rows were listed."""
        sets, members, table = self._sets[r], self._members[r], self._tables[r]
        done = np.zeros(rows.size, dtype=bool)
        for part, first in self._blocks_by_floor(r, rows):
            if sets.full:
                break
            sets.add(rows[part], table.index[first:], self._reachable_block(r, members[rows[part]], first),
                     anchors[part], table.z[first:])
            done[part] = True
        return done

    def _state_table(self, r: int) -> StateColumns:
        """The distinct states of region ``r`` as the listing and the scan read them: by
        increasing D where D filters them (:meth:`_dissipation_order`, so that the states a
        floor admits are a tail of the table), with their columns and whitened points."""
        by_d = self._by_dissipation[r]
        index = self._rep[r] if by_d is None else by_d[0]
        return StateColumns.of(self.regions[r].dataset, index, self._z[r][index])

    # ------------------------------------------------------------------ nearest admissible combination
    def _nearest_combination(self, eps: np.ndarray, sig: np.ndarray, current: MaterialStates
                             ) -> tuple[MaterialStates, np.ndarray, np.ndarray]:
        k = self.local_convex.k
        M = eps.shape[0]
        committed = self.current
        blocks, dist = [], np.empty(M)
        e_out, s_out = np.empty_like(eps), np.empty_like(sig)
        counts, unfinished, proven_total = np.zeros(3, dtype=np.int64), 0, 0
        a = self.local_convex.shifted_candidates
        shifted = shifted_state(eps, sig, current.eps, current.sig, [r.metric for r in self.regions],
                                self.point_region, factor=a) if a else None
        for r, (reg, sel) in enumerate(zip(self.regions, self._members)):
            if sel.size == 0:
                continue
            ds = reg.dataset
            z = reg.metric.whiten(eps[sel], sig[sel])
            # the k nearest admissible data points (widened where fewer qualified) of z, and of
            # the shifted point z + a J(z - y) if asked
            queries = [z] if shifted is None else [z, reg.metric.whiten(shifted[0][sel], shifted[1][sel])]
            found = []
            for kind, q in enumerate(queries):
                chosen = np.full((sel.size, k), -1, dtype=np.int64)
                found.append(chosen)
                rows, lists = np.arange(sel.size), None
                if self.screening:   # the points whose last candidate list proves the answer
                    lists = self._lists.get((r, kind))
                    if lists is None:
                        lists = self._lists[(r, kind)] = CandidateLists(sel.size, z.shape[1], 4 * k)
                    proven, known = lists.recall(q, self._z[r], k)
                    chosen[proven] = known
                    rows = np.flatnonzero(~proven)
                    proven_total += int(proven.sum())

                def take(todo, d, ic, adm, rows, chosen=chosen, lists=lists, q=q):
                    """The first k admissible candidates into ``chosen``; more where fewer."""
                    found = _first_admissible(adm, ic, chosen, np.ascontiguousarray(rows[todo]))
                    need = found < k
                    if lists is not None:
                        lists.keep(rows[todo], q[rows[todo]], d, ic, adm, ~need | ~np.isfinite(d[:, -1]))
                    return need
                # a point searched again starts with as many candidates as answered it last time
                first = min(4 * k, self._rep[r].size)
                reach = np.full(rows.size, first) if lists is None else np.maximum(lists.reach[rows], first)
                for kk in np.unique(reach):
                    part = np.flatnonzero(reach == kk)
                    counts += self._widening_search(r, sel[rows[part]], q[rows[part]], int(kk),
                                                    functools.partial(take, rows=rows[part]), combined=True)
            chosen = np.concatenate(found, axis=1)
            # candidates: the iterate's support (the start), the successors of the committed
            # support, the admissible nearest; each state enters once (_hull_candidates)
            cand, valid, start = _hull_candidates(current.neighbours[sel], current.weights[sel],
                                                  self._next[r][committed.neighbours[sel]], committed.weights[sel],
                                                  chosen, self._group[r])
            # the second law of the combination itself: sum_i w_i D_i >= D_n (eq. 17), D_n less its
            # round-off (COMBINED_D_ROUND_OFF)
            floor = np.where(valid, ds.dissipation[cand] - self._current_energies[1][sel, None]
                             + COMBINED_D_ROUND_OFF * self._d_max[r], 0.0)
            w, cut = simplex_combination(self._z[r], cand, z, valid, start, self.local_convex.max_rounds,
                                         floor=floor)
            unfinished += int(cut.sum())
            width = int((w > 0).sum(axis=1).max(initial=1))   # zero weights carry nothing; the rest keep D >= D_n
            nb, ww, part_eps, part_sig = _heaviest(cand, w, width, ds.strain, ds.stress)
            e_out[sel], s_out[sel] = part_eps, part_sig
            dist[sel] = np.sqrt(((reg.metric.whiten(part_eps, part_sig) - z) ** 2).sum(axis=1))
            blocks.append((sel, nb, ww))
        width = max(b[1].shape[1] for b in blocks)
        nb_all = np.zeros((M, width), dtype=np.int64)
        w_all = np.zeros((M, width))
        for sel, nb, ww in blocks:
            nb_all[sel, :nb.shape[1]] = nb
            nb_all[sel, nb.shape[1]:] = nb[:, :1]
            w_all[sel, :nb.shape[1]] = ww
        self.stats = dict(zip(WIDENING_COUNTERS, counts.tolist())) | {"unfinished": unfinished, "proven": proven_total}
        return MaterialStates(nb_all, w_all, e_out, s_out), dist, np.zeros(M, dtype=bool)


class VertexProjection:
    """The nearest admissible data point of every material point (eq. 14 on eq. 17), from the
    committed states of an :class:`AdmissibleProjection` with interpolated states: the
    projection the solver polishes a converged step with (:class:`~ddfenics.solve.solver.DDSolver`).
    Where the data hold the solution itself (a point's own path, in ideal data), a combination
    converges to it only as fast as the soft data let the staggered iteration go, while the
    data point is the exact answer; the solver keeps the polished states when their global
    distance is lower and none of them dissipates less than its committed state
    (:meth:`keeps_second_law`).
    """

    def __init__(self, owner: AdmissibleProjection) -> None:
        self._owner = owner

    def project(self, eps: np.ndarray, sig: np.ndarray, current: MaterialStates | None = None,
                warm_start: bool = True) -> tuple[MaterialStates, np.ndarray, np.ndarray]:
        """As :meth:`AdmissibleProjection.project` without interpolation."""
        return self._owner._point_states(eps, sig, current)

    def moved(self, new: MaterialStates, old: MaterialStates, scale: Callable[[], float],
              distance: Callable[[], float]) -> np.ndarray:
        """Points assigned another data state."""
        return self._owner.changed(new.index, old.index)

    def keeps_second_law(self, states: MaterialStates) -> np.ndarray:
        """(M,) whether each state dissipates at least as much as the committed one (to 1e-12
        of the largest |D| of its region's data)."""
        owner = self._owner
        D = owner.energies(states)[1]
        floor = owner._current_energies[1].copy()
        for d_max, sel in zip(owner._d_max, owner._members):
            floor[sel] -= 1e-12 * d_max
        return D >= floor


@numba.njit(cache=True, nogil=True)
def _first_admissible(adm, ic, chosen, rows):  # pragma: no cover (compiled)
    """Row ``rows[a]`` of ``chosen`` (n, k) gets the first k admissible candidates ``ic[a]`` (in
    distance order; -1 after the last); returns how many admissible candidates each row has."""
    n, m = adm.shape
    k = chosen.shape[1]
    found = np.zeros(n, dtype=np.int64)
    for a in range(n):
        row = rows[a]
        chosen[row, :] = -1
        for c in range(m):
            if adm[a, c]:
                if found[a] < k:
                    chosen[row, found[a]] = ic[a, c]
                found[a] += 1
    return found


@numba.njit(cache=True, nogil=True)
def _hull_candidates(inb, iw, succ, sw, chosen, group):  # pragma: no cover (compiled)
    """The candidates of the combination search, row by row: the iterate's support ``inb``
    (weights ``iw``), the successors ``succ`` of the committed support (weights ``sw``) and the
    admissible nearest ``chosen`` (-1: none), side by side. A column is valid if its weight is
    > 0 (support, successors) or it exists (nearest), and its state (``group``) did not enter in
    an earlier valid column. The start is the iterate's weights on its valid columns, or all
    on column 0 where none of them is left; rows sum to 1. Returns (cand, valid, start)."""
    n, a = inb.shape
    b = succ.shape[1]
    m = a + b + chosen.shape[1]
    cand = np.empty((n, m), dtype=np.int64)
    valid = np.zeros((n, m), dtype=np.bool_)
    start = np.zeros((n, m))
    for row in range(n):
        for c in range(m):
            if c < a:
                j, ok = inb[row, c], iw[row, c] > 0.0
            elif c < a + b:
                j, ok = succ[row, c - a], sw[row, c - a] > 0.0
            else:
                j = chosen[row, c - a - b]
                ok = j >= 0
                if not ok:
                    j = inb[row, 0]
            cand[row, c] = j
            if ok:
                g = group[j]
                for e in range(c):
                    if valid[row, e] and group[cand[row, e]] == g:
                        ok = False
                        break
            valid[row, c] = ok
        total = 0.0
        for c in range(a):
            if valid[row, c]:
                start[row, c] = iw[row, c]
                total += iw[row, c]
        if total <= 0.0:   # an iterate support fully repeated: restart at its first point
            start[row, 0] = 1.0
            valid[row, 0] = True
            total = 1.0
        for c in range(a):
            start[row, c] /= total
    return cand, valid, start


@numba.njit(cache=True, nogil=True)
def _heaviest(cand, w, width, strain, stress):  # pragma: no cover (compiled)
    """Per row the ``width`` candidates of largest weight (ties: the earlier column), their
    weights normalised, and the combined strain and stress."""
    n, m = cand.shape
    ncomp = strain.shape[1]
    nb = np.empty((n, width), dtype=np.int64)
    ww = np.empty((n, width))
    eps = np.zeros((n, ncomp))
    sig = np.zeros((n, ncomp))
    taken = np.empty(m, dtype=np.bool_)
    for row in range(n):
        taken[:] = False
        total = 0.0
        for t in range(width):
            best = -1
            for c in range(m):
                if not taken[c] and (best < 0 or w[row, c] > w[row, best]):
                    best = c
            taken[best] = True
            nb[row, t] = cand[row, best]
            ww[row, t] = w[row, best]
            total += w[row, best]
        for t in range(width):
            ww[row, t] /= total
            j = nb[row, t]
            for c in range(ncomp):
                eps[row, c] += ww[row, t] * strain[j, c]
                sig[row, c] += ww[row, t] * stress[j, c]
    return nb, ww, eps, sig


def compile_loops() -> None:
    """Compile (or load from numba's cache) this module's loops on tiny inputs
    (:func:`ddfenics.jit.compile_kernels`)."""
    from ..data.dataset import MaterialDataSet

    points = np.random.default_rng(0).normal(size=(6, 12))
    cand = np.array([[0, 1, 2], [3, 4, 5]])
    data = MaterialDataSet(points[:, :6], points[:, 6:], free_energy=np.zeros(6), dissipation=np.zeros(6))
    zeros = (np.zeros((2, 6)), np.zeros((2, 6)), np.zeros(2), np.zeros(2))
    for mode in ADMISSIBILITY_MODES:
        Admissibility(mode).admissible_candidates(*zeros, data, cand, 1e-12)
    Admissibility().balance_residual(*zeros, points[:2, :6], points[:2, 6:], np.zeros(2), np.zeros(2))
    out = np.zeros(cand.shape, dtype=bool)
    ids = np.zeros(6, dtype=np.int64)
    _path_followers(cand, np.ones(cand.shape), cand, cand, ids, ids, ids, ids, np.zeros(6, dtype=bool), ids[:0],
                    ids[:0], ids[:0], 1, out)
    _row_distances(points, points, cand, np.empty(cand.shape))
    _pairs_within(points, cand[0], cand[1], 1.0, np.empty(cand.shape[1], dtype=bool))
    _block_followers(cand, np.ones(cand.shape), cand[0], cand[0], ids, ids, ids, ids, np.ones(6, dtype=bool), ids[:1],
                     ids[:1], ids[:1], 1, out)
    for mode in ADMISSIBILITY_MODES:
        Admissibility(mode).admissible_block(*zeros, StateColumns.of(data, cand[0]), 1e-12, 1)
    chosen = np.full((2, 2), -1, dtype=np.int64)
    _first_admissible(out, cand, chosen, np.arange(2))
    hull, valid, start = _hull_candidates(cand, np.ones(cand.shape), cand, np.ones(cand.shape), chosen, ids)
    _heaviest(hull, start, 2, points[:, :6], points[:, 6:])
    _largest_fall(np.zeros(2), ids[:2])
    _within_rows(points[:2], points, ids[:2], np.ones(2), np.zeros(2, dtype=np.int64), np.zeros((2, 2), dtype=np.int64),
                 np.zeros((2, 2)))
    sets = AdmissibleSets(2, 12)
    sets.add(np.arange(2), cand[0], np.ones(cand.shape, dtype=bool), points[:2], points[cand[0]])
    sets.nearest(np.arange(2), points[:2], points, np.full(2, np.inf), LISTED_CANDIDATES)
