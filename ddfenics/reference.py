"""Conventional FE references for validating DD solutions.

:class:`LinearElasticFE` solves the same boundary value problem as a :class:`DDProblem`
with a linear elastic law sig = C_r eps per region, by an independent code path (its own
forms, assembly and solver), and evaluates strain and stress at the DD material points.
With data sampled from that law, it is the exact answer the DD solution must approach.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from . import fem_utils  # noqa: F401,I001  (dolfinx_solver first)
import numpy as np
import numpy.typing as npt
import ufl
from dolfinx import fem
import dolfinx.fem.petsc as fpetsc
from petsc4py import PETSc

from .boundary import BoundaryData
from .constraint import stiffness_form
from .metric import Metric

if TYPE_CHECKING:
    from .problem import DDProblem


class LinearElasticFE:
    """Linear elastic FE solution of a DD problem's boundary value problem.

    Parameters
    ----------
    problem : the DD problem whose mesh, space, boundary conditions, loads and material
        points are used.
    stiffness : the elasticity matrix (Mandel) of each region, or one for all.
    """

    def __init__(self, problem: "DDProblem", stiffness: npt.ArrayLike | Sequence[npt.ArrayLike]) -> None:
        C = np.asarray(stiffness, dtype=float)
        n = len(problem.regions)
        mats = [Metric(C)] * n if C.ndim == 2 else [Metric(c) for c in C]
        if len(mats) != n:
            raise ValueError(f"{len(mats)} stiffness matrices for {n} regions")
        self.problem = problem
        V, pts = problem.V, problem.points
        bd = problem.constraint.boundary
        self.boundary = BoundaryData(V, bd.dirichlet, bd.loads, problem.facet_tags, problem.cell_tags, pts.dx)
        a = stiffness_form(V, mats, [r.tag for r in problem.regions], pts.dx, problem.cell_tags)
        self.u = fem.Function(V, name="displacement_fe")
        L = self.boundary.load_form
        if L is None:
            L = fem.form(ufl.inner(fem.Constant(V.mesh, np.zeros(V.mesh.geometry.dim)), ufl.TestFunction(V)) * pts.dx)
        self._A = fpetsc.assemble_matrix(fem.form(a), bcs=self.boundary.bcs_u)
        self._A.assemble()
        self._a = fem.form(a)
        self._L = L
        self._ksp = PETSc.KSP().create(V.mesh.comm)
        self._ksp.setOperators(self._A)
        self._ksp.setType("preonly")
        self._ksp.getPC().setType("lu")
        self._ksp.getPC().setFactorSolverType("mumps")
        self._b = fpetsc.create_vector(V)
        self._mats = mats
        self._eps = pts.strain_expression(self.u)

    def solve(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Solve at time ``t``; returns (eps, sig) at the DD material points."""
        self.boundary.set_time(t)
        with self._b.localForm() as bl:
            bl.set(0.0)
        fpetsc.assemble_vector(self._b, self._L)
        fpetsc.apply_lifting(self._b, [self._a], bcs=[self.boundary.bcs_u])
        self._b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        fpetsc.set_bc(self._b, self.boundary.bcs_u)
        self._ksp.solve(self._b, self.u.x.petsc_vec)
        self.u.x.scatter_forward()
        pts = self.problem.points
        eps = pts.evaluate(self._eps)
        sig = np.empty_like(eps)
        for r, m in enumerate(self._mats):
            sel = pts.region == r
            sig[sel] = eps[sel] @ m.C.T
        return eps, sig


def relative_l2_displacement_error(u: fem.Function, u_ref: fem.Function) -> float:
    """||u - u_ref||_L2 / ||u_ref||_L2 (all ranks)."""
    comm = u.function_space.mesh.comm
    e = u - u_ref
    num = comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(e, e) * ufl.dx)))
    den = comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(u_ref, u_ref) * ufl.dx)))
    return float(np.sqrt(num / den)) if den > 0 else float(np.sqrt(num))


def relative_l2_point_error(problem: "DDProblem", values: np.ndarray, reference: np.ndarray) -> float:
    """Relative L2 error of quadrature-point fields: sqrt(sum w|v - r|^2 / sum w|r|^2)."""
    pts = problem.points
    num = pts.integral(((values - reference) ** 2).sum(axis=1))
    den = pts.integral((reference**2).sum(axis=1))
    return float(np.sqrt(num / den)) if den > 0 else float(np.sqrt(num))
