"""The constraint set C_k and the projection P_C onto it (paper eq. 1-3, 9-13).

Given a material state y = (eps*, sig*) at every material point, the closest compatible and
equilibrated state z = (eps, sig) solves, with one matrix K = sum_e w_e B_e^T C_e B_e,

    K u   = sum_e w_e B_e^T C_e eps*_e                 (eq. 10, u meets the Dirichlet data)
    K eta = f_{k+1} - sum_e w_e B_e^T sig*_e            (eq. 11, eta meets the homogeneous data)
    eps_e = B_e u,   sig_e = sig*_e + C_e B_e eta       (eq. 12, 13)

K depends neither on the data nor on the load step: it is assembled and factored once per
simulation and reused for both solves of every iteration of every step.

Rigid platens (:class:`ddfenics.fem.bcs.Platen`) stay in the Dirichlet set of K. In force control
their displacement delta is a free unknown of the projection: with u_1 the (precomputed)
response to a unit platen displacement, u = u_0 + delta u_1 minimises the strain part of the
distance, and eta = eta_0 + gamma u_1 makes the platen resultant equal its prescribed force:

    G delta = sum_e w_e eps_1 . C (eps* - B u_0),
    G gamma = F + f . u_1 - sum_e w_e eps_1 . (sig* + C B eta_0),   G = sum_e w_e eps_1 . C eps_1

(a small matrix over the force-controlled platens), so switching control never touches K.
"""

from __future__ import annotations

from collections.abc import Sequence
from time import perf_counter

from .fem_utils import mandel_strain  # noqa: I001  (dolfinx_solver first)
import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
import dolfinx.fem.petsc as fpetsc
from petsc4py import PETSc

from ..errors import SingularProblemError
from ..method.metric import Metric, metric_rows
from .bcs import BodyForce, Dirichlet, Pressure, Traction
from .boundary import BoundaryData
from .material_points import MaterialPoints
from .rigid_modes import free_modes, near_null_space

LINEAR_SOLVERS = ("mumps-lu", "mumps-cholesky", "cg-gamg")
#: MUMPS CNTL(3): a pivot below this times ||K|| is null (null-pivot detection, ICNTL(24) = 1).
#: The MUMPS default (eps 1e-5 ||K||) misses the round-off pivots of rigid-body modes (3 of the
#: 6 of a free box found); 1e-12 finds all of them on 1 and 2 ranks.
NULL_PIVOT_THRESHOLD = 1e-12


def moduli_form(metrics: Sequence[Metric], region_tags: Sequence[int | None], dx: ufl.Measure,
                cell_tags: dmesh.MeshTags | None, trial: ufl.core.expr.Expr, test: ufl.core.expr.Expr) -> ufl.Form:
    """sum_r int_{Omega_r} (C_r trial) . test dx: the metric of every region between two Mandel
    vectors (the strains B du, B v of :func:`stiffness_form`, or the quadrature arguments of
    the B-bar stiffness, :mod:`ddfenics.fem.strain`).

    Each C_r enters as a ``fem.Constant``, not as literals: the compiled form depends on the
    number of distinct metrics, never on their values, so a problem with a new metric reuses
    the compiled kernels (bench/metric_rebuild.py)."""
    mesh = dx.ufl_domain()
    groups: dict[int, list[int]] = {}
    for r, m in enumerate(metrics):
        key = next((i for i, other in enumerate(metrics[:r]) if np.array_equal(other.C, m.C)), r)
        groups.setdefault(key, []).append(r)
    if len(groups) == 1:
        C = fem.Constant(mesh, metrics[0].C)
        return ufl.inner(C * trial, test) * dx
    if cell_tags is None or any(t is None for t in region_tags):
        raise ValueError("regions with different metrics need cell_tags and a tag per region")
    dxr = ufl.Measure("dx", domain=mesh, subdomain_data=cell_tags, metadata=dx.metadata())
    a = 0
    for key, regions in groups.items():
        C = fem.Constant(mesh, metrics[key].C)
        a = a + ufl.inner(C * trial, test) * dxr(tuple(int(region_tags[r]) for r in regions))
    return a


def stiffness_form(V: fem.FunctionSpace, metrics: Sequence[Metric], region_tags: Sequence[int | None],
                   dx: ufl.Measure, cell_tags: dmesh.MeshTags | None) -> ufl.Form:
    """a(u, v) = sum_r int_{Omega_r} C_r eps(u) . eps(v) dx: the bilinear form of K with the
    standard strain (:func:`moduli_form`)."""
    v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
    return moduli_form(metrics, region_tags, dx, cell_tags, mandel_strain(du), mandel_strain(v))


class ConstraintSet:
    """Compatibility, equilibrium and boundary conditions of a displacement space.

    Parameters
    ----------
    V : vector Lagrange displacement space (P1 or P2; tetrahedra, hexahedra, 2D cells).
    points : the material points (quadrature fields) of the problem.
    metrics : the metric of each region (``points.region`` indexes this list).
    dirichlet, loads : boundary conditions and loads (:mod:`ddfenics.fem.bcs`).
    facet_tags, cell_tags : mesh tags that integer ``where`` values refer to.
    region_tags : the cell tag of each region (None: all cells, single region only).
    linear_solver : "mumps-lu" (default), "mumps-cholesky" or "cg-gamg".
    """

    def __init__(self, V: fem.FunctionSpace, points: MaterialPoints, metrics: Sequence[Metric],
                 dirichlet: Sequence[Dirichlet] = (), loads: Sequence[Traction | Pressure | BodyForce] = (),
                 facet_tags: dmesh.MeshTags | None = None, cell_tags: dmesh.MeshTags | None = None,
                 region_tags: Sequence[int | None] = (None,), linear_solver: str = "mumps-lu",
                 rtol: float = 1e-12) -> None:
        if linear_solver not in LINEAR_SOLVERS:
            raise ValueError(f"unknown linear_solver {linear_solver!r}; choose one of {LINEAR_SOLVERS}")
        if len(region_tags) != len(metrics):
            raise ValueError(f"{len(metrics)} metrics but {len(region_tags)} region tags")
        self.V = V
        self.mesh = V.mesh
        self.points = points
        self.metrics = list(metrics)
        self._metric_rows = metric_rows(self.metrics, points.region)
        self.gdim = self.mesh.geometry.dim
        self.boundary = BoundaryData(V, dirichlet, loads, facet_tags, cell_tags, points.dx)
        self.u = fem.Function(V, name="displacement")
        self.eta = fem.Function(V, name="multiplier")
        self._Ceps_star = points.function()
        self._sig_star = points.function()
        self._eps_u = points.strain_expression(self.u)
        self._eps_eta = points.strain_expression(self.eta)
        v = ufl.TestFunction(V)
        self._L_u = fem.form(ufl.inner(self._Ceps_star, mandel_strain(v)) * points.dx)
        self._L_s = fem.form(ufl.inner(self._sig_star, mandel_strain(v)) * points.dx)
        self._b = fpetsc.create_vector(V)
        self._lift = fpetsc.create_vector(V)   # -K_{:,D} g of eq. (10), made by set_time
        t0 = perf_counter()
        self._stiffness = points.strain.stiffness(
            lambda trial, test: moduli_form(self.metrics, region_tags, points.dx, cell_tags, trial, test),
            self.boundary.bcs_u)
        self.K = self._stiffness.matrix
        t1 = perf_counter()
        self._ksp, null_pivots = self._make_solver(linear_solver, rtol)
        self._check_regular(null_pivots)
        #: one-off set-up times (s): matrix assembly and factorisation (or preconditioner set-up)
        self.setup_timings = {"assemble_matrix": t1 - t0, "factorise": perf_counter() - t1}
        #: accumulated wall time of the projection phases (s): rhs, solve, evaluate
        self.timings = {"rhs": 0.0, "solve": 0.0, "evaluate": 0.0}
        self.n_solves = 0
        self._platen_unit_fields()

    def _make_solver(self, kind: str, rtol: float) -> tuple[PETSc.KSP, int | None]:
        """The linear solver of K, set up (factorised); with MUMPS LU also the number of null
        pivots it met (INFOG(28)), else None (MUMPS detects no null pivot in an SPD, SYM=1,
        factorisation: it found none in a K with 6 free rigid-body modes)."""
        ksp = PETSc.KSP().create(self.mesh.comm)
        ksp.setOperators(self.K)
        pc = ksp.getPC()
        factor = None
        if kind.startswith("mumps"):
            ksp.setType("preonly")
            pc.setType("lu" if kind == "mumps-lu" else "cholesky")
            pc.setFactorSolverType("mumps")
            if kind == "mumps-cholesky":
                self.K.setOption(PETSc.Mat.Option.SPD, True)
            pc.setFactorSetUpSolverType()
            factor = pc.getFactorMatrix()
            if kind == "mumps-lu":
                factor.setMumpsIcntl(24, 1)                 # null-pivot detection
                factor.setMumpsCntl(3, NULL_PIVOT_THRESHOLD)
        else:
            ksp.setType("cg")
            ksp.setTolerances(rtol=rtol, atol=0.0, max_it=5000)
            pc.setType("gamg")
            self.K.setNearNullSpace(near_null_space(self.V))
            ksp.setInitialGuessNonzero(True)
        ksp.setUp()  # the factorisation happens here, once
        return ksp, int(factor.getMumpsInfog(28)) if kind == "mumps-lu" else None

    def _check_regular(self, null_pivots: int | None) -> None:
        """Raise :class:`SingularProblemError` if K is singular: rigid-body modes that no
        Dirichlet condition fixes (named), or null pivots of the factorisation."""
        free = free_modes(self.V, self.boundary.bcs_u)
        if not free and not null_pivots:
            return
        if free:
            msg = (f"the Dirichlet conditions leave {len(free)} rigid-body mode(s) free, so K is singular: "
                   f"{'; '.join(free)}")
            if null_pivots is not None:
                msg += f" (MUMPS: {null_pivots} null pivot(s))"
            msg += (". Fix them with Dirichlet conditions, e.g. Dirichlet(BOTTOM, 0.0, component=2) and "
                    "point or edge pins Dirichlet(lambda x: ..., 0.0, component=i)")
        else:
            msg = (f"K is singular (MUMPS: {null_pivots} null pivot(s)) although the Dirichlet conditions fix "
                   "every rigid-body mode of the mesh as a whole: a part of the mesh is disconnected or held by "
                   "no condition")
        self.destroy()
        raise SingularProblemError(msg, free, null_pivots)

    def _platen_unit_fields(self) -> None:
        """u_1 of every platen: the response to its unit displacement, all other Dirichlet
        data zero (one solve each, once); its strain at the material points and G."""
        bd, pts = self.boundary, self.points
        self._unit: list[tuple[fem.Function, np.ndarray, np.ndarray]] = []
        for bc in bd.bcs_u:
            bc.g.value[...] = 0.0
        for p in bd.platens:
            p.value.value[...] = 1.0
            with self._b.localForm() as b_local:
                b_local.set(0.0)
            self._stiffness.lift(self._b)
            fpetsc.set_bc(self._b, bd.bcs_u)
            u1 = fem.Function(self.V)
            self._solve(u1)
            eps1 = pts.evaluate_strain(pts.strain_expression(u1))
            self._unit.append((u1, eps1, self.apply_metric(eps1)))
            p.value.value[...] = 0.0
        n = len(self._unit)
        G = np.array([[float(pts.weights @ np.einsum("ij,ij->i", a[1], b[2])) for b in self._unit] for a in self._unit])
        self._G = self.mesh.comm.allreduce(G) if n else np.zeros((0, 0))
        self.n_solves = 0

    def _force_platens(self) -> list[int]:
        return [i for i, p in enumerate(self.boundary.platens) if p.mode == "force"]

    def _platen_correction(self, force: list[int], local: np.ndarray, common: np.ndarray | float = 0.0
                           ) -> np.ndarray:
        """Solve G_FF x = (sum over ranks of ``local``) + ``common`` (a rank-independent part)."""
        rhs = self.mesh.comm.allreduce(local) + common
        return np.linalg.solve(self._G[np.ix_(force, force)], rhs)

    # ------------------------------------------------------------------ per load step
    def set_time(self, t: float) -> None:
        """Boundary values and loads at time ``t``; assembles f_{k+1} (once per step)."""
        f = self.boundary.set_time(t)
        self._f_dot_u1 = np.array([f.dot(u1.x.petsc_vec) for u1, _, _ in self._unit])
        # the lifting of the Dirichlet data g in eq. (10), -K_{:,D} g: g changes only here, so
        # every iteration of the step adds this vector instead of lifting again
        with self._lift.localForm() as lift_local:
            lift_local.set(0.0)
        self._stiffness.lift(self._lift)

    def advance(self) -> None:
        """Commit a converged load step (platen positions)."""
        self.boundary.advance()

    @property
    def t(self) -> float | None:
        return self.boundary.t

    # ------------------------------------------------------------------ projection P_C
    def project(self, eps_star: np.ndarray, sig_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest compatible and equilibrated state to (eps*, sig*): eq. (10)-(13).

        Returns (eps, sig) at the material points; ``self.u`` and ``self.eta`` hold the
        displacement and the multiplier.
        """
        if self.t is None:
            raise RuntimeError("set_time(t) must be called before project()")
        pts, tm, bd = self.points, self.timings, self.boundary
        t0 = perf_counter()
        # sum w Bbar^T s = sum w B^T (Pi s): the strain operator's map of the fields
        pts.assign(self._Ceps_star, pts.strain.project(self.apply_metric(eps_star)))
        pts.assign(self._sig_star, pts.strain.project(sig_star))
        # eq. (10): K u = sum w B^T C eps*, u = g on the Dirichlet boundary
        self._assemble_rhs(self._L_u)
        self._b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self._b.axpy(1.0, self._lift)
        fpetsc.set_bc(self._b, bd.bcs_u)
        t1 = perf_counter()
        self._solve(self.u)
        t2 = perf_counter()
        # eq. (11): K eta = f - sum w B^T sig*, eta = 0 on the Dirichlet boundary
        self._assemble_rhs(self._L_s)
        self._b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self._b.aypx(-1.0, bd.f)
        fpetsc.set_bc(self._b, bd.bcs_homogeneous)
        t3 = perf_counter()
        self._solve(self.eta)
        t4 = perf_counter()
        eps = pts.evaluate_strain(self._eps_u)                                   # eq. (12)
        sig = sig_star + self.apply_metric(pts.evaluate_strain(self._eps_eta))  # eq. (13)
        if bd.platens:
            self._platens_in_projection(eps_star, eps, sig)
        t5 = perf_counter()
        tm["rhs"] += (t1 - t0) + (t3 - t2)
        tm["solve"] += (t2 - t1) + (t4 - t3)
        tm["evaluate"] += t5 - t4
        return eps, sig

    def _platens_in_projection(self, eps_star: np.ndarray, eps: np.ndarray, sig: np.ndarray) -> None:
        """Add the force-controlled platen modes to (u, eps) and (eta, sig), in place."""
        bd, w = self.boundary, self.points.weights
        force = self._force_platens()
        for p in bd.platens:
            p.delta = p.target
        if not force:
            return
        delta = self._platen_correction(force, np.array(
            [w @ np.einsum("ij,ij->i", eps_star - eps, self._unit[i][2]) for i in force]))
        external = np.array([bd.platens[i].target + self._f_dot_u1[i] for i in force])
        gamma = self._platen_correction(force, np.array(
            [-(w @ np.einsum("ij,ij->i", sig, self._unit[i][1])) for i in force]), external)
        for k, i in enumerate(force):
            u1, eps1, Ceps1 = self._unit[i]
            eps += delta[k] * eps1
            sig += gamma[k] * Ceps1
            self.u.x.array[:] += delta[k] * u1.x.array
            self.eta.x.array[:] += gamma[k] * u1.x.array
            bd.platens[i].delta = float(delta[k])

    def elastic_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The linear elastic solution with the metric as stiffness: K u = f, u = g on the
        Dirichlet boundary, platens in equilibrium with their forces; returns (B u, C B u)
        and leaves the platen displacements in the platens. Used to inform a first
        assignment, and as the linear elastic FE reference."""
        if self.t is None:
            raise RuntimeError("set_time(t) must be called before elastic_state()")
        bd = self.boundary
        with self._b.localForm() as b_local:
            b_local.set(0.0)
        self._b.axpy(1.0, bd.f)
        self._stiffness.lift(self._b)
        fpetsc.set_bc(self._b, bd.bcs_u)
        self._solve(self.u)
        eps = self.points.evaluate_strain(self._eps_u)
        force = self._force_platens()
        for p in bd.platens:
            p.delta = p.target
        if force:
            # platen equilibrium of the elastic state: G delta = F + f.u1 - sum w eps1.C eps0
            w = self.points.weights
            delta = self._platen_correction(
                force, np.array([-(w @ np.einsum("ij,ij->i", eps, self._unit[i][2])) for i in force]),
                np.array([bd.platens[i].target + self._f_dot_u1[i] for i in force]))
            for k, i in enumerate(force):
                eps += delta[k] * self._unit[i][1]
                self.u.x.array[:] += delta[k] * self._unit[i][0].x.array
                bd.platens[i].delta = float(delta[k])
        return eps, self.apply_metric(eps)

    def apply_metric(self, values: np.ndarray) -> np.ndarray:
        """C_e v_e at every material point (each point with its region's metric)."""
        rows = self._metric_rows
        if len(rows) == 1:
            return values @ rows[0][0].C.T
        out = np.empty_like(values)
        for m, sel in rows:
            out[sel] = values[sel] @ m.C.T
        return out

    def _assemble_rhs(self, form: fem.Form) -> None:
        with self._b.localForm() as b_local:
            b_local.set(0.0)
        fpetsc.assemble_vector(self._b, form)

    def _solve(self, w: fem.Function) -> None:
        self._ksp.solve(self._b, w.x.petsc_vec)
        reason = self._ksp.getConvergedReason()
        if reason < 0:
            raise RuntimeError(f"linear solve failed (PETSc KSP converged reason {reason})")
        w.x.scatter_forward()
        self.n_solves += 1

    # ------------------------------------------------------------------ checks and outputs
    def _internal_minus_external(self, sig: np.ndarray) -> PETSc.Vec:
        """sum_e w_e B_e^T sig_e - f, assembled (a new vector)."""
        self.points.assign(self._sig_star, self.points.strain.project(sig))
        r = fpetsc.create_vector(self.V)
        with r.localForm() as rl:
            rl.set(0.0)
        fpetsc.assemble_vector(r, self._L_s)
        r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        r.axpy(-1.0, self.boundary.f)
        return r

    def residual(self, sig: np.ndarray) -> np.ndarray:
        """Equilibrium residual sum_e w_e B_e^T sig_e - f (eq. 2) at this rank's owned dofs,
        with the Dirichlet rows zeroed (there it is the reaction)."""
        r = self._internal_minus_external(sig)
        fpetsc.set_bc(r, self.boundary.bcs_homogeneous)
        out = r.array.copy()
        r.destroy()
        return out

    def reactions(self, sig: np.ndarray) -> np.ndarray:
        """Reaction force of every Dirichlet condition (sum of the residual over its dofs)."""
        r = self._internal_minus_external(sig)
        out = self.boundary.reactions(r)
        r.destroy()
        return out

    @property
    def dirichlet_specs(self) -> list[Dirichlet]:
        return list(self.boundary.dirichlet)

    def destroy(self) -> None:
        self._ksp.destroy()
        self._stiffness.destroy()
        self._b.destroy()
        self._lift.destroy()
        self.boundary.destroy()
