"""ddfenics.tag_facets / tag_cells: mesh tags from locators, 2D, 3D and on two ranks."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from dolfinx import mesh
from mpi4py import MPI

from support import BOTTOM, LATERAL, TOP, tagged_box, vector_space

import ddfenics as dd
from ddfenics.fem.fem_utils import tagged_area

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"


@pytest.mark.parametrize("cell", [mesh.CellType.hexahedron, mesh.CellType.tetrahedron])
def test_tag_facets_3d_equals_the_hand_written_tags(cell):
    """The eight lines of dolfinx the tests used to write (support.tagged_box) in one call.
    On tetrahedra the corner triangles of the bottom and top lie on the sides too: an error
    by default, the first tag listed with overlap="first" (as the hand-written tags did)."""
    msh, ref = tagged_box((3, 3, 6), cell=cell)
    side = lambda x: np.isclose(x[0], 0) | np.isclose(x[0], 1) | np.isclose(x[1], 0) | np.isclose(x[1], 1)
    locators = {BOTTOM: lambda x: np.isclose(x[2], 0.0), TOP: lambda x: np.isclose(x[2], 2.3), LATERAL: side}
    if cell == mesh.CellType.tetrahedron:
        with pytest.raises(ValueError, match="satisfy the locators of both tag 1 and tag 3"):
            dd.tag_facets(msh, locators)
        ft = dd.tag_facets(msh, locators, overlap="first")
    else:
        ft = dd.tag_facets(msh, locators)
    assert ft.dim == 2 and ft.name == "facet_tags"
    assert np.array_equal(ft.indices, ref.indices) and np.array_equal(ft.values, ref.values)
    assert tagged_area(msh, ft, LATERAL) == pytest.approx(4 * 2.3, rel=1e-12)


@pytest.mark.parametrize("cell", [mesh.CellType.triangle, mesh.CellType.quadrilateral])
def test_tag_facets_and_cells_2d(cell):
    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [2, 1]], [8, 4], cell)
    ft = dd.tag_facets(msh, {1: lambda x: np.isclose(x[0], 0.0), 2: lambda x: np.isclose(x[1], 1.0)})
    assert tagged_area(msh, ft, 1) == pytest.approx(1.0, rel=1e-12)
    assert tagged_area(msh, ft, 2) == pytest.approx(2.0, rel=1e-12)
    ct = dd.tag_cells(msh, {1: lambda x: x[0] < 0.5, 2: lambda x: x[0] >= 0.5})
    assert ct.dim == 2
    n = msh.topology.index_map(2).size_local
    assert np.array_equal(np.sort(ct.indices), np.arange(n)) and set(ct.values) == {1, 2}
    x = mesh.compute_midpoints(msh, 2, ct.indices)
    assert np.array_equal(ct.values == 1, x[:, 0] < 0.5)


def test_interior_facets_with_boundary_false():
    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [2, 1]], [4, 2], mesh.CellType.quadrilateral)
    interface = lambda x: np.isclose(x[0], 1.0)
    with pytest.raises(ValueError, match="tag 5 selects no boundary facet"):
        dd.tag_facets(msh, {5: interface})
    ft = dd.tag_facets(msh, {5: interface}, boundary=False)
    assert len(ft.indices) == 2


def test_tag_cells_default_and_a_problem_built_from_the_tags():
    """Two regions from tag_cells (midpoint rule) and facets from tag_facets feed a DDProblem."""
    msh = mesh.create_box(MPI.COMM_WORLD, [[0, 0, 0], [1, 1, 2]], [2, 2, 4], mesh.CellType.hexahedron)
    ct = dd.tag_cells(msh, {2: lambda x: x[2] > 1.0}, default=1)
    ft = dd.tag_facets(msh, {BOTTOM: lambda x: np.isclose(x[2], 0.0), TOP: lambda x: np.isclose(x[2], 2.0)})
    m = dd.Metric.isotropic(100.0, 0.3)
    e = np.random.default_rng(0).uniform(-0.01, 0.01, (50, 6))
    regions = [dd.Region(dd.MaterialDataSet(e, e @ m.C.T), m, tag=t) for t in (1, 2)]
    pb = dd.DDProblem(vector_space(msh), regions, [dd.Dirichlet(BOTTOM, 0.0), dd.Dirichlet(TOP, [0.0, 0.0, -0.01])],
                      facet_tags=ft, cell_tags=ct)
    assert np.count_nonzero(pb.points.region == 1) == pb.points.M // 2


def test_mistakes_are_named():
    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [1, 1]], [2, 2], mesh.CellType.quadrilateral)
    with pytest.raises(ValueError, match="both tag 1 and tag 2"):
        dd.tag_facets(msh, {1: lambda x: np.isclose(x[0], 0.0), 2: lambda x: x[0] < 0.5})
    with pytest.raises(ValueError, match="tag 3 selects no boundary facet"):
        dd.tag_facets(msh, {3: lambda x: np.isclose(x[0], 7.0)})
    with pytest.raises(ValueError, match="tag 1 must return a bool array"):
        dd.tag_facets(msh, {1: lambda x: x[0]})
    with pytest.raises(TypeError, match="tags must be integers"):
        dd.tag_cells(msh, {"top": lambda x: x[0] > 0})
    with pytest.raises(TypeError, match="locator of tag 1 must be a function"):
        dd.tag_cells(msh, {1: 0.5})
    with pytest.raises(ValueError, match="1 cell\\(s\\) satisfy the locators of both tag 1 and tag 2"):
        dd.tag_cells(msh, {1: lambda x: x[0] < 0.5, 2: lambda x: x[1] < 0.5})
    with pytest.raises(ValueError, match="overlap must be one of"):
        dd.tag_cells(msh, {1: lambda x: x[0] < 0.5}, overlap="last")
    with pytest.raises(ValueError, match="default=1 is also the tag"):
        dd.tag_cells(msh, {1: lambda x: x[0] < 0.5}, default=1)


@pytest.mark.mpi
def test_tags_and_matched_points_on_two_ranks(tmp_path):
    """Tags measure on two ranks what they measure on one, and another code's Gauss points
    (one global list) find each rank's material points."""
    if not MPIEXEC.exists():
        pytest.skip("mpiexec of the mpich wheel not found")
    env = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([str(HERE), str(HERE.parent)])}
    res = {}
    for n in (1, 2):
        out = tmp_path / f"{n}.json"
        p = subprocess.run([str(MPIEXEC), "-n", str(n), sys.executable, str(HERE / "mpi_api_case.py"), str(out)],
                           env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-3000:]
        res[n] = json.loads(out.read_text())
    expected = {"2d": {"bottom": 2.0, "top": 2.0, "lower": 1.0, "upper": 1.0},
                "3d": {"bottom": 1.0, "top": 1.0, "lower": 1.0, "upper": 1.0}}
    for n in (1, 2):
        for case, vals in expected.items():
            assert res[n][case]["matched"] == 0.0, (n, case)
            del res[n][case]["matched"]
            assert res[n][case] == pytest.approx(vals, rel=1e-12), (n, case)
