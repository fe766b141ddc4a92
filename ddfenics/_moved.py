"""The modules that moved into the layer packages (docs/architecture.md), at their old paths.

Every old top-level module (``ddfenics.dataset``, ``ddfenics.problem``, ...) is a shim that
calls :func:`reexport`: it hands on the public names of its new module (:data:`MOVED`) and
warns with a DeprecationWarning naming the new path. The shims go in the next release. The
package imports the new paths only, so ``import ddfenics`` warns of nothing.
"""

from __future__ import annotations

import importlib
import warnings
from types import ModuleType
from typing import Any

#: Old module path -> new module path.
MOVED = {
    "ddfenics.atomic": "ddfenics.data.atomic",
    "ddfenics.journal": "ddfenics.data.journal",
    "ddfenics.notation": "ddfenics.data.notation",
    "ddfenics.dataset": "ddfenics.data.dataset",
    "ddfenics.tables": "ddfenics.data.tables",
    "ddfenics.response": "ddfenics.data.response",
    "ddfenics.loading_path": "ddfenics.data.loading_path",
    "ddfenics.lab_data": "ddfenics.data.lab_data",
    "ddfenics.metric": "ddfenics.method.metric",
    "ddfenics.search": "ddfenics.method.search",
    "ddfenics.states": "ddfenics.method.states",
    "ddfenics.candidates": "ddfenics.method.candidates",
    "ddfenics.accelerated": "ddfenics.method.accelerated",
    "ddfenics.projection": "ddfenics.method.projection",
    "ddfenics.convex": "ddfenics.method.convex",
    "ddfenics.admissible": "ddfenics.method.admissible",
    "ddfenics.fem_utils": "ddfenics.fem.fem_utils",
    "ddfenics.bcs": "ddfenics.fem.bcs",
    "ddfenics.tagging": "ddfenics.fem.tagging",
    "ddfenics.rigid_modes": "ddfenics.fem.rigid_modes",
    "ddfenics.material_points": "ddfenics.fem.material_points",
    "ddfenics.boundary": "ddfenics.fem.boundary",
    "ddfenics.constraint": "ddfenics.fem.constraint",
    "ddfenics.results": "ddfenics.output.results",
    "ddfenics.results_writer": "ddfenics.output.results_writer",
    "ddfenics.plotting": "ddfenics.output.plotting",
    "ddfenics.runfolder": "ddfenics.output.runfolder",
    "ddfenics.progress": "ddfenics.output.progress",
    "ddfenics.problem": "ddfenics.solve.problem",
    "ddfenics.solver": "ddfenics.solve.solver",
    "ddfenics.reference": "ddfenics.solve.reference",
    "ddfenics.run": "ddfenics.solve.run",
    "ddfenics.triaxial": "ddfenics.cases.triaxial_loading",
}


def reexport(old: str, namespace: dict[str, Any]) -> None:
    """Fill ``namespace`` (the globals of the shim ``old``) with the public names of the module
    ``old`` moved to, and warn that it moved."""
    new = MOVED[old]
    warnings.warn(f"{old} moved to {new}: import it from there (the old path goes in the next release)",
                  DeprecationWarning, stacklevel=3)
    module = importlib.import_module(new)
    names = getattr(module, "__all__", None) or [n for n, v in vars(module).items()
                                                 if not n.startswith("_") and not isinstance(v, ModuleType)]
    namespace.update({n: getattr(module, n) for n in names})
    namespace["__all__"] = list(names)
