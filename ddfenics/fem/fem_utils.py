"""Small dolfinx helpers: Mandel strain in UFL, quadrature spaces, rank-0 gathers."""

from __future__ import annotations

import h5py  # noqa: F401,I001  (its HDF5 must load before the dolfinx wheel's: the other order breaks h5py)
import dolfinx_solver  # noqa: F401  (must precede dolfinx/petsc4py)
import basix.ufl
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

SQRT2 = float(np.sqrt(2.0))


def mandel_strain(u: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
    """Small strain of a displacement as a Mandel vector (3D: 6 components, 2D: 3)."""
    e = ufl.sym(ufl.grad(u))
    if e.ufl_shape == (3, 3):
        return ufl.as_vector([e[0, 0], e[1, 1], e[2, 2], SQRT2 * e[1, 2], SQRT2 * e[0, 2], SQRT2 * e[0, 1]])
    if e.ufl_shape == (2, 2):
        return ufl.as_vector([e[0, 0], e[1, 1], SQRT2 * e[0, 1]])
    raise ValueError(f"unsupported strain shape {e.ufl_shape}")


def quadrature_space(mesh, degree: int, shape: tuple[int, ...] = ()) -> fem.FunctionSpace:
    """Quadrature space of the default Gauss scheme of ``degree`` (degree 2 on a linear hex:
    2x2x2 points, as in the paper)."""
    qe = basix.ufl.quadrature_element(mesh.basix_cell(), value_shape=shape, scheme="default", degree=degree)
    return fem.functionspace(mesh, qe)


def tagged_area(mesh, facet_tags, tag: int) -> float:
    """Area (length in 2D) of the facets carrying ``tag``, summed over all ranks."""
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=facet_tags)(int(tag))
    area = mesh.comm.allreduce(fem.assemble_scalar(fem.form(1.0 * ds)), op=MPI.SUM)
    if area <= 0:
        raise ValueError(f"no facet carries tag {tag}")
    return float(area)


def gather_rows(comm: MPI.Comm, values: np.ndarray, order: np.ndarray | None) -> np.ndarray | None:
    """Gather row blocks on rank 0 and permute them with ``order`` (rank 0 only; None elsewhere)."""
    parts = comm.gather(np.ascontiguousarray(values), root=0)
    if comm.rank != 0:
        return None
    full = np.concatenate(parts, axis=0)
    return full if order is None else full[order]
