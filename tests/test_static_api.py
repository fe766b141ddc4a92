"""A user's static problem in the top-level API: solver.solve(), solver.u, Gauss-point values
in and out of quadrature Functions, values of another code's Gauss points, and the FE
baseline without a DDProblem."""

import subprocess
import sys

import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI

from support import BOTTOM, TOP, tagged_box, tagged_rectangle, triaxial_bcs, triaxial_exact, two_region_case, vector_space

import ddfenics as dd

E, NU, P0, H = 100.0, 0.3, 10.0, 2.3
METRIC = dd.Metric.isotropic(E, NU)
#: the whole boundary clamped: problems built only for their material points need a regular K
CLAMP = [dd.Dirichlet(lambda x: np.ones(x.shape[1], dtype=bool), 0.0)]


def _random_data(n, scale=0.05, seed=0, metric=METRIC):
    e = np.random.default_rng(seed).uniform(-scale, scale, size=(n, metric.ncomp))
    return dd.MaterialDataSet(e, e @ metric.C.T)


def test_import_is_cheap_and_loads_mpi_first():
    """`import ddfenics` loads MPI (the dolfinx wheel needs it before dolfinx) and nothing heavy."""
    code = ("import sys, ddfenics as dd; assert 'mpi4py.MPI' in sys.modules; "
            "heavy = [m for m in ('numpy', 'dolfinx', 'scipy', 'h5py') if m in sys.modules]; "
            "assert not heavy, heavy; assert sorted(dd.__all__) == dd.__all__; print('ok')")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-2000:]


@pytest.mark.parametrize("name", ["LinearElasticFE", "DDProblem", "DDResults"])
def test_a_dolfinx_name_first_still_lets_h5py_load(name, tmp_path):
    """Asking first for a name that loads dolfinx (before any module that loads h5py) must not
    break h5py: the dolfinx wheel brings its own HDF5, and h5py fails with "Not a datatype"
    when it loads after it (``ddfenics.fem.fem_utils`` loads h5py first)."""
    code = (f"import ddfenics as dd; dd.{name}; import h5py; h5py.File({str(tmp_path / 'f.h5')!r}, 'w').close(); "
            "print('ok')")
    p = subprocess.run([sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-2000:]


def test_every_public_name_resolves():
    needed = {"DDProblem", "DDSolver", "Region", "MaterialDataSet", "Metric", "metric_from_data",
              "isotropic_stiffness", "Dirichlet", "Traction", "Pressure", "BodyForce", "LinearElasticFE",
              "tag_facets", "tag_cells", "load_dataset"}
    assert needed <= set(dd.__all__)
    for name in dd.__all__:
        assert getattr(dd, name).__name__ == name
    assert set(dd.__all__) <= set(dir(dd))
    with pytest.raises(AttributeError, match="no attribute 'metric_from_date'"):
        dd.metric_from_date  # noqa: B018


def test_static_solve_is_the_step_t1_and_u_is_the_displacement():
    msh, ft = tagged_box((2, 2, 4), (1.0, 1.0, H))
    bcs, loads = triaxial_bcs(H, lambda t: 0.1 * t, P0)
    data = _random_data(400, 0.15)

    def solver():
        pb = dd.DDProblem(vector_space(msh), [dd.Region(data, METRIC)], bcs, loads, facet_tags=ft)
        return dd.DDSolver(pb, seed=1)

    a, b = solver(), solver()
    info = a.solve()
    ref = b.solve_step(1.0)
    assert info.t == 1.0 and info.step == 0
    assert info.iterations == ref.iterations and info.global_distance == ref.global_distance
    assert np.array_equal(a.eps, b.eps) and np.array_equal(a.index, b.index)
    assert a.u is a.problem.constraint.u
    assert isinstance(a.u, fem.Function) and a.u.function_space is a.problem.V
    assert np.array_equal(a.u.x.array, b.problem.constraint.u.x.array)
    assert a.eps.shape == a.sig.shape == a.eps_star.shape == a.sig_star.shape == (a.problem.points.M, 6)


# ---------------------------------------------------------------------- Gauss-point values
@pytest.mark.parametrize("gdim", [2, 3])
def test_gauss_point_values_in_a_quadrature_function(gdim):
    """f = points.function(values) integrates to sum_e w_e v_e: the rows are in the points' order."""
    msh = tagged_rectangle((3, 4))[0] if gdim == 2 else tagged_box((2, 2, 3))[0]
    pts = dd.DDProblem(vector_space(msh), [dd.Region(_random_data(5, metric=dd.Metric(
        dd.isotropic_stiffness(E, NU, gdim))), dd.Metric(dd.isotropic_stiffness(E, NU, gdim)))], CLAMP).points
    x = pts.coordinates
    assert x.shape == (pts.M, gdim)
    scalar = 1.0 + x[:, 0] ** 2 + 3.0 * x[:, 1]
    vector = np.stack([x[:, 0], x[:, 1] ** 3, np.sin(x[:, 0])], axis=1)
    two = np.stack([x[:, 1], -x[:, 0]], axis=1)
    for values, shape in ((scalar, ()), (vector, (3,)), (two, (2,))):
        f = pts.function(values, name="field")
        assert f.ufl_shape == shape and f.name == "field"
        integrand = f if shape == () else ufl.inner(f, ufl.as_vector([1.0] * shape[0]))
        got = msh.comm.allreduce(fem.assemble_scalar(fem.form(integrand * pts.dx)), op=MPI.SUM)
        want = pts.integral(values if shape == () else values.sum(axis=1))
        assert got == pytest.approx(want, rel=1e-12)
    with pytest.raises(ValueError, match=f"shape \\({pts.M},\\) or \\({pts.M}, k\\)"):
        pts.function(scalar[:-1])


def test_values_from_another_codes_gauss_points():
    """The other code lists its Gauss points in its own order (here: shuffled, rounded to 1e-9):
    values_from puts its values in the order of problem.points."""
    msh, ft = tagged_box((2, 2, 3))
    pts = dd.DDProblem(vector_space(msh), [dd.Region(_random_data(5), METRIC)], CLAMP).points
    rng = np.random.default_rng(3)
    perm = rng.permutation(pts.M)
    theirs_x = np.round(pts.coordinates[perm], 9)
    field = lambda x: np.stack([x[:, 0] + 2 * x[:, 1], x[:, 2] ** 2], axis=1)
    theirs_v = field(theirs_x)
    got = pts.values_from(theirs_x, theirs_v)
    assert np.abs(got - field(pts.coordinates)).max() < 1e-8
    assert np.array_equal(perm[pts.match(theirs_x)], np.arange(pts.M))
    # the mistakes
    with pytest.raises(ValueError, match=f"{pts.M - 1} points given for {pts.M} material points"):
        pts.match(theirs_x[1:])
    moved = theirs_x.copy()
    moved[5] += 0.01
    with pytest.raises(ValueError, match="1 of .* material points have no given point within"):
        pts.match(moved)
    doubled = theirs_x.copy()
    doubled[1] = doubled[0]
    with pytest.raises(ValueError, match="no given point within|match no material point"):
        pts.match(doubled)
    with pytest.raises(ValueError, match="two given points within"):
        pts.match(theirs_x, tolerance=10.0)
    with pytest.raises(ValueError, match="coordinates must have shape"):
        pts.match(theirs_x[:, :2].T)
    with pytest.raises(ValueError, match="values have"):
        pts.values_from(theirs_x, theirs_v[1:])


def test_values_from_accepts_z_zero_in_2d():
    msh, _ = tagged_rectangle((2, 3))
    m2 = dd.Metric(dd.isotropic_stiffness(E, NU, 2))
    pts = dd.DDProblem(vector_space(msh), [dd.Region(_random_data(5, metric=m2), m2)], CLAMP).points
    x3 = np.concatenate([pts.coordinates[::-1], np.zeros((pts.M, 1))], axis=1)
    assert np.array_equal(pts.values_from(x3, np.arange(pts.M)), np.arange(pts.M)[::-1])
    x3[0, 2] = 0.5
    with pytest.raises(ValueError, match="third column must be 0"):
        pts.match(x3)


# ---------------------------------------------------------------------- FE baseline
def test_linear_elastic_fe_without_a_problem_is_the_exact_triaxial_state():
    msh, ft = tagged_box((3, 3, 5), (1.0, 1.0, H))
    bcs, loads = triaxial_bcs(H, lambda t: 0.1 * t, P0)
    fe = dd.LinearElasticFE(vector_space(msh), METRIC.C, bcs, loads, facet_tags=ft)
    u, sig = fe.solve()
    eps_x, sig_x = triaxial_exact(E, NU, P0, -0.1)
    assert isinstance(u, fem.Function) and u is fe.u
    assert sig.shape == (fe.points.M, 6) and sig is fe.sig
    assert np.abs(fe.eps - eps_x).max() < 1e-13 and np.abs(sig - sig_x).max() < 1e-11
    # uz at the top is -0.1 H
    top = np.isclose(fe.V.tabulate_dof_coordinates()[:, 2], H)
    assert top.any() and np.allclose(u.x.array.reshape(-1, 3)[top, 2], -0.1 * H, rtol=1e-12)
    assert fe.reactions()[1] == pytest.approx(sig_x[2], rel=1e-10)


def test_linear_elastic_fe_without_a_problem_equals_the_problem_form_two_regions():
    """Same regions, conditions and Gauss points: the same numbers as LinearElasticFE(problem)."""
    msh, ft, ct, regions, bcs, loads = two_region_case(10)
    V = vector_space(msh)
    C = [r.metric.C for r in regions]
    a = dd.LinearElasticFE(V, C, bcs, loads, facet_tags=ft, cell_tags=ct, region_tags=[r.tag for r in regions])
    b = dd.LinearElasticFE(dd.DDProblem(V, regions, bcs, loads, facet_tags=ft, cell_tags=ct), C)
    for t in (0.3, 1.0):
        (ua, sa), (ub, sb) = a.solve(t), b.solve(t)
        assert np.array_equal(ua.x.array, ub.x.array) and np.array_equal(sa, sb)
        assert np.array_equal(a.points.coordinates, b.points.coordinates)


def test_linear_elastic_fe_2d_plane_strain_uniaxial_stress():
    """Plane strain bar pulled along y with free sides: sig_yy = s, sig_xx = 0."""
    msh, ft = tagged_rectangle((4, 8), (1.0, 2.0))
    C = dd.isotropic_stiffness(E, NU, gdim=2)
    bcs = [dd.Dirichlet(BOTTOM, 0.0, component=1), dd.Dirichlet(lambda x: np.isclose(x[0], 0) & np.isclose(x[1], 0),
                                                                0.0, component=0)]
    fe = dd.LinearElasticFE(vector_space(msh), C, bcs, [dd.Traction(TOP, [0.0, 4.0])], facet_tags=ft)
    _, sig = fe.solve()
    assert np.abs(sig - [0.0, 4.0, 0.0]).max() < 1e-11
    assert np.abs(fe.eps - np.linalg.solve(C, [0.0, 4.0, 0.0])).max() < 1e-13


def test_linear_elastic_fe_mistakes_are_named():
    msh, ft = tagged_box((1, 1, 1))
    V = vector_space(msh)
    pb = dd.DDProblem(V, [dd.Region(_random_data(5), METRIC)], [dd.Dirichlet(BOTTOM, 0.0)], facet_tags=ft)
    with pytest.raises(ValueError, match="takes its dirichlet, facet_tags from the problem"):
        dd.LinearElasticFE(pb, METRIC.C, [dd.Dirichlet(BOTTOM, 0.0)], facet_tags=ft)
    with pytest.raises(ValueError, match="2 stiffness matrices need region_tags"):
        dd.LinearElasticFE(V, [METRIC.C, METRIC.C], [dd.Dirichlet(BOTTOM, 0.0)], facet_tags=ft)
    with pytest.raises(ValueError, match="needs a 6x6 stiffness, got 3x3"):
        dd.LinearElasticFE(V, dd.isotropic_stiffness(E, NU, 2), [dd.Dirichlet(BOTTOM, 0.0)], facet_tags=ft)
    with pytest.raises(TypeError, match="FunctionSpace or a DDProblem"):
        dd.LinearElasticFE(msh, METRIC.C)
    with pytest.raises(ValueError, match="positive definite"):
        dd.LinearElasticFE(V, -METRIC.C, [dd.Dirichlet(BOTTOM, 0.0)], facet_tags=ft)
    with pytest.raises(ValueError, match="no facet carries tag 9"):
        dd.LinearElasticFE(V, METRIC.C, [dd.Dirichlet(9, 0.0)], facet_tags=ft)
