"""Material points: all quadrature-point fields of a DD problem and their evaluation.

One object owns the states of the M material points of paper §2.1 on this rank: the
mechanical states z = (eps, sig) (constraint set), the material states y = (eps*, sig*)
(data set) with their data indices, the local distances d_e (eq. 8), the volume weights w_e
(eq. 2, 7), the region of each point and a partition-independent global numbering. UFL
expressions are compiled once here and evaluated into numpy arrays; never inside a loop.
"""

from __future__ import annotations

from .fem_utils import quadrature_space, mandel_strain, gather_rows  # noqa: I001  (dolfinx_solver first)
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI


class MaterialPoints:
    """Quadrature-point storage of a displacement space ``V`` (owned cells of this rank).

    Parameters
    ----------
    V : vector Lagrange space of the displacement.
    degree : quadrature degree (default scheme; 2 on linear hexahedra = 2x2x2 Gauss points).
    cell_region : (n_owned_cells,) region index of every owned cell.
    """

    def __init__(self, V: fem.FunctionSpace, degree: int, cell_region: np.ndarray) -> None:
        mesh = V.mesh
        self.mesh = mesh
        self.comm: MPI.Comm = mesh.comm
        self.gdim = mesh.geometry.dim
        self.ncomp = 6 if self.gdim == 3 else 3
        self.degree = degree
        tdim = mesh.topology.dim
        self.n_cells = mesh.topology.index_map(tdim).size_local
        self.cells = np.arange(self.n_cells, dtype=np.int32)
        self.Q = quadrature_space(mesh, degree, (self.ncomp,))
        self.Qs = quadrature_space(mesh, degree)
        self.points = self.Q.element.interpolation_points
        self.nq = self.points.shape[0]
        self.M = self.n_cells * self.nq
        cell_region = np.asarray(cell_region, dtype=np.int64)
        if cell_region.shape != (self.n_cells,):
            raise ValueError(f"cell_region must have one entry per owned cell ({self.n_cells})")
        self.cell_region = cell_region
        self.region = np.repeat(cell_region, self.nq)
        self.cell = np.repeat(self.cells, self.nq)
        # dofs of the owned points in the quadrature spaces, in (cell, point) order
        self._qdofs = self.Qs.dofmap.list[: self.n_cells].reshape(-1)
        # volume weights w_e: the integral of each quadrature basis function
        measure = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": degree, "quadrature_scheme": "default"})
        self.dx = measure
        wform = fem.form(ufl.TestFunction(self.Qs) * measure)
        wvec = fem.assemble_vector(wform)
        self.weights = wvec.array[self._qdofs].copy()
        self.cell_volume = self.weights.reshape(self.n_cells, self.nq).sum(axis=1)
        ocell = np.asarray(mesh.topology.original_cell_index[: self.n_cells], dtype=np.int64)
        self.global_index = (ocell[:, None] * self.nq + np.arange(self.nq)[None, :]).reshape(-1)
        self.global_cell = ocell
        self.n_global = self.comm.allreduce(self.M, op=MPI.SUM)
        self.n_global_cells = self.comm.allreduce(self.n_cells, op=MPI.SUM)
        self.coordinates = self.evaluate(fem.Expression(ufl.SpatialCoordinate(mesh), self.points))
        # rank-0 permutations to the global (partition-independent) order
        gi = gather_rows(self.comm, self.global_index, None)
        gc = gather_rows(self.comm, ocell, None)
        self._point_order = None if gi is None else np.argsort(gi, kind="stable")
        self._cell_order = None if gc is None else np.argsort(gc, kind="stable")

    # ------------------------------------------------------------------ evaluation
    def strain_expression(self, w: fem.Function) -> fem.Expression:
        """Compiled Mandel strain of ``w`` at the material points (compile once, evaluate often)."""
        return fem.Expression(mandel_strain(w), self.points)

    def evaluate(self, expr: fem.Expression) -> np.ndarray:
        """Values of a compiled expression at the owned material points, shape (M, value_size)."""
        vals = expr.eval(self.mesh, self.cells)
        return vals.reshape(self.M, -1)

    def function(self, values: np.ndarray | None = None) -> fem.Function:
        """A function of the (vector) quadrature space, optionally filled with ``values``."""
        f = fem.Function(self.Q)
        if values is not None:
            self.assign(f, values)
        return f

    def assign(self, f: fem.Function, values: np.ndarray) -> None:
        """Write (M, ncomp) values into a quadrature function (owned points; ghosts updated)."""
        bs = f.function_space.dofmap.bs
        arr = f.x.array.reshape(-1, bs)
        arr[self._qdofs] = values
        f.x.scatter_forward()

    # ------------------------------------------------------------------ reductions
    def cell_rms(self, values: np.ndarray) -> np.ndarray:
        """Volume-weighted RMS over each cell's points: sqrt(sum_q w_q v_q^2 / V_cell).

        With v = d_e this is the element local distance of the coverage analysis (§4.1),
        and sum_cells V_cell * rms^2 equals the global distance squared of eq. (7).
        """
        s = (self.weights * values**2).reshape(self.n_cells, self.nq).sum(axis=1)
        return np.sqrt(s / self.cell_volume)

    def cell_mean(self, values: np.ndarray) -> np.ndarray:
        """Volume-weighted average over each cell's points, (n_cells, ...): the exact L2
        projection of quadrature data onto piecewise constants."""
        v = values.reshape(self.n_cells, self.nq, -1)
        w = self.weights.reshape(self.n_cells, self.nq, 1)
        out = (v * w).sum(axis=1) / self.cell_volume[:, None]
        return out.reshape((self.n_cells,) + values.shape[1:])

    def integral(self, values: np.ndarray) -> float:
        """Global sum_e w_e v_e over all ranks."""
        return self.comm.allreduce(float(self.weights @ values), op=MPI.SUM)

    def average(self, values: np.ndarray, select: np.ndarray | None = None) -> np.ndarray:
        """Volume average of point values over all ranks (optionally over ``select``ed points)."""
        w = self.weights if select is None else np.where(select, self.weights, 0.0)
        num = self.comm.allreduce(np.tensordot(w, values, axes=1), op=MPI.SUM)
        return num / self.comm.allreduce(float(w.sum()), op=MPI.SUM)

    def gather_points(self, values: np.ndarray) -> np.ndarray | None:
        """Point values of all ranks in global order, on rank 0 (None elsewhere)."""
        return gather_rows(self.comm, values, self._point_order)

    def gather_cells(self, values: np.ndarray) -> np.ndarray | None:
        """Cell values of all ranks in global (original cell) order, on rank 0."""
        return gather_rows(self.comm, values, self._cell_order)
