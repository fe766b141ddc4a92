"""A data-driven boundary value problem: mesh, material regions, boundary conditions, loads.

:class:`DDProblem` ties together the material points (quadrature fields), the constraint
set (projection P_C, paper eq. 9-13) and the data projection (P_D, eq. 14). It is built once
per simulation: forms and expressions are compiled and K is assembled and factored here.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..fem.material_points import MaterialPoints  # noqa: I001  (dolfinx_solver first)
import numpy as np
from dolfinx import fem, mesh as dmesh

from ..fem.bcs import BodyForce, Dirichlet, Pressure, Traction
from ..fem.constraint import ConstraintSet
from ..method.admissible import Admissibility, AdmissibleProjection
from ..method.convex import LocalConvex, LocalConvexProjection
from ..method.projection import DataProjection, Region
from ..method.search import DEFAULT_BACKEND


def default_quadrature_degree(V: fem.FunctionSpace) -> int:
    """2x2x2 Gauss points on linear hexahedra (paper §4.1); exact stiffness on simplices."""
    p = V.ufl_element().embedded_superdegree
    simplex = V.mesh.topology.cell_name() in ("interval", "triangle", "tetrahedron")
    return max(1, 2 * (p - 1)) if simplex else 2 * p


class DDProblem:
    """Data-driven problem on a vector Lagrange displacement space.

    Parameters
    ----------
    V : displacement space, ``fem.functionspace(mesh, ("Lagrange", 1 or 2, (gdim,)))``.
    regions : material regions; with several, each has a cell ``tag`` of ``cell_tags``.
    dirichlet, loads : see :mod:`ddfenics.fem.bcs`.
    facet_tags, cell_tags : mesh tags referred to by integer ``where``/``tag`` values (from a
        gmsh model's physical groups, or :func:`~ddfenics.fem.tagging.tag_facets` and
        :func:`~ddfenics.fem.tagging.tag_cells`).
    quadrature_degree : default :func:`default_quadrature_degree`.
    strain : the strain operator B_e of eq. (1): ``"standard"`` (default, B u) or ``"b-bar"``
        (the mean dilatation of each element, free of volumetric locking on linear quadrilaterals
        and hexahedra; :mod:`ddfenics.fem.strain`). K, the right-hand sides and the strains
        of eq. (10)-(13) all use it.
    linear_solver : "mumps-lu" (default), "mumps-cholesky", "cg-gamg".
    search_backend : nearest-neighbour backend (``ddfenics.method.search.BACKENDS``).
    search_workers : threads per search query (keep 1 under MPI).
    search_screening : search only the material points not proven to keep their nearest
        data point (exact; :meth:`~ddfenics.method.projection.DataProjection.project`); with history
        and interpolated states, those whose kept candidate list does not prove their k nearest
        admissible data points (exact; :mod:`ddfenics.method.candidates`).
    search_approximate : eps > 0: (1 + eps)-approximate searches in the first iterations of
        every load step, then the exact search to the end of the step (nearest data point
        without history only; :mod:`ddfenics.method.projection`); 0 (default): exact throughout.
    search_single : the search tree holds the whitened data in float32 (exact answers, half
        the memory; :class:`~ddfenics.method.search.SinglePrecisionIndex`).
    tie_tolerance : relative distance within which data points tie (see
        :mod:`ddfenics.method.projection`); 0 leaves ties to round-off.
    history : an :class:`~ddfenics.method.admissible.Admissibility` rule makes the problem history
        dependent (paper §2.2): the search admits only states reachable from each point's
        current material state, committed at converged steps.
    initial_state : history only: the initial material state, as one data index per region
        (e.g. the consolidated state) or an (M,) array of region-local indices.
    local_convex : a :class:`~ddfenics.method.convex.LocalConvex` replaces the nearest data point of
        eq. (14) by the nearest convex combination of the k nearest (with ``history``: of the
        k nearest admissible ones, :mod:`ddfenics.method.admissible`); default None: the plain
        nearest-point projection.
    """

    def __init__(self, V: fem.FunctionSpace, regions: Sequence[Region],
                 dirichlet: Sequence[Dirichlet] = (), loads: Sequence[Traction | Pressure | BodyForce] = (), *,
                 facet_tags: dmesh.MeshTags | None = None, cell_tags: dmesh.MeshTags | None = None,
                 quadrature_degree: int | None = None, strain: str = "standard", linear_solver: str = "mumps-lu",
                 search_backend: str = DEFAULT_BACKEND, search_workers: int = 1, search_screening: bool = True,
                 tie_tolerance: float = 1e-8, history: Admissibility | None = None,
                 initial_state: Sequence[int] | np.ndarray | None = None,
                 local_convex: LocalConvex | None = None, search_approximate: float = 0.0,
                 search_single: bool = False) -> None:
        msh = V.mesh
        gdim = msh.geometry.dim
        if V.ufl_element().reference_value_shape != (gdim,) or V.ufl_element().family_name not in ("P", "Q", "Lagrange"):
            raise ValueError(f"V must be a vector Lagrange space with {gdim} components")
        regions = list(regions)
        if not regions:
            raise ValueError("at least one material region is needed")
        ncomp = 6 if gdim == 3 else 3
        for r in regions:
            if r.metric.ncomp != ncomp:
                raise ValueError(f"region {r.name!r}: a {gdim}D problem needs {ncomp}-component data and metric, "
                                 f"got {r.metric.ncomp}")
        if local_convex is not None and not isinstance(local_convex, LocalConvex):
            raise TypeError(f"local_convex must be a ddfenics.method.convex.LocalConvex, got {type(local_convex).__name__}")
        self.V = V
        self.mesh = msh
        self.regions = regions
        self.facet_tags = facet_tags
        self.cell_tags = cell_tags
        cell_region = cell_regions(msh, [r.tag for r in regions], cell_tags, [r.name for r in regions])
        self.quadrature_degree = default_quadrature_degree(V) if quadrature_degree is None else int(quadrature_degree)
        self.points = MaterialPoints(V, self.quadrature_degree, cell_region, strain=strain)
        self.constraint = ConstraintSet(V, self.points, [r.metric for r in regions], dirichlet, loads,
                                        facet_tags, cell_tags, [r.tag for r in regions], linear_solver)
        if (search_approximate or search_single) and (history is not None or local_convex is not None):
            raise ValueError("search_approximate and search_single are options of the nearest data point "
                             "projection without history (history=None, local_convex=None)")
        if history is None:
            if initial_state is not None:
                raise ValueError("initial_state is only meaningful with history=Admissibility(...)")
            if local_convex is None:
                self.projection = DataProjection(regions, self.points.region, backend=search_backend,
                                                 workers=search_workers, tie_tolerance=tie_tolerance,
                                                 screening=search_screening, approximate=search_approximate,
                                                 single=search_single)
            else:
                self.projection = LocalConvexProjection(regions, self.points.region, local_convex,
                                                        backend=search_backend, workers=search_workers,
                                                        tie_tolerance=tie_tolerance)
        else:
            if initial_state is None:
                raise ValueError("a history-dependent problem needs initial_state: the data index of the "
                                 "initial material state of each region (or of each material point)")
            state = np.asarray(initial_state, dtype=np.int64)
            if state.shape == (len(regions),):
                state = state[self.points.region]
            self.projection = AdmissibleProjection(regions, self.points.region, state, history, local_convex,
                                                   backend=search_backend, workers=search_workers,
                                                   tie_tolerance=tie_tolerance, screening=search_screening,
                                                   comm=self.points.comm)
        self.history = history
        self.local_convex = local_convex


def cell_regions(msh: dmesh.Mesh, tags: Sequence[int | None], cell_tags: dmesh.MeshTags | None,
                 names: Sequence[str] | None = None) -> np.ndarray:
    """Region index of every owned cell (DDProblem, LinearElasticFE, ConstitutiveFE): region
    i holds the cells tagged ``tags[i]``; a single region with tag None holds every cell. Raises ValueError for missing tags, empty or
    overlapping regions and cells in no region. Collective."""
    names = [f"#{i}" for i in range(len(tags))] if names is None else [n or f"#{i}" for i, n in enumerate(names)]
    n = msh.topology.index_map(msh.topology.dim).size_local
    if len(tags) == 1 and tags[0] is None:
        return np.zeros(n, dtype=np.int64)
    if cell_tags is None:
        raise ValueError("several regions (or a region with a tag) need cell_tags")
    if any(t is None for t in tags):
        raise ValueError("with several regions, every region needs a cell tag")
    out = np.full(n, -1, dtype=np.int64)
    for i, (tag, name) in enumerate(zip(tags, names)):
        cells = cell_tags.find(int(tag))
        cells = cells[cells < n]
        if msh.comm.allreduce(len(cells)) == 0:
            raise ValueError(f"region {name!r}: no cell carries tag {tag}")
        if msh.comm.allreduce(int(np.count_nonzero(out[cells] >= 0))):   # every rank raises, none waits
            raise ValueError(f"region {name!r} overlaps another region")
        out[cells] = i
    missing = msh.comm.allreduce(int(np.count_nonzero(out < 0)))
    if missing:
        raise ValueError(f"{missing} cell(s) belong to no region (cell tags of the regions: {list(tags)})")
    return out
