"""Realisation of boundary conditions and loads (:mod:`ddfenics.fem.bcs`) on a dolfinx space.

:class:`BoundaryData` builds, once, the Dirichlet conditions of the displacement (with
``fem.Constant`` values), their homogeneous twins for the Lagrange multiplier of eq. (11),
and one compiled linear form for all loads; :meth:`BoundaryData.set_time` updates the
constants and assembles the load vector f_{k+1} once per load step. Rigid platens
(:class:`ddfenics.fem.bcs.Platen`) are Dirichlet conditions whose value is the platen
displacement; in force control that value is found by the constraint set.
"""

from __future__ import annotations

from collections.abc import Sequence

from . import fem_utils  # noqa: F401,I001  (dolfinx_solver first)
import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
import dolfinx.fem.petsc as fpetsc
from petsc4py import PETSc

from .bcs import BodyForce, Dirichlet, Platen, Pressure, Traction, evaluate


class PlatenState:
    """Run-time state of one platen: its Dirichlet condition, mode and displacements."""

    def __init__(self, spec: Platen, value: fem.Constant, index: int) -> None:
        self.spec = spec
        self.value = value          # the Dirichlet value of the platen dofs in K u = b
        self.index = index          # position among the Dirichlet conditions
        self.mode = "displacement"
        self.target = 0.0           # force (force mode) or displacement (displacement mode)
        self.delta = 0.0            # current displacement (last projection)
        self.delta_committed = 0.0  # displacement at the last converged step
        self.delta_switch = 0.0     # displacement when displacement control last began
        self.committed_mode: str | None = None


class BoundaryData:
    """Dirichlet conditions and loads of a displacement space ``V``.

    Parameters
    ----------
    V : vector Lagrange space.
    dirichlet, loads : specifications from :mod:`ddfenics.fem.bcs` (``dirichlet`` may hold
        :class:`~ddfenics.fem.bcs.Platen` conditions too).
    facet_tags, cell_tags : tags that integer ``where`` values refer to.
    dx : the volume measure (its quadrature metadata is used for body forces).
    """

    def __init__(self, V: fem.FunctionSpace, dirichlet: Sequence[Dirichlet] = (),
                 loads: Sequence[Traction | Pressure | BodyForce] = (),
                 facet_tags: dmesh.MeshTags | None = None, cell_tags: dmesh.MeshTags | None = None,
                 dx: ufl.Measure | None = None) -> None:
        self.V = V
        self.mesh = V.mesh
        self.gdim = self.mesh.geometry.dim
        self.facet_tags = facet_tags
        self.cell_tags = cell_tags
        self.dirichlet = list(dirichlet)
        self.loads = list(loads)
        self._dx = dx if dx is not None else ufl.Measure("dx", domain=self.mesh)
        self.bcs_u: list[fem.DirichletBC] = []
        self.bcs_homogeneous: list[fem.DirichletBC] = []
        #: (constant, value spec, shape, who, a scalar fills every component)
        self._bc_values: list[tuple[fem.Constant, object, tuple[int, ...], str, bool]] = []
        self.platens: list[PlatenState] = []
        self._build_dirichlet()
        self._load_values: list[tuple[fem.Constant, object, tuple[int, ...], str, bool]] = []
        self.load_form = self._build_loads(ufl.TestFunction(V))
        self.f = fpetsc.create_vector(V)
        self.t: float | None = None

    def _tagged(self, tags: dmesh.MeshTags | None, value: int, kind: str, who: str) -> np.ndarray:
        if tags is None:
            raise ValueError(f"{who}: where={value!r} refers to a {kind} tag but no {kind}_tags were given")
        ents = tags.find(int(value))
        if self.mesh.comm.allreduce(len(ents)) == 0:
            present = sorted(set(self.mesh.comm.allreduce(tags.values.tolist())))
            raise ValueError(f"{who}: no {kind} carries tag {value} (tags present: {present})")
        return ents

    def _build_dirichlet(self) -> None:
        V, msh = self.V, self.mesh
        fdim = msh.topology.dim - 1
        for i, bc in enumerate(self.dirichlet):
            who = f"dirichlet[{i}]"
            if not isinstance(bc, (Dirichlet, Platen)):
                raise TypeError(f"{who} must be a ddfenics.fem.bcs.Dirichlet or Platen, got {type(bc).__name__}")
            who = f"dirichlet[{i}] ({type(bc).__name__} on {'a locator' if callable(bc.where) else f'tag {bc.where}'})"
            if isinstance(bc, Platen) and (bc.component is None or callable(bc.where)):
                raise ValueError(f"{who}: a platen needs a facet tag and a component")
            if bc.component is not None and not (0 <= bc.component < self.gdim):
                raise ValueError(f"{who}: component {bc.component} out of range for a {self.gdim}D mesh")
            sub = V if bc.component is None else V.sub(bc.component)
            if callable(bc.where) and bc.component is None:
                dofs = fem.locate_dofs_geometrical(V, bc.where)
            elif callable(bc.where):
                dofs = fem.locate_dofs_geometrical((sub, sub.collapse()[0]), bc.where)[0]
            else:
                facets = self._tagged(self.facet_tags, bc.where, "facet", who)
                msh.topology.create_connectivity(fdim, msh.topology.dim)
                dofs = fem.locate_dofs_topological(sub, fdim, facets)
            if msh.comm.allreduce(len(dofs)) == 0:
                raise ValueError(f"{who} (where={bc.where!r}) selects no degree of freedom")
            shape = () if bc.component is not None else (self.gdim,)
            value = fem.Constant(msh, np.zeros(shape))
            self.bcs_u.append(fem.dirichletbc(value, dofs, sub))
            self.bcs_homogeneous.append(fem.dirichletbc(fem.Constant(msh, np.zeros(shape)), dofs, sub))
            evaluate(bc.value, 0.0, shape, who, scalar_fills=True)  # a wrong value fails here, not in a step
            if isinstance(bc, Platen):
                bc.mode_at(0.0)
                self.platens.append(PlatenState(bc, value, i))
            else:
                self._bc_values.append((value, bc.value, shape, who, True))

    def _build_loads(self, v) -> fem.Form | None:
        msh = self.mesh
        L = 0
        for i, ld in enumerate(self.loads):
            who = f"loads[{i}]"
            if isinstance(ld, (Pressure, Traction)):
                self._tagged(self.facet_tags, ld.where, "facet", who)
                ds = ufl.Measure("ds", domain=msh, subdomain_data=self.facet_tags)(int(ld.where))
                shape = () if isinstance(ld, Pressure) else (self.gdim,)
                c = fem.Constant(msh, np.zeros(shape))
                term = -c * ufl.inner(ufl.FacetNormal(msh), v) if isinstance(ld, Pressure) else ufl.inner(c, v)
                L = L + term * ds
            elif isinstance(ld, BodyForce):
                shape = (self.gdim,)
                c = fem.Constant(msh, np.zeros(shape))
                if ld.where is None:
                    L = L + ufl.inner(c, v) * self._dx
                else:
                    self._tagged(self.cell_tags, ld.where, "cell", who)
                    dxr = ufl.Measure("dx", domain=msh, subdomain_data=self.cell_tags, metadata=self._dx.metadata())
                    L = L + ufl.inner(c, v) * dxr(int(ld.where))
            else:
                raise TypeError(f"{who} must be a Traction, Pressure or BodyForce, got {type(ld).__name__}")
            who = f"{who} ({type(ld).__name__} on {'all cells' if ld.where is None else f'tag {ld.where}'})"
            evaluate(ld.value, 0.0, shape, who)
            self._load_values.append((c, ld.value, shape, who, False))
        return None if isinstance(L, int) else fem.form(L)

    def set_time(self, t: float) -> PETSc.Vec:
        """Boundary values and loads at time ``t``; returns the assembled load vector f."""
        for c, value, shape, who, fills in self._bc_values + self._load_values:
            c.value[...] = evaluate(value, t, shape, who, scalar_fills=fills)
        for p in self.platens:
            p.mode = p.spec.mode_at(t)
            v = float(evaluate(p.spec.value, t, (), f"dirichlet[{p.index}] (Platen on tag {p.spec.where})"))
            if p.mode == "displacement" and p.committed_mode != "displacement":
                p.delta_switch = p.delta_committed
            p.target = v if p.mode == "force" else p.delta_switch + v
            p.value.value[...] = p.target if p.mode == "displacement" else 0.0
        with self.f.localForm() as f_local:
            f_local.set(0.0)
        if self.load_form is not None:
            fpetsc.assemble_vector(self.f, self.load_form)
            self.f.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self.t = float(t)
        return self.f

    def advance(self) -> None:
        """Commit the platen displacements of a converged load step."""
        for p in self.platens:
            p.delta_committed = p.delta
            p.committed_mode = p.mode

    def reactions(self, residual: PETSc.Vec) -> np.ndarray:
        """Sum of an assembled residual over the dofs of each Dirichlet condition (all ranks).

        For a condition on all components the sum runs over all of them."""
        n_owned = self.V.dofmap.index_map.size_local * self.V.dofmap.index_map_bs
        out = np.zeros(len(self.bcs_u))
        arr = residual.array
        for i, bc in enumerate(self.bcs_u):
            dofs, n_own = bc.dof_indices()
            d = dofs[:n_own]
            out[i] = arr[d[d < n_owned]].sum()
        return self.mesh.comm.allreduce(out)

    def destroy(self) -> None:
        self.f.destroy()
