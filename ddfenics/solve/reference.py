"""Conventional FE references for validating DD solutions.

:class:`LinearElasticFE` solves a boundary value problem with a linear elastic law
sig = C_r eps per region: K u = f with K = sum_e w_e B_e^T C_e B_e, the Dirichlet data, and
the rigid platens in force or displacement control. It reuses the constraint-set machinery
(:meth:`ConstraintSet.elastic_state`) with the elasticity matrices in place of the metric,
so every boundary condition the DD solver supports is supported here. It is built either
from a displacement space and the conditions (no data set needed: a baseline) or from a
:class:`DDProblem`, whose conditions and material points it then shares. With data sampled
from that law it is the exact answer the DD solution must approach; the tests also check it
against analytic solutions.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..fem import fem_utils  # noqa: F401,I001  (dolfinx_solver first)
import numpy as np
import numpy.typing as npt
import ufl
from dolfinx import fem, mesh as dmesh

from ..fem.bcs import BodyForce, Dirichlet, Pressure, Traction
from ..fem.constraint import ConstraintSet
from ..fem.material_points import MaterialPoints
from ..method.metric import Metric
from .problem import DDProblem, cell_regions, default_quadrature_degree


class LinearElasticFE:
    """Linear elastic FE solution of a boundary value problem.

    Parameters
    ----------
    V : vector Lagrange displacement space, or a :class:`DDProblem` (then the conditions, the
        tags, the regions and the material points are the problem's, and the arguments after
        ``stiffness`` must not be given).
    stiffness : the elasticity matrix C (Mandel notation, :mod:`ddfenics.data.notation`), one for
        all cells, or one per region.
    dirichlet, loads : boundary conditions and loads (:mod:`ddfenics.fem.bcs`).
    facet_tags, cell_tags : mesh tags that integer ``where`` values and ``region_tags`` refer to.
    region_tags : with one stiffness per region, the cell tag of each region.
    quadrature_degree : default :func:`~ddfenics.solve.problem.default_quadrature_degree`, the DD
        problem's, so that the Gauss points and their order (``points``) are the same.
    linear_solver : as for :class:`DDProblem`.
    strain : the strain operator, ``"standard"`` (default) or ``"b-bar"`` (mean dilatation,
        free of volumetric locking; :mod:`ddfenics.fem.strain`); of a DDProblem: the problem's.

    After :meth:`solve`: ``u`` (displacement Function), ``eps`` and ``sig`` ((M, ncomp)
    Gauss-point strain and stress in the order of ``points``, a
    :class:`~ddfenics.fem.material_points.MaterialPoints`).
    """

    def __init__(self, V: fem.FunctionSpace | DDProblem, stiffness: npt.ArrayLike | Sequence[npt.ArrayLike],
                 dirichlet: Sequence[Dirichlet] = (), loads: Sequence[Traction | Pressure | BodyForce] = (), *,
                 facet_tags: dmesh.MeshTags | None = None, cell_tags: dmesh.MeshTags | None = None,
                 region_tags: Sequence[int] | None = None, quadrature_degree: int | None = None,
                 linear_solver: str = "mumps-lu", strain: str | None = None) -> None:
        C = np.asarray(stiffness, dtype=float)
        if C.ndim not in (2, 3):
            raise ValueError(f"stiffness must be one (n, n) matrix or a sequence of them, got shape {C.shape}")
        if isinstance(V, DDProblem):
            problem = V
            given = [k for k, v in (("dirichlet", dirichlet), ("loads", loads), ("facet_tags", facet_tags),
                                    ("cell_tags", cell_tags), ("region_tags", region_tags),
                                    ("quadrature_degree", quadrature_degree), ("strain", strain))
                     if v is not None and not (isinstance(v, (list, tuple)) and len(v) == 0)]
            if given:
                raise ValueError(f"LinearElasticFE of a DDProblem takes its {', '.join(given)} from the problem")
            n = len(problem.regions)
            mats = [Metric(C)] * n if C.ndim == 2 else [Metric(c) for c in C]
            if len(mats) != n:
                raise ValueError(f"{len(mats)} stiffness matrices for {n} regions")
            bd = problem.constraint.boundary
            V, points, tags = problem.V, problem.points, [r.tag for r in problem.regions]
            dirichlet, loads, facet_tags, cell_tags = bd.dirichlet, bd.loads, problem.facet_tags, problem.cell_tags
        else:
            if not isinstance(V, fem.FunctionSpace):
                raise TypeError(f"V must be a dolfinx FunctionSpace or a DDProblem, got {type(V).__name__}")
            mats = [Metric(C)] if C.ndim == 2 else [Metric(c) for c in C]
            if C.ndim == 2 and region_tags is not None:
                raise ValueError("region_tags go with one stiffness per region; one stiffness means all cells")
            if C.ndim == 3 and (region_tags is None or len(region_tags) != len(mats)):
                raise ValueError(f"{len(mats)} stiffness matrices need region_tags: the cell tag of each region")
            tags = [None] if region_tags is None else [int(t) for t in region_tags]
            gdim = V.mesh.geometry.dim
            if V.ufl_element().reference_value_shape != (gdim,):
                raise ValueError(f"V must be a vector Lagrange space with {gdim} components")
            degree = default_quadrature_degree(V) if quadrature_degree is None else int(quadrature_degree)
            points = MaterialPoints(V, degree, cell_regions(V.mesh, tags, cell_tags),
                                    strain="standard" if strain is None else strain)
            if mats[0].ncomp != points.ncomp:
                raise ValueError(f"a {gdim}D problem needs a {points.ncomp}x{points.ncomp} stiffness, "
                                 f"got {mats[0].ncomp}x{mats[0].ncomp}")
        self.V = V
        self.points = points
        self._cs = ConstraintSet(V, points, mats, dirichlet, loads, facet_tags, cell_tags, tags, linear_solver)
        self.u = self._cs.u
        self.eps = np.zeros((points.M, points.ncomp))
        self.sig = np.zeros((points.M, points.ncomp))

    def solve(self, t: float = 1.0) -> tuple[fem.Function, np.ndarray]:
        """Solve at time ``t`` (default 1: a static problem; steps in order, as platens
        remember where they were). Returns the displacement Function ``u`` (overwritten by the
        next solve) and the Gauss-point stress ``sig``; ``eps`` holds the strain."""
        self._cs.set_time(t)
        self.eps, self.sig = self._cs.elastic_state()
        self._cs.advance()
        return self.u, self.sig

    def reactions(self) -> np.ndarray:
        """Reaction force of every Dirichlet condition at the last solve (all ranks)."""
        return self._cs.reactions(self.sig)


def displacement_error_norms(u: fem.Function, u_ref: fem.Function) -> tuple[float, float]:
    """(||u - u_ref||^2, ||u_ref||^2) in L2 (all ranks)."""
    comm = u.function_space.mesh.comm
    e = u - u_ref
    num = comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(e, e) * ufl.dx)))
    den = comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(u_ref, u_ref) * ufl.dx)))
    return float(num), float(den)


def point_error_norms(problem: DDProblem, values: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """(sum w|v - r|^2, sum w|r|^2) of quadrature-point fields (all ranks)."""
    pts = problem.points
    return pts.integral(((values - reference) ** 2).sum(axis=1)), pts.integral((reference**2).sum(axis=1))


def element_error_norms(problem: DDProblem, values: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """(sum_e V_e |<v - r>_e|^2, sum_e V_e |<r>_e|^2) of quadrature-point fields, with <.>_e the
    volume average over the points of element e (all ranks).

    <.>_e is the L2 projection onto piecewise constants, so the point norm of
    :func:`point_error_norms` splits exactly as
    sum w|v - r|^2 = sum_e V_e |<v - r>_e|^2 + sum w|(v - r) - <v - r>|^2:
    the element error is the point error without what varies inside the elements. It is the
    resolution of the coverage analysis and of the experiments of §4.1-4.2, which work per
    element (docs/history.md, "Element and point errors").
    """
    pts = problem.points
    d, a = (pts.cell_average(v)[pts.cell] for v in (values - reference, reference))   # <.>_e at every point
    return pts.integral((d**2).sum(axis=1)), pts.integral((a**2).sum(axis=1))


def _ratio(num: float, den: float) -> float:
    return float(np.sqrt(num / den)) if den > 0 else float(np.sqrt(num))


def relative_l2_displacement_error(u: fem.Function, u_ref: fem.Function) -> float:
    """||u - u_ref||_L2 / ||u_ref||_L2 (all ranks)."""
    return _ratio(*displacement_error_norms(u, u_ref))


def relative_l2_point_error(problem: DDProblem, values: np.ndarray, reference: np.ndarray) -> float:
    """Relative L2 error of quadrature-point fields: sqrt(sum w|v - r|^2 / sum w|r|^2)."""
    return _ratio(*point_error_norms(problem, values, reference))


def relative_l2_element_error(problem: DDProblem, values: np.ndarray, reference: np.ndarray) -> float:
    """Relative L2 error of the element averages of quadrature-point fields:
    sqrt(sum_e V_e |<v - r>_e|^2 / sum_e V_e |<r>_e|^2) (:func:`element_error_norms`)."""
    return _ratio(*element_error_norms(problem, values, reference))


class ErrorHistory:
    """Relative L2 errors of a DD run against reference fields, step by step and over the
    whole load history: sqrt(sum_k ||e_k||^2 / sum_k ||ref_k||^2). A writer for
    :meth:`DDSolver.run` (``write(solver, info)``).

    ``reference(step) -> (u_ref_values, sig_ref)``: the reference displacement dof values
    and quadrature-point stresses of a step.

    The stress error is given at the quadrature points (``stress_error``) and on element
    averages (``stress_error_element``, :func:`element_error_norms`), with the share of the
    reference stress that varies inside the elements (``reference_stress_within_element``,
    sqrt(sum w|r - <r>|^2 / sum w|r|^2)): a field constant in every element cannot come closer
    to the reference at the points than that.
    """

    def __init__(self, problem: DDProblem, reference) -> None:
        self.problem = problem
        self.reference = reference
        self._u_ref = fem.Function(problem.V)
        self.norms: list[tuple[float, ...]] = []

    def write(self, solver, info) -> None:
        u_vals, sig_ref = self.reference(info.step)
        self._u_ref.x.array[:] = u_vals
        self.norms.append(displacement_error_norms(self.problem.constraint.u, self._u_ref)
                          + point_error_norms(self.problem, solver.sig, sig_ref)
                          + element_error_norms(self.problem, solver.sig, sig_ref))

    def summary(self) -> dict[str, float | list[float]]:
        n = np.array(self.norms)
        return {"displacement_error": _ratio(n[:, 0].sum(), n[:, 1].sum()),
                "stress_error": _ratio(n[:, 2].sum(), n[:, 3].sum()),
                "stress_error_element": _ratio(n[:, 4].sum(), n[:, 5].sum()),
                "reference_stress_within_element": _ratio(max(n[:, 3].sum() - n[:, 5].sum(), 0.0), n[:, 3].sum()),
                "displacement_error_per_step": [_ratio(a, b) for a, b in n[:, :2]],
                "stress_error_per_step": [_ratio(a, b) for a, b in n[:, 2:4]],
                "stress_error_element_per_step": [_ratio(a, b) for a, b in n[:, 4:]]}
