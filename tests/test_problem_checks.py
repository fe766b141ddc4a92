"""A problem that cannot be solved is refused at construction, with a message that names the
defect: singular K (free rigid-body modes), boundary values of the wrong kind."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from support import BOTTOM, TOP, tagged_box, tagged_rectangle, triaxial_bcs, vector_space

from ddfenics.fem.bcs import BodyForce, Dirichlet, Platen, Pressure, Traction
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.errors import SingularProblemError
from ddfenics.method.metric import Metric
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region

HERE = Path(__file__).parent
METRIC = Metric.isotropic(100.0, 0.3)
REGION = Region(MaterialDataSet(np.zeros((2, 6)), np.zeros((2, 6))), METRIC)
ORIGIN = lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], 0.0) & np.isclose(x[2], 0.0)  # noqa: E731


@pytest.fixture(scope="module")
def box():
    msh, ft = tagged_box((2, 2, 3))
    return vector_space(msh), ft


def _free(V, ft, bcs, solver="mumps-lu"):
    with pytest.raises(SingularProblemError) as exc:
        DDProblem(V, [REGION], bcs, [Traction(TOP, [0.0, 0.0, -1.0])], facet_tags=ft, linear_solver=solver)
    return exc.value


def test_no_dirichlet_condition_names_all_six_modes(box):
    """Before: 'converged', with an equilibrium residual of 0.035 against |f| = 0.21."""
    err = _free(*box, [])
    assert err.null_pivots == 6
    centre = "(0.5, 0.5, 1.15)"
    assert err.free_modes == [f"rotation about the axis along {a} through {centre}" for a in "xyz"] + \
        [f"translation along {a}" for a in "xyz"]
    assert "6 rigid-body mode(s) free" in str(err) and "MUMPS: 6 null pivot(s)" in str(err)


def test_axial_support_only_leaves_the_horizontal_modes_free(box):
    err = _free(*box, [Dirichlet(BOTTOM, 0.0, component=2)])
    assert err.null_pivots == 3
    assert err.free_modes == ["rotation about the axis along z through (0.5, 0.5, 1.15)", "translation along x",
                              "translation along y"]


def test_a_pinned_point_leaves_the_rotations_about_it_free(box):
    err = _free(*box, [Dirichlet(ORIGIN, 0.0)])
    assert err.null_pivots == 3
    assert len(err.free_modes) == 3 and all(m.startswith("rotation about the axis along") for m in err.free_modes)
    assert err.free_modes[2] == "rotation about the axis along z through (0, 0, 1.15)"


@pytest.mark.parametrize("solver", ["mumps-cholesky", "cg-gamg"])
def test_other_solvers_are_checked_too(box, solver):
    err = _free(*box, [Dirichlet(BOTTOM, 0.0, component=2)], solver)
    assert err.null_pivots is None and len(err.free_modes) == 3


def test_pinned_problems_are_accepted(box):
    V, ft = box
    for bcs in ([Dirichlet(BOTTOM, 0.0)], triaxial_bcs(2.3, lambda t: 0.1 * t, 1.0)[0],
                [Dirichlet(BOTTOM, 0.0, 2), Platen(TOP, 2, -1.0, "force"), Dirichlet(ORIGIN, 0.0),
                 Dirichlet(lambda x: np.isclose(x[0], 1.0) & np.isclose(x[1], 0.0) & np.isclose(x[2], 0.0), 0.0, 1)]):
        DDProblem(V, [REGION], bcs, facet_tags=ft)


def test_plane_strain():
    msh, ft = tagged_rectangle()
    region = Region(MaterialDataSet(np.zeros((2, 3)), np.zeros((2, 3))), Metric.isotropic(100.0, 0.3, 2))
    with pytest.raises(SingularProblemError) as exc:
        DDProblem(vector_space(msh), [region], [], facet_tags=ft)
    assert exc.value.free_modes == ["rotation about the point (0.5, 1)", "translation along x", "translation along y"]
    assert exc.value.null_pivots == 3
    with pytest.raises(SingularProblemError) as exc:
        DDProblem(vector_space(msh), [region], [Dirichlet(BOTTOM, 0.0, component=1)], facet_tags=ft)
    assert exc.value.free_modes == ["translation along x"]
    DDProblem(vector_space(msh), [region], [Dirichlet(BOTTOM, 0.0)], facet_tags=ft)


_MPI_CASE = """
import sys, ddfenics, numpy as np
from mpi4py import MPI
from support import BOTTOM, tagged_box, vector_space
from ddfenics.fem.bcs import Dirichlet
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.errors import SingularProblemError
from ddfenics.method.metric import Metric
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region
m = Metric.isotropic(100.0, 0.3)
reg = Region(MaterialDataSet(np.zeros((2, 6)), np.zeros((2, 6))), m)
msh, ft = tagged_box((2, 2, 4))
V = vector_space(msh)
assert MPI.COMM_WORLD.size == 2 and msh.topology.index_map(3).size_local < 16
try:
    DDProblem(V, [reg], [Dirichlet(BOTTOM, 0.0, component=2)], facet_tags=ft)
    raise SystemExit("no error")
except SingularProblemError as e:
    assert e.null_pivots == 3 and len(e.free_modes) == 3, e
DDProblem(V, [reg], [Dirichlet(BOTTOM, 0.0)], facet_tags=ft)
open(f"{sys.argv[1]}/rank{MPI.COMM_WORLD.rank}", "w").write("ok")
"""


@pytest.mark.mpi
def test_singular_problem_on_two_ranks(tmp_path):
    mpiexec = Path(sys.executable).parent / "mpiexec"
    if not mpiexec.exists():
        pytest.skip("mpiexec of the mpich wheel not found")
    p = subprocess.run([str(mpiexec), "-n", "2", sys.executable, "-c", _MPI_CASE, str(tmp_path)], capture_output=True,
                       text=True, timeout=120, env={**os.environ, "PYTHONPATH": f"{HERE.parent}:{HERE}"})
    assert p.returncode == 0, p.stdout + p.stderr[-3000:]
    assert [(tmp_path / f"rank{r}").read_text() for r in (0, 1)] == ["ok", "ok"]


# ---------------------------------------------------------------------- boundary values
def test_vector_load_given_as_a_scalar_is_refused(box):
    """Before: Traction(2, -1.0) in 3D was silently applied as (-1, -1, -1)."""
    with pytest.raises(ValueError, match=r"Traction\(where=2\): a vector load needs one value per component"):
        Traction(TOP, -1.0)
    with pytest.raises(ValueError, match=r"BodyForce\(where=None\): a vector load"):
        BodyForce(-9.81)
    V, ft = box
    with pytest.raises(ValueError, match=r"loads\[0\] \(Traction on tag 2\): boundary value has shape \(\) at t=0.0, "
                                         r"expected \(3,\) \(a vector of 3 components\)"):
        DDProblem(V, [REGION], [Dirichlet(BOTTOM, 0.0)], [Traction(TOP, lambda t: -t)], facet_tags=ft)


def test_callable_returning_none_is_named(box):
    """Before: 'boundary value at t=0.0 is not finite: nan'."""
    V, ft = box
    with pytest.raises(ValueError, match=r"dirichlet\[1\] \(Dirichlet on tag 2\): the value callable returned None "
                                         r"at t=0.0; it must return a number"):
        DDProblem(V, [REGION], [Dirichlet(BOTTOM, 0.0), Dirichlet(TOP, lambda t: None, component=2)], facet_tags=ft)
    late = lambda t: None if t > 0.5 else [0.0, 0.0, -t]  # noqa: E731
    pb = DDProblem(V, [REGION], [Dirichlet(BOTTOM, 0.0)], [Traction(TOP, late)], facet_tags=ft)
    with pytest.raises(ValueError, match=r"loads\[0\] \(Traction on tag 2\): the value callable returned None at "
                                         r"t=1.0; it must return 3 numbers"):
        pb.constraint.set_time(1.0)


def test_facet_array_instead_of_a_tag_is_refused(box):
    """Before: a TypeError from deep inside dolfinx (only length-1 arrays can be converted)."""
    V, ft = box
    facets = ft.find(TOP)
    for make in (lambda: Dirichlet(facets, 0.0), lambda: Traction(facets, [0.0, 0.0, 1.0]),
                 lambda: Pressure(list(facets), 1.0), lambda: Platen(facets, 2, 0.0)):
        with pytest.raises(TypeError, match=rf"where must be an integer tag .* got an array of {len(facets)} "
                                            r"entries; .*meshtags"):
            make()
    with pytest.raises(TypeError, match="got bool True"):
        Pressure(True, 1.0)
    with pytest.raises(TypeError, match="value must be a number"):
        Pressure(TOP, "high")


def test_dirichlet_value_of_all_components_may_be_a_scalar(box):
    V, ft = box
    pb = DDProblem(V, [REGION], [Dirichlet(BOTTOM, lambda t: 0.25 * t), Dirichlet(TOP, 0.0)], facet_tags=ft)
    pb.constraint.set_time(2.0)
    bc = pb.constraint.boundary.bcs_u[0]
    assert np.array_equal(bc.g.value, [0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match=r"dirichlet\[0\] \(Dirichlet on tag 1\): boundary value has shape \(3,\) "
                                         r"at t=0.0, expected \(\) \(a scalar\)"):
        DDProblem(V, [REGION], [Dirichlet(BOTTOM, [0.0, 0.0, 0.0], component=2)], facet_tags=ft)
