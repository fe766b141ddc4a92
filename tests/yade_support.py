"""Shared set-up of the YADE unit-cell tests: the small sphere cell and its oracle."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from micro_yade import YadeUnitCellOracle

YADE_MARKS = [pytest.mark.yade,
              pytest.mark.skipif(shutil.which("yade") is None, reason="needs the yade executable")]

SPHERE_CELL = {"shape": "spheres", "n_particles": 200, "seed": 3}
TRIAXIAL_MASK = np.array([True, True, False, True, True, True])   # eps_zz controlled, rest stress


def prepared_oracle(cell: dict, workdir: Path) -> YadeUnitCellOracle:
    """A prepared (consolidated) oracle for ``cell`` under ``workdir``; strict: no retries."""
    o = YadeUnitCellOracle(cell, workdir=workdir, timeout=300, retries=0)
    o.prepare()
    return o
