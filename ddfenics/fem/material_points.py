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
from scipy.spatial import cKDTree

from .strain import StrainOperator, strain_operator


class MaterialPoints:
    """Quadrature-point storage of a displacement space ``V`` (owned cells of this rank).

    Parameters
    ----------
    V : vector Lagrange space of the displacement.
    degree : quadrature degree (default scheme; 2 on linear hexahedra = 2x2x2 Gauss points).
    cell_region : (n_owned_cells,) region index of every owned cell.
    strain : the discrete strain operator, ``"standard"`` (B u) or ``"b-bar"`` (mean
        dilatation, free of volumetric locking): :mod:`ddfenics.fem.strain`.

    Every per-point array of ddfenics (the solver's ``eps, sig, eps_star, sig_star``,
    ``distance``, ``index``) has one row per material point of this rank, in this order:
    the owned cells in local order, and within each cell its ``nq`` Gauss points in the
    order of the quadrature rule. Point ``i`` lies in local cell ``cell[i]`` at
    ``coordinates[i]``.

    Attributes
    ----------
    M : number of material points of this rank (``n_cells * nq``); ``n_global`` on all ranks.
    nq : Gauss points per cell.
    ncomp : components of a strain or stress (6 in 3D, 3 in plane strain; Mandel notation).
    coordinates : (M, gdim) physical coordinates of the material points.
    weights : (M,) volume weights w_e (eq. 2, 7), the quadrature weight times the Jacobian.
    region : (M,) region index of every point (into the problem's regions).
    cell : (M,) local cell index of every point.
    global_index : (M,) partition-independent point numbers (original cell x nq + point).
    strain : the strain operator (:class:`~ddfenics.fem.strain.StrainOperator`).
    """

    def __init__(self, V: fem.FunctionSpace, degree: int, cell_region: np.ndarray, *,
                 strain: str = "standard") -> None:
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
        self._spaces: dict[tuple[int, ...], fem.FunctionSpace] = {}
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
        self.strain: StrainOperator = strain_operator(strain, V, self)

    @property
    def quadrature_dofs(self) -> np.ndarray:
        """(M,) the local dof (block) of every point in the quadrature spaces, in this
        class's point order."""
        return self._qdofs

    # ------------------------------------------------------------------ evaluation
    def strain_expression(self, w: fem.Function) -> fem.Expression:
        """Compiled standard Mandel strain B w at the material points (compile once, evaluate
        often with :meth:`evaluate_strain`, which applies the strain operator)."""
        return fem.Expression(mandel_strain(w), self.points)

    def evaluate_strain(self, expr: fem.Expression) -> np.ndarray:
        """The strain of the points' operator (:attr:`strain`) from a compiled
        :meth:`strain_expression`, shape (M, ncomp)."""
        return self.strain.project(self.evaluate(expr))

    def evaluate(self, expr: fem.Expression) -> np.ndarray:
        """Values of a compiled expression at the owned material points, shape (M, value_size)."""
        vals = expr.eval(self.mesh, self.cells)
        return vals.reshape(self.M, -1)

    def function(self, values: np.ndarray | None = None, *, name: str | None = None) -> fem.Function:
        """A quadrature Function holding Gauss-point ``values`` (in this class's order).

        ``values`` of shape (M, ncomp) (or None: zeros) give a function of the vector space
        ``Q``; (M,) a function of the scalar space ``Qs``; (M, k) one of a k-vector
        quadrature space (made once per k). The function can enter UFL forms and
        expressions (with ``dx = self.dx``) like any coefficient.
        """
        if values is None:
            return fem.Function(self.Q, name=name)
        values = np.asarray(values, dtype=np.float64)
        if values.ndim not in (1, 2) or values.shape[0] != self.M:
            raise ValueError(f"Gauss-point values must have shape ({self.M},) or ({self.M}, k) (one row per "
                             f"material point of this rank), got {values.shape}")
        f = fem.Function(self._space(values.shape[1:]), name=name)
        self.assign(f, values)
        return f

    def _space(self, shape: tuple[int, ...]) -> fem.FunctionSpace:
        """The quadrature space of one value shape (cached)."""
        if shape == ():
            return self.Qs
        if shape == (self.ncomp,):
            return self.Q
        if shape not in self._spaces:
            self._spaces[shape] = quadrature_space(self.mesh, self.degree, shape)
        return self._spaces[shape]

    def assign(self, f: fem.Function, values: np.ndarray) -> None:
        """Write (M, bs) values (or (M,) for a scalar space) into a quadrature function of
        this degree (owned points; ghosts updated)."""
        bs = f.function_space.dofmap.bs
        values = np.asarray(values)
        if values.reshape(values.shape[0], -1).shape != (self.M, bs):
            raise ValueError(f"values of shape {values.shape} do not fit a quadrature function with {bs} "
                             f"component(s) at {self.M} material points")
        arr = f.x.array.reshape(-1, bs)
        arr[self._qdofs] = values.reshape(self.M, bs)
        f.x.scatter_forward()

    # ------------------------------------------------------------------ values of another code
    def match(self, coordinates: np.ndarray, *, tolerance: float | None = None) -> np.ndarray:
        """Match the Gauss points of another code to these material points by position.

        ``coordinates``: (N, gdim) positions of all the other code's points (every rank
        passes the whole array; (N, 3) with z = 0 is accepted in 2D). Returns, for each
        material point of this rank, the row of ``coordinates`` at its position, so that
        ``values[match(coordinates)]`` are the other code's values in this class's order.

        The match must be one to one: N equals ``n_global`` and every material point has
        exactly one point within ``tolerance`` (default 1e-6 times the diagonal of the
        mesh's bounding box). Anything else raises ValueError saying how many points failed
        and where the worst one is. Nearest neighbours by ``scipy.spatial.cKDTree``.
        Collective.
        """
        X = np.asarray(coordinates, dtype=np.float64)
        gdim, comm = self.gdim, self.comm
        if X.ndim != 2 or X.shape[1] not in (gdim, 3):
            raise ValueError(f"coordinates must have shape (N, {gdim}), got {X.shape}")
        tol = self._default_tolerance() if tolerance is None else float(tolerance)
        if not tol > 0:
            raise ValueError(f"tolerance must be positive, got {tolerance}")
        if X.shape[1] != gdim:
            if np.abs(X[:, gdim:]).max(initial=0.0) > tol:
                raise ValueError(f"a {gdim}D mesh: the coordinates' third column must be 0, its largest entry "
                                 f"is {np.abs(X[:, gdim:]).max():.3g}")
            X = X[:, :gdim]
        if not np.all(np.isfinite(X)):
            raise ValueError("coordinates contain NaN or inf")
        if X.shape[0] != self.n_global:
            raise ValueError(f"{X.shape[0]} points given for {self.n_global} material points (a different mesh "
                             f"or quadrature rule? this problem has {self.nq} Gauss points per cell, degree "
                             f"{self.degree})")
        k = min(2, X.shape[0])
        dist, idx = cKDTree(X).query(self.coordinates, k=k)
        dist, idx = dist.reshape(self.M, k), idx.reshape(self.M, k)
        far = dist[:, 0] > tol
        n_far = comm.allreduce(int(np.count_nonzero(far)), op=MPI.SUM)
        if n_far:
            worst = max(comm.allgather((float(dist[:, 0].max()), self.coordinates[int(np.argmax(dist[:, 0]))].tolist())
                                       if self.M else (-1.0, [])))
            raise ValueError(f"{n_far} of {self.n_global} material points have no given point within {tol:.3g}; the "
                             f"worst, at x = {worst[1]}, is {worst[0]:.3g} from the nearest (another mesh, "
                             f"quadrature rule or unit? pass tolerance= if the positions are rounded)")
        n_twice = comm.allreduce(int(np.count_nonzero(dist[:, k - 1] <= tol)) if k == 2 else 0, op=MPI.SUM)
        if n_twice:
            raise ValueError(f"{n_twice} material points have two given points within {tol:.3g}: duplicated "
                             f"points, or a tolerance as large as the spacing of the Gauss points")
        hits = np.bincount(idx[:, 0], minlength=X.shape[0]).astype(np.int64)
        comm.Allreduce(MPI.IN_PLACE, hits, op=MPI.SUM)
        if np.any(hits != 1):
            raise ValueError(f"{int(np.count_nonzero(hits == 0))} given points match no material point (and "
                             f"{int(np.count_nonzero(hits > 1))} match several)")
        return idx[:, 0]

    def values_from(self, coordinates: np.ndarray, values: np.ndarray, *,
                    tolerance: float | None = None) -> np.ndarray:
        """The other code's Gauss-point ``values`` (N, ...) at these material points, in this
        class's order: ``values[self.match(coordinates)]`` (see :meth:`match`). Collective."""
        values = np.asarray(values)
        if values.shape[:1] != (np.shape(coordinates)[0],):
            raise ValueError(f"values have {values.shape[:1]} rows but coordinates {np.shape(coordinates)[:1]}")
        return values[self.match(coordinates, tolerance=tolerance)]

    def _default_tolerance(self) -> float:
        lo = self.coordinates.min(axis=0, initial=np.inf)
        hi = self.coordinates.max(axis=0, initial=-np.inf)
        self.comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
        self.comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
        return 1e-6 * float(np.linalg.norm(hi - lo))

    # ------------------------------------------------------------------ reductions
    def cell_rms(self, values: np.ndarray) -> np.ndarray:
        """Volume-weighted RMS over each cell's points: sqrt(sum_q w_q v_q^2 / V_cell).

        With v = d_e this is the element local distance of the coverage analysis (§4.1),
        and sum_cells V_cell * rms^2 equals the global distance squared of eq. (7).
        """
        s = (self.weights * values**2).reshape(self.n_cells, self.nq).sum(axis=1)
        return np.sqrt(s / self.cell_volume)

    def cell_average(self, values: np.ndarray) -> np.ndarray:
        """Volume-weighted average over each cell's points, (n_cells, ...): the exact L2
        projection of quadrature data onto piecewise constants (as
        :meth:`ddfenics.output.results.DDResults.cell_average` of the stored, gathered values)."""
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
