"""Element-average errors against a reference (ddfenics.solve.reference.element_error_norms).

The element error is the point error without what varies inside the elements: the average over
an element's quadrature points is the L2 projection onto piecewise constants, so the squared
point error splits exactly into the element part and the within-element part.
"""

import numpy as np
import pytest

from support import tagged_box, vector_space

from ddfenics.fem.bcs import Dirichlet
from ddfenics.method.metric import isotropic_stiffness
from ddfenics.solve.reference import (LinearElasticFE, element_error_norms, point_error_norms, relative_l2_element_error,
                                relative_l2_point_error)


@pytest.fixture(scope="module")
def fe():
    """A hexahedral box: 8 quadrature points per element. The norms read only its points."""
    msh, _ = tagged_box(n=(2, 2, 3))
    clamp = Dirichlet(lambda x: np.ones(x.shape[1], dtype=bool), 0.0)   # a regular K; never solved
    return LinearElasticFE(vector_space(msh), isotropic_stiffness(100.0, 0.3), [clamp])


def _within_element_oscillation(pts, rng):
    """A random field whose volume average over every element is zero."""
    osc = rng.normal(size=(pts.M, pts.ncomp))
    return osc - pts.cell_average(osc)[pts.cell]


def test_an_oscillation_inside_the_elements_is_no_element_error(fe):
    points = fe.points
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(points.M, points.ncomp)) + 3.0
    values = ref + 0.5 * _within_element_oscillation(points, rng)
    assert relative_l2_point_error(fe, values, ref) > 0.05
    assert relative_l2_element_error(fe, values, ref) == pytest.approx(0.0, abs=1e-13)


def test_an_offset_constant_in_each_element_is_the_whole_point_error(fe):
    points = fe.points
    rng = np.random.default_rng(1)
    ref = rng.normal(size=(points.M, points.ncomp))
    offset = rng.normal(size=(points.n_cells, points.ncomp))[points.cell]
    num_p, _ = point_error_norms(fe, ref + offset, ref)
    num_e, _ = element_error_norms(fe, ref + offset, ref)
    assert num_e == pytest.approx(num_p, rel=1e-12)


def test_point_error_splits_into_element_and_within_element_parts(fe):
    points = fe.points
    rng = np.random.default_rng(2)
    ref = rng.normal(size=(points.M, points.ncomp))
    values = rng.normal(size=(points.M, points.ncomp))
    num_p, den_p = point_error_norms(fe, values, ref)
    num_e, den_e = element_error_norms(fe, values, ref)
    d = values - ref
    within = points.integral(((d - points.cell_average(d)[points.cell]) ** 2).sum(axis=1))
    assert num_p == pytest.approx(num_e + within, rel=1e-12)
    assert den_e <= den_p * (1 + 1e-12)
    # a constant reference: its element averages are itself, and zero values miss all of it
    const = np.tile(np.arange(1.0, points.ncomp + 1), (points.M, 1))
    assert relative_l2_element_error(fe, np.zeros_like(const), const) == pytest.approx(1.0, rel=1e-12)
    assert element_error_norms(fe, const, const)[0] == pytest.approx(0.0, abs=1e-20)
