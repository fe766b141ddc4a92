"""Lower-scale experiments informed by the DD solution (paper §3, §4.2.5).

A representative of a cluster becomes a loading path for the lower-scale model of its region:

- a mechanical *state* (history-independent data, §4.1) becomes a one-increment path from
  the reference (zero) state to it;
- a mechanical *path* (history-dependent data, §4.2.5) becomes the sequence of its increments.

Each component is strain- or stress-controlled according to a mask (e.g. control eps_zz and
all other stresses outside the shear band, eps_xz and all other stresses inside): the
controlled quantity follows the DD mechanical solution, the others are the model's response.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from ..loading_path import LoadingPath
from ..notation import COMPONENTS


def control_mask(strain_controlled: str | list[str] | None, ncomp: int = 6) -> np.ndarray:
    """Stress-control mask from the names of the strain-controlled components.

    ``control_mask("zz")`` -> eps_zz controlled, every other stress controlled (§4.2.5);
    ``control_mask("zz,xx")`` or ``["zz", "xx"]`` -> eps_zz and eps_xx controlled;
    ``control_mask("all")`` or ``None`` -> pure strain control.
    """
    names = COMPONENTS[ncomp]
    wanted = strain_controlled.split(",") if isinstance(strain_controlled, str) else strain_controlled
    if wanted is None or list(wanted) == ["all"]:
        return np.zeros(ncomp, dtype=bool)
    wanted = [w.strip() for w in wanted]
    aliases = {"zx": "xz", "yx": "xy", "zy": "yz"}
    wanted = [aliases.get(w, w) for w in wanted]
    unknown = [w for w in wanted if w not in names]
    if unknown:
        raise ValueError(f"unknown component(s) {unknown}; components are {names}")
    return np.array([n not in wanted for n in names])


def state_path(strain: npt.ArrayLike, stress: npt.ArrayLike, stress_controlled: npt.ArrayLike,
               metadata: dict[str, Any] | None = None) -> LoadingPath:
    """A one-increment path from the zero state to the mechanical state (strain, stress)."""
    eps = np.asarray(strain, dtype=np.float64)
    sig = np.asarray(stress, dtype=np.float64)
    z = np.zeros_like(eps)
    return LoadingPath.from_states(np.stack([z, eps]), np.stack([z, sig]), stress_controlled, metadata)


def mechanical_path(strain: npt.ArrayLike, stress: npt.ArrayLike, stress_controlled: npt.ArrayLike,
                    metadata: dict[str, Any] | None = None) -> LoadingPath:
    """The increments of a mechanical path (steps, ncomp), from its first state on."""
    return LoadingPath.from_states(strain, stress, stress_controlled, metadata)
