"""Constitutive models with exact thermodynamics, used as lower-scale oracles (paper §2.2).

* :mod:`.drucker_prager`: non-associated Drucker-Prager plasticity with linear kinematic
  hardening and optional linear cohesion softening, vectorised return mapping, consistent
  tangent, free energy and dissipation;
* :mod:`.j2`: :class:`J2Plasticity`, von Mises plasticity with linear isotropic and kinematic
  hardening, radial return, consistent tangent, exact free energy and dissipation;
* :mod:`.driver`: mixed strain/stress control along a :class:`~ddfenics.data.loading_path.LoadingPath`;
* :mod:`.oracle`: :class:`ModelOracle` (any model of the driver's protocol,
  :class:`MaterialModel`) and :class:`DruckerPragerOracle`, :class:`~ddfenics.oracle.Oracle` objects;
* :mod:`.ideal_data`, :mod:`.fe`: path data along given strain histories, and the Newton FE
  reference with one model per region (it needs :mod:`ddfenics.solve`).
"""

from __future__ import annotations

from .driver import DriverConvergenceError, MaterialModel, drive, isotropic_stress
from .drucker_prager import DruckerPrager, DruckerPragerState
from .j2 import J2Plasticity, J2PlasticityState
from .oracle import DruckerPragerOracle, ModelOracle

__all__ = ["DriverConvergenceError", "DruckerPrager", "DruckerPragerOracle", "DruckerPragerState",
           "J2Plasticity", "J2PlasticityState", "MaterialModel", "ModelOracle", "drive", "isotropic_stress"]
