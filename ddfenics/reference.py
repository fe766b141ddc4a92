"""Conventional FE references for validating DD solutions.

:class:`LinearElasticFE` solves the boundary value problem of a :class:`DDProblem` with a
linear elastic law sig = C_r eps per region: K u = f with K = sum_e w_e B_e^T C_e B_e, the
Dirichlet data, and the rigid platens in force or displacement control. It reuses the
constraint-set machinery (:meth:`ConstraintSet.elastic_state`) with the elasticity matrices
in place of the metric, so every boundary condition the DD solver supports is supported
here. With data sampled from that law it is the exact answer the DD solution must approach;
the tests also check it against analytic solutions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from . import fem_utils  # noqa: F401,I001  (dolfinx_solver first)
import numpy as np
import numpy.typing as npt
import ufl
from dolfinx import fem

from .constraint import ConstraintSet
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
        bd = problem.constraint.boundary
        self._cs = ConstraintSet(problem.V, problem.points, mats, bd.dirichlet, bd.loads, problem.facet_tags,
                                 problem.cell_tags, [r.tag for r in problem.regions])
        self.u = self._cs.u

    def solve(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Solve at time ``t`` (steps in order: platens remember where they were); returns
        (eps, sig) at the DD material points."""
        self._cs.set_time(t)
        eps, sig = self._cs.elastic_state()
        self._cs.advance()
        return eps, sig


def displacement_error_norms(u: fem.Function, u_ref: fem.Function) -> tuple[float, float]:
    """(||u - u_ref||^2, ||u_ref||^2) in L2 (all ranks)."""
    comm = u.function_space.mesh.comm
    e = u - u_ref
    num = comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(e, e) * ufl.dx)))
    den = comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(u_ref, u_ref) * ufl.dx)))
    return float(num), float(den)


def point_error_norms(problem: "DDProblem", values: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """(sum w|v - r|^2, sum w|r|^2) of quadrature-point fields (all ranks)."""
    pts = problem.points
    return pts.integral(((values - reference) ** 2).sum(axis=1)), pts.integral((reference**2).sum(axis=1))


def _ratio(num: float, den: float) -> float:
    return float(np.sqrt(num / den)) if den > 0 else float(np.sqrt(num))


def relative_l2_displacement_error(u: fem.Function, u_ref: fem.Function) -> float:
    """||u - u_ref||_L2 / ||u_ref||_L2 (all ranks)."""
    return _ratio(*displacement_error_norms(u, u_ref))


def relative_l2_point_error(problem: "DDProblem", values: np.ndarray, reference: np.ndarray) -> float:
    """Relative L2 error of quadrature-point fields: sqrt(sum w|v - r|^2 / sum w|r|^2)."""
    return _ratio(*point_error_norms(problem, values, reference))


class ErrorHistory:
    """Relative L2 errors of a DD run against reference fields, step by step and over the
    whole load history: sqrt(sum_k ||e_k||^2 / sum_k ||ref_k||^2). A writer for
    :meth:`DDSolver.run` (``write(solver, info)``).

    ``reference(step) -> (u_ref_values, sig_ref)``: the reference displacement dof values
    and quadrature-point stresses of a step.
    """

    def __init__(self, problem: "DDProblem", reference) -> None:
        self.problem = problem
        self.reference = reference
        self._u_ref = fem.Function(problem.V)
        self.norms: list[tuple[float, float, float, float]] = []

    def write(self, solver, info) -> None:
        u_vals, sig_ref = self.reference(info.step)
        self._u_ref.x.array[:] = u_vals
        self.norms.append(displacement_error_norms(self.problem.constraint.u, self._u_ref)
                          + point_error_norms(self.problem, solver.sig, sig_ref))

    def summary(self) -> dict[str, float | list[float]]:
        n = np.array(self.norms)
        return {"displacement_error": _ratio(n[:, 0].sum(), n[:, 1].sum()),
                "stress_error": _ratio(n[:, 2].sum(), n[:, 3].sum()),
                "displacement_error_per_step": [_ratio(a, b) for a, b in n[:, :2]],
                "stress_error_per_step": [_ratio(a, b) for a, b in n[:, 2:]]}
