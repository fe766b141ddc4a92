"""Component order, Mandel notation and the invariants used in the paper's plots.

Every strain and stress in ddfenics is a vector in **Mandel notation**:

* 3D (``ncomp = 6``): ``[xx, yy, zz, sqrt2*yz, sqrt2*xz, sqrt2*xy]``
* 2D plane strain (``ncomp = 3``): ``[xx, yy, sqrt2*xy]``

The tensor (not engineering) shear components are multiplied by ``sqrt(2)`` for strain and
stress alike, so that ``eps . sig == eps : sig`` and the metric tensor ``C`` of eq. (8) is a
plain symmetric positive definite matrix. Signs: tension positive. Units are the user's
(the workflows use cm and kPa, as the paper does).

Invariants (paper §4.1, §4.2.4): ``p = -tr(sig)/3``, ``q = sqrt(3/2)|dev sig|``,
``eps_V = tr(eps)``, ``eps_a = -eps_zz``, ``eps_S = sqrt(2/3)|dev eps|``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

SQRT2 = float(np.sqrt(2.0))

#: Component labels, in storage order, per number of components.
COMPONENTS: dict[int, tuple[str, ...]] = {
    6: ("xx", "yy", "zz", "yz", "xz", "xy"),
    3: ("xx", "yy", "xy"),
}

#: Notations accepted on input. Files are always written in Mandel notation.
#: ``voigt``: engineering shear strain (gamma = 2 eps_ij) and plain shear stress.
#: ``tensor``: plain tensor components eps_ij and sig_ij.
NOTATIONS = ("mandel", "voigt", "tensor")


def ncomp_of(gdim: int) -> int:
    """Number of Mandel components for a geometric dimension (3 -> 6, 2 -> 3)."""
    if gdim == 3:
        return 6
    if gdim == 2:
        return 3
    raise ValueError(f"geometric dimension must be 2 or 3, got {gdim}")


def shear_slice(ncomp: int) -> slice:
    """The shear components of a Mandel vector with ``ncomp`` components."""
    if ncomp not in COMPONENTS:
        raise ValueError(f"number of components must be 3 (plane strain) or 6, got {ncomp}")
    return slice(3, 6) if ncomp == 6 else slice(2, 3)


def to_mandel(values: npt.ArrayLike, notation: str, kind: str) -> np.ndarray:
    """Convert strains (``kind='strain'``) or stresses (``kind='stress'``) to Mandel notation."""
    a = np.array(values, dtype=np.float64)
    if notation not in NOTATIONS:
        raise ValueError(f"unknown notation {notation!r}; expected one of {NOTATIONS}")
    if kind not in ("strain", "stress"):
        raise ValueError(f"kind must be 'strain' or 'stress', got {kind!r}")
    sh = shear_slice(a.shape[-1])
    if notation == "tensor":
        a[..., sh] *= SQRT2
    elif notation == "voigt":
        a[..., sh] *= SQRT2 / 2.0 if kind == "strain" else SQRT2
    return a


def from_mandel(values: npt.ArrayLike, notation: str, kind: str) -> np.ndarray:
    """Inverse of :func:`to_mandel`."""
    a = np.array(values, dtype=np.float64)
    if notation not in NOTATIONS:
        raise ValueError(f"unknown notation {notation!r}; expected one of {NOTATIONS}")
    sh = shear_slice(a.shape[-1])
    if notation == "tensor":
        a[..., sh] /= SQRT2
    elif notation == "voigt":
        a[..., sh] *= 2.0 / SQRT2 if kind == "strain" else 1.0 / SQRT2
    return a


def to_tensor(values: npt.ArrayLike) -> np.ndarray:
    """Mandel vectors (..., 6) or (..., 3) to symmetric tensors (..., 3, 3) or (..., 2, 2)."""
    a = np.asarray(values, dtype=np.float64)
    n = a.shape[-1]
    if n == 6:
        t = np.empty(a.shape[:-1] + (3, 3))
        t[..., 0, 0], t[..., 1, 1], t[..., 2, 2] = a[..., 0], a[..., 1], a[..., 2]
        t[..., 1, 2] = t[..., 2, 1] = a[..., 3] / SQRT2
        t[..., 0, 2] = t[..., 2, 0] = a[..., 4] / SQRT2
        t[..., 0, 1] = t[..., 1, 0] = a[..., 5] / SQRT2
        return t
    if n == 3:
        t = np.empty(a.shape[:-1] + (2, 2))
        t[..., 0, 0], t[..., 1, 1] = a[..., 0], a[..., 1]
        t[..., 0, 1] = t[..., 1, 0] = a[..., 2] / SQRT2
        return t
    raise ValueError(f"number of components must be 3 or 6, got {n}")


def from_tensor(t: npt.ArrayLike) -> np.ndarray:
    """Symmetric tensors (..., 3, 3) or (..., 2, 2) to Mandel vectors."""
    t = np.asarray(t, dtype=np.float64)
    if t.shape[-2:] == (3, 3):
        return np.stack([t[..., 0, 0], t[..., 1, 1], t[..., 2, 2], SQRT2 * t[..., 1, 2],
                         SQRT2 * t[..., 0, 2], SQRT2 * t[..., 0, 1]], axis=-1)
    if t.shape[-2:] == (2, 2):
        return np.stack([t[..., 0, 0], t[..., 1, 1], SQRT2 * t[..., 0, 1]], axis=-1)
    raise ValueError(f"expected (...,3,3) or (...,2,2) tensors, got shape {t.shape}")


def _trace_and_dev_norm(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Trace and deviatoric norm of 3D Mandel vectors (plane strain: out-of-plane part zero)."""
    n = a.shape[-1]
    if n == 6:
        normal, shear = a[..., :3], a[..., 3:]
    elif n == 3:
        normal = np.concatenate([a[..., :2], np.zeros(a.shape[:-1] + (1,))], axis=-1)
        shear = a[..., 2:]
    else:
        raise ValueError(f"number of components must be 3 or 6, got {n}")
    tr = normal.sum(axis=-1)
    dev = normal - tr[..., None] / 3.0
    return tr, np.sqrt((dev**2).sum(axis=-1) + (shear**2).sum(axis=-1))


def pressure(sig: npt.ArrayLike) -> np.ndarray:
    """p = -tr(sig)/3 (compression positive)."""
    return -_trace_and_dev_norm(np.asarray(sig, dtype=float))[0] / 3.0


def deviatoric_stress(sig: npt.ArrayLike) -> np.ndarray:
    """q = sqrt(3/2) |dev sig|."""
    return np.sqrt(1.5) * _trace_and_dev_norm(np.asarray(sig, dtype=float))[1]


def volumetric_strain(eps: npt.ArrayLike) -> np.ndarray:
    """eps_V = tr(eps) (tension positive)."""
    return _trace_and_dev_norm(np.asarray(eps, dtype=float))[0]


def deviatoric_strain(eps: npt.ArrayLike) -> np.ndarray:
    """eps_S = sqrt(2/3) |dev eps|."""
    return np.sqrt(2.0 / 3.0) * _trace_and_dev_norm(np.asarray(eps, dtype=float))[1]


def axial_strain(eps: npt.ArrayLike) -> np.ndarray:
    """eps_a = -eps_zz (compression positive); 3D only."""
    eps = np.asarray(eps, dtype=float)
    if eps.shape[-1] != 6:
        raise ValueError("axial strain eps_a = -eps_zz needs 3D (6-component) strains")
    return -eps[..., 2]
