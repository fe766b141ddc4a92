"""Shared set-ups of the test suite: tagged box meshes, triaxial boundary conditions, the
workflows' definitions."""

from __future__ import annotations

import ddfenics.fem.fem_utils  # noqa: F401  (dolfinx_solver before dolfinx)
import numpy as np
from dolfinx import fem, mesh
from mpi4py import MPI

from ddfenics.fem.bcs import Dirichlet, Pressure
from ddfenics.method.metric import isotropic_stiffness
from ddfenics.cases.triaxial_loading import rigid_body_pins
from meshes.tags import BOTTOM, LATERAL, TOP


def workflow_module(name: str):
    """The module of ``workflows/<name>.py`` (its materials, initial data: one definition)."""
    import importlib.util
    import sys
    from pathlib import Path

    key = f"workflow_{name}"
    if key not in sys.modules:
        path = Path(__file__).resolve().parents[1] / "workflows" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(key, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module   # the workflow's dataclasses resolve their module
        spec.loader.exec_module(module)
    return sys.modules[key]


def tagged_box(n=(3, 3, 6), size=(1.0, 1.0, 2.3), cell=mesh.CellType.hexahedron, comm=MPI.COMM_WORLD):
    """Box [0,a]x[0,b]x[0,c] with facets tagged bottom (z=0), top (z=c), lateral (the rest)."""
    a, b, c = size
    msh = mesh.create_box(comm, [[0, 0, 0], [a, b, c]], list(n), cell)
    fdim = msh.topology.dim - 1
    msh.topology.create_connectivity(fdim, msh.topology.dim)
    sets = [(BOTTOM, lambda x: np.isclose(x[2], 0.0)), (TOP, lambda x: np.isclose(x[2], c)),
            (LATERAL, lambda x: np.isclose(x[0], 0) | np.isclose(x[0], a) | np.isclose(x[1], 0) | np.isclose(x[1], b))]
    idx, val = [], []
    for tag, where in sets:
        f = mesh.locate_entities_boundary(msh, fdim, where)
        idx.append(f)
        val.append(np.full(len(f), tag, dtype=np.int32))
    idx, val = np.concatenate(idx), np.concatenate(val)
    idx, first = np.unique(idx, return_index=True)
    return msh, mesh.meshtags(msh, fdim, idx, val[first])


def tagged_rectangle(n=(4, 8), size=(1.0, 2.0), comm=MPI.COMM_WORLD):
    """Rectangle with edges tagged bottom (y=0), top (y=h), lateral (x=0, x=w)."""
    w, h = size
    msh = mesh.create_rectangle(comm, [[0, 0], [w, h]], list(n), mesh.CellType.quadrilateral)
    msh.topology.create_connectivity(1, 2)
    idx, val = [], []
    for tag, where in [(BOTTOM, lambda x: np.isclose(x[1], 0)), (TOP, lambda x: np.isclose(x[1], h)),
                       (LATERAL, lambda x: np.isclose(x[0], 0) | np.isclose(x[0], w))]:
        f = mesh.locate_entities_boundary(msh, 1, where)
        idx.append(f)
        val.append(np.full(len(f), tag, dtype=np.int32))
    idx, val = np.concatenate(idx), np.concatenate(val)
    idx, first = np.unique(idx, return_index=True)
    return msh, mesh.meshtags(msh, 1, idx, val[first])


def triaxial_bcs(height: float, axial_strain, pressure: float):
    """Triaxial test on a box standing on z=0: uz=0 at the bottom, uz=-eps_a(t) H at the top,
    rigid-body modes pinned at the bottom corner lines, lateral pressure."""
    dirichlet = [
        Dirichlet(BOTTOM, 0.0, component=2),
        Dirichlet(TOP, lambda t: -axial_strain(t) * height, component=2),
        *rigid_body_pins(),
    ]
    return dirichlet, [Pressure(LATERAL, pressure)]


def triaxial_exact(E: float, nu: float, pressure: float, eps_zz: float) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous linear elastic triaxial state (Mandel): lateral stress -p, axial strain eps_zz."""
    C = isotropic_stiffness(E, nu)
    lam, mu = C[0, 1], (C[0, 0] - C[0, 1]) / 2
    e = (-pressure - lam * eps_zz) / (2 * lam + 2 * mu)
    eps = np.array([e, e, eps_zz, 0, 0, 0])
    return eps, C @ eps


def vector_space(msh, degree: int = 1):
    return fem.functionspace(msh, ("Lagrange", degree, (msh.geometry.dim,)))


def two_region_case(n_data: int, seed: int = 0):
    """The MPI agreement cases: a 4x4x8 box in two regions (tags 1 below z = 1.2, 2 above)
    with random elastic data of their own stiffness, a platen switching from force to
    displacement control, a traction and a pressure. Returns (mesh, facet_tags, cell_tags,
    regions, dirichlet, loads)."""
    from ddfenics.fem.bcs import Platen, Traction
    from ddfenics.data.dataset import MaterialDataSet
    from ddfenics.method.metric import Metric
    from ddfenics.method.projection import Region

    msh, ft = tagged_box((4, 4, 8))
    tdim = msh.topology.dim
    cells = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
    mid = mesh.compute_midpoints(msh, tdim, cells)
    ct = mesh.meshtags(msh, tdim, cells, np.where(mid[:, 2] > 1.2, 2, 1).astype(np.int32))
    rng = np.random.default_rng(seed)
    regions = []
    for tag, E in ((1, 100.0), (2, 150.0)):
        m = Metric.isotropic(E, 0.3)
        e = rng.uniform(-0.08, 0.08, size=(n_data, 6))
        regions.append(Region(MaterialDataSet(e, e @ m.C.T), m, tag=tag, name=f"r{tag}"))
    bcs = [Dirichlet(BOTTOM, 0.0),
           Platen(TOP, 2, value=lambda t: -4.0 if t < 0.5 else -0.05 * t,
                  mode=lambda t: "force" if t < 0.5 else "displacement")]
    loads = [Traction(TOP, lambda t: [2.0 * t, 0.0, 0.0]), Pressure(LATERAL, 3.0)]
    return msh, ft, ct, regions, bcs, loads
