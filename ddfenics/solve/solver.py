"""The staggered data-driven solver (Kirchdoerfer-Ortiz distance minimisation, paper §2.1).

Per load step t_k: project the current material states onto the constraint set (P_C,
eq. 9-13), project the mechanical states onto the data set (P_D, eq. 14), and repeat until
the assignment of data points to material points no longer changes. The first step starts
from a seeded random assignment, later steps from the previous step's optimum.

This plain scheme is the default without history and the reference. Options (measured against it by
bench/variants.py):

* ``update="accelerated"``: search from the mechanical state shifted by a multiple ``shift``
  of the multiplier correction (:mod:`ddfenics.method.accelerated`, which derives it and the
  factor); the distance reported stays the true d(z, y).
* ``restarts=n``: solve the first step from n seeded random assignments (seeds ``seed`` ...
  ``seed + n - 1``) and keep the one of lowest global distance (eq. 7); the choice is made on
  rank 0 and broadcast, the distances being reductions over all ranks.
* a problem with a local convex projection (:mod:`ddfenics.method.convex`; with history,
  interpolated admissible states, :mod:`ddfenics.method.admissible`): the material states are
  convex combinations of data points; a state has moved when it changes by more than the
  projection's tolerance times the RMS state norm (eq. 8 metric), and, with
  ``LocalConvex.distance_fraction`` c, by more than c times the RMS local distance d(z, y) of
  the iterate. With history, a converged step is then polished onto single admissible data
  points (:meth:`DDSolver._polish`).

History-dependent problems default to the nearest admissible data point and the accelerated
update (``DDProblem(local_convex=None)``, ``DDSolver(update=None)``, which is
:func:`~ddfenics.method.accelerated.default_update`): on the cyclic benchmark (bench/dd_cyclic.py,
docs/history.md) it is exact with every point's path in the data, never lowers D, and costs a
fraction of the interpolated states' iterations.

* ``crowded_metric_scale=alpha`` (history problems with the nearest admissible data point;
  default :data:`CROWDED_METRIC_SCALE`): a *crowded* step, whose prediction starts at least
  :data:`CROWDED_START` of the material points from a state that several data paths share
  (the consolidated or virgin state before the first step, a homogeneous elastic step before
  the first plastic one), is solved in two passes: first under the metric alpha C, then under
  C from where that pass ended. Such points carry no history to choose among the paths
  through their state: the prediction starts them all from one successor
  (:meth:`~ddfenics.method.admissible.AdmissibleProjection.predict`), and the iteration must
  sort the crowd out over the paths, a first step from scratch. Under C (the elasticity, the
  usual choice) the accelerated iteration does so slowly where the data are soft (plastic),
  and on constant-strain triangles it stopped at a spurious fixed point (global distance
  0.015 where the data hold the solution, stress error 1.3e-2); under a softer metric it
  reaches the solution, and the pass under C then ends at a fixed point of the problem's own
  metric (docs/history.md, "Crowded steps"). ``StepInfo.softened`` counts the first pass's
  iterations; alpha = 1 solves every step in one pass.

A step of plain updates also ends when its global distance (eq. 7) has not fallen by more
than :data:`STALL_DECREASE` (relative) for :data:`STALL` iterations: the points still moving
then hop between data points that are as near as round-off.
* ``moved_fraction=phi`` (approximate; default 0, exact): a step also ends when the material
  points whose state still moves hold at most the volume fraction phi of the body. The last
  iterations of a step often move a handful of points back and forth among nearly equidistant
  data; phi = 1e-3 ends those (bench/dd_vs_fe.py, docs/benchmarks.md: the error it costs).

One iteration loop serves every projection (:class:`~ddfenics.method.projection.DataProjection` and
its variants): the material states are :class:`~ddfenics.method.states.MaterialStates` throughout,
and the iteration stops when no state moves (:meth:`~ddfenics.method.projection.DataProjection.moved`).
History-dependent problems start every load step from the projection's prediction (the next
state along the data paths, ``predictor="path"``) and commit the states of converged steps.

Whatever the variant, a step ends with a consistent pair: z = P_C(y) and the material state y
it came from, and the distance reported is d(z, y).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from time import perf_counter

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from ..method.accelerated import (HISTORY_SHIFT, SHIFT, UPDATES, Patience, checked_shift, default_patience,
                                  default_update, shifted_state)
from ..method.metric import metric_rows
from ..method.states import MaterialStates
from .problem import DDProblem

log = logging.getLogger("ddfenics")

INITIAL_ASSIGNMENTS = ("random", "elastic", "current")
PREDICTORS = ("path", "none")
#: a step of plain updates ends when its global distance has not fallen by more than the
#: relative STALL_DECREASE for STALL iterations: the points that still move hop between data
#: points that are equally near to round-off (measured: stresses 1e-8 to 1e-7 apart, the
#: global distance constant to 11 digits, for 200 iterations)
STALL, STALL_DECREASE = 5, 1e-10
#: a step is crowded when its prediction starts at least this share of all material points from a
#: state several data paths share (module docstring: the homogeneous states before the first
#: plastic step; on the cyclic benchmark's block at 30 % of the paths, twin points of mirror-
#: symmetric paths make 2-720 of the 4 096 points start so at every step, where a second pass
#: doubles the iterations and gains nothing)
CROWDED_START = 0.5
#: the metric scale alpha of the first pass of a crowded step (module docstring). Measured with
#: 0.1, 0.25, 0.35, 0.5 and 0.7 on bench/dd_vs_fe.py, bench/dd_cyclic.py and bench/dd_untuned.py
#: (docs/history.md, "Crowded steps"): the triangle plates whose first plastic step starts from
#: a homogeneous elastic state are exact with any of them; those whose first step goes deep into
#: plasticity from the virgin state only with 0.25 and below (2e-2 to 7e-2 with 0.5); the band
#: cylinder's first step takes the fewest iterations with 0.25-0.35 in one benchmark and 0.5 in
#: the other (49 and 64 with 0.25, 44 and 56 with 0.5, 53 and 69 in one pass)
CROWDED_METRIC_SCALE = 0.25
#: iterations of the polish of a step with interpolated states (:meth:`DDSolver._polish`)
POLISH_ITERATIONS = 10
#: global distances that differ by less than this fraction of the global norm of the material
#: states (the square root of the integral of |y|^2 in the metric of eq. 8) are equal: the
#: decisions on a global distance (progress, the stall, the polish) leave such differences to
#: round-off, which the partition and the parallel MUMPS solve (its last bits vary from run to
#: run) change (issue 37)
ROUND_OFF = 1e-12


def checked_moved_fraction(phi: float) -> float:
    """``phi`` as a float if it is a volume fraction in [0, 1) (``DDSolver(moved_fraction=)``),
    otherwise a ValueError."""
    phi = float(phi)
    if not 0.0 <= phi < 1.0:
        raise ValueError(f"moved_fraction must be in [0, 1), got {phi:g}")
    return phi


def checked_time(t: float, name: str = "t") -> float:
    """``t`` as a float if it is a finite number (the time of a load step), otherwise a
    ValueError naming ``name``. Any finite time is a load step (see :meth:`DDSolver.run`)."""
    try:
        value = float(t)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {t!r}") from None
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}: the boundary values and loads of a load step "
                         "are evaluated at its time")
    return value


class ConvergenceWarning(UserWarning):
    """The staggered iteration reached its iteration limit before the assignment settled."""


@dataclass
class StepInfo:
    """Summary of one converged (or stopped) load step.

    ``reactions``: one number per Dirichlet condition of the problem, in the order given to
    :class:`~ddfenics.solve.problem.DDProblem` (rigid-body pins included): the reaction force, the
    sum over the condition's dofs of the internal minus the external nodal forces of the
    step's stress sigma = z (all ranks; a condition on one component gives that component's
    force, one on all components the sum of all three). ``platens``: the displacement of
    every platen. ``restarts``: (iterations, global distance) of every start of a first step solved with
    ``restarts > 1`` (empty otherwise); the step reports the one kept. ``softened``: the
    iterations of the first pass of a crowded step, under the softened metric
    (``DDSolver(crowded_metric_scale=)``, included in ``iterations``; 0: one pass). ``polished``: the
    step ended on single data points (:meth:`DDSolver._polish`; interpolated history states
    only); its ``iterations`` and ``changed`` include the polish.
    """

    step: int
    t: float
    iterations: int
    converged: bool
    global_distance: float
    changed: list[int] = field(default_factory=list)
    reactions: list[float] = field(default_factory=list)
    platens: list[float] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    restarts: list[tuple[int, float]] = field(default_factory=list)
    polished: bool = False
    softened: int = 0


@dataclass
class _Pass:
    """The outcome of one staggered iteration from one start: a consistent pair z = P_C(y)."""

    iterations: int
    converged: bool
    changed: list[int]
    eps: np.ndarray
    sig: np.ndarray
    eps_star: np.ndarray
    sig_star: np.ndarray
    distance: np.ndarray
    state: MaterialStates
    global_distance: float
    search_time: float
    softened: int = 0   #: iterations of a crowded step's first pass (DDSolver._crowded_pass)


class _Safeguard:
    """Falls back from accelerated to plain updates by the :class:`Patience` rule: after
    ``patience.iterations`` iterations in a row without a new smallest step |y_new - y| or in a
    cycle (ddfenics.method.accelerated, point 4)."""

    def __init__(self, accelerate: bool, patience: Patience) -> None:
        self.accelerate = accelerate
        self.patience = patience
        self._best = np.inf
        self._stalled = 0

    def update(self, step: float, moved: int = 0, back: int = 0) -> None:
        """One accelerated iteration: its step, the points that moved, and of those, the points
        back at their state of two iterations before."""
        cycle = back > self.patience.cycle * moved
        if step < self._best * (1.0 - 1e-12) and not cycle:
            self._best, self._stalled = step, 0
        else:
            self._best, self._stalled = min(self._best, step), self._stalled + 1
        self.accelerate = self.accelerate and self._stalled < self.patience.iterations

    @property
    def watches_cycles(self) -> bool:
        """Whether the rule needs the points back at their state of two iterations before."""
        return self.accelerate and self.patience.cycle < 1.0


class DDSolver:
    """Staggered fixed-point solver of a :class:`~ddfenics.solve.problem.DDProblem`.

    Parameters
    ----------
    problem : the DD problem.
    max_iterations : iteration limit per step (a :class:`ConvergenceWarning` when reached).
    seed : seed of the random first assignment.
    warm_start : bound each search by the distance to the current assignment.
    initial : first assignment: "random" (seeded, paper §2.1), "elastic" (the projection of
        the linear elastic solution whose stiffness is the metric C), "current"
        (history-dependent problems: the initial material states), or an (M,) array of
        region-local data indices (an informed assignment, §4.2.5-4.2.6). Default: "current"
        for history-dependent problems, "random" otherwise.
    update : "plain" (eq. 9-14) or "accelerated" (:mod:`ddfenics.method.accelerated`). Default
        (:func:`~ddfenics.method.accelerated.default_update`): "accelerated" for history-dependent
        problems, "plain" otherwise.
    shift : the accelerated update's factor a of z~ = z + a J(z - y), 0 < a < 2 sqrt(2)
        (:mod:`ddfenics.method.accelerated`, point 5). Default: 2 (``HISTORY_SHIFT``) for
        history-dependent problems, whose plastic data are soft, 1/2 (``SHIFT``) otherwise.
    restarts : random starts of the first step (``initial="random"`` only); the lowest global
        distance wins.
    predictor : history-dependent problems: "path" (default) starts every load step, the first
        included, from the projection's prediction: the next state along the data paths of
        each point's current state (:meth:`~ddfenics.method.admissible.AdmissibleProjection.predict`);
        "none" from the current states (the last converged assignment, paper §2.1). Without
        history both start from the last converged states.
    moved_fraction : phi in [0, 1): a step ends when the points whose state moved hold at most
        this fraction of the volume (0, the default: when no state moves). The step ends on
        the consistent pair of the last iterate, z = P_C(y), as always.
    crowded_metric_scale : alpha in (0, 1]: the metric scale of the first of the two passes of
        a crowded step (module docstring); 1: one pass. Default :data:`CROWDED_METRIC_SCALE`
        for history problems with the nearest admissible data point and the path predictor;
        other problems have no crowded steps and take no value.

    After a step: ``steps`` (the :class:`StepInfo` of every solved step), ``eps, sig`` (mechanical states), ``eps_star, sig_star`` (material states),
    ``distance`` (d_e), ``state`` (the :class:`~ddfenics.method.states.MaterialStates`) and ``index``
    (data indices; with a local convex projection the data point of largest weight).
    ``eps, sig, eps_star, sig_star`` are (M, ncomp) arrays in Mandel notation
    (:mod:`ddfenics.data.notation`; ncomp = 6 in 3D, 3 in plane strain), ``distance`` and
    ``index`` (M,) arrays, with one row per material point of this rank in the order of
    ``problem.points`` (:class:`~ddfenics.fem.material_points.MaterialPoints`: owned cells in
    local order, the Gauss points of each cell in a row; ``problem.points.coordinates``
    are their positions). ``u`` is the displacement Function. A static problem needs no
    time: :meth:`solve` is the load step t = 1.
    """

    def __init__(self, problem: DDProblem, *, max_iterations: int = 200, seed: int = 0, warm_start: bool = True,
                 initial: str | np.ndarray | None = None, update: str | None = None, restarts: int = 1,
                 predictor: str = "path", shift: float | None = None, moved_fraction: float = 0.0,
                 crowded_metric_scale: float | None = None) -> None:
        if max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
        if predictor not in PREDICTORS:
            raise ValueError(f"predictor must be one of {PREDICTORS}, got {predictor!r}")
        lc = problem.local_convex
        if update is None:   # shifted candidates are the plain update's view of the shifted point
            update = default_update(problem.history is not None and not (lc is not None and lc.shifted_candidates))
        if update not in UPDATES:
            raise ValueError(f"unknown update {update!r}; choose one of {UPDATES}")
        if update == "accelerated" and lc is not None and lc.shifted_candidates:
            raise ValueError(f"LocalConvex.shifted_candidates={lc.shifted_candidates} shows the plain update the "
                             "accelerated update's search point; with update='accelerated' the search point is "
                             "already shifted: use shifted_candidates=0 or update='plain'")
        if shift is not None and update != "accelerated":
            raise ValueError(f"shift={shift} is the factor of the accelerated update; the {update!r} update searches "
                             "from z itself: leave shift unset or use update='accelerated'")
        crowds = problem.history is not None and lc is None and predictor == "path"
        if crowded_metric_scale is not None and not crowds:
            raise ValueError(f"crowded_metric_scale={crowded_metric_scale} is an option of history problems with "
                             "the nearest admissible data point (local_convex=None) and predictor='path', whose "
                             "steps can start crowds of points at shared states: leave it unset")
        if crowded_metric_scale is None:
            crowded_metric_scale = CROWDED_METRIC_SCALE if crowds else 1.0
        if not 0.0 < float(crowded_metric_scale) <= 1.0:
            raise ValueError(f"crowded_metric_scale must lie in (0, 1], got {crowded_metric_scale}")
        if int(restarts) != restarts or restarts < 1:
            raise ValueError(f"restarts must be an integer >= 1, got {restarts}")
        self.problem = problem
        self.max_iterations = int(max_iterations)
        self.seed = int(seed)
        self.warm_start = bool(warm_start)
        self.update = update
        self.restarts = int(restarts)
        self.predictor = predictor
        self.moved_fraction = checked_moved_fraction(moved_fraction)
        self.crowded_metric_scale = float(crowded_metric_scale)
        pts = problem.points
        self.comm: MPI.Comm = pts.comm
        self.state: MaterialStates | None = None
        self._given: np.ndarray | None = None
        has_history = problem.history is not None
        self.shift = checked_shift(shift) if shift is not None else (HISTORY_SHIFT if has_history else SHIFT)
        self._patience = default_patience(has_history, lc is not None)
        if initial is None:
            initial = "current" if has_history else "random"
        if isinstance(initial, str) and initial == "current" and not has_history:
            raise ValueError("initial='current' needs a history-dependent problem")
        if isinstance(initial, str):
            if initial not in INITIAL_ASSIGNMENTS:
                raise ValueError(f"unknown initial assignment {initial!r}; choose one of {INITIAL_ASSIGNMENTS} "
                                 "or give an array of data indices")
        else:
            self._given = np.asarray(initial, dtype=np.int64)
            self._check_index(self._given)
        self.initial = initial if isinstance(initial, str) else "given"
        if self.restarts > 1 and self.initial != "random":
            raise ValueError(f"restarts={self.restarts} needs initial='random' (a {self.initial!r} first "
                             "assignment is the same at every restart)")
        M, n = pts.M, pts.ncomp
        self.eps = np.zeros((M, n))
        self.sig = np.zeros((M, n))
        self.eps_star = np.zeros((M, n))
        self.sig_star = np.zeros((M, n))
        self.distance = np.zeros(M)
        self.steps: list[StepInfo] = []
        self._volume = pts.integral(np.ones(M))
        self._metric_rows = metric_rows([r.metric for r in problem.regions], pts.region)

    def _check_index(self, index: np.ndarray) -> None:
        pts = self.problem.points
        if index.shape != (pts.M,):
            raise ValueError(f"the initial assignment must have shape ({pts.M},), got {index.shape}")
        for r, reg in enumerate(self.problem.regions):
            sel = index[pts.region == r]
            if sel.size and (sel.min() < 0 or sel.max() >= len(reg.dataset)):
                raise ValueError(f"initial assignment out of range for region {reg.name!r} ({len(reg.dataset)} points)")

    @property
    def index(self) -> np.ndarray | None:
        """(M,) the data index of every material state (the heaviest of a combination)."""
        return None if self.state is None else self.state.index

    # ------------------------------------------------------------------ one step
    def solve_step(self, t: float) -> StepInfo:
        """Solve the load step at time ``t`` (eq. 9-14 until no material state moves); ``t``
        must be finite (:meth:`run` says what any finite time means)."""
        t = checked_time(t)
        pb = self.problem
        cs, proj = pb.constraint, pb.projection
        cs.set_time(t)
        tm0 = dict(cs.timings)
        starts, crowded = self._starts()
        passes = [self._crowded_pass(start) if crowded else self._iterate(start) for start in starts]
        best = self.comm.bcast(int(np.argmin([p.global_distance for p in passes])) if self.comm.rank == 0 else None,
                               root=0)
        p = passes[best]
        if best != len(passes) - 1:
            cs.project(p.eps_star, p.sig_star)   # u, eta and the platens of the pass kept
        p, polished = self._polish(p)
        if not p.converged:
            warnings.warn(f"load step t={t:g}: {p.changed[-1]} material state(s) still moved after "
                          f"{self.max_iterations} iterations; the step is not converged", ConvergenceWarning,
                          stacklevel=2)
        self.state = p.state
        cs.advance()
        proj.advance(p.state)   # history advances only here, at the end of a load step
        self.eps, self.sig, self.eps_star, self.sig_star, self.distance = p.eps, p.sig, p.eps_star, p.sig_star, \
            p.distance
        timings = {k: cs.timings[k] - tm0[k] for k in cs.timings} | {"search": sum(q.search_time for q in passes)}
        info = StepInfo(len(self.steps), float(t), p.iterations, p.converged, p.global_distance, p.changed,
                        cs.reactions(p.sig).tolist(), [pl.delta for pl in cs.boundary.platens], timings,
                        [(q.iterations, q.global_distance) for q in passes] if len(passes) > 1 else [], polished,
                        p.softened)
        self.steps.append(info)
        return info

    def _polish(self, p: _Pass) -> tuple[_Pass, bool]:
        """The step's answer on single data points, if it is better (and whether it was taken).

        A step with interpolated states ends when no combination moves by more than the
        projection's tolerance; where the data hold the solution itself, the combinations
        still carry small weights on far data points, which the next step's predictions
        inherit. From the vertex projection of the step's mechanical states
        (:meth:`~ddfenics.method.projection.DataProjection.vertices`), at most
        :data:`POLISH_ITERATIONS` plain iterations on single admissible data points; their
        answer replaces the step's if it converged, its global distance (eq. 7) is lower (by
        more than round-off, :data:`ROUND_OFF`) and
        no point dissipates less than its committed state (eq. 16). Otherwise the step's own
        pair is restored. Collective."""
        view = self.problem.projection.vertices()
        if view is None:
            return p, False
        start = view.project(p.eps, p.sig, p.state)[0]
        q = self._iterate(start, view, accelerate=False, max_iterations=POLISH_ITERATIONS,
                          abandon_above=2.0 * p.global_distance)
        better = q.converged and q.global_distance < p.global_distance - self._round_off(p.state)
        if self.comm.allreduce(better and bool(np.all(view.keeps_second_law(q.state))), op=MPI.LAND):
            return replace(q, iterations=p.iterations + q.iterations, changed=p.changed + q.changed,
                           search_time=p.search_time + q.search_time), True
        self.problem.constraint.project(p.eps_star, p.sig_star)   # u and eta of the step's pair
        return p, False

    def _starts(self) -> tuple[list[MaterialStates], bool]:
        """The material states the step's iteration(s) start from, and whether the step is
        crowded (module docstring)."""
        pts, cs, proj = self.problem.points, self.problem.constraint, self.problem.projection
        if self.state is None:
            if self.initial == "given":
                return [proj.from_index(self._given)], False
            if self.initial == "random":
                return [proj.from_index(proj.random_assignment(pts.global_index, pts.n_global, self.seed + i))
                        for i in range(self.restarts)], False
            if self.initial == "elastic":
                return [proj.project(*cs.elastic_state())[0]], False
            current = proj.current
        else:
            current = self.state
        if self.predictor == "none":
            return [current], False
        start = proj.predict(current, lambda: cs.project(current.eps, current.sig))
        return [start], self.crowded_metric_scale < 1.0 and proj.shared_start >= CROWDED_START

    def _crowded_pass(self, start: MaterialStates) -> _Pass:
        """A crowded step (module docstring): the iteration from ``start`` under the metric
        alpha C (the projection's :meth:`~ddfenics.method.admissible.AdmissibleProjection.softened`,
        with the accelerated update's shift under alpha C too; at most half the step's
        iterations), then under C from its end. Collective."""
        soft = self.problem.projection.softened(self.crowded_metric_scale)
        first = self._iterate(start, soft, max_iterations=max(1, self.max_iterations // 2),
                              shift_metrics=[r.metric for r in soft.regions])
        p = self._iterate(first.state, max_iterations=max(1, self.max_iterations - first.iterations))
        return replace(p, iterations=first.iterations + p.iterations, changed=first.changed + p.changed,
                       search_time=first.search_time + p.search_time, softened=first.iterations)

    def _query(self, eps: np.ndarray, sig: np.ndarray, eps_star: np.ndarray, sig_star: np.ndarray,
               accelerate: bool, metrics: Sequence | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The point the data set is searched from: z (plain) or the shifted z~ (accelerated,
        under the regions' ``metrics``, default the problem's)."""
        if not accelerate:
            return eps, sig
        metrics = [r.metric for r in self.problem.regions] if metrics is None else metrics
        return shifted_state(eps, sig, eps_star, sig_star, metrics, self.problem.points.region, factor=self.shift)

    def _iterate(self, state: MaterialStates, projection=None, *, accelerate: bool | None = None,
                 max_iterations: int | None = None, abandon_above: float = np.inf,
                 shift_metrics: Sequence | None = None) -> _Pass:
        """The staggered iteration from ``state`` until no material state moves (or, with
        plain updates, the global distance has not fallen for :data:`STALL` iterations: only
        near-ties still move; a global distance lower by round-off, :data:`ROUND_OFF`, is no
        progress). ``projection``: P_D (default the problem's); ``accelerate``:
        the accelerated update (default as the solver's); ``abandon_above``: stop, not
        converged, when the global distance of the first iteration exceeds it; ``shift_metrics``:
        the regions' metrics of the accelerated update's shift (default the problem's; the
        distances, the safeguard and the stall are measured under the problem's metric)."""
        pts, cs = self.problem.points, self.problem.constraint
        proj = self.problem.projection if projection is None else projection
        t_search = 0.0
        changed: list[int] = []
        converged = False
        gd_prev = gd_best = np.inf
        stalled = 0
        round_off = self._round_off(state)
        guard = _Safeguard(self.update == "accelerated" if accelerate is None else accelerate, self._patience)
        y_before: MaterialStates | None = None
        for it in range(1, (self.max_iterations if max_iterations is None else max_iterations) + 1):
            y = state
            eps, sig = cs.project(y.eps, y.sig)
            ts = perf_counter()
            query = self._query(eps, sig, y.eps, y.sig, guard.accelerate, shift_metrics)
            new, dist, tie_move = proj.project(*query, y, self.warm_start)
            t_search += perf_counter() - ts
            # the RMS state norm and the RMS local distance, computed only by projections that use them
            scale, distance = lambda: self._rms(y.eps, y.sig, 0.0, 0.0), lambda: self._rms(eps, sig, y.eps, y.sig)
            moved = proj.moved(new, y, scale, distance)
            # the points that moved back to their state of two iterations before (a cycle, Patience)
            back = moved & ~proj.moved(new, y_before, scale, distance) if guard.watches_cycles and y_before is not None \
                else np.zeros_like(moved)
            n_changed, n_strict, n_back = self.comm.allreduce(
                np.array([np.count_nonzero(moved), np.count_nonzero(moved & ~tie_move), np.count_nonzero(back)]),
                op=MPI.SUM).tolist()
            changed.append(n_changed)
            if n_changed == 0 or (self.moved_fraction and
                                  pts.integral(moved.astype(float)) <= self.moved_fraction * self._volume):
                converged = True
                break
            if guard.accelerate:   # the search distance is from z~: the true one is d(z, y_new)
                dist = np.sqrt(np.maximum(self._local_distance_sq(eps, sig, new.eps, new.sig), 0.0))
                guard.update(np.sqrt(max(pts.integral(self._local_distance_sq(new.eps, new.sig, y.eps, y.sig)), 0.0)),
                             n_changed, n_back)
            gd = float(np.sqrt(pts.integral(dist**2)))
            if it == 1 and gd > abandon_above:
                break
            if n_strict == 0 and gd >= gd_prev * (1.0 - 1e-12) - round_off:
                # only tie moves and no progress: stay (tied data points would alternate)
                converged = True
                break
            stalled = 0 if guard.accelerate or gd < gd_best * (1.0 - STALL_DECREASE) - round_off else stalled + 1
            gd_best = min(gd_best, gd)
            if stalled >= STALL:
                # plain updates that no longer lower the global distance: near-ties hopping
                converged = True
                break
            gd_prev = gd
            y_before, state = y, new
        # the consistent pair: z = P_C(y) with y the state it came from
        dist = np.sqrt(np.maximum(self._local_distance_sq(eps, sig, y.eps, y.sig), 0.0))
        gd = float(np.sqrt(pts.integral(dist**2)))
        return _Pass(it, converged, changed, eps, sig, y.eps, y.sig, dist, y, gd, t_search)

    def _round_off(self, states: MaterialStates) -> float:
        """:data:`ROUND_OFF` times the global norm of ``states``: global distances closer than
        this are equal. Collective."""
        return ROUND_OFF * float(np.sqrt(max(self.problem.points.integral(
            self._local_distance_sq(states.eps, states.sig, 0.0, 0.0)), 0.0)))

    def _rms(self, eps, sig, eps_star, sig_star) -> float:
        """RMS over the body of the local distance of eq. (8) between the two states."""
        return float(np.sqrt(max(self.problem.points.integral(self._local_distance_sq(eps, sig, eps_star, sig_star)),
                                 0.0) / self._volume))

    def _local_distance_sq(self, eps, sig, eps_star, sig_star) -> np.ndarray:
        out = np.empty(self.problem.points.M)
        eps_star = np.broadcast_to(eps_star, eps.shape)
        sig_star = np.broadcast_to(sig_star, sig.shape)
        for metric, sel in self._metric_rows:
            out[sel] = metric.local_distance_sq(eps[sel], sig[sel], eps_star[sel], sig_star[sel])
        return out

    # ------------------------------------------------------------------ load stepping
    def run(self, times: Iterable[float], writers: Sequence = (),
            progress: Callable[[StepInfo], None] | None = None) -> list[StepInfo]:
        """Solve a sequence of load steps; ``writers`` get ``write(solver, info)`` after each.

        Every time must be finite (all are checked before the first step). They need not
        increase or be positive: a time is the load parameter at which the boundary values
        and loads are evaluated, and the steps are solved in the order given, each from the
        last one's state. With history-dependent data the state of every step is committed in
        that order, so a time below the previous one is an unloading (a load cycle is
        ``[0.5, 1, 0.5, 0, 0.5, 1]``); a negative time evaluates callable values there (a ramp
        held at its first value, a linear law reversed)."""
        times = [checked_time(t, f"times[{i}]") for i, t in enumerate(times)]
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

    def solve(self) -> StepInfo:
        """Solve a static problem: the single load step t = 1, the boundary values and loads
        as given (a callable value is evaluated at t = 1). Calling it again iterates on from
        the last assignment."""
        return self.solve_step(1.0)

    @property
    def u(self) -> fem.Function:
        """The displacement of the last projection P_C (eq. 10), a dolfinx Function on
        ``problem.V``; overwritten by every iteration (copy it to keep a step's)."""
        return self.problem.constraint.u

    @property
    def local_distance(self) -> np.ndarray:
        """d_e (eq. 8) of every material point of this rank at the last step."""
        return self.distance

    def cell_distance(self) -> np.ndarray:
        """Element local distance (RMS of d_e over the cell's points) at the last step."""
        return self.problem.points.cell_rms(self.distance)
