"""Ideal history-dependent data: a model's responses along given strain histories.

The convergence studies of history-dependent DD (docs/history.md, ``bench/dd_vs_fe.py``)
need data whose refinement is known: the responses along the material points' own strain
paths of a direct FE solution, thinned to fewer paths or completed with perturbed copies.
As the data grow they come to contain every point's own path, so the DD solution must tend
to the FE one (Kirchdoerfer & Ortiz 2016; Eggersmann et al. 2019).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..data.dataset import MaterialDataSet
from .driver import MaterialModel
from .mandel_points import carried_components

#: relative amplitude of the perturbed copies that complete a data set beyond the given paths
PERTURBATION = 0.1


def global_strain_paths(points, strains: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The strain paths (points, steps, ncomp) and the regions of the material points of all
    ranks, in the global (partition-independent) point order, on every rank; ``points`` a
    :class:`~ddfenics.fem.material_points.MaterialPoints`, ``strains`` one (M, ncomp) array per
    step of this rank's points (e.g. ``ConstitutiveFE.strain`` after each step). Data drawn
    from them (:func:`strain_path_data`) are the same whatever the partition; each rank's own
    points would give each rank another data set, and under MPI another answer. Collective."""
    local = np.array(strains).transpose(1, 0, 2)
    n, steps, ncomp = local.shape
    rows = np.column_stack([local.reshape(n, -1), points.region.astype(float)])
    full = points.comm.bcast(points.gather_points(rows), root=0)
    return full[:, :-1].reshape(-1, steps, ncomp), full[:, -1].astype(np.int64)


def strain_path_data(model: MaterialModel, strain_paths: npt.ArrayLike, initial_stress: npt.ArrayLike,
                     n_target: int, *, seed: int = 0) -> MaterialDataSet:
    """The responses of ``model`` along strain histories, as a data set of about
    ``n_target`` points in paths.

    Parameters
    ----------
    model : any vectorised material-point model of the driver's protocol
        (:class:`~ddfenics.materials.driver.MaterialModel`, e.g.
        :class:`~ddfenics.materials.drucker_prager.DruckerPrager` or
        :class:`~ddfenics.materials.j2.J2Plasticity`) whose states carry strain, stress,
        free_energy and dissipation; all paths are updated together, one point per path.
    strain_paths : (paths, steps, ncomp) strain histories relative to the initial state
        (Mandel notation: 6 components in 3D, the 3 in-plane ones in plane strain, where the
        model holds the out-of-plane strain and the data carry the in-plane components); step 0
        of every response is the initial state itself.
    initial_stress : the 3D Mandel stress (6,) of the initial (consolidated) state, also in
        plane strain.
    n_target : about this many data points: ``n_target // (steps + 1)`` paths, a random
        subset of the given ones, or all of them and copies scaled componentwise by factors
        in [1 - PERTURBATION, 1 + PERTURBATION].
    seed : of the subset and the perturbations.
    """
    paths_in = np.asarray(strain_paths, dtype=float)
    if paths_in.ndim != 3 or paths_in.shape[0] == 0:
        raise ValueError(f"strain_paths must be a non-empty (paths, steps, ncomp) array, got {paths_in.shape}")
    if n_target < 1:
        raise ValueError(f"n_target must be >= 1, got {n_target}")
    rng = np.random.default_rng(seed)
    n_paths, steps, ncomp = paths_in.shape
    try:
        comp = carried_components(ncomp)
    except ValueError as exc:
        raise ValueError(f"strain_paths: {exc}") from None
    want = max(1, n_target // (steps + 1))
    if want <= n_paths:
        paths = paths_in[rng.choice(n_paths, want, replace=False)]
    else:
        extra = paths_in[rng.integers(0, n_paths, want - n_paths)]
        scale = rng.uniform(1 - PERTURBATION, 1 + PERTURBATION, (want - n_paths, 1, ncomp))
        paths = np.concatenate([paths_in, extra * scale])
    state = model.initial_state(len(paths), initial_stress)
    eps0 = state.strain[:, comp].copy()
    rows = [(np.zeros_like(eps0), state.stress[:, comp], state.free_energy, state.dissipation)]
    for k in range(steps):
        _, _, state = model.update(eps0 + paths[:, k], state)
        rows.append((state.strain[:, comp] - eps0, state.stress[:, comp], state.free_energy, state.dissipation))
    eps, sig, A, D = (np.concatenate([r[i] for r in rows]) for i in range(4))
    pid = np.tile(np.arange(len(paths)), steps + 1)
    step = np.repeat(np.arange(steps + 1), len(paths))
    return MaterialDataSet(eps, sig, A, D, pid, step)
