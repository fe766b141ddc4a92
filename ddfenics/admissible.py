"""History-dependent data: the admissible set and the constrained projection (paper §2.2).

Every data point carries its free energy A and dissipation D (eq. 15-16), and every material
point keeps its *current material state* y_n = (eps_n, sig_n, A_n, D_n): the data point it
was assigned at the last converged load step. At the next step only data states y' reachable
from y_n are admissible (eq. 17). With

    d_eps = eps' - eps_n,   W = (sig_n + sig')/2 . d_eps   (mid-point stress power, eq. 16),
    dA = A' - A_n,   dD = D' - D_n,   r = dD - (W - dA),   s = |W| + |dA| + |dD| + s_0,

the rules implemented (:class:`Admissibility`) are

* ``mode="balance"`` (default): dD >= -tau_D s  and  |r| <= tau_E s. The second law
  (dissipation never decreases) and the discrete energy balance of eq. (16): the data
  point's own dissipation increment must be the one the transition would dissipate. This is
  what tells loading, unloading and reloading apart: unloading along a loading path would
  lower D; a jump to another path with a different history breaks the balance.
* ``mode="second_law"`` (the relaxation of Fig. 2): dD >= -tau_D s  and  W - dA >= -tau_E s.
  The energy balance is relaxed to its inequality: any state of any path that has dissipated
  at least as much, and that the transition can reach without creating energy, is admitted:
  states of other paths with an equivalent history.

s_0 = 1e-12 x the energy scale of the data set keeps the test meaningful for transitions
that do not move. Staying at the current state (d_eps = dA = dD = 0) is always admissible,
so the search never comes back empty. With ``follow_paths=True`` (default) the states further
along the current state's own response path (same path id, later step), or along any path
through a state equal to it (every path that starts at the consolidated state, for a point
still there), are admissible too:
the material passed through them, and eq. (16) holds along the path summed over its
increments, whereas the mid-point rule over several increments at once (a DD step coarser
than the data, across the onset of yield) can miss the balance.

The search (:class:`AdmissibleProjection`) is fast: staying and the next few states of the
own path are tried first (always admissible); the k nearest candidates nearer than the best
of them (farther ones cannot win) come from the k-d tree, are
filtered by admissibility in one vectorised pass, and k is widened (x4) only for the points
where no candidate qualified while closer candidates may remain. It is exact up to
``k_max`` candidates: a point whose ``k_max`` nearest candidates are all inadmissible (its
mechanical state lies among states it cannot reach, far from all it can) keeps its current
state; ``stats["capped"]`` counts such points (bench/admissible_search.py measures both
regimes).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .projection import DataProjection, Region
from .search import DEFAULT_BACKEND

ADMISSIBILITY_MODES = ("balance", "second_law")


@dataclass(frozen=True)
class Admissibility:
    """The admissible set of eq. (17); see the module docstring for the inequalities.

    follow_paths : states later on the current state's own path are admissible.
    energy_tolerance : tau_E, relative to the transition's energy scale s. The default 5 %
        admits transitions that span several increments of a data path across a change of
        regime (e.g. the onset of yield: the mid-point rule over two 0.05 % increments of the
        Drucker-Prager oracle misses the balance by 1.4 %), and the balance residual of DEM
        data (0.1-1 %); jumps between paths of different history miss it by O(1).
    dissipation_tolerance : tau_D, relative to s.
    """

    mode: str = "balance"
    follow_paths: bool = True
    energy_tolerance: float = 5e-2
    dissipation_tolerance: float = 1e-9

    def __post_init__(self) -> None:
        if self.mode not in ADMISSIBILITY_MODES:
            raise ValueError(f"admissibility mode must be one of {ADMISSIBILITY_MODES}, got {self.mode!r}")
        if not (self.energy_tolerance >= 0 and self.dissipation_tolerance >= 0):
            raise ValueError("admissibility tolerances must be non-negative")

    def admissible(self, eps_n: np.ndarray, sig_n: np.ndarray, A_n: np.ndarray, D_n: np.ndarray,
                   eps: np.ndarray, sig: np.ndarray, A: np.ndarray, D: np.ndarray, s0: float) -> np.ndarray:
        """Broadcasting test: current states (..., ncomp)/(...), candidates (..., ncomp)/(...)."""
        W = 0.5 * np.einsum("...i,...i->...", sig_n + sig, eps - eps_n)
        dA = A - A_n
        dD = D - D_n
        s = np.abs(W) + np.abs(dA) + np.abs(dD) + s0
        ok = dD >= -self.dissipation_tolerance * s
        if self.mode == "balance":
            return ok & (np.abs(dD - (W - dA)) <= self.energy_tolerance * s)
        return ok & (W - dA >= -self.energy_tolerance * s)


def _successors(ds) -> np.ndarray:
    """For every data point, the index of the next step of its path (itself at a path's end)."""
    order = np.lexsort((ds.step, ds.path_id))
    nxt = np.arange(len(ds))
    same = ds.path_id[order[1:]] == ds.path_id[order[:-1]]
    nxt[order[:-1][same]] = order[1:][same]
    return nxt


def _path_entries(ds, group: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Where the paths pass through states that several data points share: sorted keys
    ``group * n_paths + path_id`` and the first step of that path at that state."""
    n_paths = int(ds.path_id.max()) + 1 if len(ds) else 1
    _, inverse, counts = np.unique(group, return_inverse=True, return_counts=True)
    multi = np.flatnonzero(counts[inverse] > 1)
    if multi.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), n_paths
    key = group[multi] * n_paths + ds.path_id[multi]
    order = np.lexsort((ds.step[multi], key))
    key, step = key[order], ds.step[multi][order]
    first = np.concatenate([[True], key[1:] != key[:-1]])
    return key[first], step[first], n_paths


class AdmissibleProjection(DataProjection):
    """The projection onto the admissible data set D_{e,k+1} of eq. (17).

    Parameters
    ----------
    regions, point_region, backend, workers, tie_tolerance : as :class:`DataProjection`.
    initial_state : (M,) region-local data indices of the initial material state of every
        point (e.g. the consolidated state every response path starts from).
    rule : the :class:`Admissibility` rule.
    k0 : candidates of the first round.
    k_max : the widest candidate list (see the module docstring).
    lookahead : with ``follow_paths``, the next ``lookahead`` states of each point's own path
        are tried first; the nearest of them (or staying) bounds the tree search.
    """

    def __init__(self, regions: Sequence[Region], point_region: np.ndarray, initial_state: np.ndarray,
                 rule: Admissibility | None = None, backend: str = DEFAULT_BACKEND, workers: int = 1,
                 tie_tolerance: float = 1e-8, k0: int = 16, k_max: int = 1024, lookahead: int = 4) -> None:
        for r in regions:
            if not r.dataset.has_history:
                raise ValueError(f"region {r.name!r}: history-dependent DD needs data with free energy and "
                                 "dissipation (MaterialDataSet.free_energy / .dissipation)")
        super().__init__(regions, point_region, backend, workers, tie_tolerance)
        self._key_cache = [self._key(r) for r in range(len(self.regions))]
        self.rule = rule or Admissibility()
        if not 2 <= k0 <= k_max:
            raise ValueError(f"need 2 <= k0 <= k_max, got k0={k0}, k_max={k_max}")
        self.k0, self.k_max = int(k0), int(k_max)
        if lookahead < 0:
            raise ValueError(f"lookahead must be >= 0, got {lookahead}")
        self.lookahead = int(lookahead)
        self._next = [_successors(r.dataset) for r in self.regions]
        self._entries = [_path_entries(r.dataset, g) for r, g in zip(self.regions, self._group)]
        self.current = self._checked_index(initial_state)
        self._s0 = [1e-12 * max(np.abs(r.dataset.free_energy).max(), np.abs(r.dataset.dissipation).max(), 1e-300)
                    for r in self.regions]
        #: counters of the last projection: candidate rounds, widened and capped points
        self.stats = {"rounds": 0, "widened": 0, "capped": 0}

    def _key(self, r: int) -> np.ndarray:
        """Two data points are the same material state if (eps, sig, A, D) agree."""
        ds = self.regions[r].dataset
        scale = np.sqrt(max(np.abs(ds.free_energy).max(), np.abs(ds.dissipation).max(), 1e-300))
        return np.column_stack([self._z[r], ds.free_energy / scale, ds.dissipation / scale])

    def distinct(self, r: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        key = self._key_cache[r]
        return ((key[a] - key[b]) ** 2).sum(axis=-1) > self._same[r] ** 2

    def _checked_index(self, index: np.ndarray) -> np.ndarray:
        idx = np.asarray(index, dtype=np.int64)
        if idx.shape != self.point_region.shape:
            raise ValueError(f"initial_state must have one data index per material point ({self.point_region.size})")
        for r, sel in zip(self.regions, self._members):
            if sel.size and (idx[sel].min() < 0 or idx[sel].max() >= len(r.dataset)):
                raise ValueError(f"initial_state out of range for region {r.name!r}")
        return idx.copy()

    def advance(self, index: np.ndarray) -> None:
        """Commit the assignment of a converged load step as the current material states."""
        self.current = np.asarray(index, dtype=np.int64).copy()

    def _on_a_path_from(self, r: int, c: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Whether data point ``j`` lies further along a path that passes through (a state
        equal to) ``c``: its own path, or any path through a duplicate of it (e.g. every path
        starting at the consolidated state)."""
        ds = self.regions[r].dataset
        out = (ds.path_id[j] == ds.path_id[c]) & (ds.step[j] >= ds.step[c])
        keys, first_step, n_paths = self._entries[r]
        if keys.size:
            key = self._group[r][c] * n_paths + ds.path_id[j]
            pos = np.minimum(np.searchsorted(keys, key), keys.size - 1)
            out |= (keys[pos] == key) & (ds.step[j] >= first_step[pos])
        return out

    def successor(self, index: np.ndarray) -> np.ndarray:
        """The next state on each point's own data path (the same state at a path's end)."""
        out = np.asarray(index, dtype=np.int64).copy()
        for r, sel in enumerate(self._members):
            out[sel] = self._next[r][out[sel]]
        return out

    def energies(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Free energy and dissipation of the assigned data points."""
        A = np.empty(index.shape)
        D = np.empty(index.shape)
        for r, sel in zip(self.regions, self._members):
            A[sel] = r.dataset.free_energy[index[sel]]
            D[sel] = r.dataset.dissipation[index[sel]]
        return A, D

    def project(self, eps: np.ndarray, sig: np.ndarray, previous: np.ndarray | None = None,
                warm_start: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest *admissible* data point of every material point (eq. 14 on eq. 17)."""
        M = eps.shape[0]
        idx = self.current.copy()
        dist = np.empty(M)
        tie_move = np.zeros(M, dtype=bool)
        rounds = widened = capped = 0
        for r, (reg, sel) in enumerate(zip(self.regions, self._members)):
            if sel.size == 0:
                continue
            ds, N = reg.dataset, len(reg.dataset)
            n_distinct = self._rep[r].size
            z = reg.metric.whiten(eps[sel], sig[sel])
            cur = self.current[sel]
            # staying, or moving on along the own path: always admissible; the nearest of these
            # bounds the tree search (only nearer candidates can win)
            own = [cur]
            if self.rule.follow_paths:
                for _ in range(self.lookahead):
                    own.append(self._next[r][own[-1]])
            own = np.stack(own, axis=1)
            d_own = np.sqrt(((z[:, None, :] - self._z[r][own]) ** 2).sum(axis=2))
            j = np.argmin(d_own, axis=1)
            rows_all = np.arange(sel.size)
            idx[sel], dist[sel] = own[rows_all, j], d_own[rows_all, j]
            d_best = d_own[rows_all, j]
            prev = cur if previous is None else previous[sel]
            todo = np.arange(sel.size)
            k = min(self.k0, n_distinct)
            while todo.size:
                rounds += 1
                bound = d_best[todo] * (1.0 + 1e-9) + 1e-300
                d, i = self._nearest(r, z[todo], bound, k=k)
                d, i = d.reshape(todo.size, -1), i.reshape(todo.size, -1)
                valid = (i < N) & (d <= bound[:, None])
                ic = np.minimum(i, N - 1)
                c = cur[todo][:, None]
                adm = self.rule.admissible(
                    ds.strain[c], ds.stress[c], ds.free_energy[c], ds.dissipation[c],
                    ds.strain[ic], ds.stress[ic], ds.free_energy[ic], ds.dissipation[ic], self._s0[r])
                if self.rule.follow_paths:
                    adm |= self._on_a_path_from(r, c, ic)
                adm &= valid
                has = adm.any(axis=1)
                rows = np.flatnonzero(has)
                first = np.argmax(adm, axis=1)[rows]
                pick = first.copy()
                if self.tie_tolerance > 0 and rows.size:
                    # ties: leave the previous assignment for an equally near admissible state
                    best = ic[rows, first]
                    adm2 = adm[rows] & self.distinct(r, ic[rows], best[:, None])
                    has2 = adm2.any(axis=1)
                    second = np.argmax(adm2, axis=1)
                    d1, d2 = d[rows, first], d[rows, second]
                    tie = (has2 & ~self.distinct(r, best, prev[todo[rows]]) & (d2 <= d1 * (1 + self.tie_tolerance)))
                    pick = np.where(tie, second, first)
                    tie_move[sel[todo[rows]]] = tie
                idx[sel[todo[rows]]] = i[rows, pick]
                dist[sel[todo[rows]]] = d[rows, pick]
                more = ~has & valid[:, -1] & (k < n_distinct)   # closer candidates may remain unseen
                if k >= self.k_max:
                    capped += int(more.sum())
                    break
                todo = todo[more]
                widened += todo.size
                k = min(4 * k, n_distinct, self.k_max)
        self.stats = {"rounds": rounds, "widened": widened, "capped": capped}
        return idx, dist, tie_move
