"""The metric of the phase space (paper eq. 7-8) and its whitening for the search.

The local distance of eq. (8) between a mechanical state ``(eps, sig)`` and a material
state ``(eps', sig')`` is

    d_e^2 = 1/2 [ C (eps - eps') . (eps - eps') + C^{-1} (sig - sig') . (sig - sig') ]

with C symmetric positive definite (Mandel notation). With the Cholesky factor C = L L^T,
the map ``z = [L^T eps / sqrt2, L^{-1} sig / sqrt2]`` makes eq. (8) the squared Euclidean
distance, so that a k-d tree in z-space searches eq. (8) exactly.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.linalg

from .notation import ncomp_of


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
        return 0.5 * (np.einsum("...i,ij,...j->...", de, self.C, de)
                      + np.einsum("...i,ij,...j->...", ds, self.C_inv, ds))

    def whiten(self, eps: npt.ArrayLike, sig: npt.ArrayLike) -> np.ndarray:
        """Map states to the space where eq. (8) is Euclidean: (..., 2*ncomp)."""
        eps = np.asarray(eps, dtype=np.float64)
        sig = np.asarray(sig, dtype=np.float64)
        return np.concatenate([eps @ self._Wst, sig @ self._Wsg], axis=-1)

    def unwhiten(self, z: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`whiten`."""
        z = np.asarray(z, dtype=np.float64)
        n = self.ncomp
        eps = scipy.linalg.solve_triangular(self._Wst.T, z[..., :n].T, lower=False).T
        sig = z[..., n:] @ (self.L.T * np.sqrt(2.0))
        return eps, sig
