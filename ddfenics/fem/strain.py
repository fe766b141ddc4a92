r"""The discrete strain operator of the material points (paper eq. 1: eps_e = B_e u).

Two variants behind one interface (:class:`StrainOperator`), chosen by name (``strain=`` of
:class:`~ddfenics.solve.problem.DDProblem`, :class:`~ddfenics.materials.fe.ConstitutiveFE` and
:class:`~ddfenics.solve.reference.LinearElasticFE`; :data:`STRAINS`):

``"standard"`` (default): eps_e = B_e u, the symmetric gradient at the Gauss point.

``"b-bar"``: the mean-dilatation strain of Hughes (1980), which frees linear quadrilaterals
and hexahedra of volumetric locking (nearly incompressible elasticity, isochoric or dilatant
plastic flow). The trace of the strain at every Gauss point of an element T is replaced by its
volume average over the element:

    eps_bar_e = (Pi B u)_e,   (Pi v)_e = v_e + (m / d) (<m . v>_T - m . v_e),

with m the identity in Mandel notation over the d normal components (3D: d = 3,
m = (1, 1, 1, 0, 0, 0); plane strain: d = 2, m = (1, 1, 0)) and
<f>_T = sum_{e in T} w_e f_e / sum_{e in T} w_e. Pi is a projection (Pi^2 = Pi: m . Pi v = <m . v>_T
is constant on T) and symmetric in <a, b>_w = sum_e w_e a_e . b_e, so for any point field s

    sum_e w_e s_e . Bbar_e v = sum_e w_e (Pi s)_e . B_e v:

the right-hand sides of eq. (10)-(11) and the internal forces are the standard forms applied to
Pi s, and the stiffness

    K = sum_e w_e Bbar_e^T C_e Bbar_e = P^T (W C) P,   P = Pi B,

is a product of sparse matrices (P^T and P kept, W C P and its product re-made), W C the block-diagonal matrix of the w_e C_e
(any C_e: a metric per region, a tangent per point). With an isotropic C it is the mixed
displacement / piecewise-constant pressure element (Q1/P0) with the pressure condensed out. On
constant-strain simplices (P1 triangles and tetrahedra, one Gauss point) Pi is the identity.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

from .fem_utils import mandel_strain  # noqa: I001  (dolfinx_solver first)
import numpy as np
import ufl
from dolfinx import fem
import dolfinx.fem.petsc as fpetsc
from petsc4py import PETSc

#: the names of the strain operators (the ``strain=`` option)
STRAINS = ("standard", "b-bar")

#: ``moduli(trial, test) -> ufl.Form``: sum over the points of w_e (C_e trial) . test, with
#: trial and test Mandel vectors (the strain operator decides what they are)
ModuliForm = Callable[[ufl.core.expr.Expr, ufl.core.expr.Expr], ufl.Form]


class Stiffness(Protocol):
    """K = sum_e w_e Bbar_e^T C_e Bbar_e of a strain operator, with the Dirichlet rows and
    columns of ``bcs`` zeroed and 1 on their diagonal (``matrix``)."""

    matrix: PETSc.Mat

    def assemble(self) -> None:
        """(Re)assemble ``matrix`` from the current coefficients of the moduli form."""

    def lift(self, b: PETSc.Vec, x0: PETSc.Vec | None = None, alpha: float = 1.0) -> None:
        """b <- b - alpha K_{:,D} (g - x0) at the free rows (owned entries updated; the rows of D
        are left for ``set_bc``): the lifting of the Dirichlet data g."""

    def destroy(self) -> None:
        """Free the PETSc objects."""


class StrainOperator(Protocol):
    """The strain of the material points: ``project`` maps the standard Gauss-point strains
    (B u) to the operator's (Pi B u), and stresses s to the field whose standard forms give
    sum w s . Bbar v (the same map, Pi being symmetric); ``stiffness`` assembles K."""

    name: str

    def project(self, values: np.ndarray) -> np.ndarray: ...

    def stiffness(self, moduli: ModuliForm, bcs: Sequence[fem.DirichletBC]) -> Stiffness: ...


class _FormStiffness:
    """K assembled from the UFL form of the standard strain (dolfinx's assembler and lifting)."""

    def __init__(self, form: fem.Form, bcs: Sequence[fem.DirichletBC]) -> None:
        self._form, self._bcs = form, list(bcs)
        self.matrix = fpetsc.create_matrix(form)
        self.assemble()

    def assemble(self) -> None:
        self.matrix.zeroEntries()
        fpetsc.assemble_matrix(self.matrix, self._form, bcs=self._bcs)
        self.matrix.assemble()

    def lift(self, b: PETSc.Vec, x0: PETSc.Vec | None = None, alpha: float = 1.0) -> None:
        fpetsc.apply_lifting(b, [self._form], bcs=[self._bcs], x0=None if x0 is None else [x0], alpha=alpha)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def destroy(self) -> None:
        self.matrix.destroy()


class StandardStrain:
    """eps_e = B_e u (module doc)."""

    name = "standard"

    def __init__(self, V: fem.FunctionSpace) -> None:
        self._V = V

    def project(self, values: np.ndarray) -> np.ndarray:
        return values

    def stiffness(self, moduli: ModuliForm, bcs: Sequence[fem.DirichletBC]) -> Stiffness:
        v, du = ufl.TestFunction(self._V), ufl.TrialFunction(self._V)
        return _FormStiffness(fem.form(moduli(mandel_strain(du), mandel_strain(v))), bcs)


class _ProductStiffness:
    """K = P^T (W C) P with the Dirichlet rows and columns zeroed (module doc)."""

    def __init__(self, P: PETSc.Mat, form: fem.Form, Q: fem.FunctionSpace, V: fem.FunctionSpace,
                 bcs: Sequence[fem.DirichletBC]) -> None:
        self._P, self._form, self._bcs = P, form, list(bcs)
        self._WC = _point_block_matrix(Q)
        self.assemble_moduli()
        # P^T (W C P) with P^T kept: half the time of PETSc's PtAP (24 against 50 ms on 8 192 points)
        self._Pt = P.transpose(PETSc.Mat())       # a new matrix (without one: in place)
        self._WCP = self._WC.matMult(P)
        self._full = self._Pt.matMult(self._WCP)
        self.matrix = self._full.duplicate(copy=True)
        imap, bs = V.dofmap.index_map, V.dofmap.index_map_bs
        rows = [np.empty(0, dtype=np.int64)]
        for bc in self._bcs:
            dofs, first_ghost = bc.dof_indices()
            owned = np.asarray(dofs[:first_ghost], dtype=np.int64)
            rows.append(imap.local_to_global(owned // bs) * bs + owned % bs)
        self._rows = np.unique(np.concatenate(rows)).astype(PETSc.IntType)
        self.matrix.zeroRowsColumns(self._rows, 1.0)
        self._x, self._y = self._full.createVecRight(), self._full.createVecLeft()

    def assemble_moduli(self) -> None:
        """W C from the moduli form (the explicit zeros between points skipped)."""
        self._WC.zeroEntries()
        fpetsc.assemble_matrix(self._WC, self._form)
        self._WC.assemble()

    def assemble(self) -> None:
        self.assemble_moduli()
        self._WC.matMult(self._P, result=self._WCP)
        self._Pt.matMult(self._WCP, result=self._full)
        self._full.copy(self.matrix, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self.matrix.zeroRowsColumns(self._rows, 1.0)

    def lift(self, b: PETSc.Vec, x0: PETSc.Vec | None = None, alpha: float = 1.0) -> None:
        self._x.zeroEntries()
        fpetsc.set_bc(self._x, self._bcs, x0=x0)              # x = g - x0 on D, 0 elsewhere
        self._full.mult(self._x, self._y)
        b.axpy(-alpha, self._y)

    def destroy(self) -> None:
        for obj in (self._WC, self._Pt, self._WCP, self._full, self.matrix, self._x, self._y):
            obj.destroy()


class MeanDilatation:
    """The B-bar strain (module doc) of the material points ``points``: Pi and P = Pi B."""

    name = "b-bar"

    def __init__(self, V: fem.FunctionSpace, points) -> None:
        self._V, self._points = V, points
        d = points.gdim
        self._normal = np.arange(d)
        self._d = d
        self._P: PETSc.Mat | None = None

    def project(self, values: np.ndarray) -> np.ndarray:
        """Pi v: the trace of every point's Mandel vector replaced by its element average."""
        values = np.asarray(values, dtype=np.float64)
        trace = values[:, self._normal].sum(axis=1)
        mean = self._points.cell_average(trace)[self._points.cell]
        out = values.copy()
        out[:, self._normal] += ((mean - trace) / self._d)[:, None]
        return out

    def stiffness(self, moduli: ModuliForm, bcs: Sequence[fem.DirichletBC]) -> Stiffness:
        Q = self._points.Q
        form = fem.form(moduli(ufl.TrialFunction(Q), ufl.TestFunction(Q)))
        return _ProductStiffness(self._product(), form, Q, self._V, bcs)

    def _product(self) -> PETSc.Mat:
        """P = Pi B as a sparse matrix from the displacement dofs to the Gauss-point Mandel
        components (rows in the layout of the points' quadrature space), made once."""
        if self._P is not None:
            return self._P
        pts, Q = self._points, self._points.Q
        bs = Q.dofmap.index_map_bs
        Bw = fpetsc.assemble_matrix(fem.form(ufl.inner(mandel_strain(ufl.TrialFunction(self._V)),
                                                       ufl.TestFunction(Q)) * pts.dx))
        Bw.assemble()                                          # rows: w_e B_e
        inv_w = Bw.createVecLeft()
        blocks = np.asarray(pts.quadrature_dofs, dtype=np.int64)
        n_owned = Q.dofmap.index_map.size_local
        if blocks.size and blocks.max() >= n_owned:
            raise RuntimeError("a material point's quadrature dof is not owned by its cell's rank")
        arr = np.ones(n_owned * bs)
        arr.reshape(-1, bs)[blocks] = (1.0 / pts.weights)[:, None]
        inv_w.array[:] = arr
        Bw.diagonalScale(L=inv_w)                              # B
        Pi = self._projection_matrix(blocks, n_owned, bs)
        self._P = Pi.matMult(Bw)
        for obj in (Bw, inv_w, Pi):
            obj.destroy()
        return self._P

    def _projection_matrix(self, blocks: np.ndarray, n_owned: int, bs: int) -> PETSc.Mat:
        """Pi as a sparse matrix on the quadrature space: identity but in the normal rows of
        each element, where (Pi)_{(e,i),(f,j)} = delta_ef (delta_ij - 1/d) + w_f / (d V_T)."""
        pts, d = self._points, self._d
        Q = pts.Q
        gblock = Q.dofmap.index_map.local_to_global(np.arange(n_owned, dtype=np.int32)).astype(np.int64)
        nq, n_cells = pts.nq, pts.n_cells
        rows_all = np.arange(n_owned * bs, dtype=np.int64)
        # entries: (row, col, value); start with the identity of every row that is not normal
        normal_row = np.zeros(n_owned * bs, dtype=bool)
        normal_row.reshape(-1, bs)[blocks[:, None], self._normal[None, :]] = True
        r_id = rows_all[~normal_row]
        c_id = gblock[r_id // bs] * bs + r_id % bs
        v_id = np.ones(r_id.size)
        # normal rows: every (e, i) couples with every (f, j) of its element, i, j normal
        cb = blocks.reshape(n_cells, nq)                                  # local blocks per cell
        wf = (pts.weights / np.repeat(pts.cell_volume, nq)).reshape(n_cells, nq) / d
        e_idx, i_idx, f_idx, j_idx = np.meshgrid(np.arange(nq), self._normal, np.arange(nq), self._normal,
                                                 indexing="ij")
        r_n = (cb[:, e_idx] * bs + i_idx).reshape(-1)
        c_n = (gblock[cb[:, f_idx]] * bs + j_idx).reshape(-1)
        v_n = (wf[:, f_idx] + (e_idx == f_idx) * ((i_idx == j_idx) - 1.0 / d)).reshape(-1)
        r = np.concatenate([r_id, r_n])
        c = np.concatenate([c_id, c_n])
        v = np.concatenate([v_id, v_n])
        order = np.lexsort((c, r))
        r, c, v = r[order], c[order], v[order]
        indptr = np.zeros(n_owned * bs + 1, dtype=PETSc.IntType)
        np.cumsum(np.bincount(r, minlength=n_owned * bs), out=indptr[1:])
        n_global = Q.dofmap.index_map.size_global * bs
        Pi = PETSc.Mat().createAIJ(size=((n_owned * bs, n_global), (n_owned * bs, n_global)),
                                   csr=(indptr, c.astype(PETSc.IntType), v), comm=pts.comm)
        Pi.assemble()
        return Pi


def _point_block_matrix(Q: fem.FunctionSpace) -> PETSc.Mat:
    """An empty matrix for a moduli form on the quadrature space ``Q``, with the pattern of
    its values only: one ncomp x ncomp block per point. dolfinx would allocate the coupling of
    all points of a cell (8x more entries on linear hexahedra), whose values are zero (a
    quadrature basis function vanishes at the other points); they are dropped at insertion
    (IGNORE_ZERO_ENTRIES), and an entry outside the blocks raises (NEW_NONZERO_LOCATION_ERR)."""
    imap, bs = Q.dofmap.index_map, Q.dofmap.index_map_bs
    n = imap.size_local
    first = imap.local_range[0] * bs
    rows = np.arange(n * bs, dtype=np.int64)
    indices = ((first + rows // bs * bs)[:, None] + np.arange(bs)[None, :]).reshape(-1)
    indptr = np.arange(0, n * bs * bs + 1, bs, dtype=PETSc.IntType)
    size = (n * bs, imap.size_global * bs)
    A = PETSc.Mat().createAIJ(size=(size, size), bsize=bs, csr=(indptr, indices.astype(PETSc.IntType),
                                                                  np.zeros(indices.size)), comm=Q.mesh.comm)
    local = np.arange(n + imap.num_ghosts, dtype=np.int32)             # the assembler's local (block) numbers
    lgmap = PETSc.LGMap().create(imap.local_to_global(local).astype(PETSc.IntType), bsize=bs, comm=Q.mesh.comm)
    A.setLGMap(lgmap, lgmap)
    A.setOption(PETSc.Mat.Option.IGNORE_ZERO_ENTRIES, True)
    A.setOption(PETSc.Mat.Option.NEW_NONZERO_LOCATION_ERR, True)
    return A


def strain_operator(name: str, V: fem.FunctionSpace, points) -> StrainOperator:
    """The strain operator called ``name`` (:data:`STRAINS`) of the material points ``points``."""
    if name == "standard":
        return StandardStrain(V)
    if name == "b-bar":
        return MeanDilatation(V, points)
    raise ValueError(f"unknown strain {name!r}; choose one of {STRAINS}")
