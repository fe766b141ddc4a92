"""Structured hexahedral box with the cylinder's tag convention, for quick tests.

The box is ``[-lx/2, lx/2] x [-ly/2, ly/2] x [0, lz]``: centred on the z axis like the cylinder,
so with even ``nx``, ``ny`` there are node lines on x = 0 and y = 0. Cells are tagged 1;
facets bottom = 1 (z = 0), top = 2 (z = lz), lateral = 3 (the four sides).
"""

from __future__ import annotations

import numpy as np

from .tags import BOTTOM, LATERAL, OUTSIDE, TOP


def create_box(comm, lx: float = 1.0, ly: float = 1.0, lz: float = 2.3,
               nx: int = 4, ny: int = 4, nz: int = 8):
    """``(mesh, cell_tags, facet_tags)`` of a structured box of linear hexahedra. Collective."""
    import dolfinx_solver  # noqa: F401  (must precede dolfinx)
    from dolfinx import mesh as dmesh

    if min(lx, ly, lz) <= 0 or min(nx, ny, nz) < 1:
        raise ValueError(f"box sizes must be positive and counts >= 1, got {(lx, ly, lz)}, {(nx, ny, nz)}")
    msh = dmesh.create_box(
        comm, [np.array([-lx / 2, -ly / 2, 0.0]), np.array([lx / 2, ly / 2, lz])],
        [nx, ny, nz], cell_type=dmesh.CellType.hexahedron,
    )
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    tol = 1e-10 * max(lx, ly, lz)
    found = {
        BOTTOM: dmesh.locate_entities_boundary(msh, tdim - 1, lambda x: np.abs(x[2]) < tol),
        TOP: dmesh.locate_entities_boundary(msh, tdim - 1, lambda x: np.abs(x[2] - lz) < tol),
        LATERAL: dmesh.locate_entities_boundary(
            msh, tdim - 1,
            lambda x: (np.abs(np.abs(x[0]) - lx / 2) < tol) | (np.abs(np.abs(x[1]) - ly / 2) < tol)),
    }
    # A facet is located when all its vertices satisfy the marker, so each facet lies on one
    # side only and the three groups are disjoint; np.unique just sorts them.
    entities = np.concatenate([found[t] for t in (BOTTOM, TOP, LATERAL)])
    values = np.concatenate([np.full(found[t].size, t, dtype=np.int32) for t in (BOTTOM, TOP, LATERAL)])
    entities, first = np.unique(entities, return_index=True)
    facet_tags = dmesh.meshtags(msh, tdim - 1, entities.astype(np.int32), values[first])
    facet_tags.name = "facet_tags"
    n_cells = msh.topology.index_map(tdim).size_local + msh.topology.index_map(tdim).num_ghosts
    cell_tags = dmesh.meshtags(msh, tdim, np.arange(n_cells, dtype=np.int32),
                               np.full(n_cells, OUTSIDE, dtype=np.int32))
    cell_tags.name = "cell_tags"
    return msh, cell_tags, facet_tags
