"""Child of tests/test_import_order.py: import the modules named on the command line in that
order, then write and read a data set (h5py) and an XDMF file (dolfinx, and meshio through
h5py) in this process, and print one JSON line with what was read back."""

import importlib
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
for name in sys.argv[2:]:
    importlib.import_module(name)

import numpy as np  # noqa: E402

import ddfenics as dd  # noqa: E402
from dolfinx import io, mesh  # noqa: E402
from mpi4py import MPI  # noqa: E402

rng = np.random.default_rng(0)
strain, stress = rng.normal(size=(50, 6)), rng.normal(size=(50, 6))
dd.MaterialDataSet(strain, stress).save(out / "data.h5", "sand")
back = dd.load_dataset(out / "data.h5", "sand")

box = mesh.create_unit_cube(MPI.COMM_SELF, 2, 2, 2, mesh.CellType.hexahedron)
with io.XDMFFile(MPI.COMM_SELF, str(out / "box.xdmf"), "w") as f:
    f.write_mesh(box)
with io.XDMFFile(MPI.COMM_SELF, str(out / "box.xdmf"), "r") as f:
    again = f.read_mesh(name="mesh")
import meshio  # noqa: E402

cells = meshio.read(out / "box.xdmf")
print(json.dumps({
    "strain_equal": bool(np.array_equal(back.strain, strain)),
    "stress_equal": bool(np.array_equal(back.stress, stress)),
    "cells_dolfinx": int(again.topology.index_map(3).size_global),
    "points_meshio": int(len(cells.points)),
    "cells_meshio": int(sum(len(c.data) for c in cells.cells)),
}))
