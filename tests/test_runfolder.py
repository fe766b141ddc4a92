"""Output folders: only a folder ddfenics made is written into or deleted (--fresh); a resume
with changed options is refused; every JSON record is replaced atomically."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ddfenics.data.atomic import write_json
from ddfenics.errors import RunFolderError
from ddfenics.output.runfolder import LOCK, MARKER, OPTIONS_FILE, check_options, claim, differences, options_of

ROOT = Path(__file__).resolve().parents[1]


def _foreign(tmp_path):
    d = tmp_path / "thesis"
    (d / "sub").mkdir(parents=True)
    (d / "thesis.tex").write_text("\\documentclass{book}")
    (d / "sub" / "fig.pdf").write_bytes(b"%PDF")
    return d


@pytest.mark.parametrize("fresh", [True, False])
def test_a_folder_of_other_files_is_neither_deleted_nor_written_into(tmp_path, fresh):
    """Before: --fresh deleted whatever --out named (a thesis.tex and a sub/ in the audit)."""
    d = _foreign(tmp_path)
    with pytest.raises(RunFolderError, match=rf"{d} holds files that ddfenics did not write .*{MARKER}"):
        claim(d, fresh=fresh)
    assert sorted(p.name for p in d.rglob("*")) == ["fig.pdf", "sub", "thesis.tex"]


def test_fresh_empties_a_folder_ddfenics_made(tmp_path):
    out = claim(tmp_path / "run")
    assert (out / MARKER).exists()
    (out / "iterations" / "000").mkdir(parents=True)
    (out / "summary.json").write_text("{}")
    claim(out)                                       # a resume keeps everything
    assert (out / "summary.json").exists()
    claim(out, fresh=True)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, LOCK]
    link = tmp_path / "link"
    link.symlink_to(out)
    (out / "x").write_text("1")
    claim(link, fresh=True)                          # through a link: the target is emptied, the link kept
    assert link.is_symlink() and sorted(p.name for p in out.iterdir()) == [MARKER, LOCK]


def test_empty_folder_is_adopted_and_a_file_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    assert (claim(tmp_path / "empty", fresh=True) / MARKER).exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunFolderError, match="is not a folder"):
        claim(tmp_path / "file")


def test_workflow_refuses_fresh_on_a_foreign_folder(tmp_path):
    d = _foreign(tmp_path)
    p = subprocess.run([sys.executable, str(ROOT / "workflows" / "elastic_cylinder.py"), "--fresh", "--out", str(d)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 1 and "error:" in p.stderr and "refusing to delete it (--fresh)" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    assert (d / "thesis.tex").exists() and (d / "sub" / "fig.pdf").exists()


#: every script that writes an output folder, with its option naming the folder
SCRIPTS = {"workflows/quickstart.py": "--out", "workflows/tutorial_plate.py": "--out",
           "workflows/tutorial_cyclic.py": "--out",
           "workflows/calibrate_unit_cell.py": "--out", "workflows/elastic_cylinder.py": "--out",
           "workflows/inelastic_cylinder.py": "--out", "workflows/sand_cylinder.py": "--out",
           "bench/cell_scatter.py": "--plot", "scripts/build_docs.py": "--out"}


def _snapshot(folder: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(folder)): None if p.is_dir() else p.read_bytes() for p in folder.rglob("*")}


#: the scripts the default suite tries (every one of SCRIPTS: make test-all)
QUICK_SCRIPTS = ("workflows/quickstart.py", "workflows/inelastic_cylinder.py")


@pytest.mark.parametrize("scripts", [pytest.param(QUICK_SCRIPTS, id="two"),
                                     pytest.param(tuple(SCRIPTS), id="all", marks=pytest.mark.slow)])
def test_every_script_refuses_a_folder_of_other_files(tmp_path, scripts):
    """One rule for every script that writes an output folder (before: quickstart.py overwrote a
    foreign folder's results.h5 and added ParaView files, tutorial_plate.py its summary.json and
    plate.png, calibrate_unit_cell.py had no check): a folder of other files is refused at once,
    with the message and no traceback, and left as it was. Every script in make test-all, two
    in the default suite (each run costs an interpreter with dolfinx: 40 s for all of them)."""
    assert set(SCRIPTS) >= {f"workflows/{p.name}" for p in (ROOT / "workflows").glob("*.py")}
    runs = {}
    for script in scripts:
        option = SCRIPTS[script]
        d = _foreign(tmp_path / Path(script).stem)
        (d / "results.h5").write_bytes(b"my own results")
        (d / "summary.json").write_text('{"mine": true}')
        runs[script] = d, _snapshot(d), subprocess.Popen(
            [sys.executable, str(ROOT / script), option, str(d)], cwd=ROOT, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, env=os.environ | {"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"})
    for script, (d, before, p) in runs.items():
        _, err = p.communicate(timeout=300)
        assert p.returncode == 1 and f"error: {d} holds files that ddfenics did not write" in err, (script, err)
        assert "Traceback" not in err, (script, err)
        assert _snapshot(d) == before, script


def test_a_dangling_link_is_refused_with_its_target(tmp_path):
    """Before: a raw FileExistsError from mkdir."""
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "gone")
    with pytest.raises(RunFolderError, match=rf"^{link} is a symbolic link to {tmp_path / 'gone'}, which does not "
                                             r"exist: create the folder it points to, or choose another --out$"):
        claim(link)
    p = subprocess.run([sys.executable, str(ROOT / "workflows" / "quickstart.py"), "--out", str(link)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300, env=os.environ | {"PYTHONPATH": str(ROOT)})
    assert p.returncode == 1 and "is a symbolic link to" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert link.is_symlink() and not link.exists()


_MPI_FRESH = """
import sys, ddfenics
from mpi4py import MPI
from ddfenics.errors import RunFolderError
from ddfenics.solve.run import prepare_output
try:
    prepare_output(sys.argv[1], True)
except RunFolderError as exc:
    open(f"{sys.argv[2]}/rank{MPI.COMM_WORLD.rank}", "w").write("refused")
"""


@pytest.mark.mpi
def test_refusal_reaches_every_rank(tmp_path):
    """Rank 0 checks the folder; the others must raise too, not wait for it."""
    mpiexec = Path(sys.executable).parent / "mpiexec"
    if not mpiexec.exists():
        pytest.skip("mpiexec of the mpich wheel not found")
    d = _foreign(tmp_path)
    p = subprocess.run([str(mpiexec), "-n", "2", sys.executable, "-c", _MPI_FRESH, str(d), str(tmp_path)],
                       capture_output=True, text=True, timeout=120, env=os.environ | {"PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, p.stderr
    assert [(tmp_path / f"rank{r}").read_text() for r in (0, 1)] == ["refused", "refused"]
    assert (d / "thesis.tex").exists()


def test_options_are_recorded_then_checked(tmp_path):
    opts = {"control": "zz", "radius_factor": 0.3, "sampling": {"max_iterations": 6, "metric": [[1.0, 0.5]]}}
    assert check_options(tmp_path, opts, first_run=True) == opts
    assert json.loads((tmp_path / OPTIONS_FILE).read_text())["options"] == opts
    assert check_options(tmp_path, json.loads(json.dumps(opts)), first_run=False) == opts
    changed = opts | {"control": "all", "radius_factor": 0.05}
    with pytest.raises(RunFolderError, match=r"refusing to resume with options that change the results .*"
                                             r"control: recorded \"zz\", now \"all\"; radius_factor: recorded 0.3, "
                                             r"now 0.05\. Resume with the recorded options"):
        check_options(tmp_path, changed, first_run=False)
    # nothing computed yet: the new options replace the record
    assert check_options(tmp_path, changed, first_run=True) == changed


def test_an_added_option_at_its_old_value_still_resumes_an_older_folder(tmp_path):
    """options_of(..., added=...): a folder recorded before an option existed resumes with the
    option at the value that gives what the older run did, and refuses any other value."""
    import argparse

    check_options(tmp_path, {"control": "zz"}, first_run=True)          # an older run's record
    added = {"moved_fraction": 0.0}
    same = options_of(argparse.Namespace(control="zz", moved_fraction=0.0, out="x"), added=added)
    assert same == {"control": "zz"} and check_options(tmp_path, same, first_run=False) == same
    other = options_of(argparse.Namespace(control="zz", moved_fraction=1e-3, out="x"), added=added)
    with pytest.raises(RunFolderError, match=r"moved_fraction: not recorded, now 0\.001"):
        check_options(tmp_path, other, first_run=False)


def test_differences_are_listed_by_key():
    a = {"x": 1, "y": {"z": [1.0, 2.0]}, "gone": True}
    b = {"x": 1, "y": {"z": [1.0, 2.5]}, "new": None}
    assert differences(a, b) == ["gone: recorded true, now absent", "new: not recorded, now null",
                                 "y.z[1]: recorded 2.0, now 2.5"]
    assert differences({"C": [0.1 + 0.2]}, {"C": [0.3]}) == []      # last-bit noise of a recomputed float


def test_write_json_is_atomic(tmp_path, monkeypatch):
    """A writer that fails half-way leaves the previous file whole, and no temporary file."""
    f = tmp_path / "summary.json"
    write_json(f, {"iterations": [1, 2]})

    def boom(self, *a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(Path, "write_text", boom)
    with pytest.raises(OSError, match="disk full"):
        write_json(f, {"iterations": [1, 2, 3]})
    monkeypatch.undo()
    assert json.loads(f.read_text()) == {"iterations": [1, 2]}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]


_HOLDER = """
import sys, time
from ddfenics.output.runfolder import claim
claim(sys.argv[1])
print("claimed", flush=True)
time.sleep(60)
"""


def test_a_folder_in_use_is_refused(tmp_path):
    """A second run in the same folder (or a --fresh that would empty it) waits for none and
    is refused while the first one lives; the lock goes with the process."""
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(out)], stdout=subprocess.PIPE, text=True,
                         env=os.environ | {"PYTHONPATH": str(ROOT)})
    try:
        assert p.stdout.readline().strip() == "claimed"
        (out / "results.h5").write_text("live")
        with pytest.raises(RunFolderError, match=rf"in use by another run \(process {p.pid}\)"):
            claim(out, fresh=True)
        assert (out / "results.h5").read_text() == "live"
    finally:
        p.kill()
        p.wait()
    claim(out, fresh=True)
    assert not (out / "results.h5").exists()
    claim(out)              # this process holds it already
