"""History data from measured strain-stress paths: free energy and dissipation from the work.

Laboratory tests (and many lower-scale simulations) record strain and stress along a loading
path, not the free energy A and the dissipation D that history-dependent DD needs (paper
§2.2, eq. 16-17). With a linear elastic stiffness C of the material, :func:`history_data`
splits the work of every path:

* the work by the trapezoidal rule, W_k = W_{k-1} + 1/2 (sigma_k + sigma_{k-1}) . (eps_k - eps_{k-1}),
  the mid-point balance of eq. (16);
* the free energy of the elastic strain eps_e = C^-1 sigma,
  A_k = 1/2 sigma_k . C^-1 sigma_k (plus the initial state's A_0, given or its elastic energy);
* the dissipation D_k = D_0 + W_k - (A_k - A_0).

The split is exact for a material whose only stored energy is elastic (e.g. perfect J2
plasticity with the elastic stiffness C). Energy stored in hardening (the kinematic back
stress, the isotropic hardening) is not elastic strain energy; it is counted as dissipated,
so that D here is an upper bound of the material's dissipation and A + D balances the work
exactly. Measurement noise can make D decrease along a path; the admissibility rule
(:class:`~ddfenics.method.admissible.Admissibility`) then refuses those transitions, or admits them
within its tolerance.

This module imports no dolfinx.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from .dataset import MaterialDataSet


def history_data(paths: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]], stiffness: npt.ArrayLike, *,
                 initial_free_energy: float | None = None, initial_dissipation: float = 0.0,
                 source: str = "lab") -> MaterialDataSet:
    """A history data set from measured (strain, stress) paths and the elastic stiffness.

    Parameters
    ----------
    paths : (strain, stress) pairs, each (steps, ncomp) in Mandel notation
        (:mod:`ddfenics.data.notation`), step 0 the initial state of the path.
    stiffness : (ncomp, ncomp) symmetric positive definite elastic stiffness C (Mandel).
    initial_free_energy : A at step 0 of every path; default its elastic energy
        1/2 sigma_0 . C^-1 sigma_0.
    initial_dissipation : D at step 0 of every path.
    source : provenance recorded with every path.

    Returns the data set of all paths (path ids 0, 1, ... in the order given, steps 0, 1, ...),
    with A and D from the module's split. Raises ValueError naming the path and the defect for
    arrays of the wrong shape, values that are not finite and a stiffness that is not
    symmetric positive definite.
    """
    C = np.asarray(stiffness, dtype=float)
    if C.ndim != 2 or C.shape[0] != C.shape[1] or C.shape[0] not in (3, 6):
        raise ValueError(f"stiffness must be a (3, 3) or (6, 6) Mandel matrix, got shape {C.shape}")
    if not np.all(np.isfinite(C)) or not np.allclose(C, C.T, rtol=1e-12, atol=0):
        raise ValueError("stiffness must be finite and symmetric")
    try:
        chol = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        raise ValueError("stiffness must be positive definite") from None
    ncomp = C.shape[0]
    if not paths:
        raise ValueError("paths is empty: give at least one (strain, stress) path")
    if not np.isfinite(initial_dissipation) or (initial_free_energy is not None and not np.isfinite(initial_free_energy)):
        raise ValueError("the initial free energy and dissipation must be finite")
    columns: list[list[np.ndarray]] = [[], [], [], [], [], []]   # strain, stress, A, D, path id, step
    for p, pair in enumerate(paths):
        if len(pair) != 2:
            raise ValueError(f"path {p}: give a (strain, stress) pair")
        eps, sig = (np.asarray(a, dtype=float) for a in pair)
        for name, a in (("strain", eps), ("stress", sig)):
            if a.ndim != 2 or a.shape[1] != ncomp or a.shape[0] < 1:
                raise ValueError(f"path {p}: {name} must be a (steps, {ncomp}) array, got shape {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"path {p}: {name} has values that are not finite")
        if eps.shape != sig.shape:
            raise ValueError(f"path {p}: strain {eps.shape} and stress {sig.shape} differ in shape")
        elastic = np.linalg.solve(chol, sig.T)            # L^-1 sigma: |.|^2 = sigma . C^-1 sigma
        A = 0.5 * (elastic**2).sum(axis=0)
        A0 = A[0] if initial_free_energy is None else float(initial_free_energy)
        A = A - A[0] + A0
        dW = 0.5 * ((sig[1:] + sig[:-1]) * np.diff(eps, axis=0)).sum(axis=1)
        W = np.concatenate([[0.0], np.cumsum(dW)])
        D = float(initial_dissipation) + W - (A - A0)
        for column, values in zip(columns, (eps, sig, A, D, np.full(len(eps), p), np.arange(len(eps)))):
            column.append(values)
    eps, sig, A, D, path_id, step = (np.concatenate(c) for c in columns)
    return MaterialDataSet(eps, sig, A, D, path_id, step, np.zeros(len(eps), dtype=np.int64),
                           [{"batch": 0, "n_points": len(eps), "source": source, "paths": len(columns[0]),
                             "produced_by": "ddfenics.data.lab_data.history_data"}])
