"""Figures of the paper's kind (Figs. 5-7, 10-13), with matplotlib (Agg, files only)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..data.dataset import MaterialDataSet  # noqa: E402
from ..data.notation import axial_strain, deviatoric_strain, deviatoric_stress, pressure, volumetric_strain  # noqa: E402


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def scatter_data(ax_pq, ax_ev, ds: MaterialDataSet, **kw) -> None:
    """Data points in p-q and eps_a-eps_V (Fig. 5)."""
    ax_pq.scatter(pressure(ds.stress), deviatoric_stress(ds.stress), s=kw.pop("s", 8), **kw)
    ax_ev.scatter(axial_strain(ds.strain), volumetric_strain(ds.strain), s=8, **kw)
    ax_pq.set_xlabel("p")
    ax_pq.set_ylabel("q")
    ax_ev.set_xlabel(r"$\epsilon_a$")
    ax_ev.set_ylabel(r"$\epsilon_V$")


def line_states(ax_pq, ax_ev, states: MaterialDataSet, **kw) -> None:
    """A sequence of states (e.g. the exact solution) as lines in p-q and eps_a-eps_V."""
    kw = {"color": "C0", "lw": 1.2, "label": "exact"} | kw
    ax_pq.plot(pressure(states.stress), deviatoric_stress(states.stress), **kw)
    ax_ev.plot(axial_strain(states.strain), volumetric_strain(states.strain), **kw)


def plot_dataset(ds: MaterialDataSet, path: str | os.PathLike, title: str = "initial data set",
                 reference: MaterialDataSet | None = None) -> Path:
    """Fig. 5: a data set in p-q and eps_a-eps_V (with the states of a reference solution)."""
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.8))
    scatter_data(ax[0], ax[1], ds, color="k")
    if reference is not None:
        line_states(ax[0], ax[1], reference)
        ax[0].legend(fontsize=8)
    fig.suptitle(f"{title} ({len(ds)} points)")
    return _save(fig, path)


def plot_datasets_per_iteration(datasets: Sequence[MaterialDataSet], path: str | os.PathLike,
                                reference: MaterialDataSet | None = None) -> Path:
    """Fig. 6: the data set of every iteration, new points of each iteration in colour."""
    n = len(datasets)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig, ax = plt.subplots(2 * rows, cols, figsize=(3.2 * cols, 5.6 * rows), squeeze=False)
    for k, ds in enumerate(datasets):
        r, c = divmod(k, cols)
        a_pq, a_ev = ax[2 * r, c], ax[2 * r + 1, c]
        old = ds.subset(np.flatnonzero(ds.batch < ds.batch.max())) if k and ds.batch.max() > 0 else None
        if old is not None and len(old):
            scatter_data(a_pq, a_ev, old, color="0.6")
        new = ds.subset(np.flatnonzero(ds.batch == ds.batch.max())) if k else ds
        scatter_data(a_pq, a_ev, new, color="C3" if k else "k")
        if reference is not None:
            line_states(a_pq, a_ev, reference, lw=0.8)
        a_pq.set_title(f"iteration {k + 1}: {len(ds)} points", fontsize=9)
    for k in range(n, rows * cols):
        r, c = divmod(k, cols)
        ax[2 * r, c].axis("off")
        ax[2 * r + 1, c].axis("off")
    return _save(fig, path)


def plot_distance_distributions(distances: Sequence[np.ndarray], path: str | os.PathLike,
                                label: str = "element local distance") -> Path:
    """Fig. 7a / 13a: distribution of (element or path) distances per iteration."""
    fig, ax = plt.subplots(figsize=(7, 3.8))
    pos = np.arange(1, len(distances) + 1)
    ax.violinplot([np.asarray(d) for d in distances], positions=pos, showmedians=True)
    ax.set_yscale("log")
    ax.set_xticks(pos)
    ax.set_xlabel("iteration")
    ax.set_ylabel(label)
    return _save(fig, path)


def plot_global_distance(iterations: Sequence[int], distance: Sequence[float], path: str | os.PathLike) -> Path:
    """Fig. 7b / 13b: global distance at the final step per iteration."""
    fig, ax = plt.subplots(figsize=(5, 3.6))
    ax.semilogy(np.asarray(iterations) + 1, distance, "o-k")
    ax.set_xlabel("iteration")
    ax.set_ylabel("global distance (final step)")
    return _save(fig, path)


def plot_curves(curves: Mapping[str, tuple[np.ndarray, np.ndarray]], path: str | os.PathLike,
                xlabel: str, ylabel: str, reference: tuple[np.ndarray, np.ndarray] | None = None,
                reference_label: str = "exact") -> Path:
    """Response curves (one per label), with an optional reference in black."""
    fig, ax = plt.subplots(figsize=(5.5, 4))
    cmap = plt.get_cmap("viridis")
    for i, (label, (x, y)) in enumerate(curves.items()):
        ax.plot(x, y, "-", color=cmap(i / max(len(curves) - 1, 1)), label=label)
    if reference is not None:
        ax.plot(*reference, "k--", lw=2, label=reference_label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_error_vs_size(series: Mapping[str, tuple[np.ndarray, np.ndarray]], path: str | os.PathLike,
                       ylabel: str = "relative L2 error") -> Path:
    """Error against data-set size for several sampling strategies (log-log); the legend sits
    below the axes, clear of the curves."""
    fig, ax = plt.subplots(figsize=(5.5, 4.6))
    for label, (n, err) in series.items():
        ax.loglog(n, err, "o-", label=label)
    ax.set_xlabel("data set size")
    ax.set_ylabel(ylabel)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2 if len(series) > 2 else 1, fontsize="small")
    return _save(fig, path)


def plot_paths(paths_eps: np.ndarray, paths_sig: np.ndarray, labels: np.ndarray, path: str | os.PathLike,
               title: str = "") -> Path:
    """Fig. 10: clustered mechanical paths in p-q-eps_V and p-q-eps_S (one colour per cluster)."""
    fig = plt.figure(figsize=(10, 4.5))
    ax1 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    for i in np.argsort(labels, kind="stable"):          # noise first, clusters drawn over it
        e, s, lab = paths_eps[i], paths_sig[i], labels[i]
        color, lw = ("0.75", 0.6) if lab < 0 else (f"C{lab % 10}", 1.4)
        p, q = pressure(s), deviatoric_stress(s)
        ax1.plot(p, q, volumetric_strain(e), color=color, lw=lw)
        ax2.plot(p, q, deviatoric_strain(e), color=color, lw=lw)
    for ax, z in ((ax1, r"$\epsilon_V$"), (ax2, r"$\epsilon_S$")):
        ax.set_xlabel("p")
        ax.set_ylabel("q")
        ax.set_zlabel(z)
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)


def plot_localisation(cell_x: np.ndarray, values: np.ndarray, path: str | os.PathLike, title: str = "") -> Path:
    """Fig. 8b: a per-element field near the vertical mid-plane y = 0 (the elements whose
    centroids lie within twice the smallest |y| of any centroid), contoured in the x-z plane."""
    y = np.abs(cell_x[:, 1])
    near = y <= 2.0 * y.min() + 1e-9 * np.ptp(cell_x[:, 2])
    fig, ax = plt.subplots(figsize=(3.6, 6))
    x, z, v = cell_x[near, 0], cell_x[near, 2], values[near]
    cs = ax.tricontourf(x, z, v, levels=20, cmap="magma") if near.sum() >= 3 else ax.scatter(x, z, c=v)
    ax.plot(x, z, "k.", ms=2)
    fig.colorbar(cs, ax=ax, shrink=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_title(title, fontsize=8)
    return _save(fig, path)
