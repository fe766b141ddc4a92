"""Clustering of poorly covered mechanical states or paths with DBSCAN (paper §4.2.4).

States are clustered in the whitened phase space, where the local distance of eq. (8) is
Euclidean. Paths (sequences of states over the stored steps) are clustered with the path
metric of eq. (25), d_p^2 = sum_k d^2(z_{e1,k}, z_{e2,k}), given to DBSCAN as a precomputed
distance matrix; in the whitened space it is the Euclidean distance of the stacked states.

Defaults of §4.2.4: radius r = 0.1 x the mean distance of the n_p poorly covered samples,
s_min = ceil(n_p / 10). One representative per cluster: the member closest to the cluster
mean (for paths: to the time-averaged cluster path, §4.2.5); of members equally near to
round-off (:data:`REPRESENTATIVE_TIE`), the first sample.

Noise (samples DBSCAN leaves out of every cluster): ``noise="ignore"`` (default, as the
paper: only cluster representatives are sampled) or ``noise="sample"``: every noise sample
is its own representative, the most poorly covered first, at most ``max_noise_samples``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist
from sklearn.cluster import DBSCAN

NOISE_POLICIES = ("ignore", "sample")
#: members whose squared distances to the cluster mean differ by at most this fraction of the
#: largest squared norm of a member are equally near (round-off: the states of mirror-symmetric
#: points of a run on 2 ranks differ by 1e-15); the first sample of them represents the cluster,
#: whatever the round-off (issue 37)
REPRESENTATIVE_TIE = 1e-12


@dataclass
class Clusters:
    """Result of :meth:`Clustering.fit` on n samples.

    labels : (n,) cluster label of every sample, -1 for noise.
    representatives : sample indices of the representatives (one per cluster, then sampled
        noise points).
    representative_label : label of each representative (-1 for a noise representative).
    radius, min_samples : the DBSCAN parameters used.
    """

    labels: np.ndarray
    representatives: np.ndarray
    representative_label: np.ndarray
    radius: float
    min_samples: int

    @property
    def n_clusters(self) -> int:
        return int(self.labels.max() + 1) if self.labels.size else 0

    @property
    def n_noise(self) -> int:
        return int((self.labels < 0).sum())


class Clustering:
    """DBSCAN of poorly covered samples (states (n, d) or paths (n, steps, d), whitened).

    Parameters
    ----------
    radius_factor : r = radius_factor x mean distance of the samples (§4.2.4: 0.1).
    min_samples_fraction : s_min = ceil(min_samples_fraction x n_p) (§4.2.4: 1/10).
    radius, min_samples : fixed values instead of the formulas.
    noise : "ignore" or "sample" (see the module docstring).
    max_noise_samples : cap on the noise representatives.
    """

    def __init__(self, radius_factor: float = 0.1, min_samples_fraction: float = 0.1,
                 radius: float | None = None, min_samples: int | None = None,
                 noise: str = "ignore", max_noise_samples: int = 10) -> None:
        if not radius_factor > 0:
            raise ValueError(f"radius_factor must be positive, got {radius_factor}")
        if not 0 < min_samples_fraction <= 1:
            raise ValueError(f"min_samples_fraction must lie in (0, 1], got {min_samples_fraction}")
        if radius is not None and not radius > 0:
            raise ValueError(f"radius must be positive, got {radius}")
        if min_samples is not None and min_samples < 1:
            raise ValueError(f"min_samples must be >= 1, got {min_samples}")
        if noise not in NOISE_POLICIES:
            raise ValueError(f"noise must be one of {NOISE_POLICIES}, got {noise!r}")
        if max_noise_samples < 0:
            raise ValueError(f"max_noise_samples must be >= 0, got {max_noise_samples}")
        self.radius_factor = radius_factor
        self.min_samples_fraction = min_samples_fraction
        self.radius = radius
        self.min_samples = min_samples
        self.noise = noise
        self.max_noise_samples = max_noise_samples

    def parameters(self, distances: np.ndarray) -> tuple[float, int]:
        """(r, s_min) for poorly covered samples with these coverage distances."""
        n_p = len(distances)
        r = self.radius if self.radius is not None else self.radius_factor * float(np.mean(distances))
        s = self.min_samples if self.min_samples is not None else math.ceil(self.min_samples_fraction * n_p)
        return r, max(int(s), 1)

    def fit(self, samples: np.ndarray, distances: np.ndarray) -> Clusters:
        """Cluster whitened ``samples`` ((n, d) states or (n, steps, d) paths) whose coverage
        distances are ``distances`` (n,)."""
        X = np.asarray(samples, dtype=np.float64)
        distances = np.asarray(distances, dtype=np.float64)
        if X.ndim not in (2, 3) or X.shape[0] != distances.shape[0]:
            raise ValueError(f"samples must be (n, d) or (n, steps, d) with n = {distances.shape[0]}, got {X.shape}")
        n = X.shape[0]
        if n == 0:
            return Clusters(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), 0.0, 0)
        flat = X.reshape(n, -1)
        r, s = self.parameters(distances)
        if r <= 0:
            labels = np.full(n, -1, dtype=np.int64)
        elif X.ndim == 3:  # paths: precomputed eq. (25)
            labels = DBSCAN(eps=r, min_samples=s, metric="precomputed").fit(path_distance_matrix(X)).labels_
        else:
            labels = DBSCAN(eps=r, min_samples=s).fit(flat).labels_
        reps, rep_labels = [], []
        for c in range(int(labels.max()) + 1 if n else 0):
            members = np.flatnonzero(labels == c)
            mean = flat[members].mean(axis=0)  # for paths: the time-averaged cluster path
            d2 = ((flat[members] - mean) ** 2).sum(axis=1)
            # members as near as round-off (mirror-symmetric points) tie: the first of them
            tie = REPRESENTATIVE_TIE * float((flat[members] ** 2).sum(axis=1).max())
            reps.append(members[np.flatnonzero(d2 <= d2.min() + tie)[0]])
            rep_labels.append(c)
        if self.noise == "sample":
            noise = np.flatnonzero(labels < 0)
            noise = noise[np.argsort(-distances[noise], kind="stable")][: self.max_noise_samples]
            reps.extend(noise.tolist())
            rep_labels.extend([-1] * len(noise))
        return Clusters(labels.astype(np.int64), np.array(reps, dtype=np.int64),
                        np.array(rep_labels, dtype=np.int64), r, s)


def path_distance_matrix(paths: np.ndarray) -> np.ndarray:
    """Eq. (25) between all pairs of whitened paths (n, steps, d): sqrt(sum_k |z1_k - z2_k|^2)."""
    flat = np.asarray(paths, dtype=np.float64).reshape(paths.shape[0], -1)
    return cdist(flat, flat)
