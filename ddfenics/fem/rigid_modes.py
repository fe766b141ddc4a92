"""Rigid-body modes of a displacement space, and those the Dirichlet conditions leave free.

A rigid-body motion u(x) = t + w x (x - c) has zero strain, so K v = 0 for it unless the
Dirichlet conditions (which replace their rows of K by the identity) see it: K of eq. (10)-(11)
is singular exactly when some rigid motion vanishes on every Dirichlet dof. With R the values
of the 3 translations and 3 rotations (2D: 2 and 1) at the Dirichlet dofs, the free motions
are the null space of G = R^T R (summed over ranks). Rotations are taken about the centre of
the mesh and scaled by its size, so that G is well scaled.
"""

from __future__ import annotations

from collections.abc import Sequence

from . import fem_utils  # noqa: F401,I001  (dolfinx_solver first)
import numpy as np
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

AXES = "xyz"
#: relative size of an eigenvalue of G below which a combination of modes is free
FREE_TOLERANCE = 1e-10


def mode_values(x: np.ndarray, gdim: int, centre: np.ndarray, scale: float) -> np.ndarray:
    """Values (n, gdim, n_modes) of the rigid-body modes at points ``x`` (n, gdim): the
    translations along each axis, then the rotations (3D: about x, y, z; 2D: about z)."""
    r = (x - centre) / scale
    n = len(x)
    if gdim == 2:
        modes = np.zeros((n, 2, 3))
        modes[:, 0, 0] = modes[:, 1, 1] = 1.0
        modes[:, 0, 2], modes[:, 1, 2] = -r[:, 1], r[:, 0]
        return modes
    modes = np.zeros((n, 3, 6))
    for k in range(3):
        modes[:, k, k] = 1.0
        axis = np.zeros(3)
        axis[k] = 1.0
        modes[:, :, 3 + k] = np.cross(axis, r)
    return modes


def describe(v: np.ndarray, gdim: int, centre: np.ndarray, scale: float) -> str:
    """Name a rigid motion: coefficients ``v`` of the modes of :func:`mode_values`."""
    t = np.zeros(3)
    t[:gdim] = v[:gdim]
    w = np.array([0.0, 0.0, v[2]]) if gdim == 2 else np.asarray(v[3:], dtype=float)
    if np.abs(w).max() <= 1e-8 * np.abs(v).max():
        return f"translation along {_direction(t[:gdim])}"
    # t + w x (x - c)/scale is a rotation about the axis through p = c + scale (w x t)/|w|^2
    p = np.zeros(3)
    p[:gdim] = centre
    p += scale * np.cross(w, t) / (w @ w)
    p[np.abs(p) <= 1e-9 * scale] = 0.0
    where = ", ".join(f"{c:.4g}" for c in (p[:gdim] if gdim == 2 else p))
    name = (f"rotation about the point ({where})" if gdim == 2
            else f"rotation about the axis along {_direction(w)} through ({where})")
    slide = t @ w / np.linalg.norm(w)
    return name if abs(slide) <= 1e-8 * np.abs(v).max() else f"screw motion ({name}, with a slide along it)"


def _direction(d: np.ndarray) -> str:
    d = d / d[np.argmax(np.abs(d))]
    big = np.flatnonzero(np.abs(d) > 1e-6)
    return AXES[big[0]] if len(big) == 1 else "(" + ", ".join(f"{c:.3g}" for c in d) + ")"


def free_modes(V: fem.FunctionSpace, bcs: Sequence[fem.DirichletBC]) -> list[str]:
    """Names of the rigid-body motions that vanish on every dof of ``bcs`` (collective)."""
    msh = V.mesh
    gdim = msh.geometry.dim
    bs = V.dofmap.index_map_bs
    n_owned = V.dofmap.index_map.size_local * bs
    x = V.tabulate_dof_coordinates()[:, :gdim]
    lo, hi = np.full(gdim, np.inf), np.full(gdim, -np.inf)
    msh.comm.Allreduce(x.min(axis=0) if len(x) else lo.copy(), lo, op=MPI.MIN)
    msh.comm.Allreduce(x.max(axis=0) if len(x) else hi.copy(), hi, op=MPI.MAX)
    centre, scale = 0.5 * (lo + hi), max(float((hi - lo).max()), 1e-300)
    n_modes = 3 if gdim == 2 else 6
    G = np.zeros((n_modes, n_modes))
    for bc in bcs:
        dofs, _ = bc.dof_indices()
        dofs = dofs[dofs < n_owned]
        if len(dofs):
            R = mode_values(x[dofs // bs], gdim, centre, scale)[np.arange(len(dofs)), dofs % bs]
            G += R.T @ R
    G = msh.comm.allreduce(G)
    w, vecs = np.linalg.eigh(G)
    free = vecs[:, w <= FREE_TOLERANCE * max(np.trace(G), 1.0)]
    if free.shape[1] == 0:
        return []
    # a readable basis of the free space: reduced row echelon form, rotations first
    order = np.r_[np.arange(gdim, n_modes), np.arange(gdim)]
    basis = _rref(free[order].T)
    out = np.zeros_like(basis)
    out[:, order] = basis
    return [describe(b, gdim, centre, scale) for b in out]


def near_null_space(V: fem.FunctionSpace) -> PETSc.NullSpace:
    """The rigid-body modes as a PETSc near null space (for algebraic multigrid)."""
    gdim = V.mesh.geometry.dim
    x = V.tabulate_dof_coordinates()[: V.dofmap.index_map.size_local, :gdim]
    coords = PETSc.Vec().createWithArray(x.reshape(-1).copy(), bsize=gdim, comm=V.mesh.comm)
    return PETSc.NullSpace().createRigidBody(coords)


def _rref(A: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    A = A.astype(float).copy()
    row = 0
    for col in range(A.shape[1]):
        if row == A.shape[0]:
            break
        p = row + int(np.argmax(np.abs(A[row:, col])))
        if abs(A[p, col]) <= tol:
            continue
        A[[row, p]] = A[[p, row]]
        A[row] /= A[row, col]
        for r in range(A.shape[0]):
            if r != row:
                A[r] -= A[r, col] * A[row]
        row += 1
    return A[:row]

