"""Mesh generators for the triaxial specimens of paper §4.1 and §4.2.

- :mod:`meshes.cylinder`: all-hexahedral O-grid cylinder (diameter 1 cm, height 2.3 cm by
  default), optionally with a band of element layers inclined at 48° where the shear band forms
  (§4.2.1); gmsh model, dolfinx mesh, ``.msh``/XDMF input and output, and a CLI
  (``python -m meshes.cylinder --help``).
- :mod:`meshes.box`: a structured hexahedral box with the same facet tags, for quick tests.

Tag convention shared by every mesh here (:mod:`meshes.tags`): cells 1 (2 = inside the band, when there is one);
facets bottom = 1 (z = 0), top = 2 (z = height), lateral = 3.

Nothing heavy is imported here: gmsh and dolfinx load only when a function needs them.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "BandSpec": "cylinder", "CylinderInfo": "cylinder", "MeshSize": "cylinder",
    "plan_cylinder": "cylinder", "cylinder_model": "cylinder", "gmsh_session": "cylinder",
    "band_map": "cylinder", "create_cylinder": "cylinder", "write_msh": "cylinder",
    "write_xdmf": "cylinder", "load_mesh": "cylinder", "hex_quality": "cylinder",
    "COARSE": "cylinder", "PAPER": "cylinder", "PAPER_BAND": "cylinder",
    "BOTTOM": "tags", "TOP": "tags", "LATERAL": "tags",
    "OUTSIDE": "tags", "BAND": "tags", "MeshError": "cylinder",
    "create_box": "box",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'meshes' has no attribute {name!r}")
