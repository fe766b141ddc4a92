"""The staggered data-driven solver (Kirchdoerfer-Ortiz distance minimisation, paper §2.1).

Per load step t_k: project the current material states onto the constraint set (P_C,
eq. 9-13), project the mechanical states onto the data set (P_D, eq. 14), and repeat until
the assignment of data points to material points no longer changes. The first step starts
from a seeded random assignment, later steps from the previous step's optimum.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from time import perf_counter

import numpy as np
from mpi4py import MPI

from .problem import DDProblem

log = logging.getLogger("ddfenics")

INITIAL_ASSIGNMENTS = ("random", "elastic", "current")


class ConvergenceWarning(UserWarning):
    """The staggered iteration reached its iteration limit before the assignment settled."""


@dataclass
class StepInfo:
    """Summary of one converged (or stopped) load step."""

    step: int
    t: float
    iterations: int
    converged: bool
    global_distance: float
    changed: list[int] = field(default_factory=list)
    reactions: list[float] = field(default_factory=list)
    platens: list[float] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)


class DDSolver:
    """Staggered fixed-point solver of a :class:`~ddfenics.problem.DDProblem`.

    Parameters
    ----------
    problem : the DD problem.
    max_iterations : iteration limit per step (a :class:`ConvergenceWarning` when reached).
    seed : seed of the random first assignment.
    warm_start : bound each search by the distance to the current assignment.
    initial : first assignment: "random" (seeded, paper §2.1), "elastic" (the data points
        nearest to the linear elastic solution whose stiffness is the metric C), "current"
        (history-dependent problems: the initial material states), or an (M,) array of
        region-local data indices (an informed assignment, §4.2.5-4.2.6). Default: "current"
        for history-dependent problems, "random" otherwise.
    """

    def __init__(self, problem: DDProblem, max_iterations: int = 200, seed: int = 0,
                 warm_start: bool = True, initial: str | np.ndarray | None = None) -> None:
        if max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
        self.problem = problem
        self.max_iterations = int(max_iterations)
        self.seed = int(seed)
        self.warm_start = bool(warm_start)
        pts = problem.points
        self.comm: MPI.Comm = pts.comm
        self.index: np.ndarray | None = None
        history = problem.history is not None
        if initial is None:
            initial = "current" if history else "random"
        if isinstance(initial, str) and initial == "current" and not history:
            raise ValueError("initial='current' needs a history-dependent problem")
        if isinstance(initial, str):
            if initial not in INITIAL_ASSIGNMENTS:
                raise ValueError(f"unknown initial assignment {initial!r}; choose one of {INITIAL_ASSIGNMENTS} "
                                 "or give an array of data indices")
        else:
            self.index = np.asarray(initial, dtype=np.int64)
            self._check_index(self.index)
        self.initial = initial if isinstance(initial, str) else "given"
        M, n = pts.M, pts.ncomp
        self.eps = np.zeros((M, n))
        self.sig = np.zeros((M, n))
        self.eps_star = np.zeros((M, n))
        self.sig_star = np.zeros((M, n))
        self.distance = np.zeros(M)
        self.history: list[StepInfo] = []

    def _check_index(self, index: np.ndarray) -> None:
        pts = self.problem.points
        if index.shape != (pts.M,):
            raise ValueError(f"the initial assignment must have shape ({pts.M},), got {index.shape}")
        for r, reg in enumerate(self.problem.regions):
            sel = index[pts.region == r]
            if sel.size and (sel.min() < 0 or sel.max() >= len(reg.dataset)):
                raise ValueError(f"initial assignment out of range for region {reg.name!r} ({len(reg.dataset)} points)")

    # ------------------------------------------------------------------ one step
    def solve_step(self, t: float) -> StepInfo:
        """Solve the load step at time ``t`` (eq. 9-14 until the assignment is stable)."""
        pb = self.problem
        pts, cs, proj = pb.points, pb.constraint, pb.projection
        cs.set_time(t)
        if self.index is None:
            if self.initial == "random":
                self.index = proj.random_assignment(pts.global_index, pts.n_global, self.seed)
            elif self.initial == "current":
                self.index = proj.current.copy()
            else:
                self.index = proj.project(*cs.elastic_state())[0]
        idx = self.index
        t_search = 0.0
        tm0 = dict(cs.timings)
        changed: list[int] = []
        converged = False
        gd_prev = np.inf
        for it in range(1, self.max_iterations + 1):
            eps_star, sig_star = proj.states(idx)
            eps, sig = cs.project(eps_star, sig_star)
            ts = perf_counter()
            new_idx, dist, tie_move = proj.project(eps, sig, idx, self.warm_start)
            t_search += perf_counter() - ts
            moved = proj.changed(new_idx, idx)
            n_changed, n_strict = self.comm.allreduce(
                np.array([np.count_nonzero(moved), np.count_nonzero(moved & ~tie_move)]), op=MPI.SUM).tolist()
            changed.append(n_changed)
            if n_changed == 0:
                converged = True
                break
            gd = float(np.sqrt(pts.integral(dist**2)))
            if n_strict == 0 and gd >= gd_prev * (1.0 - 1e-12):
                # only tie moves and no progress: stay (tied data points would alternate)
                converged = True
                dist = np.sqrt(np.maximum(self._local_distance_sq(eps, sig, eps_star, sig_star), 0.0))
                break
            gd_prev = gd
            idx = new_idx
        if not converged:
            # keep the last consistent pair: z = P_C(y) with y the assignment it came from
            dist = np.sqrt(np.maximum(self._local_distance_sq(eps, sig, eps_star, sig_star), 0.0))
            warnings.warn(f"load step t={t:g}: the assignment still changed at {changed[-1]} point(s) after "
                          f"{self.max_iterations} iterations; the step is not converged", ConvergenceWarning,
                          stacklevel=2)
        self.index = idx
        cs.advance()
        if pb.history is not None:
            proj.advance(idx)   # history advances only here, at the end of a load step
        self.eps, self.sig, self.eps_star, self.sig_star, self.distance = eps, sig, eps_star, sig_star, dist
        gd = float(np.sqrt(pts.integral(dist**2)))
        timings = {k: cs.timings[k] - tm0[k] for k in cs.timings} | {"search": t_search}
        info = StepInfo(len(self.history), float(t), it, converged, gd, changed,
                        cs.reactions(sig).tolist(), [p.delta for p in cs.boundary.platens], timings)
        self.history.append(info)
        return info

    def _local_distance_sq(self, eps, sig, eps_star, sig_star) -> np.ndarray:
        pts = self.problem.points
        out = np.empty(pts.M)
        for r, reg in enumerate(self.problem.regions):
            sel = pts.region == r
            out[sel] = reg.metric.local_distance_sq(eps[sel], sig[sel], eps_star[sel], sig_star[sel])
        return out

    # ------------------------------------------------------------------ load stepping
    def run(self, times: Iterable[float], writers: Sequence = (),
            progress: Callable[[StepInfo], None] | None = None) -> list[StepInfo]:
        """Solve a sequence of load steps; ``writers`` get ``write(solver, info)`` after each."""
        times = [float(t) for t in times]
        if not times:
            raise ValueError("times is empty")
        out = []
        for t in times:
            info = self.solve_step(t)
            for w in writers:
                w.write(self, info)
            if progress is not None:
                progress(info)
            if self.comm.rank == 0:
                log.info("step %d t=%.4g: %d iterations, global distance %.4e%s", info.step, t,
                         info.iterations, info.global_distance, "" if info.converged else " (NOT converged)")
            out.append(info)
        return out

    @property
    def local_distance(self) -> np.ndarray:
        """d_e (eq. 8) of every material point of this rank at the last step."""
        return self.distance

    def cell_distance(self) -> np.ndarray:
        """Element local distance (RMS of d_e over the cell's points) at the last step."""
        return self.problem.points.cell_rms(self.distance)
