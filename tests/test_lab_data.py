"""History data from measured strain-stress paths (ddfenics.data.lab_data) against the J2 model,
whose free energy and dissipation are known exactly (ddfenics.materials.j2)."""

import numpy as np
import pytest

import ddfenics as dd
from ddfenics.materials.ideal_data import strain_path_data
from ddfenics.materials.j2 import J2Plasticity


def _paths(model, n_paths=3, seed=0):
    """Exact responses of ``model`` along cyclic strain paths (load into plasticity, unload,
    reverse, reload), with their A and D: (data set, list of (strain, stress))."""
    rng = np.random.default_rng(seed)
    amp = np.linspace(0, 1, 9)[1:]
    s = np.concatenate([[0.0], amp, amp[::-1][1:] * 1.0, -amp, -amp[::-1][1:], amp * 1.2]) * 4e-3
    paths = np.array([np.outer(s, d / np.linalg.norm(d)) for d in rng.normal(size=(n_paths, 6))])
    ds = strain_path_data(model, paths, np.zeros(6), n_paths * (paths.shape[1] + 1))
    pairs = [(ds.strain[ds.path_id == p], ds.stress[ds.path_id == p]) for p in np.unique(ds.path_id)]
    return ds, pairs


def test_the_split_is_exact_for_perfect_plasticity():
    """Perfect J2 plasticity stores only elastic energy: A and D from strain, stress and C
    equal the model's to 1e-10 of the largest D, along paths that yield, unload and reverse."""
    model = J2Plasticity(isotropic_hardening=0.0, kinematic_hardening=0.0)
    ds, pairs = _paths(model)
    lab = dd.history_data(pairs, model.elastic_stiffness(6))
    scale = ds.dissipation.max()
    assert scale > 0
    for p, (eps, sig) in enumerate(pairs):
        exact = ds.path_id == np.unique(ds.path_id)[p]
        mine = lab.path_id == p
        assert np.allclose(lab.free_energy[mine], ds.free_energy[exact], rtol=0, atol=1e-10 * scale)
        assert np.allclose(lab.dissipation[mine], ds.dissipation[exact], rtol=0, atol=1e-10 * scale)
        assert np.array_equal(lab.step[mine], np.arange(len(eps)))


def test_hardening_energy_is_counted_as_dissipated():
    """With hardening, the elastic free energy misses the stored hardening energy: A + D still
    balances the model's (the work), and D is an upper bound of the model's D, strictly above
    it once the path has yielded."""
    model = J2Plasticity(isotropic_hardening=2e4, kinematic_hardening=2e4)
    ds, pairs = _paths(model)
    lab = dd.history_data(pairs, model.elastic_stiffness(6))
    scale = ds.dissipation.max()
    for p in range(len(pairs)):
        exact = ds.path_id == np.unique(ds.path_id)[p]
        mine = lab.path_id == p
        total = lab.free_energy[mine] + lab.dissipation[mine]
        assert np.allclose(total, ds.free_energy[exact] + ds.dissipation[exact], rtol=0, atol=1e-10 * scale)
        excess = lab.dissipation[mine] - ds.dissipation[exact]
        assert excess.min() >= -1e-10 * scale and excess.max() > 1e-3 * scale


@pytest.mark.parametrize("paths, stiffness, match", [
    ([], np.eye(6), "paths is empty"),
    ([(np.zeros((3, 6)), np.zeros((2, 6)))], np.eye(6), "path 0: strain .* differ"),
    ([(np.zeros((3, 6)), np.full((3, 6), np.nan))], np.eye(6), "path 0: stress has values that are not finite"),
    ([(np.zeros((3, 5)), np.zeros((3, 5)))], np.eye(6), r"path 0: strain must be a \(steps, 6\)"),
    ([(np.zeros((3, 6)), np.zeros((3, 6)))], -np.eye(6), "positive definite"),
    ([(np.zeros((3, 6)), np.zeros((3, 6)))], np.eye(4), "Mandel matrix"),
])
def test_bad_input_is_refused_naming_the_defect(paths, stiffness, match):
    with pytest.raises(ValueError, match=match):
        dd.history_data(paths, stiffness)
