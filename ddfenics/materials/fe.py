r"""Conventional FE reference: Newton-Raphson with return mapping at the quadrature points.

:class:`ConstitutiveFE` solves the small-strain boundary value problem of a DD problem with a
constitutive model (e.g. :class:`~ddfenics.materials.drucker_prager.DruckerPrager`) in place
of the data: the answer a history-dependent DD solution must approach (issue 4, "Validation
2"), and the conventional solve it is timed against (issue 7).

Discretisation. Displacement u in a vector Lagrange space (P1 or P2 on hexahedra or tetrahedra;
in plane strain on quadrilaterals or triangles, the points carrying the in-plane Mandel
components and the models' states the 3D ones), material points e with volume weights w_e
at the Gauss points of the DD problem
(:class:`~ddfenics.fem.material_points.MaterialPoints`, same quadrature), Mandel strain
``ε_e = ε⁰_e + B_e u`` (B_e the points' strain operator: standard, or the mean-dilatation
B-bar of :mod:`ddfenics.fem.strain`, also in R and K) where ``ε⁰`` is the strain of the initial material state (zero, or
``C⁻¹σ⁰`` under an initial stress σ⁰: the body starts at σ⁰ with u = 0). Each region r has
its own model; at load step k+1 (time t) the model maps ``ε_e`` and the state committed at
step k to ``σ_e`` and the consistent tangent ``C_e = ∂σ_e/∂ε_e`` (backward-Euler return
mapping). Newton's method on

    R(u) = Σ_e w_e B_eᵀ σ_e(ε_e) - f(t) = 0   at the free dofs,    u = g(t) on Γ_D,

    K_i Δu = -R(u_i),   K_i = Σ_e w_e B_eᵀ C_e B_e,   u_{i+1} = u_i + Δu,

with K re-assembled and re-factorised (MUMPS LU: K is non-symmetric for non-associated flow)
at every iteration; the first iteration of a step uses the tangent and stress of the last
converged state and imposes the new Dirichlet values (lifting), later ones have homogeneous
Dirichlet increments. Convergence: ``|R_free| <= rtol · max(|F_int|, |f|, F_ref)`` (Euclidean
norms; ``F_int = Σ_e w_e B_eᵀ σ_e`` over all dofs, so the scale includes the reactions; F_ref the
largest |F_int| of the committed states, so that a state of no force, an elastic body brought
back to its initial displacement, is judged against the forces of the load history and not
against its own round-off: without it Newton stalled there at a relative residual of 0.25),
checked after every solve (at least one per step). An update that does not lower the residual below the
last one is halved up to ``line_search`` times (backtracking: where a non-smooth return, the
Drucker-Prager apex under extension, makes full updates stall; the band cylinder reversed into
extension stalled at a residual of 0.92 and converges in 9 iterations with it). A failing step
is halved up to ``max_halvings`` times, then :class:`NewtonConvergenceError` names it. The material history is committed only at
converged (sub)steps.

Outputs per step: material strain, stress, free energy A and dissipation D at the points
((M, ncomp) / (M,)), the displacement, the reaction of every Dirichlet condition (the residual
summed over its dofs, :meth:`ddfenics.fem.boundary.BoundaryData.reactions`), Newton iterations,
residual history and timings; and the external work, cumulated by the trapezoidal rule

    W_{k+1} = W_k + ½ (P_k + P_{k+1}) · (u_{k+1} - u_k),   P = f at free dofs, F_int on Γ_D

(loads plus support reactions; ``P_0 = F_int`` of the initial state, which is f(0) at the free
dofs when the initial stress is equilibrated and 0 without one). For a model with the exact
mid-point energy identity (the Drucker-Prager model, identity (*) of
:mod:`ddfenics.materials.drucker_prager`) the balance ``W = Σ_e w_e (A_e + D_e) - Σ_e w_e A_e(0)``
holds to the Newton tolerance.

Boundary conditions and loads come from :mod:`ddfenics.fem.bcs` through
:class:`~ddfenics.fem.boundary.BoundaryData`: Dirichlet, Pressure, Traction, BodyForce; a rigid
:class:`~ddfenics.fem.bcs.Platen` in displacement mode is a plain Dirichlet condition. A
force-controlled platen is not supported (it would add the platen force as an equation of the
Newton system): :class:`NotImplementedError` at the step that asks for one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from time import perf_counter
from typing import Any

from ..fem.material_points import MaterialPoints  # noqa: I001  (dolfinx_solver first)
import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
import dolfinx.fem.petsc as fpetsc
from mpi4py import MPI
from petsc4py import PETSc

from ..fem.bcs import BodyForce, Dirichlet, Platen, Pressure, Traction
from ..fem.boundary import BoundaryData
from ..fem.fem_utils import mandel_strain, quadrature_space
from ..solve.problem import DDProblem, cell_regions, default_quadrature_degree
from .driver import MaterialModel
from .mandel_points import carried_components

TIMERS = ("evaluate", "constitutive", "assemble", "factorise", "solve")


class NewtonConvergenceError(RuntimeError):
    """Newton's method failed on the load step from ``t_start`` to ``t``."""

    def __init__(self, t_start: float, t: float, detail: str, residuals: Sequence[float]) -> None:
        self.t_start, self.t, self.residuals = t_start, t, list(residuals)
        seq = ", ".join(f"{r:.2e}" for r in self.residuals[-6:])
        super().__init__(f"load step t = {t_start:g} -> {t:g}: Newton iteration failed ({detail}); "
                         f"last relative residuals [{seq}]")


@dataclass
class NewtonStep:
    """Summary of one converged call of :meth:`ConstitutiveFE.solve`.

    ``times`` are the end times of the converged sub-steps (``[t]`` without halving),
    ``strains`` the material strains (M, ncomp) at their ends (the points' strain paths through
    the step, e.g. for ideal data along them) and ``residuals`` the relative residual after
    each Newton iteration of each of them;
    ``iterations`` counts all iterations (linear solves) of the step, failed attempts
    included; ``halvings`` the failed attempts; ``timings`` the wall times (s) of the step.
    """

    t: float
    iterations: int
    times: list[float]
    residuals: list[list[float]]
    reactions: np.ndarray
    timings: dict[str, float]
    halvings: int = 0
    strains: list[np.ndarray] = field(default_factory=list)

    @property
    def substeps(self) -> int:
        return len(self.times)


def _region_stresses(initial_stress: Any, n: int) -> list[np.ndarray | None]:
    """None, one (6,) stress for all regions, or one (6,)/None per region."""
    if initial_stress is None:
        return [None] * n
    if isinstance(initial_stress, Sequence) and any(s is None for s in initial_stress):
        if len(initial_stress) != n:
            raise ValueError(f"{len(initial_stress)} initial stresses for {n} regions")
        return [None if s is None else _region_stresses(s, 1)[0] for s in initial_stress]
    a = np.asarray(initial_stress, dtype=float)
    if a.shape == (6,):
        return [a] * n
    if a.shape == (n, 6):
        return list(a)
    raise ValueError(f"initial_stress must be a 3D Mandel stress (6,) or one per region ({n}, 6), "
                     f"got shape {a.shape}")


class ConstitutiveFE:
    """Newton-Raphson FE solution with a constitutive model per region (see module doc).

    Parameters
    ----------
    V : vector Lagrange displacement space of a 3D mesh, or of a 2D mesh (plane strain: the
        points carry the 3 in-plane Mandel components, the models' states stay 3D).
    models : one model for all cells, or one per region (``update(eps, state) -> (sigma,
        tangent, new_state)`` and ``initial_state(n, stress)``, the driver's protocol).
    dirichlet, loads : :mod:`ddfenics.fem.bcs` specifications (platens in displacement mode only).
    facet_tags, cell_tags : mesh tags that integer ``where`` / region tags refer to.
    region_tags : cell tag of each region (``(None,)``: one region, all cells). Not with
        ``points``, whose regions index ``models``.
    initial_stress : None, a 3D Mandel stress (6,) (also in plane strain) for all regions, or
        one per region (an (n_regions, 6) array or a list of (6,)/None): the stress at u = 0,
        which the loads and supports of the first step must equilibrate (e.g. ``-p0 I`` with a
        lateral pressure p0).
    points : material points to use (e.g. a DD problem's); default: built on ``V`` with
        ``quadrature_degree`` (default :func:`ddfenics.solve.problem.default_quadrature_degree`).
    rtol : relative residual tolerance; max_iterations : Newton iterations per attempt;
    max_halvings : how often a failing step may be halved (0: fail at once).
    line_search : at most this many backtracking halvings of a Newton update whose residual
        has not fallen below the last one (0: full Newton updates). Non-smooth returns (the
        Drucker-Prager apex under extension) can make full updates stall.
    strain : the strain operator, ``"standard"`` (default) or ``"b-bar"`` (mean dilatation, free
        of volumetric locking; :mod:`ddfenics.fem.strain`); with ``points``, theirs.
    """

    def __init__(self, V: fem.FunctionSpace, models: MaterialModel | Sequence[MaterialModel],
                 dirichlet: Sequence[Dirichlet | Platen] = (),
                 loads: Sequence[Traction | Pressure | BodyForce] = (), *,
                 facet_tags: dmesh.MeshTags | None = None, cell_tags: dmesh.MeshTags | None = None,
                 region_tags: Sequence[int | None] = (None,), initial_stress: Any = None,
                 points: MaterialPoints | None = None, quadrature_degree: int | None = None,
                 rtol: float = 1e-10, max_iterations: int = 25, max_halvings: int = 0,
                 line_search: int = 4, strain: str | None = None) -> None:
        msh = V.mesh
        gdim = msh.geometry.dim
        if gdim not in (2, 3) or V.ufl_element().reference_value_shape != (gdim,):
            raise ValueError(f"ConstitutiveFE needs a vector displacement space of the mesh's dimension (2 or 3), "
                             f"got shape {V.ufl_element().reference_value_shape} on a {gdim}D mesh")
        self.models = list(models) if isinstance(models, Sequence) else [models]
        n_regions = len(self.models)
        if not 0 < rtol < 1e-3:
            raise ValueError(f"rtol must lie in (0, 1e-3), got {rtol}")
        if int(max_iterations) != max_iterations or max_iterations < 1:
            raise ValueError(f"max_iterations must be a positive integer, got {max_iterations}")
        if int(max_halvings) != max_halvings or max_halvings < 0:
            raise ValueError(f"max_halvings must be a non-negative integer, got {max_halvings}")
        if int(line_search) != line_search or line_search < 0:
            raise ValueError(f"line_search must be a non-negative integer, got {line_search}")
        if points is None:
            if len(region_tags) != n_regions:
                raise ValueError(f"{n_regions} models but {len(region_tags)} region tags")
            degree = default_quadrature_degree(V) if quadrature_degree is None else int(quadrature_degree)
            points = MaterialPoints(V, degree, cell_regions(msh, region_tags, cell_tags),
                                    strain="standard" if strain is None else strain)
        else:
            if strain is not None and strain != points.strain.name:
                raise ValueError(f"strain {strain!r} differs from the points' strain {points.strain.name!r}")
            if tuple(region_tags) != (None,):
                raise ValueError("give region_tags or points, not both: the points carry the regions")
            if points.mesh is not msh:
                raise ValueError("points live on another mesh than V")
            if quadrature_degree is not None and quadrature_degree != points.degree:
                raise ValueError(f"quadrature_degree {quadrature_degree} differs from the points' "
                                 f"degree {points.degree}")
            used = msh.comm.allreduce(int(points.region.max(initial=-1)), op=MPI.MAX)
            if used >= n_regions:
                raise ValueError(f"the points have {used + 1} regions but {n_regions} models were given")
        self.V, self.mesh, self.points = V, msh, points
        self.rtol, self.max_iterations, self.max_halvings = float(rtol), int(max_iterations), int(max_halvings)
        self.line_search = int(line_search)
        self.boundary = BoundaryData(V, dirichlet, loads, facet_tags, cell_tags, points.dx)

        # material states of the regions present on this rank (None where a region has no point)
        self._index = [np.flatnonzero(points.region == r) for r in range(n_regions)]
        self.states: list[Any] = []
        stresses = _region_stresses(initial_stress, n_regions)
        for r, (model, idx) in enumerate(zip(self.models, self._index)):
            try:
                self.states.append(model.initial_state(len(idx), stresses[r]) if len(idx) else None)
            except ValueError as exc:
                raise ValueError(f"region {r}: {exc}") from None
        M, nc = points.M, points.ncomp
        #: the components of the models' 3D Mandel states the points carry: all (3D), or the
        #: in-plane ones of plane strain (2D; the models hold the out-of-plane strain)
        self._components = carried_components(nc)
        self.initial_strain = self.strain
        self._sig_n = self.stress
        self._C_n = np.zeros((M, nc, nc))
        for model, idx, st in zip(self.models, self._index, self.states):
            if st is not None:
                self._C_n[idx] = model.update(st.strain[:, self._components], st)[1]
        self._A0 = points.integral(self._gather("free_energy", (M,)))

        # compiled once: strain expression, residual and tangent forms
        self.u = fem.Function(V, name="displacement")
        self._du = fem.Function(V)
        self._sig_q = points.function()
        self._C_q = fem.Function(quadrature_space(msh, points.degree, (nc, nc)))
        self._eps_expr = points.strain_expression(self.u)
        v = ufl.TestFunction(V)
        self._L = fem.form(ufl.inner(self._sig_q, mandel_strain(v)) * points.dx)
        self._stiffness = points.strain.stiffness(
            lambda trial, test: ufl.inner(ufl.dot(self._C_q, trial), test) * points.dx, self.boundary.bcs_u)
        self.K = self._stiffness.matrix
        self._F, self._R, self._Rfree, self._b = (fpetsc.create_vector(V) for _ in range(4))
        self._ksp = PETSc.KSP().create(msh.comm)
        self._ksp.setType("preonly")
        self._ksp.getPC().setType("lu")
        self._ksp.getPC().setFactorSolverType("mumps")
        # committed state at t = 0: F_int, power vector P_0 = F_int (= f(0) at the free dofs
        # when the initial stress is equilibrated), displacement, reactions
        f0 = self.boundary.set_time(0.0)
        self._assign_quadrature(self._sig_n, self._C_n)
        self._assemble_internal()
        self._F_n = self._F.copy()
        #: the largest |F_int| of the committed states: the force scale of the convergence test
        self._force_scale = self._F.norm()
        self._P_n = self._F.copy()
        self._u_n = self.u.x.petsc_vec.copy()
        self._R.waxpy(-1.0, f0, self._F)
        self.reactions = self.boundary.reactions(self._R)
        self.t = 0.0
        self.external_work = 0.0
        self.timings = dict.fromkeys(TIMERS, 0.0)
        self.n_steps = 0
        self.total_iterations = 0

    @classmethod
    def from_problem(cls, problem: DDProblem, models: MaterialModel | Sequence[MaterialModel],
                     initial_stress: Any = None, **options: Any) -> "ConstitutiveFE":
        """The boundary value problem of a DD problem (space, points, boundary conditions,
        loads, regions), solved with ``models`` (one per region, in the problem's order)."""
        bd = problem.constraint.boundary
        return cls(problem.V, models, bd.dirichlet, bd.loads, facet_tags=problem.facet_tags,
                   cell_tags=problem.cell_tags, initial_stress=initial_stress, points=problem.points, **options)

    # ------------------------------------------------------------------ committed state
    @property
    def strain(self) -> np.ndarray:
        """Material strain ε⁰ + B u at the points, (M, ncomp): 6 Mandel components in 3D, the 3
        in-plane ones in plane strain (2D)."""
        return self._gather("strain", (self.points.M, 6))[:, self._components]

    @property
    def stress(self) -> np.ndarray:
        """Material stress at the points, (M, ncomp) (as :attr:`strain`)."""
        return self._gather("stress", (self.points.M, 6))[:, self._components]

    @property
    def free_energy(self) -> np.ndarray:
        return self._gather("free_energy", (self.points.M,))

    @property
    def dissipation(self) -> np.ndarray:
        """Cumulative dissipation D at the points, (M,)."""
        return self._gather("dissipation", (self.points.M,))

    @property
    def energy_balance(self) -> tuple[float, float]:
        """(W_ext, Σ_e w_e (A_e + D_e) - Σ_e w_e A_e(0)): equal for an exact model."""
        stored = self.points.integral(self.free_energy + self.dissipation) - self._A0
        return self.external_work, stored

    def _gather(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        out = np.zeros(shape)
        for idx, st in zip(self._index, self.states):
            if st is not None:
                out[idx] = getattr(st, name)
        return out

    # ------------------------------------------------------------------ load stepping
    def solve(self, t: float) -> NewtonStep:
        """Advance from the committed time to ``t``: Newton, halving failing (sub)steps up to
        ``max_halvings`` times; the history is committed at every converged (sub)step."""
        t = float(t)
        if not t > self.t:
            raise ValueError(f"load steps must go forward in time: t = {t:g} <= {self.t:g}")
        step = NewtonStep(t, 0, [], [], np.zeros(0), dict.fromkeys(TIMERS, 0.0))
        self._advance(self.t, t, 0, step)
        step.reactions = self.reactions.copy()
        for k, v in step.timings.items():
            self.timings[k] += v
        self.n_steps += 1
        self.total_iterations += step.iterations
        return step

    def _advance(self, t0: float, t1: float, depth: int, step: NewtonStep) -> None:
        history, detail, accepted = self._newton(t1, step)
        if accepted is not None:
            self._commit(t1, *accepted)
            step.times.append(t1)
            step.strains.append(self.strain)
            step.residuals.append(history)
            return
        self._restore()
        if depth == self.max_halvings:
            halved = f" after {depth} halving(s)" if depth else ""
            raise NewtonConvergenceError(t0, t1, detail + halved, history)
        step.halvings += 1
        tm = 0.5 * (t0 + t1)
        self._advance(t0, tm, depth + 1, step)
        self._advance(tm, t1, depth + 1, step)

    def _set_time(self, t: float) -> PETSc.Vec:
        f = self.boundary.set_time(t)
        for p in self.boundary.platens:
            if p.mode == "force":
                raise NotImplementedError(
                    f"dirichlet[{p.index}] is a force-controlled platen at t = {t:g}: ConstitutiveFE "
                    "supports platens in displacement mode only; prescribe the top displacement "
                    "(Platen in 'displacement' mode or Dirichlet) or apply the force as a Traction/"
                    "Pressure on the face")
        return f

    def _newton(self, t: float, step: NewtonStep
                ) -> tuple[list[float], str, tuple[list[Any], np.ndarray, np.ndarray] | None]:
        """Newton iterations from the committed state to time ``t`` (``u`` updated in place).
        Returns the relative residuals, the reason of a failure and, on convergence, the
        trial states, stresses and tangents to commit (None on failure)."""
        f = self._set_time(t)
        tm = step.timings
        history: list[float] = []
        # start from the committed stress, tangent and internal force
        self._assign_quadrature(self._sig_n, self._C_n)
        self._F_n.copy(self._F)
        trial: list[Any] = list(self.states)
        for _ in range(self.max_iterations):
            step.iterations += 1
            t0 = perf_counter()
            self._stiffness.assemble()
            with self._b.localForm() as b_local:
                b_local.set(0.0)
            self._stiffness.lift(self._b, x0=self.u.x.petsc_vec, alpha=-1.0)
            self._b.axpy(1.0, self._F)                                    # b = R(u) = F_int - f, lifted
            self._b.axpy(-1.0, f)
            fpetsc.set_bc(self._b, self.boundary.bcs_u, x0=self.u.x.petsc_vec, alpha=-1.0)
            t1 = perf_counter()
            try:
                self._ksp.setOperators(self.K)
                self._ksp.setUp()                                         # MUMPS LU factorisation
                t2 = perf_counter()
                self._ksp.solve(self._b, self._du.x.petsc_vec)
            except PETSc.Error as exc:
                return history, f"linear solver error {exc}", None
            t3 = perf_counter()
            tm["assemble"] += t1 - t0
            tm["factorise"] += t2 - t1
            tm["solve"] += t3 - t2
            if self._ksp.getConvergedReason() < 0:
                return history, f"linear solve failed (KSP reason {self._ksp.getConvergedReason()})", None
            self.u.x.petsc_vec.axpy(-1.0, self._du.x.petsc_vec)           # u <- u + Δu, Δu = -du
            r, sig, C, failure = self._residual(f, trial, tm)
            # backtracking: while the residual has not fallen, halve the last step
            alpha = 1.0
            for _ in range(self.line_search if history else 0):
                if failure or not r >= history[-1]:
                    break
                self.u.x.petsc_vec.axpy(0.5 * alpha, self._du.x.petsc_vec)
                alpha *= 0.5
                r, sig, C, failure = self._residual(f, trial, tm)
            if failure:
                return history, failure, None
            history.append(float(r))
            if r <= self.rtol:
                return history, "", (trial, sig, C)
        return history, f"no convergence in {self.max_iterations} iterations", None

    def _residual(self, f: PETSc.Vec, trial: list[Any], tm: dict[str, float]
                  ) -> tuple[float, np.ndarray, np.ndarray, str]:
        """The relative residual at the current ``u`` (material update from the committed
        states into ``trial``), the stresses and tangents, and the reason of a failure ("" if
        none)."""
        t4 = perf_counter()
        self.u.x.scatter_forward()
        eps = self.initial_strain + self.points.evaluate_strain(self._eps_expr)
        t5 = perf_counter()
        if not self.mesh.comm.allreduce(bool(np.all(np.isfinite(eps))), op=MPI.LAND):   # all ranks alike
            return np.inf, self._sig_n, self._C_n, "non-finite displacement"
        sig, C = self._sig_n.copy(), self._C_n.copy()
        for r, (model, idx, st) in enumerate(zip(self.models, self._index, self.states)):
            if st is not None:
                sig[idx], C[idx], trial[r] = model.update(eps[idx], st)
        t6 = perf_counter()
        self._assign_quadrature(sig, C)
        self._assemble_internal()
        self._R.waxpy(-1.0, f, self._F)
        self._R.copy(self._Rfree)
        fpetsc.set_bc(self._Rfree, self.boundary.bcs_homogeneous)
        scale = max(self._F.norm(), f.norm(), self._force_scale)
        r = self._Rfree.norm() / scale if scale > 0 else self._Rfree.norm()
        t7 = perf_counter()
        tm["evaluate"] += t5 - t4
        tm["constitutive"] += t6 - t5
        tm["assemble"] += t7 - t6
        return float(r), sig, C, "" if np.isfinite(r) else "non-finite residual"

    def _commit(self, t: float, trial: list[Any], sig: np.ndarray, C: np.ndarray) -> None:
        """Commit the converged (sub)step: states, external work, reactions, platens."""
        self.states = list(trial)
        self._sig_n, self._C_n = sig, C
        P = self._F.copy()
        P.axpy(-1.0, self._Rfree)                                         # f at free dofs, F_int on Γ_D
        du = self.u.x.petsc_vec.copy()
        du.axpy(-1.0, self._u_n)
        P_sum = P.copy()
        P_sum.axpy(1.0, self._P_n)
        self.external_work += 0.5 * P_sum.dot(du)
        for vec in (P_sum, du, self._P_n):
            vec.destroy()
        self._P_n = P
        self._F.copy(self._F_n)
        self._force_scale = max(self._force_scale, self._F.norm())
        self.u.x.petsc_vec.copy(self._u_n)
        self.reactions = self.boundary.reactions(self._R)
        for p in self.boundary.platens:
            p.delta = p.target
        self.boundary.advance()
        self.t = t

    def _restore(self) -> None:
        """Back to the committed displacement and boundary data after a failed attempt."""
        self._u_n.copy(self.u.x.petsc_vec)
        self.u.x.scatter_forward()
        self.boundary.set_time(self.t)

    # ------------------------------------------------------------------ helpers
    def _assign_quadrature(self, sig: np.ndarray, C: np.ndarray) -> None:
        # sum w Bbar^T sig = sum w B^T (Pi sig) (:mod:`ddfenics.fem.strain`)
        self.points.assign(self._sig_q, self.points.strain.project(sig))
        self.points.assign(self._C_q, C.reshape(C.shape[0], -1))

    def _assemble_internal(self) -> None:
        """F_int = Σ_e w_e B_eᵀ σ_e from the stress quadrature function (all dofs)."""
        with self._F.localForm() as F_local:
            F_local.set(0.0)
        fpetsc.assemble_vector(self._F, self._L)
        self._F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def residual(self) -> np.ndarray:
        """Equilibrium residual F_int - f of the last converged step (after construction: of
        the initial state at t = 0) at this rank's owned dofs, Dirichlet rows zeroed."""
        R = self._F_n.copy()
        R.axpy(-1.0, self.boundary.f)
        fpetsc.set_bc(R, self.boundary.bcs_homogeneous)
        out = R.array.copy()
        R.destroy()
        return out

    def destroy(self) -> None:
        self._ksp.destroy()
        self._stiffness.destroy()
        for vec in (self._F, self._R, self._Rfree, self._b, self._F_n, self._P_n, self._u_n):
            vec.destroy()
        self.boundary.destroy()

