# %% [markdown]
# # Tutorial: your own history problem, loaded, unloaded and reloaded
#
# History-dependent data-driven (DD) mechanics (paper §2.2) with a problem of your own: a
# block with a weaker inclusion, a plasticity model as the lower-scale "truth", material
# data with free energy and dissipation, and a displacement programme that loads the block
# into plasticity, unloads it and reloads it past the old peak. The history variables are
# what tell the three apart: on unloading the material must follow its elastic branch, on
# reloading past the peak it must yield again.
#
# You will
#
# 1. solve the problem with a conventional Newton finite element (FE) solver and *your*
#    model (`dd.ConstitutiveFE`), the reference;
# 2. build history data: the model's responses along the Gauss points' own strain paths
#    (`dd.strain_path_data`), or from measured strain-stress paths alone
#    (`dd.history_data`, for laboratory data, which carry no energies);
# 3. solve the same problem by DD with the library's defaults, and compare the
#    force-displacement curves.
#
# The tutorial is a literate script: [workflows/tutorial_cyclic.py](../workflows/tutorial_cyclic.py)
# holds the text in comments, and docs/tutorial_cyclic.md is made from it by
# `scripts/literate.py` (`make docs`). Run it with
#
# ```sh
# .venv/bin/python workflows/tutorial_cyclic.py --out out/tutorial_cyclic     # about 20 s
# ```
#
# `--quick` runs a coarser mesh (the test suite runs that). Everything it writes goes
# into `--out`.

# %%
import argparse
import json
from pathlib import Path

import ddfenics as dd  # first: it loads MPI before dolfinx

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from ddfenics.materials.ideal_data import global_strain_paths
from ddfenics.materials.j2 import J2Plasticity
from ddfenics.solve.run import prepare_output
from ddfenics.output.runfolder import exit_on_refusal
from meshes import create_box
from meshes.tags import BOTTOM, TOP

dd.abort_on_error()   # under mpiexec, an exception on one rank ends every rank, with its message

ap = argparse.ArgumentParser(description="ddfenics tutorial: a history problem of your own, cyclic loading")
ap.add_argument("--out", type=Path, default=Path("out/tutorial_cyclic"))
ap.add_argument("--quick", action="store_true", help="coarser mesh (the test)")
args = ap.parse_args()
comm = MPI.COMM_WORLD
rank0 = comm.rank == 0
out = args.out
with exit_on_refusal():      # a new or empty folder, or one ddfenics wrote: never a folder of other files
    prepare_output(out, fresh=False, comm=comm)

# %% [markdown]
# ## The problem: a block with a weaker inclusion, sheared
#
# A unit cube of hexahedra; the cells of the inclusion `|x|, |y| < 1/4, 1/4 < z < 3/4` get
# the tag 2, the others 1 (`dd.tag_cells`). The bottom is clamped, the top is sheared along
# x with `u_y = u_z = 0`. The shear displacement follows a programme of 12 load steps: up
# to the peak in 4, down to 40 % of it in 2 (elastic), back to the peak in 2 and on to 1.3
# times the peak in 4. Step k is the time t = k.

# %%
n = 4 if args.quick else 8
msh, _, facets = create_box(comm, lx=1.0, ly=1.0, lz=1.0, nx=n, ny=n, nz=n)
cells = dd.tag_cells(msh, {2: lambda x: (np.abs(x[0]) < 0.25) & (np.abs(x[1]) < 0.25) & (np.abs(x[2] - 0.5) < 0.25)},
                     default=1)
V = fem.functionspace(msh, ("Lagrange", 1, (3,)))

peak = 3e-3
programme = np.concatenate([np.linspace(0, peak, 5)[1:], [0.7 * peak, 0.4 * peak, 0.7 * peak, peak],
                            np.linspace(peak, 1.3 * peak, 5)[1:]])
times = np.arange(1.0, len(programme) + 1)


def shear(t: float) -> float:
    return float(np.interp(t, np.concatenate([[0.0], times]), np.concatenate([[0.0], programme])))


dirichlet = [dd.Dirichlet(BOTTOM, 0.0), dd.Dirichlet(TOP, shear, component=0),
             dd.Dirichlet(TOP, 0.0, component=1), dd.Dirichlet(TOP, 0.0, component=2)]

# %% [markdown]
# ## Your model, and the FE reference
#
# Any material-point model with the driver's protocol
# (`ddfenics.materials.driver.MaterialModel`: `initial_state(n, stress)` and
# `update(strain, state) -> (stress, tangent, new_state)`, vectorised over points, states
# carrying strain, stress, free energy and dissipation) can be the reference. Here it is
# von Mises plasticity with linear isotropic and kinematic hardening
# (`J2Plasticity`): yield stress 250 outside, 150 in the inclusion.
#
# `dd.ConstitutiveFE` is a Newton FE solver with one model per region: the regions are
# the cell tags `region_tags`. Its `reactions` are the forces of the Dirichlet conditions
# in their order, so `reactions[1]` is the shear force on the top. After every step we
# keep the strain of every Gauss point: the points' strain paths.

# %%
models = [J2Plasticity(yield_stress=250.0, isotropic_hardening=2e3, kinematic_hardening=8e3),
          J2Plasticity(yield_stress=150.0, isotropic_hardening=2e3, kinematic_hardening=8e3)]
fe = dd.ConstitutiveFE(V, models, dirichlet, facet_tags=facets, cell_tags=cells, region_tags=[1, 2])
fe_force, fe_strain, fe_stress = [], [], []
for t in times:
    fe.solve(t)
    fe_force.append(float(fe.reactions[1]))
    fe_strain.append(fe.strain.copy())
    fe_stress.append(fe.stress.copy())

# %% [markdown]
# ## History data
#
# Ideal data: the model's responses along the points' own strain paths, one data path per
# Gauss point, each starting at the initial (unstressed) state. `dd.strain_path_data`
# gives them with the model's exact free energy A and dissipation D. We make two data
# sets per region: all the paths, and a random 30 % of them (a scarce database). Under
# `mpiexec` every rank builds the same data from all ranks' paths, in the global order of
# the points (`global_strain_paths`).
#
# Laboratory data carry strain and stress only. `dd.history_data(paths, C)` makes A the
# energy of the elastic strain C^-1 sigma and D the rest of the work (trapezoidal rule); it
# is exact for a material that stores only elastic energy, and counts the energy of
# hardening as dissipated (here it gives a D above the model's, by the stored hardening
# energy).

# %%
everything, region = global_strain_paths(fe.points, fe_strain)   # all ranks' points, global order


def data(fraction: float) -> list[dd.MaterialDataSet]:
    sets = []
    for r, model in enumerate(models):
        own = everything[region == r]
        n_paths = max(1, round(fraction * len(own)))
        sets.append(dd.strain_path_data(model, own, np.zeros(6), n_paths * (len(times) + 1), seed=r))
    return sets


full = data(1.0)
lab = dd.history_data([(full[1].strain[full[1].path_id == p], full[1].stress[full[1].path_id == p])
                       for p in np.unique(full[1].path_id)[:3]], models[1].elastic_stiffness(6))
hardening_share = float(np.max(lab.dissipation) / np.max(full[1].dissipation[np.isin(full[1].path_id,
                                                                                     np.unique(full[1].path_id)[:3])]))

# %% [markdown]
# ## DD with the defaults
#
# A history-dependent DD problem is a `dd.DDProblem` with `history=dd.Admissibility()`
# (eq. 16-17: only states reachable from each point's current state are admissible) and
# the initial state of every region (data index 0: every path's step 0). `dd.DDSolver`
# with its defaults solves it: the nearest admissible data point and the accelerated update.
# The metric is the elastic stiffness of the outside material.

# %%
metric = dd.Metric(models[0].elastic_stiffness(6))


def solve(sets: list[dd.MaterialDataSet]) -> dict:
    regions = [dd.Region(ds, metric, tag=tag, name=name) for ds, tag, name in zip(sets, (1, 2), ("outside", "inside"))]
    problem = dd.DDProblem(V, regions, dirichlet, facet_tags=facets, cell_tags=cells,
                           history=dd.Admissibility(), initial_state=[0, 0])
    solver = dd.DDSolver(problem)
    force, error, iterations = [], [], 0
    for t, ref in zip(times, fe_stress):
        info = solver.solve_step(t)
        force.append(info.reactions[1])
        error.append(dd.relative_l2_point_error(problem, solver.sig, ref))
        iterations += info.iterations
    return {"force": force, "stress_error": error, "iterations": iterations,
            "data_points": sum(len(ds) for ds in sets),
            "force_error": float(np.max(np.abs(np.subtract(force, fe_force))) / np.max(np.abs(fe_force)))}


runs = {"all paths": solve(full), "30 % of the paths": solve(data(0.3))}

# %% [markdown]
# ## The force-displacement curves
#
# With every point's path in the data, DD reproduces FE at every step (to round-off),
# through the elastic unloading and reloading and past the old peak. With 30 % of the
# paths the force stays within about 1 % of FE's on the coarse mesh of `--quick` (1.2 %,
# `force_error` in summary.json), while the stresses at single Gauss points of the
# inclusion are up to 30 % off during the unloading: the data hold the neighbours' paths,
# not the point's own. (The balance of eq. (16) is checked to 5 % of the dissipation a
# transition involves, so that a point does not unload onto a neighbour's path of higher D;
# checked to 5 % of the energy moved, `dd.Admissibility(scale="transition")`, the force is
# within 0.7 %, but points may dissipate while FE unloads elastically: docs/history.md.)

# %%
summary = {"fe_force": fe_force, "shear": programme.tolist(), "lab_dissipation_over_model": hardening_share,
           "runs": runs}
if rank0:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(np.concatenate([[0], programme]) * 1e3, np.concatenate([[0], fe_force]), "k-", lw=2, label="FE (your model)")
    for (name, run), style in zip(runs.items(), ("o", "s")):
        ax.plot(np.concatenate([[0], programme]) * 1e3, np.concatenate([[0], run["force"]]), style, mfc="none",
                label=f"DD, {name} ({run['data_points']} points)")
    ax.set_xlabel("top shear displacement (1e-3)")
    ax.set_ylabel("shear force on the top")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "force_displacement.png", dpi=120)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    for name, run in runs.items():
        print(f"{name}: {run['data_points']} data points, {run['iterations']} DD iterations, "
              f"largest stress error against FE {max(run['stress_error']):.2e}, force {run['force_error']:.2e}")
