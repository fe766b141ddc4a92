# %% [markdown]
# # Tutorial: a plate with a hole, from a data table
#
# This tutorial solves a problem of your own with ddfenics: your geometry (meshed by your
# own gmsh script), your material data (a CSV table), a data-driven (DD) solve, and a
# conventional finite element (FE) solution to check it against. It ends with what to do
# when the DD iteration stops in a poor *local* minimum.
#
# The problem is the classic quarter of a plate with a circular hole, in plane strain,
# pulled along x by a traction `S` on its right edge (the Kirsch problem). Symmetry gives
# `u_x = 0` on the left edge and `u_y = 0` on the bottom edge; the top edge and the hole are
# free. Units: mm and MPa.
#
# The tutorial is a literate script, like the FEniCSx demos:
# [workflows/tutorial_plate.py](../workflows/tutorial_plate.py) holds the text in comments,
# and docs/tutorial.md is made from it by `scripts/literate.py` (`make docs`). Run it with
#
# ```sh
# .venv/bin/python workflows/tutorial_plate.py --out out/tutorial     # about 30 s
# ```
#
# `--quick` runs a coarser mesh and a smaller data set (the test suite runs that); with
# `mpiexec -n 2` it runs in parallel. Everything it writes goes into `--out`.

# %%
import argparse
import json
import time
from pathlib import Path

import ddfenics as dd  # first: it loads MPI before dolfinx

import gmsh
import numpy as np
from dolfinx import fem, io
from dolfinx.io import gmsh as gmshio
from mpi4py import MPI

from ddfenics.solve.run import prepare_output
from ddfenics.output.runfolder import exit_on_refusal

dd.abort_on_error()   # under mpiexec, an exception on one rank ends every rank, with its message

ap = argparse.ArgumentParser(description="ddfenics tutorial: a plate with a hole from a data table")
ap.add_argument("--out", type=Path, default=Path("out/tutorial"))
ap.add_argument("--quick", action="store_true", help="coarser mesh, smaller data set (the test)")
args = ap.parse_args()
comm = MPI.COMM_WORLD
rank0 = comm.rank == 0
out = args.out
with exit_on_refusal():      # a new or empty folder, or one ddfenics wrote: never a folder of other files
    prepare_output(out, fresh=False, comm=comm)

# %% [markdown]
# ## The mesh: your own gmsh script, with physical groups
#
# A plate `[0, L] x [0, L]` minus a disk of radius `R` at the origin, meshed with
# triangles that are finer at the hole. The *physical groups* are what dolfinx turns into
# tags: one surface group (the cells) and one group per boundary part (the facets). Their
# numbers are ours to choose; the boundary conditions below refer to them.

# %%
L, R, S = 1.0, 0.2, 100.0                  # plate size and hole radius (mm), traction (MPa)
h_hole, h_far = (0.03, 0.1) if args.quick else (0.01, 0.03)
LEFT, BOTTOM, RIGHT, TOP, HOLE = 1, 2, 3, 4, 5
PLATE = 1

gmsh.initialize(interruptible=False)
gmsh.option.setNumber("General.Verbosity", 2)
if rank0:                                   # the model is built on one rank, then distributed
    occ = gmsh.model.occ
    plate, _ = occ.cut([(2, occ.addRectangle(0.0, 0.0, 0.0, L, L))], [(2, occ.addDisk(0.0, 0.0, 0.0, R, R))])
    occ.synchronize()
    for _, curve in gmsh.model.getEntities(1):
        x, y, _ = occ.getCenterOfMass(1, curve)
        group = (LEFT if np.isclose(x, 0.0) else BOTTOM if np.isclose(y, 0.0) else RIGHT if np.isclose(x, L)
                 else TOP if np.isclose(y, L) else HOLE)
        gmsh.model.addPhysicalGroup(1, [curve], group)
    gmsh.model.addPhysicalGroup(2, [plate[0][1]], PLATE)
    # element size: h_hole at the hole, growing to h_far one radius away
    dist = gmsh.model.mesh.field.add("Distance")
    gmsh.model.mesh.field.setNumbers(dist, "CurvesList", gmsh.model.getEntitiesForPhysicalGroup(1, HOLE))
    size = gmsh.model.mesh.field.add("Threshold")
    for name, value in (("InField", dist), ("SizeMin", h_hole), ("SizeMax", h_far), ("DistMin", 0.0),
                        ("DistMax", R)):
        gmsh.model.mesh.field.setNumber(size, name, value)
    gmsh.model.mesh.field.setAsBackgroundMesh(size)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.model.mesh.generate(2)
mesh_data = gmshio.model_to_mesh(gmsh.model, comm, 0, gdim=2)
gmsh.finalize()
mesh, cell_tags, facet_tags = mesh_data.mesh, mesh_data.cell_tags, mesh_data.facet_tags
n_cells = comm.allreduce(mesh.topology.index_map(2).size_local)

# %% [markdown]
# A mesh without physical groups (made by another tool, or by `dolfinx.mesh.create_*`) gets
# its tags from locators instead: a facet takes a tag when all its vertices satisfy the
# tag's function of the coordinates `x` (rows x, y, z). Here both ways give the same tags:

# %%
located = dd.tag_facets(mesh, {LEFT: lambda x: np.isclose(x[0], 0.0), BOTTOM: lambda x: np.isclose(x[1], 0.0),
                               RIGHT: lambda x: np.isclose(x[0], L), TOP: lambda x: np.isclose(x[1], L),
                               HOLE: lambda x: np.isclose(np.hypot(x[0], x[1]), R, atol=1e-6)})
assert np.array_equal(located.indices, facet_tags.indices) and np.array_equal(located.values, facet_tags.values)

# %% [markdown]
# ## The data: a CSV table
#
# The material is known only through strain-stress states, one per row of a table. Ours is
# made here from an isotropic linear law (E = 70 GPa, nu = 0.3) at random strains that
# span what the plate will see (up to about 3.5 times the far-field strain at the hole); with
# data of your own, skip this cell. The table is in **Voigt notation**, as lab data often
# are: engineering shear strain `gamma_xy = 2 eps_xy` and plain shear stress.

# %%
E, NU = 70e3, 0.3
C_true = dd.isotropic_stiffness(E, NU, gdim=2)       # Mandel notation (ddfenics' storage)
n_data = 4000 if args.quick else 20000
table = out / "plate_data.csv"
if rank0:
    rng = np.random.default_rng(0)
    e_far = S / E
    strain = rng.uniform([-1.5 * e_far, -1.5 * e_far, -2.5 * e_far], [4.0 * e_far, 1.5 * e_far, 2.5 * e_far],
                         size=(n_data, 3))
    dd.MaterialDataSet(strain, strain @ C_true).to_table(table, notation="voigt")
comm.barrier()

# %% [markdown]
# Reading it back converts it to Mandel notation (`[xx, yy, sqrt2 xy]` for strain and
# stress alike, in which the metric is a plain SPD matrix). Columns are found by their names
# in the header (`eps_xx, eps_yy, eps_xy, sig_xx, sig_yy, sig_xy`, in any order, or spelled
# `strain_11`, `sigma_12`, ...); a table without a header must have these six columns in
# this order (twelve in 3D). The metric C of the distance (paper eq. 8) is estimated from
# the data; for data from a linear law it is that law's stiffness.

# %%
data = dd.MaterialDataSet.from_table(table, notation="voigt")
metric = dd.metric_from_data(data)
assert np.allclose(metric.C, C_true, rtol=1e-8)

# %% [markdown]
# ## The data-driven problem and its solution
#
# A problem is a displacement space, material regions (here one: all cells, with its data
# set and metric), Dirichlet conditions and loads, referring to the facet tags. A value may
# be a constant or a function of the load factor `t`; the solver's `solve()` runs the one
# load step of a static problem, at t = 1 (the traction is written as a function of `t`
# only so that the ramp in the last section can use it).

# %%
V = fem.functionspace(mesh, ("Lagrange", 1, (2,)))
dirichlet = [dd.Dirichlet(LEFT, 0.0, component=0), dd.Dirichlet(BOTTOM, 0.0, component=1)]
loads = [dd.Traction(RIGHT, lambda t: [S * t, 0.0])]
problem = dd.DDProblem(V, [dd.Region(data, metric)], dirichlet, loads, facet_tags=facet_tags)
solver = dd.DDSolver(problem, seed=0)
t0 = time.perf_counter()
info = solver.solve()
t_dd = time.perf_counter() - t0
if rank0:
    print(f"{n_cells} triangles, {problem.points.n_global} material points, {len(data)} data points: "
          f"DD converged={info.converged} in {info.iterations} iterations ({t_dd:.1f} s), "
          f"global distance {info.global_distance:.4g}")

# %% [markdown]
# The results live on the solver: `solver.u` is the displacement (a dolfinx Function),
# `solver.eps, solver.sig` the mechanical states and `solver.eps_star, solver.sig_star` the
# material states (the data points assigned), as (M, 3) arrays with one row per material
# point (Gauss point) of this rank, at `problem.points.coordinates`.
#
# ## The FE solution to compare with
#
# `LinearElasticFE` solves the same boundary value problem with a linear elastic law, no
# data set needed. Its Gauss points are the DD problem's (same space and mesh), so the
# stresses compare row by row.

# %%
fe = dd.LinearElasticFE(V, C_true, dirichlet, loads, facet_tags=facet_tags)
u_fe, sig_fe = fe.solve()
u_error = dd.relative_l2_displacement_error(solver.u, u_fe)
sig_error = dd.relative_l2_point_error(problem, solver.sig, sig_fe)
# the stress concentration: sig_xx at the Gauss point nearest the top of the hole, (0, R);
# gather_points collects an array of all ranks on rank 0, in a partition-independent order
pts = problem.points
x_all, sig_dd_all, sig_fe_all = (pts.gather_points(a) for a in (pts.coordinates, solver.sig, sig_fe))
if rank0:
    top = np.argmin(np.hypot(x_all[:, 0], x_all[:, 1] - R))
    peak = (float(sig_dd_all[top, 0]), float(sig_fe_all[top, 0]))
    print(f"DD against FE: displacement error {u_error:.4f}, stress error {sig_error:.4f}; "
          f"sig_xx at the hole: DD {peak[0]:.1f}, FE {peak[1]:.1f} MPa (Kirsch, infinite plate: {3 * S:.0f})")

# %% [markdown]
# ## ParaView output and a figure
#
# `ParaViewWriter` writes the DD fields (displacement, cell averages of stress and strain,
# local distance per cell) to XDMF; the FE displacement goes to a file of its own with
# dolfinx's XDMF writer. In ParaView open `dd.xdmf` with the *Xdmf3 Reader S*, colour by
# `stress` (component XX) and apply *Warp By Vector* on `displacement`.

# %%
with dd.ParaViewWriter(out / "dd.xdmf", problem) as pv:
    pv.write(solver, info)
u_fe.name = "displacement"
with io.XDMFFile(comm, str(out / "fe.xdmf"), "w") as f:
    f.write_mesh(mesh)
    f.write_function(u_fe)

# %% [markdown]
# The figure: sig_xx along the symmetry line x = 0 above the hole (Gauss points within
# a few elements of it), DD against FE and against Kirsch's infinite-plate solution
# `S (1 + R^2 / 2y^2 + 3 R^4 / 2y^4)`; and the data with the material states DD picked.

# %%
states = [pts.gather_points(a) for a in (solver.eps_star, solver.sig_star)]
if rank0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = x_all[:, 0] < 1.5 * h_hole
    order = np.argsort(x_all[sel, 1])
    y = x_all[sel, 1][order]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    yy = np.linspace(R, L, 200)
    a1.plot(yy, S * (1 + R**2 / (2 * yy**2) + 3 * R**4 / (2 * yy**4)), "k--", label="Kirsch (infinite plate)")
    a1.plot(y, sig_fe_all[sel, 0][order], ".", color="tab:blue", label="FE")
    a1.plot(y, sig_dd_all[sel, 0][order], "x", color="tab:red", ms=4, label="DD")
    a1.set(xlabel="y (mm), at x ≈ 0", ylabel="sig_xx (MPa)", title="stress concentration")
    a1.legend()
    a2.plot(data.strain[:, 0], data.stress[:, 0], ".", color="0.8", ms=2, label="data")
    a2.plot(states[0][:, 0], states[1][:, 0], ".", color="tab:red", ms=3, label="material states (DD)")
    a2.set(xlabel="eps_xx", ylabel="sig_xx (MPa)", title="data and the states DD picked")
    a2.legend()
    fig.tight_layout()
    fig.savefig(out / "plate.png", dpi=120)

# %% [markdown]
# ![sig_xx above the hole, DD and FE; the data and the material states](figures/tutorial_plate.png)
#
# *The default run: DD follows the FE stress concentration with the scatter of a random
# data set of 20 000 points; the FE solution lies above Kirsch's because the plate is only
# five radii wide.*

# %% [markdown]
# ## Local minima: what to do when DD stops too early
#
# The DD solution minimises the distance between the mechanical states (compatible and in
# equilibrium) and the data (paper eq. 7), over a *discrete* set: the assignment of one data
# point to each material point. The staggered iteration stops at the first assignment that
# no longer changes, a **local** minimum, and which one depends on where it starts and how
# it moves. A converged DD run (`info.converged`) therefore says nothing about how good the
# minimum is. The global distance (`info.global_distance`) says how well the data fit the
# mechanical state; the error of the solution is seen only against a reference, here FE.
# Four remedies are built in; each runs here on the same plate and the same data:
#
# * **one step, not a ramp**: a static problem needs one load step (`solver.solve()`).
#   Ramping the load (here over four steps, t = 0.25 ... 1) starts each step from the
#   previous step's minimum instead of a fresh start.
# * **restarts**: `DDSolver(problem, restarts=n)` solves the step from n random first
#   assignments and keeps the lowest global distance (costs n solves).
# * **the accelerated update**: `DDSolver(problem, update="accelerated")` searches the data
#   from the mechanical state shifted by half the multiplier correction, which moves the
#   assignment further per iteration (`ddfenics.method.accelerated`).
# * **the local convex search**: `DDProblem(..., local_convex=dd.LocalConvex(k=6))`
#   replaces the nearest data point by the nearest convex combination of the k nearest: the
#   material states move continuously, and the iteration stops when they settle
#   (`ddfenics.method.convex`).
#
# `initial="elastic"` (start from the data nearest to the linear elastic solution with the
# metric as stiffness) is measured too.

# %%
norm = np.sqrt(pts.integral(np.einsum("ij,ij->i", fe.eps, sig_fe)))   # energy norm of the FE state


def run(label, make_problem=None, times=(1.0,), **options):
    pb = problem if make_problem is None else make_problem()
    s = dd.DDSolver(pb, seed=0, **options)
    t0 = time.perf_counter()
    for t in times:
        step = s.solve_step(t)
    row = {"variant": label, "iterations": sum(h.iterations for h in s.steps), "converged": step.converged,
           "global_distance": step.global_distance, "relative_distance": step.global_distance / norm,
           "wall_s": time.perf_counter() - t0,
           "displacement_error": dd.relative_l2_displacement_error(s.u, u_fe),
           "stress_error": dd.relative_l2_point_error(pb, s.sig, sig_fe)}
    if rank0:
        print(f"  {label:32s} {row['iterations']:4d} iterations  relative distance {row['relative_distance']:.4f}  "
              f"u error {row['displacement_error']:.4f}  sig error {row['stress_error']:.4f}  "
              f"{row['wall_s']:5.1f} s")
    return row


def convex_problem():
    return dd.DDProblem(V, [dd.Region(data, metric)], dirichlet, loads, facet_tags=facet_tags,
                        local_convex=dd.LocalConvex(k=6))


if rank0:
    print("local minima, on this plate:")
variants = [run("one step (plain)"), run("ramp, 4 steps", times=(0.25, 0.5, 0.75, 1.0)),
            run("initial='elastic'", initial="elastic"), run("restarts=4", restarts=4),
            run("update='accelerated'", update="accelerated"), run("local convex k=6", convex_problem),
            run("local convex k=6 + accelerated", convex_problem, update="accelerated")]

# %% [markdown]
# Measured on this plate at the default size (2 981 triangles, one Gauss point each,
# 20 000 data points), against the FE solution; the relative distance is the global
# distance over the energy norm of the FE state, sqrt(sum_e w_e eps_e . sig_e):
#
# | variant | iterations | relative distance | displacement error | stress error |
# |---|---|---|---|---|
# | one step (plain) | 8 | 0.095 | 0.018 | 0.107 |
# | ramp, 4 steps | 25 (all steps) | 0.093 | 0.102 | 0.056 |
# | `initial="elastic"` | 1 | 0.054 | 0.009 | 0.050 |
# | `restarts=4` | 8 (the start kept) | 0.095 | 0.018 | 0.107 |
# | `update="accelerated"` | 6 | 0.060 | 0.012 | 0.064 |
# | local convex, k = 6 | 26 | 0.0085 | 0.0009 | 0.009 |
# | local convex + accelerated | 13 | 0.0059 | 0.0007 | 0.006 |
#
# What it shows:
#
# * **Ramping made the displacement 5.7 times worse** (0.102 against 0.018) at a slightly
#   *lower* global distance. Its material states lag behind the load: their mean eps_xx is
#   0.90 of the FE strain (1.004 for one step). Each step starts from the previous step's
#   assignment and stops as soon as no point wants to move, so data points that fitted the
#   smaller loads stay. A static problem with history-independent data needs one step.
#   (History-dependent data, paper §2.2, need their load steps; that is another matter.)
# * **The global distance does not rank minima by their error.** A bias shared by all
#   points, as in the ramp, costs little distance; scattered misfits cost more. The
#   distance says how well the data fit the mechanical state, not how close the solution
#   is: where you can, compare with an FE solution of a guessed law (`LinearElasticFE` with
#   the metric), whose error against DD flags a bias.
# * `initial="elastic"` was the best nearest-point start here, because the metric is the
#   data's own stiffness, so the elastic solution is the answer. With a metric that models
#   the data poorly the elastic start can end at a worse point than a random one: compare.
# * `restarts=4` changed nothing worth its fourfold cost: the random starts end at minima of
#   nearly equal distance (0.0950 to 0.0951).
# * The **accelerated update** lowered distance and errors by about 40 % in fewer iterations,
#   at no extra cost. (On the coarse `--quick` plate it lowered the distance but not the
#   displacement error: on small problems these effects are noisy.)
# * The **local convex search** is in another class: 12-20 times smaller errors, since
#   material states between data points are allowed (the answer is no longer a data point
#   per material point). An iteration costs about 15-20 times a plain one here (k
#   neighbours and a small least-squares problem per point); with the accelerated update it
#   needs half the iterations.

# %%
summary = {"cells": n_cells, "material_points": problem.points.n_global, "data_points": len(data),
           "dd": {"iterations": info.iterations, "converged": info.converged,
                  "global_distance": info.global_distance, "displacement_error": u_error,
                  "stress_error": sig_error},
           "variants": variants}
if rank0:
    summary["dd"] |= {"sig_xx_hole": peak[0], "sig_xx_hole_fe": peak[1]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"wrote {out}/summary.json, dd.xdmf, fe.xdmf, plate.png")
