"""Direct tests of the FE building blocks: material points, boundary data, the constraint set
(the projection P_C of eq. 9-13), and the plotting helpers; exact or analytic values.

The box of tests/support.py is [0, 1] x [0, 1] x [0, 2.3] (3 x 3 x 6 hexahedra), so that
integrals of linear fields are known in closed form and computed exactly.
"""

import numpy as np
import pytest
from dolfinx import fem
from matplotlib import image as mpimg

from support import BOTTOM, LATERAL, TOP, tagged_box, triaxial_bcs, triaxial_exact, vector_space

from ddfenics.output import plotting
from ddfenics.fem.bcs import BodyForce, Dirichlet, Platen, Pressure, Traction
from ddfenics.fem.boundary import BoundaryData
from ddfenics.fem.constraint import ConstraintSet
from ddfenics.data.dataset import MaterialDataSet
from ddfenics.fem.material_points import MaterialPoints
from ddfenics.method.metric import Metric

A, B, C_H = 1.0, 1.0, 2.3
E, NU, P0 = 100.0, 0.3, 10.0
METRIC = Metric.isotropic(E, NU)


@pytest.fixture(scope="module")
def box():
    msh, ft = tagged_box()
    V = vector_space(msh)
    return msh, ft, V, MaterialPoints(V, 2, np.zeros(msh.topology.index_map(3).size_local, dtype=np.int64))


# ---------------------------------------------------------------------------- material points
def test_material_point_weights_and_cell_reductions(box):
    """Weights sum to the volume; the cell average of x is the cell centroid (exact for a
    linear field), the RMS of a constant is the constant, the average of x the centroid."""
    msh, _, _, pts = box
    assert pts.nq == 8 and pts.M == 54 * 8
    assert pts.integral(np.ones(pts.M)) == pytest.approx(A * B * C_H, rel=1e-13)
    assert np.allclose(pts.cell_volume, A * B * C_H / 54, rtol=1e-13)
    centroids = pts.cell_average(pts.coordinates)
    cells = msh.geometry.x[msh.geometry.dofmaps[0][: pts.n_cells]]      # (cells, 8 vertices, 3)
    assert np.allclose(centroids, cells.mean(axis=1), atol=1e-14)
    assert np.allclose(pts.cell_rms(np.full(pts.M, 3.0)), 3.0, rtol=1e-14)
    assert np.allclose(pts.average(pts.coordinates), [A / 2, B / 2, C_H / 2], rtol=1e-13)
    upper = pts.coordinates[:, 2] > C_H / 2
    assert pts.average(pts.coordinates[:, 2], select=upper) == pytest.approx(0.75 * C_H, rel=1e-13)


def test_material_points_match_another_codes_order(box):
    """Values given in a shuffled order come back in the points' order; a wrong count is
    refused with both numbers."""
    _, _, _, pts = box
    perm = np.random.default_rng(0).permutation(pts.M)
    other_x, other_v = pts.coordinates[perm], np.arange(pts.M)[perm] * 1.5
    assert np.array_equal(pts.values_from(other_x, other_v), np.arange(pts.M) * 1.5)
    with pytest.raises(ValueError, match=f"{pts.M - 1} points given for {pts.M} material points"):
        pts.match(other_x[1:])


# ---------------------------------------------------------------------------- boundary data
def test_load_vector_is_the_virtual_work_of_the_loads(box):
    """f . v for v = x (interpolated exactly by P1) against the closed forms:
    pressure p on the lateral faces: -2 p a b c; traction t on the top: t_x a^2 b/2 + t_y a b^2/2
    + t_z c a b; body force b_z: b_z a b c^2 / 2."""
    msh, ft, V, pts = box
    loads = [Pressure(LATERAL, lambda t: 10.0 * t), Traction(TOP, lambda t: [1.0 * t, 2.0 * t, -3.0 * t]),
             BodyForce(lambda t: [0.0, 0.0, -5.0 * t])]
    bd = BoundaryData(V, [Dirichlet(BOTTOM, 0.0, component=2)], loads, ft, None, pts.dx)
    v = fem.Function(V)
    v.interpolate(lambda X: X[:3])
    t = 0.5
    f = bd.set_time(t)
    p, tr, bz = 10.0 * t, np.array([1.0, 2.0, -3.0]) * t, -5.0 * t
    exact = -2 * p * A * B * C_H + tr[0] * A**2 * B / 2 + tr[1] * A * B**2 / 2 + tr[2] * C_H * A * B \
        + bz * A * B * C_H**2 / 2
    assert f.dot(v.x.petsc_vec) == pytest.approx(exact, rel=1e-12)
    bd.destroy()


def test_dirichlet_values_reactions_and_platen_bookkeeping(box):
    """The reaction of a condition sums its dofs; a platen keeps its displacement when it
    switches from force to displacement control (delta_switch + value)."""
    msh, ft, V, pts = box
    platen = Platen(TOP, 2, value=lambda t: -7.0 if t <= 1.0 else -0.01 * (t - 1.0),
                    mode=lambda t: "force" if t <= 1.0 else "displacement")
    bd = BoundaryData(V, [Dirichlet(BOTTOM, lambda t: 0.1 * t, component=2), platen], [], ft, None, pts.dx)
    ones = bd.f.duplicate()
    ones.set(1.0)
    assert bd.reactions(ones).tolist() == [16.0, 16.0]          # 4 x 4 nodes on each face, one component
    bd.set_time(0.5)
    assert float(bd.bcs_u[0].g.value) == pytest.approx(0.05)
    [ps] = bd.platens
    assert (ps.mode, ps.target, float(ps.value.value)) == ("force", -7.0, 0.0)
    ps.delta = -0.02                                              # found by the projection
    bd.advance()
    bd.set_time(1.5)
    assert ps.mode == "displacement" and ps.delta_switch == -0.02
    assert ps.target == pytest.approx(-0.02 - 0.005) and float(ps.value.value) == pytest.approx(-0.025)
    with pytest.raises(ValueError, match=r"loads\[0\]: no facet carries tag 7 \(tags present: \[1, 2, 3\]\)"):
        BoundaryData(V, [], [Pressure(7, 1.0)], ft, None, pts.dx)
    ones.destroy()
    bd.destroy()


# ---------------------------------------------------------------------------- constraint set
def _constraint(box):
    msh, ft, V, pts = box
    dirichlet, loads = triaxial_bcs(C_H, lambda t: 0.01 * t, P0)
    cs = ConstraintSet(V, pts, [METRIC], dirichlet, loads, ft)
    cs.set_time(1.0)
    return cs, pts


def _inner(pts, de, ds):
    """<(de, ds), (de, ds)'>_C of eq. (7): sum_e w_e (de . C de' + ds . C^-1 ds')."""
    return lambda de2, ds2: float(pts.weights @ (np.einsum("mi,ij,mj->m", de, METRIC.C, de2)
                                                 + np.einsum("mi,ij,mj->m", ds, METRIC.C_inv, ds2)))


def test_projection_keeps_an_admissible_state_and_is_orthogonal(box):
    """P_C is the C-orthogonal projection onto the affine constraint set: it returns the
    homogeneous triaxial solution unchanged, and for any state y, with z = P_C(y), z meets
    equilibrium and <y - z, z' - z>_C = 0 for another admissible z' (eq. 9-13)."""
    cs, pts = _constraint(box)
    eps0, sig0 = triaxial_exact(E, NU, P0, -0.01)
    e_h, s_h = np.tile(eps0, (pts.M, 1)), np.tile(sig0, (pts.M, 1))
    eps, sig = cs.project(e_h, s_h)
    assert np.abs(eps - e_h).max() <= 1e-10 * np.abs(eps0).max()
    assert np.abs(sig - s_h).max() <= 1e-10 * np.abs(sig0).max()
    rng = np.random.default_rng(1)
    y_e, y_s = e_h + rng.normal(scale=1e-3, size=e_h.shape), s_h + rng.normal(scale=0.5, size=s_h.shape)
    z_e, z_s = cs.project(y_e, y_s)
    assert np.abs(cs.residual(z_s)).max() <= 1e-10 * P0
    inner = _inner(pts, y_e - z_e, y_s - z_s)
    scale = np.sqrt(inner(y_e - z_e, y_s - z_s) * _inner(pts, e_h - z_e, s_h - z_s)(e_h - z_e, s_h - z_s))
    assert abs(inner(e_h - z_e, s_h - z_s)) <= 1e-9 * scale
    again = cs.project(z_e, z_s)                                    # a projection: idempotent
    assert np.allclose(again[0], z_e, atol=1e-12) and np.allclose(again[1], z_s, atol=1e-9)
    cs.destroy()


def test_reactions_and_elastic_state_of_the_homogeneous_test(box):
    """The elastic state (metric as stiffness) is the homogeneous triaxial solution, and the
    top reaction is sigma_zz times the top area."""
    cs, pts = _constraint(box)
    eps, sig = cs.elastic_state()
    eps0, sig0 = triaxial_exact(E, NU, P0, -0.01)
    assert np.allclose(eps, eps0, atol=1e-12) and np.allclose(sig, sig0, atol=1e-9)
    top = cs.reactions(sig)[1]                                       # triaxial_bcs: [bottom, top, pins...]
    assert top == pytest.approx(sig0[2] * A * B, rel=1e-10)   # internal force on the top: sigma_zz n_z A
    cs.destroy()


# ---------------------------------------------------------------------------- plotting
def _png(path):
    img = mpimg.imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) > 200
    return img


def test_plots_draw_their_data(tmp_path):
    """Every figure is a readable PNG that is not blank and changes with its data."""
    rng = np.random.default_rng(0)
    eps = rng.normal(scale=1e-3, size=(40, 6))
    ds = MaterialDataSet(eps, eps @ METRIC.C.T)
    curves = {"a": (np.linspace(0, 1, 5), np.linspace(0, 2, 5))}
    made = [plotting.plot_dataset(ds, tmp_path / "d.png"),
            plotting.plot_datasets_per_iteration([ds, ds], tmp_path / "it.png"),
            plotting.plot_distance_distributions([rng.random(30), rng.random(30)], tmp_path / "h.png"),
            plotting.plot_global_distance([0, 1, 2], [1.0, 0.5, 0.2], tmp_path / "g.png"),
            plotting.plot_curves(curves, tmp_path / "c.png", "x", "y", (curves["a"][0], curves["a"][1] * 0.9)),
            plotting.plot_error_vs_size({"adaptive": (np.array([10, 20, 40]), np.array([0.3, 0.1, 0.05]))},
                                        tmp_path / "e.png", "error"),
            plotting.plot_paths(rng.normal(size=(6, 4, 6)), rng.normal(size=(6, 4, 6)), np.array([0, 0, 1, 1, -1, -1]),
                                tmp_path / "p.png", "paths"),
            plotting.plot_localisation(rng.random((50, 3)), rng.random(50), tmp_path / "l.png", "band")]
    for path in made:
        img = _png(path)
        assert img[..., :3].std() > 0.01, path
    other = plotting.plot_curves({"a": (np.linspace(0, 1, 5), np.linspace(2, 0, 5))}, tmp_path / "c2.png", "x", "y")
    assert not np.array_equal(_png(other), _png(tmp_path / "c.png"))
