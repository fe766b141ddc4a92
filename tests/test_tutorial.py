"""The tutorials (workflows/tutorial_plate.py, docs/tutorial.md; workflows/tutorial_cyclic.py,
docs/tutorial_cyclic.md) run and show what they say."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(out: Path, *args: str, script: str = "tutorial_plate.py") -> dict:
    p = subprocess.run([sys.executable, str(ROOT / "workflows" / script), "--out", str(out), *args],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def test_tutorial_quick(tmp_path):
    s = _run(tmp_path, "--quick")
    for f in ("plate_data.csv", "dd.xdmf", "dd.h5", "fe.xdmf", "fe.h5"):
        assert (tmp_path / f).stat().st_size > 0, f
    assert (tmp_path / "plate.png").stat().st_size > 20_000
    assert s["dd"]["converged"] and s["dd"]["displacement_error"] < 0.1
    v = {r["variant"]: r for r in s["variants"]}
    assert all(r["converged"] for r in v.values())
    assert v["one step (plain)"]["displacement_error"] == pytest.approx(s["dd"]["displacement_error"], rel=1e-12)
    # what the local-minima section shows: the ramp lags (about 6x the error of one step
    # here), and the local convex search beats every nearest-point variant
    assert v["ramp, 4 steps"]["displacement_error"] > 3 * v["one step (plain)"]["displacement_error"]
    convex = min(r["displacement_error"] for k, r in v.items() if k.startswith("local convex"))
    assert convex < 0.5 * min(r["displacement_error"] for k, r in v.items() if not k.startswith("local convex"))


@pytest.mark.slow
def test_tutorial_default_size_gives_the_numbers_it_quotes(tmp_path):
    """The table of docs/tutorial.md is the default run's (to the digits it shows)."""
    s = _run(tmp_path)
    v = {r["variant"]: r for r in s["variants"]}
    names = {"one step (plain)": "one step (plain)", "ramp, 4 steps": "ramp, 4 steps",
             '`initial="elastic"`': "initial='elastic'", "`restarts=4`": "restarts=4",
             '`update="accelerated"`': "update='accelerated'", "local convex, k = 6": "local convex k=6",
             "local convex + accelerated": "local convex k=6 + accelerated"}
    rows = re.findall(r"^\| (.+?) \| (\d+)[^|]* \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|$",
                      (ROOT / "docs" / "tutorial.md").read_text(), flags=re.MULTILINE)
    assert len(rows) == len(names)
    for label, its, dist, u, sig in rows:
        r = v[names[label]]
        assert int(its) == r["iterations"], label
        for text, value in ((dist, r["relative_distance"]), (u, r["displacement_error"]), (sig, r["stress_error"])):
            digits = len(text.split(".")[1])
            assert abs(float(text) - value) <= 0.6 * 10**-digits, (label, text, value)


def test_cyclic_tutorial_quick(tmp_path):
    """What docs/tutorial_cyclic.md says: with all paths DD is FE to round-off at every step
    (loading, elastic unloading and reloading, past the old peak); with 30 % the force stays
    within 2 % of FE's (1.2 % measured); lab data (dd.history_data) count the hardening energy
    as dissipated."""
    s = _run(tmp_path, "--quick", script="tutorial_cyclic.py")
    assert (tmp_path / "force_displacement.png").stat().st_size > 20_000
    full, scarce = s["runs"]["all paths"], s["runs"]["30 % of the paths"]
    assert max(full["stress_error"]) < 1e-10 and full["force_error"] < 1e-10
    assert scarce["force_error"] < 0.02 and scarce["data_points"] < 0.5 * full["data_points"]
    assert s["lab_dissipation_over_model"] > 1.0
