"""The metric C enters the stiffness form as a fem.Constant: the same K as with C compiled in
as literals, and one compiled kernel for every metric (a new metric costs no compilation)."""

import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh
import dolfinx.fem.petsc as fpetsc
from mpi4py import MPI

from support import tagged_rectangle, two_region_case, vector_space

from ddfenics.fem.constraint import stiffness_form
from ddfenics.fem.fem_utils import mandel_strain
from ddfenics.method.metric import Metric, isotropic_stiffness, transversely_isotropic_stiffness


def _dense(form) -> np.ndarray:
    K = fpetsc.assemble_matrix(fem.form(form))
    K.assemble()
    A = K.convert("dense").getDenseArray().copy()
    K.destroy()
    return A


def _literal_form(V, metrics, tags, dx, cell_tags):
    """The stiffness form as it was built before: C as UFL literals, one integral per metric."""
    v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
    if len(metrics) == 1:
        return ufl.inner(ufl.as_matrix(metrics[0].C.tolist()) * mandel_strain(du), mandel_strain(v)) * dx
    dxr = ufl.Measure("dx", domain=V.mesh, subdomain_data=cell_tags, metadata=dx.metadata())
    return sum(ufl.inner(ufl.as_matrix(m.C.tolist()) * mandel_strain(du), mandel_strain(v)) * dxr(t)
               for m, t in zip(metrics, tags))


def _measure(msh):
    return ufl.Measure("dx", domain=msh, metadata={"quadrature_degree": 2, "quadrature_scheme": "default"})


@pytest.mark.parametrize("case", ["2d", "3d-anisotropic", "3d-two-regions"])
def test_stiffness_with_constant_metric_equals_literal_form(case):
    """K entries agree with the literal form to round-off (the kernels sum the same products in
    another order: 2D agrees bitwise, 3D to ~1e-16 of max |K|)."""
    if case == "2d":
        msh, _ = tagged_rectangle((3, 5))
        metrics, tags, ct = [Metric(isotropic_stiffness(70.0, 0.25, gdim=2))], [None], None
    elif case == "3d-anisotropic":
        msh = mesh.create_box(MPI.COMM_WORLD, [[0, 0, 0], [1, 1, 1]], [2, 2, 2], mesh.CellType.hexahedron)
        metrics, tags, ct = [Metric(transversely_isotropic_stiffness(100.0, 80.0, 0.25, 30.0))], [None], None
    else:
        msh, _, ct, regions, _, _ = two_region_case(10)
        metrics, tags = [r.metric for r in regions], [r.tag for r in regions]
    V = vector_space(msh)
    dx = _measure(msh)
    new = _dense(stiffness_form(V, metrics, tags, dx, ct))
    old = _dense(_literal_form(V, metrics, tags, dx, ct))
    assert np.abs(new - old).max() <= 1e-15 * np.abs(old).max()
    if case == "2d":
        assert np.array_equal(new, old)


def test_a_new_metric_reuses_the_compiled_form():
    """Two metrics, one compiled module (with literals each metric was a new form to compile)."""
    msh, _ = tagged_rectangle((2, 2))
    V = vector_space(msh)
    dx = _measure(msh)
    a, b = (fem.form(stiffness_form(V, [Metric(isotropic_stiffness(E, nu, gdim=2))], [None], dx, None))
            for E, nu in ((100.0, 0.3), (37.0, 0.1)))
    assert a.module is b.module
    assert not np.array_equal(_dense(stiffness_form(V, [Metric(isotropic_stiffness(100.0, 0.3, 2))], [None], dx, None)),
                              _dense(stiffness_form(V, [Metric(isotropic_stiffness(37.0, 0.1, 2))], [None], dx, None)))
