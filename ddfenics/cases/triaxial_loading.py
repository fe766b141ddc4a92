"""The triaxial compression test of paper §4.1/§4.2: load schedule and boundary conditions.

A specimen stands on its bottom face (z = 0) with height H and top area A. Time t runs over
two stages: ``0 < t <= 1`` isotropic compression, the cell pressure growing as ``p0 t`` on
the lateral face and the top platen force-controlled at ``-p A``; ``1 < t <= 2`` axial
compression at constant cell pressure, the top platen displacement-controlled, moving down
by ``eps_a(t) H`` from where the isotropic stage left it, with ``eps_a = eps_a_max (t - 1)``.
The bottom is a frictionless platen (u_z = 0); rigid-body modes are removed by u_x = 0 on the
bottom nodes of the plane x = 0 and u_y = 0 on those of y = 0, which the homogeneous
solution satisfies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from meshes.tags import BOTTOM, LATERAL, TOP

from ..data.notation import deviatoric_strain
from ..fem.bcs import Dirichlet, Platen, Pressure
from ..method.metric import isotropic_stiffness

if TYPE_CHECKING:
    from mpi4py.MPI import Comm as MPIComm

#: distance from the planes x = 0, y = 0 and z = 0 of the nodes :func:`rigid_body_pins` holds
PIN_TOLERANCE = 1e-8


def rigid_body_pins(tolerance: float = PIN_TOLERANCE) -> list[Dirichlet]:
    """The supports that remove the rigid-body modes a frictionless bottom platen leaves
    (translations in x, y and the rotation about z): u_x = 0 on the bottom nodes of the plane
    x = 0 and u_y = 0 on those of y = 0 (``|x_i| < tolerance``). A specimen centred on the z
    axis deforming homogeneously satisfies them, so they add no reaction."""
    return [Dirichlet(lambda x: (np.abs(x[0]) < tolerance) & (np.abs(x[2]) < tolerance), 0.0, component=0),
            Dirichlet(lambda x: (np.abs(x[1]) < tolerance) & (np.abs(x[2]) < tolerance), 0.0, component=1)]


@dataclass(frozen=True)
class TriaxialTest:
    """Schedule and boundary conditions of a triaxial test.

    Parameters
    ----------
    height, top_area : specimen height H and area A of the top face (mesh units).
    p0 : cell pressure of the isotropic stage (stress units; compression positive).
    eps_a_max : final axial strain of the axial stage (compression positive, e.g. 0.15).
    n_isotropic, n_axial : load steps of the two stages.
    bottom, top, lateral : facet tags.
    axis_tolerance : distance from the planes x = 0, y = 0 of the nodes pinned at the bottom.
    """

    height: float
    top_area: float
    p0: float
    eps_a_max: float = 0.15
    n_isotropic: int = 1
    n_axial: int = 15
    bottom: int = BOTTOM
    top: int = TOP
    lateral: int = LATERAL
    axis_tolerance: float = PIN_TOLERANCE

    def __post_init__(self) -> None:
        if not (self.height > 0 and self.top_area > 0):
            raise ValueError("height and top_area must be positive")
        if self.n_isotropic < 1 or self.n_axial < 0:
            raise ValueError("need n_isotropic >= 1 and n_axial >= 0 steps")

    def times(self) -> np.ndarray:
        """Load-step times: isotropic stage in (0, 1], axial stage in (1, 2]."""
        iso = np.arange(1, self.n_isotropic + 1) / self.n_isotropic
        ax = 1.0 + np.arange(1, self.n_axial + 1) / max(self.n_axial, 1)
        return np.concatenate([iso, ax[: self.n_axial]])

    def pressure(self, t: float) -> float:
        """Cell pressure p(t)."""
        return self.p0 * min(t, 1.0)

    def axial_strain(self, t: float) -> float:
        """Axial strain of the axial stage eps_a(t) (0 in the isotropic stage)."""
        return self.eps_a_max * max(t - 1.0, 0.0)

    def conditions(self) -> tuple[list, list]:
        """(dirichlet, loads) for :class:`~ddfenics.solve.problem.DDProblem`."""
        dirichlet = [
            Dirichlet(self.bottom, 0.0, component=2),
            Platen(self.top, 2,
                   value=lambda t: -self.pressure(t) * self.top_area if t <= 1.0 else -self.axial_strain(t) * self.height,
                   mode=lambda t: "force" if t <= 1.0 else "displacement"),
            *rigid_body_pins(self.axis_tolerance),
        ]
        return dirichlet, [Pressure(self.lateral, self.pressure)]

    #: index of the top platen among the Dirichlet conditions (for its reaction and position)
    platen_index = 1

    def exact_elastic(self, E: float, nu: float, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Homogeneous linear elastic state at time t (Mandel strain, stress)."""
        C = isotropic_stiffness(E, nu)
        lam, mu = C[0, 1], 0.5 * (C[0, 0] - C[0, 1])
        p = self.pressure(t)
        e_iso = -p / (3 * lam + 2 * mu)
        ezz = e_iso - self.axial_strain(t)
        exx = (-p - lam * ezz) / (2 * lam + 2 * mu)
        eps = np.array([exx, exx, ezz, 0.0, 0.0, 0.0])
        return eps, C @ eps


def macroscopic_response(strain: np.ndarray, stress: np.ndarray, weight: np.ndarray, z: np.ndarray,
                         height: float, top_fraction: float = 0.15, comm: MPIComm | None = None
                         ) -> dict[str, np.ndarray]:
    """Macroscopic triaxial response of point fields (paper §4.2.6), per step.

    ``strain``, ``stress``: (steps, M, 6); ``weight``, ``z``: (M,) volume weights and heights of
    the material points. Returns the stress ratio sig_zz^t / ((sig_xx + sig_yy)/2), with
    sig_zz^t averaged over the points in the top ``top_fraction`` of the height and the lateral
    stresses over the whole specimen (the paper averages nodal stresses the same way), and the
    volumetric strain averaged over all points.

    ``comm``: the points are this rank's share of a distributed field (e.g. a solver's
    Gauss-point arrays); every sum is then taken over all ranks of ``comm`` (collective), and
    every rank returns the response of the whole specimen. None: the points are all there are
    (e.g. :class:`~ddfenics.output.results.DDResults` fields).
    """
    top = z >= (1.0 - top_fraction) * height
    wt = np.where(top, weight, 0.0)
    volume, top_volume, n_top, lateral, szz_top, ev = _sums(
        comm, weight.sum(), wt.sum(), np.count_nonzero(top),
        0.5 * (np.einsum("m,sm->s", weight, stress[..., 0]) + np.einsum("m,sm->s", weight, stress[..., 1])),
        np.einsum("m,sm->s", wt, stress[..., 2]), np.einsum("m,sm->s", weight, strain[..., :3].sum(axis=-1)))
    if n_top == 0:
        raise ValueError(f"no material point in the top {top_fraction:.0%} of the height {height}")
    lateral, szz_top = lateral / volume, szz_top / top_volume
    return {"stress_ratio": szz_top / lateral, "volumetric_strain": ev / volume, "sigma_zz_top": szz_top,
            "sigma_lateral": lateral}


def _sums(comm: MPIComm | None, *parts: npt.ArrayLike) -> list[np.ndarray]:
    """The ``parts`` (numbers or arrays) summed over the ranks of ``comm`` in one reduction
    (collective; None: as given), in float64 and their own shapes."""
    arrays = [np.asarray(p, dtype=np.float64) for p in parts]
    if comm is None:
        return arrays
    from mpi4py import MPI

    flat = np.concatenate([a.ravel() for a in arrays])
    comm.Allreduce(MPI.IN_PLACE, flat, op=MPI.SUM)
    out, i = [], 0
    for a in arrays:
        out.append(flat[i:i + a.size].reshape(a.shape))
        i += a.size
    return out


def curve_error(values: np.ndarray, reference: np.ndarray) -> float:
    """Relative L2 difference of two response curves sampled at the same steps."""
    den = float(np.sqrt((np.asarray(reference) ** 2).sum()))
    num = float(np.sqrt(((np.asarray(values) - reference) ** 2).sum()))
    return num / den if den > 0 else num


def localisation_ratio(strain: np.ndarray, weight: np.ndarray, inside: np.ndarray,
                       comm: MPIComm | None = None) -> np.ndarray:
    """Band/outside ratio of the volume-averaged deviatoric strain, per step (Fig. 8b's measure).

    ``strain``: (steps, M, 6) or (M, 6) Mandel strains of the material points, measured from
    the consolidated state (an isotropic strain offset does not change it); ``weight``: (M,)
    volume weights; ``inside``: (M,) bool, the points in the band. Returns
    ``<eps_S>_band / <eps_S>_outside`` with ``eps_S = sqrt(2/3)|dev eps|`` and ``<.>`` the
    weighted mean over the points of a region, shape (steps,) (or a scalar for one step).
    ``comm``: as for :func:`macroscopic_response` (the means over all ranks' points; collective).
    """
    inside = np.asarray(inside, dtype=bool)
    if inside.shape != weight.shape:
        raise ValueError(f"inside must be a boolean mask of the points, got shape {inside.shape} for weights "
                         f"{weight.shape}")
    es = deviatoric_strain(strain)
    n_in, n_all, w_in, w_out, band, outside = _sums(
        comm, np.count_nonzero(inside), inside.size, weight[inside].sum(), weight[~inside].sum(),
        es[..., inside] @ weight[inside], es[..., ~inside] @ weight[~inside])
    if n_in == 0 or n_in == n_all:
        raise ValueError("inside must be a boolean mask of the points with points in both regions, "
                         f"got {int(n_in)} of {int(n_all)} points inside")
    return ((band / w_in) / (outside / w_out))[()]   # a number for one step
