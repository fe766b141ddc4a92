"""Metric (eq. 8), whitening, and exact nearest-neighbour search backends."""

import warnings

import numpy as np
import pytest

from ddfenics.method.metric import Metric, isotropic_stiffness, transversely_isotropic_stiffness
from ddfenics.method.search import BACKENDS, LARGE_K, build_index, nearest


def test_isotropic_stiffness_uniaxial_stress():
    E, nu = 100.0, 0.3
    C = isotropic_stiffness(E, nu)
    eps = np.linalg.solve(C, np.array([1.0, 0, 0, 0, 0, 0]))  # uniaxial stress
    assert eps[0] == pytest.approx(1 / E, rel=1e-14)
    assert eps[1] == pytest.approx(-nu / E, rel=1e-14)
    # Mandel shear: sig_xy = 2 mu eps_xy holds for the sqrt2-scaled components too
    assert C[5, 5] == pytest.approx(E / (1 + nu), rel=1e-14)
    C2 = isotropic_stiffness(E, nu, gdim=2)
    assert C2.shape == (3, 3) and np.allclose(C2, C[np.ix_([0, 1, 5], [0, 1, 5])])


def test_transversely_isotropic_stiffness():
    Ex, Ez, nu, Gz = 100.0, 250.0, 0.3, 30.0
    C = transversely_isotropic_stiffness(Ex, Ez, nu, Gz)
    eps = np.linalg.solve(C, np.array([0, 0, 1.0, 0, 0, 0]))     # uniaxial stress along the axis
    assert np.allclose(eps[:3], [-nu / Ez, -nu / Ez, 1 / Ez], rtol=1e-12) and np.allclose(eps[3:], 0, atol=1e-15)
    eps = np.linalg.solve(C, np.array([1.0, 0, 0, 0, 0, 0]))     # in-plane
    assert np.allclose(eps[:3], [1 / Ex, -nu / Ex, -nu / Ez], rtol=1e-12)
    assert C[3, 3] == pytest.approx(2 * Gz, rel=1e-12) and C[4, 4] == pytest.approx(2 * Gz, rel=1e-12)
    iso = transversely_isotropic_stiffness(Ex, Ex, nu, Ex / (2 * (1 + nu)))
    assert np.allclose(iso, isotropic_stiffness(Ex, nu), rtol=1e-12)
    with pytest.raises(ValueError, match="not positive definite"):
        transversely_isotropic_stiffness(Ex, Ez, 0.9, Gz)
    with pytest.raises(ValueError, match="moduli must be positive"):
        transversely_isotropic_stiffness(Ex, -Ez, nu, Gz)


def test_eq8_equals_whitened_euclidean():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    m = Metric(A @ A.T + 6 * np.eye(6))  # a general SPD metric
    e, s, e2, s2 = (rng.normal(size=(50, 6)) for _ in range(4))
    de, ds = e - e2, s - s2
    direct = 0.5 * (np.einsum("ni,ij,nj->n", de, m.C, de) + np.einsum("ni,ij,nj->n", ds, np.linalg.inv(m.C), ds))
    assert np.allclose(m.local_distance_sq(e, s, e2, s2), direct, rtol=1e-12)
    z = m.whiten(e, s) - m.whiten(e2, s2)
    assert np.allclose((z**2).sum(axis=1), direct, rtol=1e-12)
    ee, ss = m.unwhiten(m.whiten(e, s))
    assert np.allclose(ee, e, atol=1e-13) and np.allclose(ss, s, atol=1e-12)


@pytest.mark.parametrize("C, msg", [
    (np.diag([1, 1, 1, 1, 1, -1.0]), "positive definite"),
    (np.triu(np.ones((6, 6))) + np.eye(6), "symmetric"),
    (np.eye(4), "6x6"),
    (np.full((6, 6), np.nan), "NaN"),
])
def test_bad_metric_is_rejected_clearly(C, msg):
    with pytest.raises(ValueError, match=msg):
        Metric(C)


@pytest.mark.parametrize("E, nu", [(-1.0, 0.3), (100.0, 0.5), (100.0, -1.2)])
def test_bad_elastic_constants(E, nu):
    with pytest.raises(ValueError):
        isotropic_stiffness(E, nu)


@pytest.mark.parametrize("backend", sorted(b for b in BACKENDS if b != "faiss-ivf"))
def test_backends_agree_with_brute_force(backend):
    rng = np.random.default_rng(2)
    data = rng.normal(size=(5000, 12))
    queries = np.concatenate([rng.normal(size=(400, 12)), 5 + rng.normal(size=(100, 12))])  # near and far
    d_ref = np.sqrt(((queries[:, None, :] - data[None]) ** 2).sum(axis=2))
    i_ref = d_ref.argmin(axis=1)
    index = build_index(data, backend)
    d, i = index.query(queries)
    assert np.array_equal(i, i_ref)
    assert np.allclose(d, d_ref[np.arange(len(queries)), i_ref], rtol=1e-12)
    # warm start with true upper bounds (distance to some other data point) stays exact
    prev = rng.integers(0, len(data), size=len(queries))
    upper = d_ref[np.arange(len(queries)), prev]
    d2, i2 = nearest(index, queries, upper)
    assert np.array_equal(i2, i_ref)


@pytest.mark.parametrize("k", [LARGE_K - 1, LARGE_K, LARGE_K + 44])
def test_many_neighbours_agree_with_brute_force(k):
    """The default backend on both sides of LARGE_K (pykdtree below, cKDTree from it on):
    the k nearest of brute force, in order, and nothing beyond a bound."""
    rng = np.random.default_rng(4)
    data = rng.normal(size=(3000, 12))
    queries = rng.normal(size=(60, 12))
    d_ref = np.sqrt(((queries[:, None, :] - data[None]) ** 2).sum(axis=2))
    order = np.argsort(d_ref, axis=1)[:, :k]
    index = build_index(data)
    d, i = index.query(queries, k=k)
    assert np.array_equal(i, order)
    assert np.allclose(d, np.take_along_axis(d_ref, order, axis=1), rtol=1e-12)
    bound = float(np.median(d_ref[:, k // 2]))
    d, i = index.query(queries, k=k, bound=bound)
    inside = np.take_along_axis(d_ref, order, axis=1) <= bound
    assert np.array_equal(np.isfinite(d), inside)
    assert np.array_equal(np.where(inside, i, len(data)), np.where(inside, order, len(data)))


def test_approximate_backend_has_high_recall():
    rng = np.random.default_rng(3)
    data = rng.normal(size=(20000, 12))
    q = rng.normal(size=(2000, 12))
    exact = build_index(data, "brute").query(q)[1]
    d, i = build_index(data, "faiss-ivf").query(q)
    assert np.mean(i == exact) > 0.8  # approximate: recall measured, not exactness
    assert np.allclose(d, np.sqrt(((q - data[i]) ** 2).sum(axis=1)))


def test_search_errors():
    with pytest.raises(ValueError, match="unknown search backend"):
        build_index(np.zeros((3, 2)), "faiss-magic")
    with pytest.raises(ValueError, match="shape"):
        build_index(np.zeros((0, 12)))


def test_nearly_singular_metric_is_refused_or_warned():
    """Before: a metric with eigenvalue ratio 1e-13 was accepted silently. The message gives
    the extreme eigenvalues and their ratio (3 digits; the smallest, 1e-11 next to 100, is
    computed to about 1e-3 relative: 9.99e-12 on some machines)."""
    import re

    from ddfenics.method.metric import MetricWarning
    Q = np.linalg.qr(np.random.default_rng(0).normal(size=(6, 6)))[0]
    spectrum = lambda r: Q @ np.diag([100.0, 100.0, 50.0, 80.0, 60.0, 100.0 * r]) @ Q.T  # noqa: E731
    number = r"([0-9.]+(?:e[-+]?[0-9]+)?)"
    for r, error, what in ((1e-13, ValueError, "nearly singular"), (1e-10, MetricWarning, "badly conditioned")):
        pattern = rf"C is {what} \(eigenvalues from {number} to {number}, ratio {number}"
        with pytest.raises(error, match=pattern) if error is ValueError else pytest.warns(error, match=pattern) as rec:
            Metric(spectrum(r))
        message = str(rec.value) if error is ValueError else str(rec[0].message)
        low, high, ratio = (float(x) for x in re.search(pattern, message).groups())
        assert low == pytest.approx(100.0 * r, rel=1e-2) and high == pytest.approx(100.0, rel=1e-12)
        assert ratio == pytest.approx(r, rel=1e-2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Metric(spectrum(1e-6))


def test_single_precision_index_is_exact():
    """The float32 tree with float64 rescoring and certification (SinglePrecisionIndex): the k
    nearest of brute force, in order, with float64 distances, also among near-ties far below
    float32's resolution (pairs of points 1e-9 apart, queries 1e-10 from them), with bounds,
    and built from a Rows table (a RowView) without a float64 copy of the points."""
    from ddfenics.method.projection import RowView

    rng = np.random.default_rng(5)
    data = 10.0 + rng.normal(size=(6000, 12))
    data[:200] = data[200:400] + 1e-9 * rng.normal(size=(200, 12))
    queries = np.concatenate([10.0 + rng.normal(size=(300, 12)), 15 + rng.normal(size=(50, 12)),
                              data[200:300] + 1e-10 * rng.normal(size=(100, 12))])
    d_ref = np.sqrt(((queries[:, None, :] - data[None]) ** 2).sum(axis=2))
    order = np.argsort(d_ref, axis=1)
    table = RowView(lambda i: data[i], *data.shape)
    for points in (data, table):
        index = build_index(points, single=True)
        assert index._tree._points.dtype == np.float32 and index._tree._points.shape == data.shape
        for k in (1, 2, 3):
            d, i = index.query(queries, k=k)
            assert np.array_equal(i.reshape(len(queries), k), order[:, :k])
            assert np.allclose(d.reshape(len(queries), k), np.take_along_axis(d_ref, order[:, :k], axis=1),
                               rtol=1e-13, atol=0)
    bound = float(np.median(d_ref[np.arange(len(queries)), order[:, 1]]))
    d, i = index.query(queries, k=2, bound=bound)
    inside = np.take_along_axis(d_ref, order[:, :2], axis=1) <= bound
    assert np.array_equal(np.where(inside, i, -1), np.where(inside, order[:, :2], -1))
    upper = d_ref[np.arange(len(queries)), rng.integers(0, len(data), size=len(queries))]
    assert np.array_equal(nearest(index, queries, upper)[1], order[:, 0])
    with pytest.raises(ValueError, match="single-precision"):
        build_index(data, "ckdtree", single=True)


def test_approximate_queries_keep_their_guarantee():
    """eps > 0: pykdtree's (1 + eps)-approximate search, on the float64 and the float32 tree:
    every answer within (1 + eps) of the nearest distance, its distance the float64 one of
    the point returned, and most answers exact."""
    rng = np.random.default_rng(6)
    data = rng.normal(size=(5000, 12))
    queries = rng.normal(size=(400, 12))
    d_ref = np.sqrt(((queries[:, None, :] - data[None]) ** 2).sum(axis=2))
    for single in (False, True):
        d, i = build_index(data, single=single).query(queries, eps=0.5)
        assert np.all(d <= 1.5 * d_ref.min(axis=1) * (1 + 1e-12))
        assert np.allclose(d, d_ref[np.arange(len(queries)), i], rtol=1e-13, atol=0)
        assert 0.5 < np.mean(i == d_ref.argmin(axis=1)) < 1.0


def test_single_precision_index_scans_a_cluster_it_cannot_certify():
    """400 points within 1e-9 of each other (one float32 point for the tree): no candidate list
    up to CERTIFY_MAX_K certifies the order, and the scan of all points gives brute force's."""
    from ddfenics.method.search import CERTIFY_MAX_K

    rng = np.random.default_rng(8)
    data = rng.normal(size=(3000, 12))
    data[:400] = data[0] + 1e-9 * rng.normal(size=(400, 12))
    queries = data[0] + 1e-10 * rng.normal(size=(5, 12))
    d_ref = np.sqrt(((queries[:, None, :] - data[None]) ** 2).sum(axis=2))
    assert CERTIFY_MAX_K < 400
    index = build_index(data, single=True)
    d, i = index.query(queries, k=2)
    assert np.array_equal(i, np.argsort(d_ref, axis=1)[:, :2])
    assert np.allclose(d, np.sort(d_ref, axis=1)[:, :2], rtol=1e-13, atol=0)
