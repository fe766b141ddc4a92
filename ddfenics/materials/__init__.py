"""Constitutive models with exact thermodynamics, used as lower-scale oracles (paper §2.2).

* :mod:`.drucker_prager`: non-associated Drucker-Prager plasticity with linear kinematic
  hardening and optional linear cohesion softening, vectorised return mapping, consistent
  tangent, free energy and dissipation;
* :mod:`.j2`: :class:`J2Plasticity`, von Mises plasticity with linear isotropic and kinematic
  hardening, radial return, consistent tangent, exact free energy and dissipation;
* :mod:`.driver`: mixed strain/stress control along a :class:`~ddfenics.loading_path.LoadingPath`;
* :mod:`.oracle`: :class:`DruckerPragerOracle`, an :class:`~ddfenics.oracle.Oracle`.
"""

from __future__ import annotations

from .driver import DriverConvergenceError, drive, isotropic_stress
from .drucker_prager import DruckerPrager, DruckerPragerState
from .j2 import J2Plasticity, J2PlasticityState
from .oracle import DruckerPragerOracle

__all__ = ["DriverConvergenceError", "DruckerPrager", "DruckerPragerOracle", "DruckerPragerState",
           "J2Plasticity", "J2PlasticityState", "drive", "isotropic_stress"]
