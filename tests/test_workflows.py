"""The case scripts run end to end and write what they promise (small settings)."""

import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image as mpimg

from ddfenics.output.results import DDResults

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *args: str, timeout: int = 600, returncode: int = 0) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, str(ROOT / "workflows" / script), *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
    assert p.returncode == returncode, p.stdout[-2000:] + p.stderr[-3000:]
    return p


def test_elastic_cylinder_workflow(tmp_path):
    out = tmp_path / "el"
    _run("elastic_cylinder.py", "--quick", "--iterations", "2", "--max-baseline-size", "2000",
         "--consistency-sample", "0", "--out", str(out))   # the check: the homogeneous case below
    summary = json.loads((out / "summary.json").read_text())
    its = summary["iterations"]
    assert len(its) == 2
    keys = {"iteration", "database_size", "global_distance", "median_local_distance", "n_poorly_covered",
            "n_clusters", "displacement_error", "stress_error", "wall_time_s", "baselines"}
    assert keys <= set(its[0])
    assert {"random", "grid"} == set(its[0]["baselines"])
    assert its[-1]["database_size"] > its[0]["database_size"]
    eff = summary["data_efficiency"]
    assert eff["target_displacement_error"] == its[-1]["displacement_error"]
    assert max(r["database_size"] for r in eff["random"]) <= 2000 and eff["random"]   # --max-baseline-size
    for fig in ("fig5_initial_data", "fig6_datasets", "fig7a_distances", "fig7b_global_distance",
                "response_stress", "response_volumetric", "error_vs_size"):
        _figure(out / f"{fig}.png")
    _paraview_matches_results(out / "iterations/001")
    assert summary["options"]["caller"]["control"] == "zz" and summary["options"]["caller"]["radius_factor"] == 0.3
    # resuming a finished run does not redo it, and rebuilds a summary.json damaged by a crash
    (out / "summary.json").write_text((out / "summary.json").read_text()[:500])
    _run("elastic_cylinder.py", "--quick", "--iterations", "2", "--out", str(out))
    assert json.loads((out / "summary.json").read_text())["iterations"] == its
    # a resume with options that change the results is refused, with the differences
    p = _run("elastic_cylinder.py", "--quick", "--iterations", "2", "--out", str(out), "--control", "all",
             "--radius-factor", "0.05", returncode=1)
    assert 'caller.control: recorded "zz", now "all"' in p.stderr
    assert "caller.radius_factor: recorded 0.3, now 0.05" in p.stderr and "Traceback" not in p.stderr


def test_quickstart(tmp_path):
    """The results file holds the six load steps the script printed, every material state a
    point of its data set; the ParaView file holds the four fields at those six times."""
    p = _run("quickstart.py", "--out", str(tmp_path / "qs"), "--points", "2000")
    res = DDResults(tmp_path / "qs/results.h5")
    assert res.complete and np.allclose(res.t, [1.0, 1.2, 1.4, 1.6, 1.8, 2.0]) and res.converged.all()
    printed = [float(m) for m in re.findall(r"global distance=(\S+)", p.stdout)]
    assert np.allclose(res.global_distance, printed, rtol=1e-3) and len(printed) == 6
    strain = np.random.default_rng(0).uniform(-0.2, 0.05, size=(2000, 6))   # the script's data set
    assert np.array_equal(res.field("eps_star"), strain[res.field("index")])
    xdmf = ET.parse(tmp_path / "qs/paraview.xdmf").getroot()
    names = [a.get("Name") for a in xdmf.iter("Attribute")]
    assert {n: names.count(n) for n in set(names)} == {"region": 1, "displacement": 6, "local_distance": 6,
                                                        "stress": 6, "strain": 6}
    times = sorted({float(t.get("Value")) for t in xdmf.iter("Time")})
    assert np.allclose(times, [0.0, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0])


def _paraview_matches_results(folder: Path) -> None:
    """The ParaView file of a DD run holds the displacement at every step of its results file."""
    res = DDResults(folder / "results.h5")
    xdmf = ET.parse(folder / "paraview.xdmf").getroot()
    assert [a.get("Name") for a in xdmf.iter("Attribute")].count("displacement") == res.n_steps > 0


def _figure(path: Path) -> np.ndarray:
    """A written figure: a PNG of a plot (not blank), as an array."""
    img = mpimg.imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) > 200 and img[..., :3].std() > 0.01, path
    return img


def _records(out):
    return json.loads((out / "summary.json").read_text())["iterations"]


def test_inelastic_cylinder_homogeneous_validation_1(tmp_path):
    """The DD response converges to the oracle's own triaxial response (observed: response
    error 0.12 -> 0.009, volumetric 1.2 -> 0.09, global distance 23 -> 1.1 in 3 iterations)."""
    out = tmp_path / "hom"
    _run("inelastic_cylinder.py", "--quick", "--case", "homogeneous", "--iterations", "3", "--out", str(out))
    rec = _records(out)
    assert rec[-1]["response_error"] < rec[0]["response_error"] / 5
    assert rec[-1]["volumetric_error"] < rec[0]["volumetric_error"] / 5
    assert rec[-1]["global_distance"] < rec[0]["global_distance"] / 10
    # the consistency check of every iteration (the oracle along the DD paths) falls with them
    ec = [r["consistency_error"] for r in rec]
    print("consistency error", ec)
    assert rec[0]["consistency_experiments"] >= 4 and ec[-1] < ec[0] / 5, ec
    figs = {fig: _figure(out / f"{fig}.png") for fig in (
        "fig10_clustered_paths", "fig11_mechanical_response_stress_ratio", "fig11_mechanical_response_volumetric_strain",
        "fig12_material_response_stress_ratio", "fig12_material_response_volumetric_strain", "fig13a_path_distances",
        "fig13b_global_distance", "fig8b_localisation")}
    assert not np.array_equal(figs["fig11_mechanical_response_stress_ratio"],
                              figs["fig12_material_response_stress_ratio"])


@pytest.mark.slow   # 19 s (make test-all); the homogeneous validation runs the same workflow in make test
def test_inelastic_cylinder_band_validation_2(tmp_path):
    """Two regions, direct FE reference (observed over 3 iterations: response error 0.14 ->
    0.022, volumetric 1.22 -> 0.063, global distance 23 -> 1.3)."""
    out = tmp_path / "band"
    _run("inelastic_cylinder.py", "--quick", "--iterations", "3", "--out", str(out))
    rec = _records(out)
    assert {"database_size", "global_distance", "response_error", "displacement_error", "stress_error"} <= set(rec[0])
    assert set(rec[0]["dataset_sizes"]) == {"inside", "outside"}
    assert rec[-1]["response_error"] < rec[0]["response_error"] / 4
    assert rec[-1]["volumetric_error"] < rec[0]["volumetric_error"] / 4
    assert rec[-1]["global_distance"] < rec[0]["global_distance"] / 5


def test_sand_cylinder_void_ratio_option():
    """``--void-ratio REGION=E``: parsed for the case's regions, bad input named."""
    from support import workflow_module
    wf = workflow_module("sand_cylinder")
    assert wf.parse_void_ratios(["inside=0.5", "outside=0.45"], ["outside", "inside"]) == {"inside": 0.5, "outside": 0.45}
    with pytest.raises(SystemExit, match="no region 'inside'"):
        wf.parse_void_ratios(["inside=0.5"], ["outside"])
    with pytest.raises(SystemExit, match="REGION=E"):
        wf.parse_void_ratios(["inside"], ["outside", "inside"])
    with pytest.raises(SystemExit, match=r"\[0.2, 2\]"):
        wf.parse_void_ratios(["inside=5"], ["outside", "inside"])


@pytest.mark.parametrize("name", ["sand_cylinder", "inelastic_cylinder"])
def test_control_change_option(name):
    """``--control-change ITER:REGION=COMPONENTS`` gives each region its ControlRule; bad input
    is a SystemExit naming the item (the parsing itself: tests/test_sampling.py)."""
    import argparse

    from support import workflow_module
    wf = workflow_module(name)
    args = argparse.Namespace(control_outside="zz", control_inside="xz", control_change=["2:inside=all"], case="band")
    rules = wf.control_rules(args, ["outside", "inside"])
    assert rules["outside"].components(5) == "zz" and rules["inside"].components(1) == "xz"
    assert rules["inside"].components(2) == "all"
    for bad in (["2:inside=qq"], ["2:band=all"], ["two:inside=all"]):
        with pytest.raises(SystemExit, match=bad[0]):
            wf.control_rules(argparse.Namespace(**(vars(args) | {"control_change": bad})), ["outside", "inside"])


@pytest.mark.yade
@pytest.mark.slow   # 2 min (make test-all); make test closes the loop with one YADE cell and one
                    # experiment: test_workflow_sand.py
def test_sand_cylinder_smoke(tmp_path):
    """The §4.2 loop closed with YADE unit cells, CI size: two cells, their initial histories,
    one expansion by unit-cell jobs, every promised output. The expansion lowers the global
    distance of the first load step, where every point may still take any of the new paths
    (all start at the consolidated state). At this size (26 -> 40 points per region) the
    final step's distance is not a reliable measure of the expansion: on one machine kind it
    fell, on another it rose (0.585 -> 0.654; with --update accelerated 0.779 -> 0.587, and
    with --interpolation 8 as well 0.592 -> 0.643), while the first step's fell in all three
    (0.230 -> 0.138, 0.284 -> 0.202, 0.0216 -> 0.0094). Whether the final step's distance
    falls over the restricted iterations at the default size is issue 12, item 4."""
    import shutil as _sh
    if _sh.which("yade") is None:
        pytest.skip("needs the yade executable")
    out = tmp_path / "sand"
    _run("sand_cylinder.py", "--smoke", "--out", str(out), timeout=1500)
    summary = json.loads((out / "summary.json").read_text())
    rec = summary["iterations"]
    assert len(rec) == 2
    for key in ("database_size", "global_distance", "n_clusters", "unit_cell_jobs", "wall_time_s",
                "mechanical_response", "material_response"):
        assert key in rec[0]
    assert rec[0]["unit_cell_jobs"] > 0 and rec[1]["database_size"] > rec[0]["database_size"]
    assert set(rec[0]["dataset_sizes"]) == {"inside", "outside"}
    ratio = rec[-1]["localisation_ratio_dd_per_step"]
    assert len(ratio) == 6 and rec[-1]["localisation_ratio_dd"] == ratio[-1] > 0.0
    assert rec[1]["global_distance_per_step"][0] < rec[0]["global_distance_per_step"][0]
    for fig in ("fig8b_localisation", "fig10_clustered_paths", "fig11_mechanical_response_stress_ratio",
                "fig12_material_response_volumetric_strain", "fig13a_path_distances", "fig13b_global_distance",
                "calibration_outside", "calibration_inside"):
        _figure(out / f"{fig}.png")
    _paraview_matches_results(out / "iterations/001")
    # the unit-cell responses of the expansion were kept
    assert list((out / "iterations/000/responses").glob("*.npz"))


@pytest.mark.slow
def test_inelastic_cylinder_localise_records_both_ratios(tmp_path):
    """``--case localise``: the FE reference localises (ratio 3.51 at the end, --quick), the DD
    solution of the initial data localises too (measured 2.31; 1.00 without the plane-strain
    history), every record holds the FE and DD band/outside ratios and the response error,
    Fig. 8b for both. After the 6 iterations of --quick (the band's experiments control eps_zz
    and eps_yy) the DD ratio at the end is within 10 % of FE's (measured 3.38) and the response
    error at most 0.03 (measured 0.0243; 0.027-0.034 with smaller simplex ridges,
    docs/history.md): the bars of the convergence issue, item 3."""
    out = tmp_path / "loc"
    _run("inelastic_cylinder.py", "--quick", "--case", "localise", "--out", str(out))
    summary = json.loads((out / "summary.json").read_text())
    rec = summary["iterations"]
    assert {"localisation_ratio_fe", "localisation_ratio_dd", "localisation_ratio_dd_per_step",
            "response_error"} <= set(rec[0])
    fe = summary["reference"]["localisation_ratio_fe_per_step"]
    assert len(fe) == 10 and fe[-1] == rec[0]["localisation_ratio_fe"] >= 2.0
    assert len(rec[0]["localisation_ratio_dd_per_step"]) == 10 and rec[0]["localisation_ratio_dd"] >= 2.0
    assert summary["materials"]["inside"]["softening_strain"] == 0.15
    assert summary["options"]["caller"]["control_inside"] == "zz,yy"
    last = rec[-1]
    assert len(rec) == 6 and abs(last["localisation_ratio_dd"] / last["localisation_ratio_fe"] - 1) <= 0.10, last
    assert last["response_error"] <= 0.03, last["response_error"]
    for fig in ("fig8b_localisation", "fig8b_localisation_fe"):
        assert (out / f"{fig}.png").stat().st_size > 10_000


def test_inelastic_cylinder_with_a_model_of_ones_own(tmp_path):
    """Issue 36, item 7: the band workflow's Python entry point with J2 plasticity (not
    Drucker-Prager) as each region's oracle (ModelOracle) and FE reference: the loop runs,
    records the J2 oracles, and improves the response (measured over 2 iterations: response
    error 0.35 -> 0.0031). (A resume with another model is refused: tests/test_sampling.py.)"""
    script = (
        "import sys, ddfenics\n"
        "sys.path.insert(0, 'tests')\n"
        "from support import workflow_module\n"
        "from ddfenics.materials import J2Plasticity\n"
        "wf = workflow_module('inelastic_cylinder')\n"
        "j2 = {'outside': J2Plasticity(E=6e4, yield_stress=150.0, isotropic_hardening=2e3, kinematic_hardening=2e3),\n"
        "      'inside': J2Plasticity(E=6e4, yield_stress=100.0, isotropic_hardening=2e3, kinematic_hardening=2e3)}\n"
        "wf.run_cli(lambda: wf.main(sys.argv[2:], j2))\n")
    out = tmp_path / "j2"
    p = subprocess.run([sys.executable, "-c", script, "j2", "--quick", "--iterations", "2", "--consistency-sample", "0",
                        "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    rec = _records(out)
    assert rec[-1]["response_error"] < rec[0]["response_error"] / 10
    options = json.loads((out / "run_options.json").read_text())
    assert "j2_plasticity" in json.dumps(options) and "drucker_prager" not in json.dumps(options)
