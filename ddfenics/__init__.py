"""ddfenics: model-free data-driven computational mechanics on FEniCSx.

Kirchdoerfer-Ortiz distance minimisation (paper §2.1), energy-based history (§2.2) and
adaptive goal-oriented data sampling (§3). Modules that need dolfinx are imported lazily, so
that data sets, loading paths and oracles work without it.
"""

from __future__ import annotations

import importlib
from typing import Any

from . import import_order as _import_order
from . import mpi_setup as _mpi_setup

_mpi_setup.confine_transports()  # before MPI initialises: no TCP listener (docs/reliability.md)
_import_order.h5py_before_petsc()  # h5py binds to its own HDF5, not PETSc's (ddfenics.import_order)
try:  # the dolfinx wheel needs MPI loaded before dolfinx/petsc4py: make `import ddfenics` enough
    import dolfinx_solver
except ImportError:  # data sets, paths and oracles work without dolfinx
    pass
else:
    _mpi_setup.unlink_private_segments(dolfinx_solver.mpi_module().COMM_WORLD.Get_size())

__version__ = "0.1.0"

#: Public names of ``import ddfenics as dd``, by module (layer by layer: docs/architecture.md); each
#: module loads on first use.
_LAZY = {
    "MaterialDataSet": "data.dataset", "load_dataset": "data.dataset", "load_datasets": "data.dataset",
    "save_datasets": "data.dataset", "append_batch": "data.dataset", "list_datasets": "data.dataset",
    "LoadingPath": "data.loading_path", "ResponsePath": "data.response", "history_data": "data.lab_data",
    "FormatError": "errors",
    "Metric": "method.metric", "isotropic_stiffness": "method.metric", "metric_from_data": "method.metric",
    "transversely_isotropic_stiffness": "method.metric",
    "Region": "method.projection", "LocalConvex": "method.convex", "history_interpolation": "method.convex",
    "Admissibility": "method.admissible",
    "Dirichlet": "fem.bcs", "Platen": "fem.bcs", "Traction": "fem.bcs", "Pressure": "fem.bcs",
    "BodyForce": "fem.bcs", "ramp": "fem.bcs",
    "tag_facets": "fem.tagging", "tag_cells": "fem.tagging", "tagged_area": "fem.fem_utils",
    "DDProblem": "solve.problem", "DDSolver": "solve.solver", "StepInfo": "solve.solver",
    "ConvergenceWarning": "solve.solver",
    "LinearElasticFE": "solve.reference", "relative_l2_displacement_error": "solve.reference",
    "relative_l2_point_error": "solve.reference", "relative_l2_element_error": "solve.reference",
    "ResultsWriter": "output.results_writer", "ParaViewWriter": "output.results_writer", "DDResults": "output.results",
    "ConstitutiveFE": "materials.fe", "strain_path_data": "materials.ideal_data", "ModelOracle": "materials.oracle",
    "MaterialModel": "materials.driver", "TriaxialTest": "cases.triaxial_loading",
    "abort_on_error": "abort", "aborting": "abort",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value   # later look-ups skip this function
        return value
    raise AttributeError(f"module 'ddfenics' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
