"""Grain and packing geometry of the unit cells (numpy only, no YADE), against analytic
values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from micro_yade.cell.geometry import diameters, random_rotation, sphere_cloud, template_geometry
from micro_yade.cell.spec import DEFAULT_CLUMPS, normalise_cell


def test_union_volume_of_two_overlapping_spheres():
    # two unit spheres 1 apart: V = 2 (4/3) pi - lens, lens = pi (4r + d)(2r - d)^2 / 12
    t = {"radii": [1.0, 1.0], "positions": [[0, 0, 0], [1, 0, 0]]}
    vol, centroid, bound = template_geometry(t, cells=128)
    exact = 2 * 4 / 3 * math.pi - math.pi * 5 * 1 / 12
    assert vol == pytest.approx(exact, rel=5e-3)
    assert np.allclose(centroid, [0.5, 0, 0], atol=1e-3)
    assert bound == pytest.approx(1.5, abs=2e-3)


def test_single_sphere_template_and_default_templates():
    vol, c, b = template_geometry({"radii": [2.0, 1e-9], "positions": [[0, 0, 0], [0, 0, 0]]}, 96)
    assert vol == pytest.approx(4 / 3 * math.pi * 8, rel=5e-3) and b == pytest.approx(2, abs=1e-2)
    for t in DEFAULT_CLUMPS:                     # angular grains: visibly non-spherical
        v, _, bound = template_geometry(t)
        r_eq = (3 * v / (4 * math.pi)) ** (1 / 3)
        assert 1.15 < bound / r_eq < 1.6


def test_diameters_follow_the_distribution_by_count_and_by_mass():
    d = diameters({"diameters_m": [1.0, 3.0], "passing": [0.0, 1.0], "by": "count"}, 1000)
    q = (np.arange(1000) + 0.5) / 1000
    assert np.allclose(d, 1 + 2 * q, atol=2e-3)                 # uniform by count
    psd = {"diameters_m": [1.0, 2.0, 3.0], "passing": [0.0, 0.5, 1.0], "by": "mass"}
    d = np.sort(diameters(psd, 20000))
    mass = np.cumsum(d ** 3) / np.sum(d ** 3)
    assert np.interp(2.0, d, mass) == pytest.approx(0.5, abs=0.01)   # d50 by mass


def test_sphere_cloud_has_no_overlap_and_the_requested_porosity():
    cell = normalise_cell({"n_particles": 150, "seed": 5})
    c, r, side = sphere_cloud(cell, 0.7)
    assert c.shape == (150, 3) and np.all(c >= 0) and np.all(c < side)
    dx = c[:, None, :] - c[None, :, :]
    dx -= side * np.round(dx / side)
    dist = np.sqrt((dx ** 2).sum(-1)) + np.eye(150) * 1e9
    assert np.all(dist >= r[:, None] + r[None, :])
    porosity = 1 - np.sum(4 / 3 * math.pi * r ** 3) / side ** 3
    assert porosity == pytest.approx(0.7, abs=1e-12)
    c2, r2, _ = sphere_cloud(cell, 0.7)
    assert np.array_equal(c, c2) and np.array_equal(r, r2)      # seeded
    c3, _, _ = sphere_cloud(normalise_cell({"n_particles": 150, "seed": 6}), 0.7)
    assert not np.array_equal(c, c3)


def test_random_rotations_are_unit_and_uniform():
    rng = np.random.default_rng(0)
    q = np.array([random_rotation(rng) for _ in range(4000)])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    w, x, y, z = q.T
    ez = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], 1)
    assert np.abs(ez.mean(axis=0)).max() < 0.05                # rotated axes point anywhere
