"""Mesh tags from geometric locators: the facet and cell tags a problem refers to.

A *locator* is a function ``x -> bool array``: ``x`` has shape (3, n) (rows x, y, z; z = 0
in 2D) and the result shape (n,). For example, on a plate ``[0, L] x [0, H]``::

    facet_tags = dd.tag_facets(mesh, {1: lambda x: np.isclose(x[0], 0.0),
                                      2: lambda x: np.isclose(x[0], L)})
    cell_tags = dd.tag_cells(mesh, {1: lambda x: x[1] < H / 2, 2: lambda x: x[1] >= H / 2})

Rules (the same in 2D and 3D, serial or parallel; collective calls):

* a facet carries a tag when all its vertices satisfy the tag's locator (dolfinx's
  ``locate_entities`` rule), so that ``np.isclose(x[0], 0)`` selects the facets of the edge
  x = 0 and not those that merely touch it. By default only boundary facets are candidates;
  ``boundary=False`` tags interior facets too (interfaces).
* a cell carries a tag when its midpoint satisfies the locator, so locators that split space
  (``x[1] < h`` and ``x[1] >= h``) split the cells with no cell left over or counted twice.
* an entity selected by two tags, or a tag that selects nothing anywhere, is an error that
  names the tags: both are almost always a wrong coordinate or a forgotten tolerance. Where
  locators overlap on purpose (a corner facet of a tetrahedral box lies on the bottom and
  on the sides), ``overlap="first"`` gives such an entity the tag listed first.

Owned and ghost entities are tagged alike, so the tags work with any ghost mode.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from . import fem_utils  # noqa: F401,I001  (dolfinx_solver first)
import numpy as np
from dolfinx import mesh as dmesh

Locator = Callable[[np.ndarray], np.ndarray]

_INT32 = np.iinfo(np.int32)


def _tag(who: str, tag: object) -> int:
    if isinstance(tag, (bool, np.bool_)) or not isinstance(tag, (int, np.integer)):
        raise TypeError(f"{who}: tags must be integers, got {tag!r}")
    if not _INT32.min <= int(tag) <= _INT32.max:
        raise ValueError(f"{who}: tag {tag} does not fit a 32-bit integer")
    return int(tag)


def _locator(who: str, tag: int, locator: object) -> Locator:
    """``locator`` with its result checked: a bool array with one entry per point."""
    if not callable(locator):
        raise TypeError(f"{who}: the locator of tag {tag} must be a function x -> bool array, "
                        f"got {type(locator).__name__}")

    def checked(x: np.ndarray) -> np.ndarray:
        out = np.asarray(locator(x))
        if out.shape != (x.shape[1],) or out.dtype != np.bool_:
            raise ValueError(f"{who}: the locator of tag {tag} must return a bool array of shape "
                             f"({x.shape[1]},) for x of shape {x.shape}; it returned {out.dtype} {out.shape}")
        return out

    return checked


OVERLAPS = ("error", "first")


def _meshtags(who: str, kind: str, msh: dmesh.Mesh, dim: int, found: dict[int, np.ndarray],
              name: str, overlap: str) -> dmesh.MeshTags:
    """MeshTags from the entities each tag selected (in the order given); empty tags are an
    error, and so are overlaps unless ``overlap="first"``."""
    if overlap not in OVERLAPS:
        raise ValueError(f"{who}: overlap must be one of {OVERLAPS}, got {overlap!r}")
    comm = msh.comm
    n_owned = msh.topology.index_map(dim).size_local
    owned = lambda e: int(np.count_nonzero(e < n_owned))
    for tag, ents in found.items():
        if comm.allreduce(owned(ents)) == 0:
            raise ValueError(f"{who}: the locator of tag {tag} selects no {kind}")
    tags = list(found)
    for i, a in enumerate(tags):
        for b in tags[i + 1:]:
            both = comm.allreduce(owned(np.intersect1d(found[a], found[b], assume_unique=True)))
            if both and overlap == "error":
                raise ValueError(f"{who}: {both} {kind}(s) satisfy the locators of both tag {a} and tag {b}; "
                                 f"make the locators exclusive "
                                 f"or pass overlap=\"first\"")
    entities = np.concatenate([found[t] for t in tags]).astype(np.int32)
    values = np.concatenate([np.full(found[t].size, t, dtype=np.int32) for t in tags])
    entities, first = np.unique(entities, return_index=True)   # sorted; the first tag listed wins
    mt = dmesh.meshtags(msh, dim, entities, values[first])
    mt.name = name
    return mt


def tag_facets(mesh: dmesh.Mesh, locators: Mapping[int, Locator], *, boundary: bool = True,
               overlap: str = "error", name: str = "facet_tags") -> dmesh.MeshTags:
    """Facet tags ``{tag: locator}`` (module docstring): a facet gets ``tag`` when all its
    vertices satisfy ``locator``; only boundary facets unless ``boundary=False``. Collective.

    Returns the dolfinx MeshTags for ``facet_tags=`` of a problem. Raises ValueError when a
    locator selects no facet, and when a facet satisfies two locators unless
    ``overlap="first"`` (then the tag listed first wins).
    """
    who = "tag_facets"
    if not locators:
        raise ValueError(f"{who}: no locators given")
    tdim = mesh.topology.dim
    fdim = tdim - 1
    mesh.topology.create_connectivity(fdim, tdim)
    locate = dmesh.locate_entities_boundary if boundary else dmesh.locate_entities
    found = {}
    for tag, loc in locators.items():
        t = _tag(who, tag)
        found[t] = np.unique(locate(mesh, fdim, _locator(who, t, loc)))
    return _meshtags(who, "boundary facet" if boundary else "facet", mesh, fdim, found, name, overlap)


def tag_cells(mesh: dmesh.Mesh, locators: Mapping[int, Locator], *, default: int | None = None,
              overlap: str = "error", name: str = "cell_tags") -> dmesh.MeshTags:
    """Cell tags ``{tag: locator}`` (module docstring): a cell gets ``tag`` when its midpoint
    satisfies ``locator``; cells no locator selects get ``default`` (None: no tag). Collective.

    Returns the dolfinx MeshTags for ``cell_tags=`` of a problem. Raises ValueError when a
    locator selects no cell, and when a cell satisfies two locators unless
    ``overlap="first"`` (then the tag listed first wins).
    """
    who = "tag_cells"
    if not locators:
        raise ValueError(f"{who}: no locators given")
    tdim = mesh.topology.dim
    imap = mesh.topology.index_map(tdim)
    cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
    x = dmesh.compute_midpoints(mesh, tdim, cells).T
    found = {}
    for tag, loc in locators.items():
        t = _tag(who, tag)
        found[t] = cells[_locator(who, t, loc)(x)]
    if default is not None:
        d = _tag(who, default)
        if d in found:
            raise ValueError(f"{who}: default={d} is also the tag of a locator")
        rest = np.setdiff1d(cells, np.concatenate(list(found.values())), assume_unique=True)
        if mesh.comm.allreduce(int(np.count_nonzero(rest < imap.size_local))):
            found[d] = rest
    return _meshtags(who, "cell", mesh, tdim, found, name, overlap)
