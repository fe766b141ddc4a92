"""micro_yade without YADE: job specs, shared file formats, host-side result checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ddfenics.errors import FormatError
from ddfenics.data.loading_path import LoadingPath
from ddfenics.oracle import Oracle
from ddfenics.data.response import ResponsePath
from micro_yade import DivergenceError, JobError, SpecError, YadeUnitCellOracle, write_job
from micro_yade.cell import pathio
from micro_yade.cell.control import SegmentTargets
from micro_yade.cell.spec import EXIT_CODES, cell_key, normalise_job
from micro_yade.jobs import EXIT_KINDS, check_response, classify, job_paths, read_job, yade_command
from micro_yade.runner import Launch

BASE = {"format": "micro-yade-job", "format_version": 1, "task": "prepare"}


def job(**over):
    d = dict(BASE)
    d.update(over)
    return d


def test_defaults_are_filled_and_valid():
    j = normalise_job(job())
    assert j["cell"]["shape"] == "clumps"
    assert j["cell"]["p0_Pa"] == 1e5
    assert j["control"]["stress_tolerance"] == 0.005
    assert j["units"] == {"stress": "kPa"}
    assert j["files"]["cell"] == "cell.yade.gz"


@pytest.mark.parametrize("over, words", [
    ({"cell": {"shape": "cubes"}}, ["cell.shape", "cubes", "clumps"]),
    ({"cell": {"p0_Pa": -1.0}}, ["cell.p0_Pa", "> 0"]),
    ({"cell": {"n_particles": 10}}, ["cell.n_particles", ">= 20"]),
    ({"cell": {"n_particles": float("nan")}}, ["cell.n_particles", "finite", "nan"]),
    ({"cell": {"seed": float("inf")}}, ["cell.seed", "finite"]),
    ({"task": "run_path"}, ["checksums.cell", "sha256", "preparation"]),
    ({"task": "run_path", "checksums": {"cell": "abc"}}, ["checksums.cell", "64"]),
    ({"checksums": {"nope": "0" * 64}}, ["checksums.nope", "names no file"]),
    ({"cell": {"n_partcles": 300}}, ["unknown key", "n_partcles"]),
    ({"cell": {"void_ratio": 5.0}}, ["cell.void_ratio", "<= 2"]),
    ({"cell": {"friction": "high"}}, ["cell.friction", "number"]),
    ({"cell": {"p0_Pa": 1e7}}, ["cell.p0_Pa", "1 %"]),
    ({"cell": {"psd": {"diameters_m": [3e-4, 2e-4], "passing": [0, 1]}}},
     ["cell.psd.diameters_m", "increasing"]),
    ({"cell": {"psd": {"diameters_m": [2e-4, 3e-4], "passing": [0, 0.9]}}},
     ["cell.psd.passing", "0 to 1"]),
    ({"cell": {"clump_templates": [{"fraction": 0.5, "radii": [1, 1],
                                    "positions": [[0, 0, 0], [1, 0, 0]]}]}},
     ["clump_templates", "sum to 1"]),
    ({"control": {"stress_tolerance": 0.0}}, ["control.stress_tolerance", ">="]),
    ({"control": {"inertial_number": 1.0}}, ["control.inertial_number", "<= 0.1"]),
    ({"units": {"stress": "psi"}}, ["units.stress", "psi", "kPa"]),
    ({"task": "explode"}, ["task", "explode"]),
    ({"format_version": 2}, ["format_version", "2"]),
    ({"extra": 1}, ["unknown key", "extra"]),
])
def test_bad_specs_are_rejected_with_clear_messages(over, words):
    with pytest.raises(SpecError) as exc:
        normalise_job(job(**over))
    msg = str(exc.value)
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"


def test_write_job_writes_nothing_for_a_bad_spec(tmp_path):
    with pytest.raises(SpecError):
        write_job(tmp_path / "j", "prepare", {"shape": "cubes"})
    assert not (tmp_path / "j").exists()
    with pytest.raises(SpecError, match="loading path"):
        write_job(tmp_path / "k", "run_path", {"shape": "spheres"})


def test_oracle_rejects_a_bad_cell_at_construction(tmp_path):
    with pytest.raises(SpecError, match="cell.young_Pa"):
        YadeUnitCellOracle({"young_Pa": 0.0}, workdir=tmp_path)
    with pytest.raises(SpecError, match="units.stress"):
        YadeUnitCellOracle({}, workdir=tmp_path, stress_unit="bar")
    with pytest.raises(SpecError, match="level-set cell needs >= 150"):
        YadeUnitCellOracle({"shape": "level_sets", "n_particles": 100}, workdir=tmp_path)
    assert not list(tmp_path.iterdir())                          # nothing written


def test_oracle_satisfies_the_protocol(tmp_path):
    o = YadeUnitCellOracle({"shape": "spheres", "n_particles": 100}, workdir=tmp_path)
    assert isinstance(o, Oracle)
    assert o.key in o.name and "spheres" in o.name


def test_cell_key_is_a_function_of_the_normalised_spec():
    assert cell_key({}) == cell_key({"shape": "clumps"})          # default made explicit
    assert cell_key({"seed": 1}) != cell_key({"seed": 2})


def test_job_file_roundtrip_and_command(tmp_path):
    p = LoadingPath(np.full((3, 6), 0.001), np.zeros(6, bool))
    f = write_job(tmp_path, "run_path", {"shape": "spheres"}, {"inertial_number": 5e-4},
                  "MPa", loading_path=p, cell_sha256="0" * 64)
    spec = read_job(f)
    assert spec["control"]["inertial_number"] == 5e-4 and spec["units"]["stress"] == "MPa"
    assert (tmp_path / "path.json").exists()
    cmd = yade_command(f)
    assert cmd[1:6] == ["-j1", "-n", "-x", "-L", "micro_yade.cell.noremote"]


def test_cell_side_path_reader_agrees_with_ddfenics(tmp_path):
    rng = np.random.default_rng(0)
    inc = rng.normal(size=(7, 6))
    mask = rng.random((7, 6)) < 0.5
    LoadingPath(inc, mask, metadata={"cluster": 3}).save(tmp_path / "p.json")
    p = pathio.read_loading_path(tmp_path / "p.json")
    assert np.array_equal(p.increments, inc) and np.array_equal(p.stress_controlled, mask)
    assert p.metadata == {"cluster": 3}


@pytest.mark.parametrize("edit, words", [
    (lambda d: d.update(notation="voigt"), ["notation", "voigt"]),
    (lambda d: d.update(format_version=9), ["format_version"]),
    (lambda d: d.update(increments=[[1, 2]]), ["shape"]),
    (lambda d: d.update(stress_controlled=[[2] * 6]), ["booleans"]),
    (lambda d: d.pop("increments"), ["missing", "increments"]),
])
def test_cell_side_path_reader_rejects_bad_files(tmp_path, edit, words):
    d = LoadingPath(np.zeros((1, 6)), np.zeros(6, bool)).to_dict()
    edit(d)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(d))
    with pytest.raises(pathio.PathError) as exc:
        pathio.read_loading_path(f)
    assert str(f) in str(exc.value)
    for w in words:
        assert w in str(exc.value)


def _response_arrays(n=5):
    t = np.linspace(0, 1, n)
    eps = np.outer(t, [0.01, 0, -0.02, 0, 0, 0])
    sig = np.outer(1 + t, [-100, -100, -150, 0, 0, 0])
    return eps, sig, {"free_energy": 0.1 + 0.01 * t, "dissipation": t,
                      "kinetic_energy": 1e-6 * np.ones(n)}


def test_cell_side_response_writer_is_read_by_the_host(tmp_path):
    eps, sig, arrays = _response_arrays()
    meta = {"diagnostics": {"energy_residual": [0.0, 1e-4, 2e-4, 1e-4, 0.0]}}
    pathio.write_response(tmp_path / "r.npz", eps, sig, meta, **arrays)
    r = ResponsePath.load(tmp_path / "r.npz")
    assert np.array_equal(r.strain, eps) and np.array_equal(r.stress, sig)
    assert np.array_equal(r.diagnostics["kinetic_energy"], arrays["kinetic_energy"])
    check_response(r, normalise_job(BASE)["control"], "r.npz")     # passes


def test_host_checks_detect_divergence_and_unclosed_balance(tmp_path):
    control = normalise_job(BASE)["control"]
    eps, sig, arrays = _response_arrays()
    arrays["kinetic_energy"] = np.array([0, 0, 0, 5.0, 1e3])       # > stored energy
    pathio.write_response(tmp_path / "k.npz", eps, sig, {}, **arrays)
    with pytest.raises(DivergenceError, match="kinetic energy"):
        check_response(ResponsePath.load(tmp_path / "k.npz"), control, "k.npz")
    eps, sig, arrays = _response_arrays()
    pathio.write_response(tmp_path / "b.npz", eps, sig,
                          {"diagnostics": {"energy_residual": [0, 0.02, 0, 0, 0]}}, **arrays)
    with pytest.raises(JobError) as exc:
        check_response(ResponsePath.load(tmp_path / "b.npz"), control, "b.npz")
    assert exc.value.kind == "energy_balance"
    sig[3, 2] = np.nan
    pathio.write_response(tmp_path / "n.npz", eps, sig, {}, **arrays)
    with pytest.raises(FormatError, match="NaN"):
        ResponsePath.load(tmp_path / "n.npz")


def test_job_errors_survive_pickling():
    import pickle
    e = JobError("boom", "killed", "/x/job.json", -9, "tail", 2)
    f = pickle.loads(pickle.dumps(e))
    assert (f.kind, f.returncode, f.stderr_tail, f.attempts) == ("killed", -9, "tail", 2)
    assert "signal" not in str(f) and "boom" in str(f) and "tail" in str(f)


def test_mixed_control_targets_are_cumulative_within_a_segment():
    """docs/formats.md: target[k, i] = x[s, i] + sum_{j=s..k} increments[j, i], with x the
    achieved stress or strain at row s, the start of the segment (values by hand)."""
    inc = np.array([[1.0, 10.0], [2.0, 20.0], [4.0, 40.0]])
    mask = np.array([[False, True], [False, True], [True, True]])   # component 0 switches at k = 2
    t = SegmentTargets(inc, mask)
    assert t.starts.tolist() == [[0, 0], [0, 0], [2, 0]]
    strain = np.array([[0.5, 0.0], [1.4, 0.0], [3.6, 0.0]])        # achieved rows 0..2 (off target)
    stress = np.array([[-1.0, -100.0], [0.0, -91.0], [7.0, -69.0]])
    assert t.target(0, strain, stress).tolist() == [0.5 + 1.0, -100.0 + 10.0]
    assert t.target(1, strain, stress).tolist() == [0.5 + 3.0, -100.0 + 30.0]     # not 1.4 + 2.0
    assert t.target(2, strain, stress).tolist() == [7.0 + 4.0, -100.0 + 70.0]     # stress at row 2
    assert t.new_segment(2).tolist() == [True, False]
    # lists of rows (the unit cell's recorder) and the host's LoadingPath give the same targets
    assert t.target(2, strain.tolist(), stress.tolist()).tolist() == [11.0, -30.0]
    pad = lambda a: np.pad(a, ((0, 0), (0, 1)))                     # a 3-component path
    host = LoadingPath(pad(inc), pad(mask)).targets()
    assert host.target(1, pad(strain), pad(stress)).tolist() == [3.5, -70.0, 0.0]


def _finished_run_path_job(folder, stress):
    """A run_path job folder as YADE leaves it after an 'ok' exit, with the given stress rows."""
    job = write_job(folder, "run_path", {"shape": "spheres"}, loading_path=LoadingPath(np.full((2, 6), 1e-3),
                    np.zeros(6, bool)), cell_sha256="0" * 64)
    spec = read_job(job)
    paths = job_paths(job, spec)
    strain = np.zeros((3, 6))
    pathio.write_response(str(paths["response"]), strain, stress, {"status": "ok"},
                          free_energy=np.zeros(3), dissipation=np.zeros(3))
    paths["status"].write_text(json.dumps({"status": "ok", "kind": "ok"}))
    return job, spec, paths


@pytest.mark.parametrize("folder", ["plain", "NaN_in_the_name"])
def test_a_response_with_nan_is_a_divergence_and_a_name_is_not(tmp_path, folder):
    """The kind comes from the error's type, not its text: a NaN row is 'diverged' (retried
    with half the time step); a job folder named 'NaN...' with a bad shape is not."""
    stress = np.full((3, 6), -100.0)
    stress[2, 1] = np.nan
    job, spec, paths = _finished_run_path_job(tmp_path / folder, stress)
    res = classify(job, spec, paths, Launch(0, False, 1.0, ""), 1)
    assert isinstance(res.error, DivergenceError) and res.error.kind == "diverged"
    job, spec, paths = _finished_run_path_job(tmp_path / folder / "other", np.full((3, 6), -100.0))
    np.savez(paths["response"], **(dict(np.load(paths["response"])) | {"free_energy": np.zeros(2)}))
    res = classify(job, spec, paths, Launch(0, False, 1.0, ""), 1)
    assert res.error.kind == "invalid_result" and not isinstance(res.error, DivergenceError)


def test_exit_codes_are_read_back_as_the_job_wrote_them():
    """One table (micro_yade.cell.spec.EXIT_CODES) for the cell's exit and the host's reading."""
    assert EXIT_CODES["ok"] == 0 and len(set(EXIT_CODES.values())) == len(EXIT_CODES)
    assert {EXIT_CODES[kind]: kind for kind in EXIT_KINDS.values()} == EXIT_KINDS
    assert set(EXIT_KINDS.values()) == set(EXIT_CODES) - {"ok"}
