"""Tests of the cylinder and box meshes (meshes/, paper §4.1 and §4.2.1).

Tolerances. The lateral boundary of the O-grid is the inscribed polygon with N = 4 n_core
sides, so the volume is exactly (N/2) R^2 sin(2 pi/N) H (checked to 1e-12) and falls short of
pi R^2 H by the relative amount 1 - N sin(2 pi/N) / (2 pi) ~ (2 pi/N)^2 / 6 = O(h^2): 2.55 %
at N = 16 (paper and coarse presets). End areas behave the same; the lateral area falls short
by 1 - (N/pi) sin(pi/N) ~ (pi/N)^2 / 6 (0.64 % at N = 16).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx_solver")
pytest.importorskip("gmsh")

import dolfinx_solver  # noqa: F401,E402  (must precede dolfinx)
import ufl  # noqa: E402
from dolfinx import fem  # noqa: E402
from dolfinx import mesh as dmesh  # noqa: E402
from mpi4py import MPI  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # meshes/ is a top-level directory of the repository
    sys.path.insert(0, str(ROOT))

from meshes import box, cylinder  # noqa: E402
from meshes.cylinder import (  # noqa: E402
    BAND, BOTTOM, COARSE, LATERAL, OUTSIDE, PAPER, TOP, BandSpec, MeshError,
)

D, H = 1.0, 2.3
R = D / 2
COMM = MPI.COMM_WORLD
THETA = math.radians(48.0)


def polygon_volume_deficit(n_sides: int) -> float:
    return 1 - n_sides * math.sin(2 * math.pi / n_sides) / (2 * math.pi)


def integrate(msh, tags, value, kind: str) -> float:
    measure = ufl.Measure("dx" if kind == "cell" else "ds", msh, subdomain_data=tags)
    one = fem.Constant(msh, 1.0)
    form = one * (measure if value is None else measure(value))
    return msh.comm.allreduce(fem.assemble_scalar(fem.form(form)), op=MPI.SUM)


_CACHE: dict = {}


def build(name: str):
    """(mesh, cell_tags, facet_tags, info), built once per test session."""
    if name not in _CACHE:
        size = {"coarse": COARSE, "paper": PAPER, "coarse_band": COARSE, "paper_band": PAPER}[name]
        band = BandSpec() if name.endswith("band") else None
        info = cylinder.plan_cylinder(D, H, size.h_xy, size.h_z, band)
        msh, ct, ft = cylinder.create_cylinder(COMM, D, H, size.h_xy, size.h_z, band)
        _CACHE[name] = (msh, ct, ft, info)
    return _CACHE[name]


def cells_xyz(msh) -> np.ndarray:
    """(cells, 8, 3) vertex coordinates, tensor-product order."""
    return msh.geometry.x[msh.geometry.dofmaps[0]]


# ------------------------------------------------------------------------------------------


def test_presets_counts():
    p = cylinder.plan_cylinder(h_xy=PAPER.h_xy, h_z=PAPER.h_z)
    assert (p.n_core, p.n_radial, p.n_layers, p.n_cells) == (4, 1, 16, 512)
    c = cylinder.plan_cylinder(h_xy=COARSE.h_xy, h_z=COARSE.h_z)
    assert (c.n_core, c.n_radial, c.n_layers, c.n_cells) == (4, 1, 8, 256)
    s = p.sizes()
    assert abs(s["dz"] - 0.14) < 0.01 and abs(s["mean_in_plane"] - 0.15) < 0.01
    # a finer target refines every count
    f = cylinder.plan_cylinder(h_xy=0.075, h_z=0.07)
    assert f.n_core == 8 and f.n_radial == 3 and f.n_layers == 33


@pytest.mark.parametrize("name", ["coarse", "paper", "coarse_band"])
def test_volume_hexahedra_and_tags(name):
    msh, ct, ft, info = build(name)
    assert msh.topology.cell_type == dmesh.CellType.hexahedron
    n_cells = COMM.allreduce(msh.topology.index_map(3).size_local, op=MPI.SUM)
    assert n_cells == info.n_cells
    n_sides = info.n_boundary_segments
    vol = integrate(msh, ct, None, "cell")
    exact = math.pi * R**2 * H
    assert vol == pytest.approx(info.polygon_area * H, rel=1e-12)
    assert 0 < (exact - vol) / exact <= polygon_volume_deficit(n_sides) + 1e-12 < 0.03
    # every cell is tagged, with 1 (and 2 with a band)
    tagged = integrate(msh, ct, OUTSIDE, "cell") + integrate(msh, ct, BAND, "cell")
    assert tagged == pytest.approx(vol, rel=1e-12)
    # facet areas: ends = polygon area, lateral = polygon perimeter x H
    for tag in (BOTTOM, TOP):
        area = integrate(msh, ft, tag, "facet")
        assert area == pytest.approx(info.polygon_area, rel=1e-12)
        assert area == pytest.approx(math.pi * R**2, rel=polygon_volume_deficit(n_sides) + 1e-12)
    lateral = integrate(msh, ft, LATERAL, "facet")
    assert lateral == pytest.approx(info.polygon_perimeter * H, rel=1e-12)
    assert lateral == pytest.approx(math.pi * D * H, rel=(math.pi / n_sides) ** 2 / 6 * 1.01)
    total = integrate(msh, ft, None, "facet")
    assert total == pytest.approx(2 * info.polygon_area + info.polygon_perimeter * H, rel=1e-12)


def test_volume_converges_as_h2():
    errs = []
    for n_core in (4, 8):
        info = cylinder.plan_cylinder(n_core=n_core, n_radial=1, n_layers=2)
        with cylinder.gmsh_session():
            built = cylinder.cylinder_model(n_core=n_core, n_radial=1, n_layers=2)
        assert built.quality["volume"] == pytest.approx(info.polygon_area * H, rel=1e-12)
        errs.append(1 - built.quality["volume"] / (math.pi * R**2 * H))
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.02)


@pytest.mark.parametrize("name", ["coarse", "coarse_band"])
def test_nodes_on_symmetry_planes_and_flat_ends(name):
    msh, ct, ft, info = build(name)
    x = msh.geometry.x
    bottom = np.abs(x[:, 2]) < 1e-14
    n_x0 = COMM.allreduce(int(np.count_nonzero(bottom & (x[:, 0] == 0.0))), op=MPI.SUM)
    n_y0 = COMM.allreduce(int(np.count_nonzero(bottom & (x[:, 1] == 0.0))), op=MPI.SUM)
    if COMM.size == 1:  # without shared nodes the count is exact: a full line across the disc
        assert n_x0 == n_y0 == info.n_core + 1 + 2 * info.n_radial
    assert n_x0 > 0 and n_y0 > 0
    # top and bottom facets are flat, lateral nodes on the circle
    v2g = dmesh.entities_to_geometry(msh, 2, ft.indices, False)
    for tag, z in ((BOTTOM, 0.0), (TOP, H)):
        pts = x[v2g[ft.values == tag]].reshape(-1, 3)
        assert pts.size and np.all(pts[:, 2] == z)
    lat = x[v2g[ft.values == LATERAL]].reshape(-1, 3)
    assert np.allclose(np.hypot(lat[:, 0], lat[:, 1]), R, atol=1e-14)


@pytest.mark.parametrize("name", ["coarse", "paper", "coarse_band", "paper_band"])
def test_jacobians_positive(name):
    msh, _, _, _ = build(name)
    q = cylinder.hex_quality(msh.geometry.x, msh.geometry.dofmaps[0])
    assert np.all(q["det_jacobian"] > 0)
    min_sj = COMM.allreduce(float(q["scaled_jacobian"].min()), op=MPI.MIN)
    # O-grid with bulged core: 0.846; with the 48 deg band: 0.451 (sheared cells, cos 48 = 0.67)
    assert min_sj > (0.44 if "band" in name else 0.84)


@pytest.mark.parametrize("name", ["coarse_band", "paper_band"])
def test_band_cells(name):
    msh, ct, _, info = build(name)
    spec, zc = info.band, info.band.z_centre
    assert zc == pytest.approx(H / 2)
    xc = cells_xyz(msh)
    n_local = msh.topology.index_map(3).size_local
    tag = np.full(xc.shape[0], -1)
    tag[ct.indices] = ct.values
    xc, tag = xc[:n_local], tag[:n_local]
    assert set(np.unique(tag)) <= {OUTSIDE, BAND}
    centroid = xc.mean(axis=1)
    dist = np.abs(centroid[:, 2] - zc - math.tan(THETA) * centroid[:, 0]) * math.cos(THETA)
    inside, outside = dist[tag == BAND], dist[tag == OUTSIDE]
    assert COMM.allreduce(inside.size, op=MPI.SUM) == info.n_band_cells > 0
    half = 0.5 * spec.thickness
    assert np.all(inside < half + 1e-12)
    max_in = COMM.allreduce(float(inside.max(initial=0.0)), op=MPI.MAX)
    min_out = COMM.allreduce(float(outside.min(initial=np.inf)), op=MPI.MIN)
    # the band is made of whole layers: every outside centroid is at least half a layer
    # (normal to the band) further out than the outermost inside one, and beyond half - tol
    assert min_out > max_in + 0.5 * info.dz * math.cos(THETA) * 0.9
    assert min_out > half - 0.5 * info.dz * math.cos(THETA)
    # layers inside the band are planes z - tan(48) x = const on the reference layer grid
    pts = xc[tag == BAND].reshape(-1, 3)
    k = (pts[:, 2] - math.tan(THETA) * pts[:, 0]) / info.dz
    assert np.allclose(k, np.round(k), atol=1e-9)
    # band volume = its share of layers (the shear map preserves volume)
    za, zb = info.band_zeta
    vb = integrate(msh, ct, BAND, "cell")
    assert vb == pytest.approx(info.polygon_area * (zb - za), rel=1e-12)
    assert info.band_thickness_effective == pytest.approx((zb - za) * math.cos(THETA))


def test_gmsh_model_band_quality_and_errors():
    with cylinder.gmsh_session() as gmsh:
        info = cylinder.cylinder_model(h_xy=PAPER.h_xy, h_z=PAPER.h_z, band=BandSpec())
        types, _, _ = gmsh.model.mesh.getElements(3)
        assert list(types) == [5]  # 8-node hexahedra only
        groups = {(d, t): gmsh.model.getPhysicalName(d, t) for d, t in gmsh.model.getPhysicalGroups()}
    assert groups == {(3, 1): "outside", (3, 2): "band", (2, 1): "bottom", (2, 2): "top",
                      (2, 3): "lateral"}
    assert info.band_layers == (6, 10) and info.max_squeeze == pytest.approx(0.644, abs=1e-3)
    assert info.quality["min_det_jacobian"] > 0 and info.quality["min_scaled_jacobian"] > 0.44
    with pytest.raises(ValueError, match="even"):
        cylinder.plan_cylinder(n_core=3)
    with pytest.raises(ValueError, match="squeeze"):
        cylinder.plan_cylinder(band=BandSpec(thickness=1.0))
    with pytest.raises(ValueError, match="no whole layer"):
        cylinder.plan_cylinder(h_z=0.3, band=BandSpec(thickness=0.05, z_centre=1.15))


def test_write_and_load(tmp_path):
    msh_path = tmp_path / "band.msh"
    info = cylinder.write_msh(msh_path, h_xy=COARSE.h_xy, h_z=COARSE.h_z, band=BandSpec())
    msh, ct, ft = cylinder.load_mesh(msh_path, COMM, require_cell_tags=(OUTSIDE, BAND))
    assert COMM.allreduce(msh.topology.index_map(3).size_local, op=MPI.SUM) == info.n_cells
    assert integrate(msh, ct, BAND, "cell") == pytest.approx(
        info.polygon_area * (info.band_zeta[1] - info.band_zeta[0]), rel=1e-12)
    assert integrate(msh, ft, LATERAL, "facet") == pytest.approx(info.polygon_perimeter * H, rel=1e-12)

    xdmf = tmp_path / "band.xdmf"
    cylinder.write_xdmf(xdmf, msh, ct, ft)
    m2, ct2, ft2 = cylinder.load_mesh(xdmf, COMM, require_cell_tags=(OUTSIDE, BAND))
    assert integrate(m2, ct2, BAND, "cell") == pytest.approx(integrate(msh, ct, BAND, "cell"), rel=1e-12)
    assert integrate(m2, ft2, TOP, "facet") == pytest.approx(info.polygon_area, rel=1e-12)

    with pytest.raises(FileNotFoundError, match="does not exist"):
        cylinder.load_mesh(tmp_path / "nothing.msh", COMM)
    bare = tmp_path / "bare.xdmf"
    cylinder.write_xdmf(bare, msh, ct)  # no facet tags
    with pytest.raises(MeshError, match="facet_tags"):
        cylinder.load_mesh(bare, COMM)
    m3, _, ft3 = cylinder.load_mesh(bare, COMM, require_facet_tags=None)
    assert ft3 is None and m3.topology.index_map(3).size_global == info.n_cells
    with pytest.raises(MeshError, match="facet tags \\[7\\]"):
        cylinder.load_mesh(msh_path, COMM, require_facet_tags=(BOTTOM, 7))
    with pytest.raises(MeshError, match="cannot read"):
        (tmp_path / "junk.msh").write_text("not a mesh\n")
        cylinder.load_mesh(tmp_path / "junk.msh", COMM)


def test_cli(tmp_path, capsys):
    out = tmp_path / "c.msh"
    assert cylinder.main(["--out", str(out), "--preset", "coarse", "--band"]) == 0
    text = capsys.readouterr().out
    assert out.is_file() and out.stat().st_size < 1_000_000
    assert "256 hexahedra" in text and "64 cells inside" in text and "scaled Jacobian" in text
    assert cylinder.main(["--out", str(tmp_path / "x.msh"), "--band", "--band-thickness", "1.5"]) == 2


def test_box():
    msh, ct, ft = box.create_box(COMM, 1.0, 1.0, 2.3, 4, 4, 6)
    assert integrate(msh, ct, OUTSIDE, "cell") == pytest.approx(2.3)
    assert integrate(msh, ft, BOTTOM, "facet") == pytest.approx(1.0)
    assert integrate(msh, ft, TOP, "facet") == pytest.approx(1.0)
    assert integrate(msh, ft, LATERAL, "facet") == pytest.approx(4 * 2.3)
    x = msh.geometry.x
    assert np.any((x[:, 2] == 0) & (x[:, 0] == 0)) and np.any((x[:, 2] == 0) & (x[:, 1] == 0))


_MPI_SCRIPT = r"""
import dolfinx_solver
import math, sys
import ufl
from mpi4py import MPI
from dolfinx import fem
from meshes.cylinder import COARSE, BandSpec, create_cylinder, load_mesh, hex_quality
comm = MPI.COMM_WORLD
def vol(m, ct, v):
    dx = ufl.Measure("dx", m, subdomain_data=ct)
    f = fem.Constant(m, 1.0) * (dx if v is None else dx(v))
    return comm.allreduce(fem.assemble_scalar(fem.form(f)), op=MPI.SUM)
m, ct, ft = create_cylinder(comm, h_xy=COARSE.h_xy, h_z=COARSE.h_z, band=BandSpec())
m2, ct2, ft2 = load_mesh(sys.argv[1], comm)
q = hex_quality(m.geometry.x, m.geometry.dofmaps[0])
ok = comm.allreduce(bool((q["det_jacobian"] > 0).all()), op=MPI.LAND)
local = m.topology.index_map(3).size_local
if comm.rank == 0:
    print("RESULT", comm.size, m.topology.index_map(3).size_global, repr(vol(m, ct, None)),
          repr(vol(m, ct, 2)), m2.topology.index_map(3).size_global, repr(vol(m2, ct2, None)), ok)
else:
    vol(m, ct, None); vol(m, ct, 2); vol(m2, ct2, None)
assert local > 0
"""


@pytest.mark.mpi
def test_parallel_two_ranks(tmp_path):
    mpiexec = Path(sys.executable).parent / "mpiexec"
    if not mpiexec.exists():
        pytest.skip(f"no mpiexec next to {sys.executable}")
    script = tmp_path / "par.py"
    script.write_text(_MPI_SCRIPT)
    msh_path = tmp_path / "c.msh"
    info = cylinder.write_msh(msh_path, h_xy=COARSE.h_xy, h_z=COARSE.h_z)
    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([str(mpiexec), "-n", "2", sys.executable, str(script), str(msh_path)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT"))
    _, size, n_cells, vol, vol_band, n2, vol2, ok = line.split()
    msh, ct, _, binfo = build("coarse_band")
    assert int(size) == 2 and ok == "True"
    assert int(n_cells) == binfo.n_cells and int(n2) == info.n_cells
    assert float(vol) == pytest.approx(integrate(msh, ct, None, "cell"), rel=1e-12)
    assert float(vol_band) == pytest.approx(integrate(msh, ct, BAND, "cell"), rel=1e-12)
    assert float(vol2) == pytest.approx(info.polygon_area * H, rel=1e-12)
