"""The mean-dilatation (B-bar) strain operator (ddfenics.fem.strain) in the FE references and DD.

Tolerances. (a) Lamé's thick-walled cylinder under internal pressure, plane strain, nu = 0.4999:
the analytic displacement; bilinear elements converge at O(h^2), so the B-bar error at 8x8
elements is bounded by 1e-2 (observed 4.0e-3 in 2D) and halving h divides it by at least 3
(observed 4.0); the standard strain locks: its error stays above 0.5 (observed 0.80). (b) The
projection Pi and the assembled K are exact algebra: 1e-12 relative. (c) With the B-bar FE
states in the data, the FE solution is a DD solution of global distance 0: 1e-8.
"""

from __future__ import annotations

import numpy as np
import pytest
from dolfinx import fem, mesh
from mpi4py import MPI

from support import BOTTOM, TOP, tagged_box, vector_space

import ddfenics as dd
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.fem.strain import STRAINS
from ddfenics.materials.fe import ConstitutiveFE
from ddfenics.materials.j2 import J2Plasticity
from ddfenics.method.metric import Metric
from ddfenics.method.projection import Region
from ddfenics.solve.problem import DDProblem
from ddfenics.solve.reference import LinearElasticFE, relative_l2_point_error
from ddfenics.solve.solver import DDSolver

A, B, E, NU, P = 1.0, 2.0, 1.0, 0.4999, 1e-3
INNER, SYM_Y, SYM_X = 1, 2, 3


def _quarter_annulus(n: int, gdim: int) -> mesh.Mesh:
    """The quarter annulus a <= r <= b, 0 <= theta <= pi/2 (n x n cells; in 3D one layer of
    thickness 0.2 in z), made by mapping a rectangle in (r, theta)."""
    if gdim == 2:
        msh = mesh.create_rectangle(MPI.COMM_WORLD, [[A, 0.0], [B, np.pi / 2]], [n, n], mesh.CellType.quadrilateral)
    else:
        msh = mesh.create_box(MPI.COMM_WORLD, [[A, 0.0, 0.0], [B, np.pi / 2, 0.2]], [n, n, 1],
                              mesh.CellType.hexahedron)
    x = msh.geometry.x
    r, th = x[:, 0].copy(), x[:, 1].copy()
    x[:, 0], x[:, 1] = r * np.cos(th), r * np.sin(th)
    return msh


def _lame_error(n: int, gdim: int, strain: str) -> float:
    """Relative error (nodal l2) of the FE displacement of Lamé's cylinder against
    u_r = (1 + nu)/E p a^2/(b^2 - a^2) ((1 - 2 nu) r + b^2/r) (plane strain)."""
    msh = _quarter_annulus(n, gdim)
    V = vector_space(msh)
    locators = {INNER: lambda x: np.isclose(np.hypot(x[0], x[1]), A), SYM_Y: lambda x: np.isclose(x[1], 0.0),
                SYM_X: lambda x: np.isclose(x[0], 0.0)}
    dirichlet = [dd.Dirichlet(SYM_Y, 0.0, component=1), dd.Dirichlet(SYM_X, 0.0, component=0)]
    if gdim == 3:
        locators[4] = lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], 0.2)
        dirichlet.append(dd.Dirichlet(4, 0.0, component=2))
    ft = dd.tag_facets(msh, locators, overlap="first")   # in 3D the z-face locator holds on every facet of the one layer
    fe = LinearElasticFE(V, dd.isotropic_stiffness(E, NU, gdim=gdim), dirichlet, [dd.Pressure(INNER, P)],
                         facet_tags=ft, strain=strain)
    u, _ = fe.solve()
    n_own = V.dofmap.index_map.size_local
    X = V.tabulate_dof_coordinates()[:n_own, :2]
    R = np.hypot(X[:, 0], X[:, 1])
    ur = (1 + NU) / E * P * A**2 / (B**2 - A**2) * ((1 - 2 * NU) * R + B**2 / R)
    uv = u.x.array.reshape(-1, gdim)[:n_own]
    exact = np.zeros_like(uv)
    exact[:, :2] = ur[:, None] * X / R[:, None]
    comm = msh.comm
    return float(np.sqrt(comm.allreduce(np.sum((uv - exact) ** 2)) / comm.allreduce(np.sum(exact**2))))


@pytest.mark.parametrize("gdim", [2, 3])
def test_b_bar_frees_a_nearly_incompressible_thick_cylinder_of_locking(gdim):
    coarse, fine = _lame_error(4, gdim, "b-bar"), _lame_error(8, gdim, "b-bar")
    assert fine <= 1e-2
    assert coarse / fine >= 3.0
    assert _lame_error(8, gdim, "standard") >= 0.5


def _distorted_box(strain: str):
    """A 2x2x3 box of hexahedra with every node above the bottom moved at random (the element
    averages then differ from the centroid values), bottom fixed, an elastic metric."""
    msh, ft = tagged_box((2, 2, 3), (1.0, 1.0, 1.5))
    x = msh.geometry.x
    moved = x[:, 2] > 1e-9
    rng = np.random.default_rng(0)
    x[moved, :] += rng.uniform(-0.1, 0.1, size=(int(moved.sum()), 3))
    metric = Metric.isotropic(E, 0.45)
    data = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)))
    return DDProblem(vector_space(msh), [Region(data, metric)], [dd.Dirichlet(BOTTOM, 0.0)], facet_tags=ft,
                     strain=strain), metric


def test_the_mean_dilatation_is_a_symmetric_projection_and_k_is_its_stiffness():
    """Pi^2 = Pi, <Pi a, b>_w = <a, Pi b>_w, the trace of Pi a is the element average of a's trace,
    and v^T K u = sum_e w_e (Pi B v)_e . C (Pi B u)_e for fields u, v that vanish on the
    Dirichlet boundary (distorted hexahedra)."""
    pb, metric = _distorted_box("b-bar")
    pts = pb.points
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(pts.M, 6)), rng.normal(size=(pts.M, 6))
    Pa = pts.strain.project(a)
    assert np.allclose(pts.strain.project(Pa), Pa, rtol=0, atol=1e-12)
    lhs, rhs = pts.integral(np.einsum("ij,ij->i", Pa, b)), pts.integral(np.einsum("ij,ij->i", a, pts.strain.project(b)))
    assert lhs == pytest.approx(rhs, rel=1e-12)
    assert np.allclose(Pa[:, :3].sum(axis=1), pts.cell_average(a[:, :3].sum(axis=1))[pts.cell], atol=1e-12)
    assert not np.allclose(Pa, a)
    cs = pb.constraint
    u, v = (fem.Function(pb.V) for _ in range(2))
    fixed = np.isclose(pb.V.tabulate_dof_coordinates()[:, 2], 0.0)
    for f in (u, v):
        f.x.array[:] = rng.normal(size=f.x.array.size)
        f.x.array.reshape(-1, 3)[fixed] = 0.0
        f.x.scatter_forward()
    Ku = cs.K.createVecLeft()
    cs.K.mult(u.x.petsc_vec, Ku)
    vKu = v.x.petsc_vec.dot(Ku)
    eu, ev = (pts.evaluate_strain(pts.strain_expression(f)) for f in (u, v))
    assert vKu == pytest.approx(pts.integral(np.einsum("ij,ij->i", ev, eu @ metric.C.T)), rel=1e-12)
    # the standard strain's K differs on these fields
    std, _ = _distorted_box("standard")
    std.constraint.K.mult(u.x.petsc_vec, Ku)
    assert abs(v.x.petsc_vec.dot(Ku) - vKu) > 1e-6 * abs(vKu)


def _compressed_block(strain: str):
    """A 3x3x4 block (nu = 0.49), bottom fixed, the top pressed down on its half x < 0.5: a
    nonhomogeneous, nearly incompressible field."""
    msh, ft = tagged_box((3, 3, 4), (1.0, 1.0, 1.0))
    ft = dd.tag_facets(msh, {BOTTOM: lambda x: np.isclose(x[2], 0.0),
                             TOP: lambda x: np.isclose(x[2], 1.0) & (x[0] <= 0.5 + 1e-9)})
    return vector_space(msh), ft, [dd.Dirichlet(BOTTOM, 0.0), dd.Dirichlet(TOP, lambda t: -0.01 * t, component=2)]


def test_dd_with_the_b_bar_strain_is_exact_on_its_own_fe_states():
    """Data: the B-bar FE states at every Gauss point of two load steps and 200 other elastic
    states. B-bar DD finds the FE solution (global distance 0); standard DD with the same data
    cannot (its strains are other functions of u)."""
    C = dd.isotropic_stiffness(E, 0.49)
    V, ft, dirichlet = _compressed_block("b-bar")
    fe = LinearElasticFE(V, C, dirichlet, facet_tags=ft, strain="b-bar")
    states = []
    for t in (1.0, 2.0):
        fe.solve(t)
        states.append((fe.eps.copy(), fe.sig.copy()))
    rng = np.random.default_rng(2)
    noise = rng.uniform(-0.02, 0.02, size=(200, 6))
    data = MaterialDataSet(np.vstack([s[0] for s in states] + [noise]),
                           np.vstack([s[1] for s in states] + [noise @ C.T]))
    errors = {}
    for strain in STRAINS:
        V, ft, dirichlet = _compressed_block(strain)
        pb = DDProblem(V, [Region(data, Metric(C))], dirichlet, facet_tags=ft, strain=strain)
        solver = DDSolver(pb, seed=0, initial="elastic")
        errors[strain] = []
        for t, (_, sig) in zip((1.0, 2.0), states):
            info = solver.solve_step(t)
            errors[strain].append((info.global_distance, relative_l2_point_error(pb, solver.sig, sig)))
    scale = np.abs(states[-1][1]).max()
    for distance, error in errors["b-bar"]:
        assert distance <= 1e-8 * scale and error <= 1e-8
    assert max(e for _, e in errors["standard"]) > 1e-3


def test_constitutive_fe_with_b_bar_is_the_elastic_b_bar_solution_and_converges_quadratically():
    """ConstitutiveFE(strain="b-bar") with J2 plasticity: elastic at the first step, where it
    equals LinearElasticFE(strain="b-bar") to the Newton tolerance; in isochoric plastic flow
    every step converges in a few iterations, superlinearly (the tangent is the B-bar one), and
    the external work equals the stored and dissipated energy (the residual is the B-bar one)."""
    model = J2Plasticity(E=E, nu=0.49, yield_stress=2e-3, isotropic_hardening=1e-2, kinematic_hardening=0.0)
    V, ft, dirichlet = _compressed_block("b-bar")
    fe = ConstitutiveFE(V, model, dirichlet, facet_tags=ft, strain="b-bar")
    ref = LinearElasticFE(V, dd.isotropic_stiffness(E, 0.49), dirichlet, facet_tags=ft, strain="b-bar")
    step = fe.solve(0.01)
    _, sig = ref.solve(0.01)
    assert np.abs(fe.stress - sig).max() <= 1e-8 * np.abs(sig).max()
    assert fe.dissipation.max() == 0.0
    for t in (0.5, 1.0, 1.5):
        step = fe.solve(t)
        last = step.residuals[-1]
        assert step.iterations <= 8 and last[-1] <= 1e-10
        assert last[-1] <= last[-2] ** 1.5
    assert fe.dissipation.max() > 0.0
    W_ext, stored = fe.energy_balance        # J2's mid-point energy identity: exact with any B
    assert W_ext == pytest.approx(stored, rel=1e-8)
    assert ConstitutiveFE(V, model, dirichlet, facet_tags=ft, strain="standard").points.strain.name == "standard"


def test_strain_options_are_validated():
    V, ft, dirichlet = _compressed_block("b-bar")
    data = MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)))
    with pytest.raises(ValueError, match="unknown strain 'bbar'; choose one of"):
        DDProblem(V, [Region(data, Metric.isotropic(E, 0.3))], dirichlet, facet_tags=ft, strain="bbar")
    pb = DDProblem(V, [Region(data, Metric.isotropic(E, 0.3))], dirichlet, facet_tags=ft, strain="b-bar")
    with pytest.raises(ValueError, match="takes its strain from the problem"):
        LinearElasticFE(pb, dd.isotropic_stiffness(E, 0.3), strain="b-bar")
    with pytest.raises(ValueError, match="differs from the points' strain"):
        ConstitutiveFE.from_problem(pb, J2Plasticity(), strain="standard")
    fe = ConstitutiveFE.from_problem(pb, J2Plasticity())
    assert fe.points.strain.name == "b-bar"
