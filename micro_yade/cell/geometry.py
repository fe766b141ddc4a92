"""Geometry of the grains and of the initial gas, in numpy only (no YADE).

Shared by :mod:`micro_yade.cell.packing` (inside YADE) and testable on the host: particle
size distributions, random sequential addition in a periodic cube, union volume and
centroid of clump templates, uniform random rotations.
"""

import math

import numpy as np


def number_cdf(psd: dict, samples: int = 4001) -> tuple[np.ndarray, np.ndarray]:
    """Grid of diameters and the cumulative distribution *by number* of the PSD (the PSD may
    be given by number or by mass; its passing curve is piecewise linear in diameter)."""
    d = np.asarray(psd["diameters_m"], dtype=float)
    x = np.linspace(d[0], d[-1], samples)
    cdf = np.interp(x, d, np.asarray(psd["passing"], dtype=float))
    if psd["by"] == "mass":             # number density = mass density / particle volume
        pdf = np.clip(np.gradient(cdf, x), 0.0, None) / x ** 3
        cdf = np.concatenate([[0.0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]) * np.diff(x))])
        cdf /= cdf[-1]
    return x, cdf


def diameters(psd: dict, n: int) -> np.ndarray:
    """``n`` diameters following the PSD, by stratified quantiles (deterministic)."""
    x, cdf = number_cdf(psd)
    q = (np.arange(n) + 0.5) / n
    keep = np.concatenate([[True], np.diff(cdf) > 0])
    return np.interp(q, cdf[keep], x[keep])


def sphere_cloud(cell: dict, porosity: float, inflate: float = 1.0,
                 rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Periodic gas of ``n_particles`` non-overlapping spheres with the cell's PSD (diameters
    multiplied by ``inflate``: bounding spheres of non-spherical grains), placed by seeded
    random sequential addition, largest first; returns (centres (n, 3), radii (n,), side).

    YADE's ``makeCloud`` is not used: with a PSD and a number of particles it rescales the
    distribution (by 0.56 in our tests) instead of honouring it.
    """
    n = cell["n_particles"]
    radii = np.sort(inflate * diameters(cell["psd"], n) / 2.0)[::-1]
    solid = float(np.sum(4.0 / 3.0 * math.pi * radii ** 3))
    rng = rng if rng is not None else np.random.default_rng(cell["seed"])
    for attempt in range(8):
        side = (solid / (1.0 - min(0.97, porosity + 0.03 * attempt))) ** (1.0 / 3.0)
        centres = np.empty((n, 3))
        ok = True
        for k, r in enumerate(radii):
            for _ in range(20000):
                c = rng.random(3) * side
                if k:
                    dx = centres[:k] - c
                    dx -= side * np.round(dx / side)          # minimum image
                    if np.any((dx ** 2).sum(axis=1) < (radii[:k] + r) ** 2):
                        continue
                centres[k] = c
                break
            else:
                ok = False
                break
        if ok:
            return centres, radii, side
    raise RuntimeError(f"could not place {n} non-overlapping spheres at porosity "
                       f"{porosity:g} (last try at {min(0.97, porosity + 0.21):g})")


def template_geometry(template: dict, cells: int = 64) -> tuple[float, np.ndarray, float]:
    """Union volume and centroid of a clump template (relative units), integrated on a grid."""
    r = np.asarray(template["radii"], dtype=float)
    p = np.asarray(template["positions"], dtype=float)
    lo = (p - r[:, None]).min(axis=0)
    hi = (p + r[:, None]).max(axis=0)
    h = (hi - lo) / cells
    axes = [lo[k] + h[k] * (np.arange(cells) + 0.5) for k in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    inside = np.zeros(len(pts), dtype=bool)
    for rk, pk in zip(r, p):
        inside |= ((pts - pk) ** 2).sum(axis=1) <= rk * rk
    dv = float(np.prod(h))
    vol = inside.sum() * dv
    centroid = pts[inside].mean(axis=0)
    # radius of the sphere about the centroid that contains the template
    bound = float(max(np.linalg.norm(pk - centroid) + rk for rk, pk in zip(r, p)))
    return vol, centroid, bound


def random_rotation(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """Uniformly distributed rotation as a unit quaternion (w, x, y, z) (Shoemake)."""
    u1, u2, u3 = rng.random(3)
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    w, x = a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2)
    y, z = b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3)
    return w, x, y, z
