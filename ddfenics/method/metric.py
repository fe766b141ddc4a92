"""The metric of the phase space (paper eq. 7-8) and its whitening for the search.

The local distance of eq. (8) between a mechanical state ``(eps, sig)`` and a material
state ``(eps', sig')`` is

    d_e^2 = 1/2 [ C (eps - eps') . (eps - eps') + C^{-1} (sig - sig') . (sig - sig') ]

with C symmetric positive definite (Mandel notation). With the Cholesky factor C = L L^T,
the map ``z = [L^T eps / sqrt2, L^{-1} sig / sqrt2]`` makes eq. (8) the squared Euclidean
distance, so that a k-d tree in z-space searches eq. (8) exactly.

C is of purely numerical nature (§2.1), but its choice matters for convergence; besides the
elasticity matrix of a guessed law, :func:`metric_from_data` estimates it from a data set:

* ``"lstsq"``: the least-squares stiffness of the stress on the strain, sig - sig_m ~ C (eps -
  eps_m) over the centred data (the means absorb a reference state, e.g. a consolidation
  stress), symmetrised, its eigenvalues clipped from below at ``eigenvalue_floor`` times the
  largest so that it is SPD.
* ``"covariance"``: the C that balances the two terms of eq. (8) over the data, C Cov_eps C =
  Cov_sig: in the whitened space the strain and the stress halves then have equal covariance.
  Its unique SPD solution is the geometric mean of Cov_eps^{-1} and Cov_sig,
  C = A^{1/2} (A^{-1/2} B A^{-1/2})^{1/2} A^{1/2} with A = Cov_eps^{-1}, B = Cov_sig
  (SPD whenever both covariances are).

Both return the exact C for data sig = C eps spanning all strain directions; on noisy data
"covariance" is inflated by the stress noise (Cov_sig = C Cov_eps C + noise) where "lstsq"
is not. (The optimal metric that §2.1 cites, solved for together with the DD solution, is
not implemented.)
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import scipy.linalg

from ..data.notation import ncomp_of

if TYPE_CHECKING:
    from ..data.dataset import MaterialDataSet

METRIC_FIT_METHODS = ("lstsq", "covariance")
#: smallest / largest eigenvalue of C below which the metric is refused (ValueError): the
#: whitening of the stress (by L^-1) would lose all but a few digits to round-off
SINGULAR_RATIO = 1e-12
#: ... and below which it is accepted with a :class:`MetricWarning`
ILL_CONDITIONED_RATIO = 1e-8


class MetricWarning(UserWarning):
    """The metric C is accepted but badly conditioned (see :data:`ILL_CONDITIONED_RATIO`)."""


def isotropic_stiffness(E: float, nu: float, gdim: int = 3) -> np.ndarray:
    """Isotropic elasticity matrix in Mandel notation; plane strain for ``gdim == 2``."""
    if not (E > 0):
        raise ValueError(f"Young's modulus must be positive, got E={E}")
    if not (-1.0 < nu < 0.5):
        raise ValueError(f"Poisson's ratio must lie in (-1, 0.5), got nu={nu}")
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))
    n = ncomp_of(gdim)
    nn = 3 if gdim == 3 else 2
    C = np.zeros((n, n))
    C[:nn, :nn] = lam
    C[np.arange(n), np.arange(n)] += 2 * mu
    return C


def transversely_isotropic_stiffness(E_x: float, E_z: float, nu: float, G_z: float) -> np.ndarray:
    """Transversely isotropic elasticity matrix (axis z) in Mandel notation, 3D.

    ``E_x``: in-plane Young's modulus; ``E_z``: along the axis; ``nu``: both the in-plane
    Poisson's ratio nu_xy and nu_zx (the lateral contraction under a load along z is
    nu / E_z per unit stress); ``G_z``: shear modulus of the yz and xz planes (the xy plane
    has E_x / (2 (1 + nu))). Raises ValueError unless the result is positive definite.
    """
    if not (E_x > 0 and E_z > 0 and G_z > 0):
        raise ValueError(f"moduli must be positive, got E_x={E_x}, E_z={E_z}, G_z={G_z}")
    S = np.zeros((6, 6))
    S[:3, :3] = [[1 / E_x, -nu / E_x, -nu / E_z], [-nu / E_x, 1 / E_x, -nu / E_z], [-nu / E_z, -nu / E_z, 1 / E_z]]
    S[3, 3] = S[4, 4] = 1 / (2 * G_z)
    S[5, 5] = (1 + nu) / E_x
    if np.linalg.eigvalsh(S).min() <= 0:
        raise ValueError(f"nu={nu} with E_x={E_x}, E_z={E_z} gives a compliance that is not positive definite")
    C = np.linalg.inv(S)
    return 0.5 * (C + C.T)


class Metric:
    """The metric tensor C of eq. (8), its inverse and the whitening map.

    Parameters
    ----------
    C : (ncomp, ncomp) symmetric positive definite matrix (Mandel notation).
    """

    def __init__(self, C: npt.ArrayLike) -> None:
        C = np.array(C, dtype=np.float64)
        if C.ndim != 2 or C.shape[0] != C.shape[1] or C.shape[0] not in (3, 6):
            raise ValueError(f"C must be a 3x3 (plane strain) or 6x6 matrix, got shape {C.shape}")
        if not np.all(np.isfinite(C)):
            raise ValueError("C contains NaN or inf")
        asym = np.abs(C - C.T).max()
        if asym > 1e-10 * np.abs(C).max():
            raise ValueError(f"C must be symmetric (max |C - C^T| = {asym:.3g})")
        C = 0.5 * (C + C.T)
        try:
            L = np.linalg.cholesky(C)
        except np.linalg.LinAlgError:
            w = np.linalg.eigvalsh(C)
            raise ValueError(f"C must be positive definite; its smallest eigenvalue is {w.min():.3g}") from None
        w = np.linalg.eigvalsh(C)
        ratio = w[0] / w[-1]
        scale = f"eigenvalues from {w[0]:.3g} to {w[-1]:.3g}, ratio {ratio:.3g}"
        if ratio < SINGULAR_RATIO:
            raise ValueError(f"C is nearly singular ({scale} < {SINGULAR_RATIO:g}): the distance of eq. (8) "
                             "would weigh one strain or stress direction 1e6 times more than another and lose "
                             "its digits to round-off; check its units and its fit (metric_from_data)")
        if ratio < ILL_CONDITIONED_RATIO:
            warnings.warn(f"C is badly conditioned ({scale} < {ILL_CONDITIONED_RATIO:g}): the search will "
                          "see mostly the directions of its largest eigenvalues", MetricWarning, stacklevel=2)
        self.C = C
        self.L = L
        self.C_inv = scipy.linalg.cho_solve((L, True), np.eye(C.shape[0]))
        self._Wst = L / np.sqrt(2.0)                                        # eps -> eps @ Wst
        self._Wsg = scipy.linalg.solve_triangular(L, np.eye(C.shape[0]), lower=True).T / np.sqrt(2.0)

    @property
    def ncomp(self) -> int:
        return self.C.shape[0]

    @classmethod
    def isotropic(cls, E: float, nu: float, gdim: int = 3) -> "Metric":
        return cls(isotropic_stiffness(E, nu, gdim))

    def local_distance_sq(self, eps: npt.ArrayLike, sig: npt.ArrayLike,
                          eps_star: npt.ArrayLike, sig_star: npt.ArrayLike) -> np.ndarray:
        """Eq. (8), row-wise for arrays of shape (..., ncomp)."""
        de = np.asarray(eps, dtype=float) - eps_star
        ds = np.asarray(sig, dtype=float) - sig_star
        # (de C) . de: a matrix product, then a row-wise dot (6x faster than one three-operand einsum)
        return 0.5 * (np.einsum("...i,...i->...", de @ self.C, de) + np.einsum("...i,...i->...", ds @ self.C_inv, ds))

    def whiten(self, eps: npt.ArrayLike, sig: npt.ArrayLike) -> np.ndarray:
        """Map states to the space where eq. (8) is Euclidean: (..., 2*ncomp)."""
        eps = np.asarray(eps, dtype=np.float64)
        sig = np.asarray(sig, dtype=np.float64)
        n = self.ncomp
        out = np.empty(np.broadcast_shapes(eps.shape, sig.shape)[:-1] + (2 * n,))
        np.matmul(eps, self._Wst, out=out[..., :n])     # written in place: no concatenated copy
        np.matmul(sig, self._Wsg, out=out[..., n:])
        return out

    def unwhiten(self, z: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`whiten`."""
        z = np.asarray(z, dtype=np.float64)
        n = self.ncomp
        eps = scipy.linalg.solve_triangular(self._Wst.T, z[..., :n].T, lower=False).T
        sig = z[..., n:] @ (self.L.T * np.sqrt(2.0))
        return eps, sig


def metric_rows(metrics: Sequence[Metric], point_region: np.ndarray) -> list[tuple[Metric, slice | np.ndarray]]:
    """The material points of each metric, [(metric, rows)]: ``rows`` is the boolean mask of
    the points whose region (``point_region`` indexes ``metrics``) has that metric, or
    ``slice(None)`` when one C serves every region (then per-point arrays are used whole, not
    gathered region by region)."""
    if all(np.array_equal(m.C, metrics[0].C) for m in metrics[1:]):
        return [(metrics[0], slice(None))]
    return [(m, point_region == r) for r, m in enumerate(metrics)]


def _spd_power(A: np.ndarray, p: float) -> np.ndarray:
    """A^p of a symmetric positive definite matrix."""
    w, V = np.linalg.eigh(A)
    return (V * w**p) @ V.T


def _check_full_rank(cov: np.ndarray, what: str, rcond: float) -> None:
    w = np.linalg.eigvalsh(cov)
    rank = int(np.count_nonzero(w > rcond * max(w.max(), 0.0)))
    if w.max() <= 0 or rank < cov.shape[0]:
        raise ValueError(f"the {what} data are degenerate: their covariance has rank {rank} of {cov.shape[0]} "
                         f"(eigenvalues {np.array2string(w, precision=3)}); a metric needs data that vary "
                         f"along every {what} component")


def metric_from_data(dataset: "MaterialDataSet", method: str = "lstsq", eigenvalue_floor: float = 1e-6,
                     rcond: float = 1e-10) -> Metric:
    """Estimate the metric C of eq. (8) from a data set (see the module docstring).

    Parameters
    ----------
    dataset : the data (anything with (N, ncomp) ``strain`` and ``stress`` arrays).
    method : "lstsq" (least-squares stiffness) or "covariance" (C Cov_eps C = Cov_sig).
    eigenvalue_floor : "lstsq": eigenvalues of the symmetrised fit below this fraction of the
        largest are raised to it (keeps C SPD).
    rcond : covariance eigenvalues below ``rcond`` times the largest count as zero (degenerate
        data raise ValueError).
    """
    if method not in METRIC_FIT_METHODS:
        raise ValueError(f"unknown metric method {method!r}; choose one of {METRIC_FIT_METHODS}")
    if not 0.0 < eigenvalue_floor < 1.0:
        raise ValueError(f"eigenvalue_floor must lie in (0, 1), got {eigenvalue_floor}")
    eps = np.asarray(dataset.strain, dtype=np.float64)
    sig = np.asarray(dataset.stress, dtype=np.float64)
    if eps.ndim != 2 or eps.shape != sig.shape or eps.shape[1] not in (3, 6):
        raise ValueError(f"strain and stress must both have shape (N, 6) or (N, 3), got {eps.shape}, {sig.shape}")
    n, m = eps.shape[1], eps.shape[0]
    if m < n + 1:
        raise ValueError(f"a {n}x{n} metric needs at least {n + 1} data points, got {m}")
    if not (np.all(np.isfinite(eps)) and np.all(np.isfinite(sig))):
        raise ValueError("the data contain NaN or inf")
    e = eps - eps.mean(axis=0)
    s = sig - sig.mean(axis=0)
    cov_e = e.T @ e / (m - 1)
    _check_full_rank(cov_e, "strain", rcond)
    if method == "lstsq":
        Ct = np.linalg.solve(e.T @ e, e.T @ s)          # normal equations of s ~ e C^T
        w, V = np.linalg.eigh(0.5 * (Ct + Ct.T))
        if w.max() <= rcond * np.abs(w).max():
            raise ValueError("the least-squares stiffness has no positive eigenvalue: the stress does not "
                             "grow with the strain in these data")
        C = (V * np.maximum(w, eigenvalue_floor * w.max())) @ V.T
    else:
        cov_s = s.T @ s / (m - 1)
        _check_full_rank(cov_s, "stress", rcond)
        half = _spd_power(cov_e, 0.5)
        inv_half = _spd_power(cov_e, -0.5)
        C = inv_half @ _spd_power(half @ cov_s @ half, 0.5) @ inv_half
    return Metric(0.5 * (C + C.T))
