"""Material data set files: round trip, validation of malformed input, atomic appends."""

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import psutil
import numpy as np
import pytest

from ddfenics.data.dataset import (MaterialDataSet, append_batch, list_datasets, load_dataset, load_datasets,
                              save_datasets)
from ddfenics.errors import FormatError
from ddfenics.data.journal import journal_path
from ddfenics.data.notation import SQRT2, from_mandel, to_mandel


def _ds(n=20, ncomp=6, history=False, seed=0):
    r = np.random.default_rng(seed)
    kw = {"free_energy": r.random(n), "dissipation": np.cumsum(r.random(n))} if history else {}
    return MaterialDataSet(r.normal(size=(n, ncomp)), r.normal(size=(n, ncomp)),
                           path_id=np.repeat(np.arange(n // 4), 4), step=np.tile(np.arange(4), n // 4), **kw)


@pytest.mark.parametrize("ncomp, history", [(6, False), (6, True), (3, False), (3, True)])
def test_round_trip(tmp_path, ncomp, history):
    ds = _ds(ncomp=ncomp, history=history)
    f = tmp_path / "data.h5"
    ds.save(f, "outside")
    back = load_dataset(f, "outside")
    assert back.ncomp == ncomp and back.has_history == history and len(back) == len(ds)
    for name in ("strain", "stress", "free_energy", "dissipation", "path_id", "step", "batch"):
        a, b = getattr(ds, name), getattr(back, name)
        assert (a is None and b is None) or np.array_equal(a, b)
    assert back.provenance == ds.provenance


def test_several_datasets_and_append_provenance(tmp_path):
    f = tmp_path / "data.h5"
    save_datasets(f, {"inside": _ds(8, seed=1), "outside": _ds(12, seed=2)})
    assert list_datasets(f) == ["inside", "outside"]
    before = load_datasets(f)
    n = append_batch(f, "inside", np.ones((3, 6)), 2 * np.ones((3, 6)), path_id=[7, 7, 9], step=[0, 1, 0],
                     iteration=2, source="oracle:linear_elastic", produced_by="test")
    back = load_datasets(f)
    assert n == len(back["inside"]) == 11 and len(back["outside"]) == 12
    expected = before["inside"].appended(np.ones((3, 6)), 2 * np.ones((3, 6)), path_id=[7, 7, 9], step=[0, 1, 0])
    for k in ("strain", "stress", "path_id", "step", "batch"):
        assert np.array_equal(getattr(back["inside"], k), getattr(expected, k)), k
    assert np.array_equal(back["outside"].strain, before["outside"].strain)
    rec = back["inside"].provenance[-1]
    assert rec["iteration"] == 2 and rec["source"] == "oracle:linear_elastic" and rec["n_points"] == 3
    assert np.array_equal(back["inside"].batch[-3:], [1, 1, 1])
    # batch-local path ids are renumbered after the existing ones, keeping their grouping
    pid = back["inside"].path_id[-3:]
    assert pid[0] == pid[1] != pid[2] and pid.min() > back["inside"].path_id[:8].max()


def test_notation_conversion_on_read(tmp_path):
    f = tmp_path / "voigt.h5"
    eps_t = np.array([[1e-3, 2e-3, 3e-3, 4e-4, 5e-4, 6e-4]])  # tensor components
    sig_t = np.array([[1.0, 2.0, 3.0, 0.4, 0.5, 0.6]])
    MaterialDataSet(eps_t, sig_t).save(f, "d")
    with h5py.File(f, "a") as h:
        g = h["datasets/d"]
        g.attrs["notation"] = "voigt"
        g["strain"][...] = eps_t * [1, 1, 1, 2, 2, 2]  # engineering shear strain
    d = load_dataset(f, "d")
    assert np.allclose(d.strain, eps_t * [1, 1, 1, SQRT2, SQRT2, SQRT2])
    assert np.allclose(d.stress, sig_t * [1, 1, 1, SQRT2, SQRT2, SQRT2])
    # the work is invariant: eps:sig (tensor) == Mandel dot product
    work_tensor = (eps_t[0, :3] * sig_t[0, :3]).sum() + 2 * (eps_t[0, 3:] * sig_t[0, 3:]).sum()
    assert d.strain[0] @ d.stress[0] == pytest.approx(work_tensor, rel=1e-14)
    for notation in ("mandel", "voigt", "tensor"):
        for kind in ("strain", "stress"):
            assert np.allclose(from_mandel(to_mandel(eps_t, notation, kind), notation, kind), eps_t)


def _corrupt(f, how):
    with h5py.File(f, "a") as h:
        g = h["datasets/d"]
        if how == "missing":
            del g["stress"]
        elif how == "shape":
            del g["stress"]
            g["stress"] = np.zeros((5, 4))
        elif how == "nan":
            g["strain"][2, 1] = np.nan
        elif how == "notation":
            g.attrs["notation"] = "engineering"
        elif how == "version":
            h.attrs["format_version"] = 99
        elif how == "length":
            del g["step"]
            g["step"] = np.zeros(3, dtype=np.int64)
        elif how == "history":
            g["free_energy"] = np.zeros(len(g["strain"]))


@pytest.mark.parametrize("how, msg", [
    ("missing", "missing array 'stress'"), ("shape", "stress must have shape"), ("nan", r"strain has NaN/inf values in 1 of 20 row\(s\): row\(s\) 2"),
    ("notation", "unknown notation 'engineering'"), ("version", "unsupported format_version 99"),
    ("length", "step must have shape"), ("history", "free_energy and dissipation must be given together"),
])
def test_malformed_files_give_clear_errors(tmp_path, how, msg):
    f = tmp_path / "bad.h5"
    _ds().save(f, "d")
    _corrupt(f, how)
    with pytest.raises(FormatError, match=msg) as exc:
        load_dataset(f, "d")
    assert str(f) in str(exc.value)
    if how not in ("version",):
        assert "data set 'd'" in str(exc.value)


def test_not_a_data_file(tmp_path):
    txt = tmp_path / "x.h5"
    txt.write_text("hello")
    with pytest.raises(FormatError, match="not a readable HDF5 file"):
        load_dataset(txt, "d")
    with pytest.raises(FormatError, match="does not exist"):
        load_dataset(tmp_path / "nope.h5", "d")
    _ds().save(tmp_path / "ok.h5", "d")
    with pytest.raises(FormatError, match="no data set named 'e'"):
        load_dataset(tmp_path / "ok.h5", "e")


def test_bad_arrays_in_memory():
    with pytest.raises(ValueError, match="stress has shape"):
        MaterialDataSet(np.zeros((3, 6)), np.zeros((4, 6)))
    with pytest.raises(ValueError, match=r"\(N, 6\) or \(N, 3\)"):
        MaterialDataSet(np.zeros((3, 5)), np.zeros((3, 5)))
    with pytest.raises(ValueError, match="not unique"):
        MaterialDataSet(np.zeros((2, 6)), np.zeros((2, 6)), path_id=[0, 0], step=[1, 1])
    ds = _ds()
    with pytest.raises(ValueError, match="exactly when"):
        ds.appended(np.zeros((1, 6)), np.zeros((1, 6)), free_energy=[0.0], dissipation=[0.0])


def test_failed_append_leaves_file_intact(tmp_path):
    f = tmp_path / "d.h5"
    _ds().save(f, "d")
    before = f.read_bytes()
    with pytest.raises(ValueError, match="NaN"):
        append_batch(f, "d", np.full((2, 6), np.nan), np.zeros((2, 6)))
    assert f.read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


_WRITER = """
import sys, numpy as np
from ddfenics.data.dataset import append_batch, load_dataset
f, n = sys.argv[1], int(sys.argv[2])
i = len(load_dataset(f, "d").provenance) - 1          # carry on where the killed writer stopped
while True:
    rng = np.random.default_rng(i)                    # batch i is a function of i alone
    append_batch(f, "d", rng.normal(size=(n, 6)), rng.normal(size=(n, 6)), iteration=i)
    i += 1
    print(i, flush=True)
"""


def _kill_during_an_append(script, f, n, fraction, period=None):
    """Start the writer, wait for its first append, then SIGKILL it ``fraction`` of an append
    period later (inside the next append, at a random phase). Returns the period: with
    ``period=None`` it is measured between the writer's first two appends."""
    p = subprocess.Popen([sys.executable, str(script), str(f), str(n)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=os.environ | {"PYTHONUNBUFFERED": "1"})
    try:
        assert p.stdout.readline(), p.stderr.read()
        if period is None:
            t0 = time.perf_counter()
            assert p.stdout.readline(), p.stderr.read()
            period = time.perf_counter() - t0
        time.sleep(fraction * period)
        p.send_signal(signal.SIGKILL)
    finally:
        p.kill()
        p.wait()
    return period


def _assert_whole_prefix(f, n, where):
    """The data set holds its 10 initial points and batches 0..k-1 of the writer, exactly."""
    ds = load_dataset(f, "d")
    k = len(ds.provenance) - 1
    assert len(ds) == 10 + k * n, where
    assert [p["iteration"] for p in ds.provenance[1:]] == list(range(k)), where
    for i in range(k):
        rng = np.random.default_rng(i)
        rows = slice(10 + i * n, 10 + (i + 1) * n)
        assert np.array_equal(ds.strain[rows], rng.normal(size=(n, 6))), where
        assert np.array_equal(ds.stress[rows], rng.normal(size=(n, 6))), where
        assert np.all(ds.batch[rows] == i + 1), where
    assert not journal_path(f).exists()
    return k


@pytest.mark.parametrize("n, kills", [(100_000, 4), (500, 6)])  # kills inside large appends; in many commits
def test_killed_writer_leaves_a_whole_prefix_of_its_batches(tmp_path, n, kills):
    """SIGKILL a process that appends batches in a loop, at random moments within an append:
    the file always loads, with the initial points and a whole prefix of the writer's batches,
    value for value, and nothing else; the file grows with its data only."""
    f = tmp_path / "d.h5"
    MaterialDataSet(np.zeros((10, 6)), np.zeros((10, 6))).save(f, "d")
    script = tmp_path / "writer.py"
    script.write_text(_WRITER)
    fractions = np.random.default_rng().uniform(0.0, 1.0, size=kills).round(3)
    period, seen = None, []
    for fraction in fractions:
        period = _kill_during_an_append(script, f, n, fraction, period)
        seen.append(_assert_whole_prefix(f, n, f"killed {fraction} x {period:.3f} s into an append "
                                               f"(fractions {fractions.tolist()})"))
    assert seen == sorted(seen) and seen[-1] >= kills + 1
    assert f.stat().st_size < 1.2 * (10 + seen[-1] * n) * 15 * 8 + 8192 * (seen[-1] + 30)
    n_before = len(load_dataset(f, "d"))
    assert append_batch(f, "d", np.ones((1, 6)), np.ones((1, 6))) == n_before + 1
    assert not list(tmp_path.glob(".d.h5.*.tmp"))


_CRASH_AT_COMMIT_POINT = """
import os, sys, numpy as np
import ddfenics.data.journal as J
real_unlink = J.Path.unlink
def crash(self, *a, **k):          # the journal is about to go: the file is already rewritten in place
    if self.name.endswith(".journal"):
        os._exit(9)
    return real_unlink(self, *a, **k)
J.Path.unlink = crash
from ddfenics.data.dataset import append_batch
append_batch(sys.argv[1], "d", np.ones((700, 6)), np.ones((700, 6)), iteration=99)
"""


def test_interrupted_commit_is_rolled_back(tmp_path):
    """A writer that dies after rewriting the file in place, before removing its journal: the
    next reader restores the file, byte for byte."""
    f = tmp_path / "d.h5"
    _ds(400).save(f, "d")
    before = f.read_bytes()
    p = subprocess.run([sys.executable, "-c", _CRASH_AT_COMMIT_POINT, str(f)], capture_output=True, text=True)
    assert p.returncode == 9, p.stderr
    assert journal_path(f).exists() and f.read_bytes() != before
    ds = load_dataset(f, "d")
    assert len(ds) == 400 and not journal_path(f).exists()
    assert f.read_bytes() == before


def test_incomplete_journal_is_discarded(tmp_path):
    """A journal without its trailer was cut short before the file was touched: removed."""
    f = tmp_path / "d.h5"
    _ds().save(f, "d")
    before = f.read_bytes()
    journal_path(f).write_bytes(b"\0" * 5000)
    assert append_batch(f, "d", np.ones((2, 6)), np.ones((2, 6))) == 22
    assert not journal_path(f).exists()
    journal_path(f).write_bytes(b"\0" * 100)
    assert len(load_dataset(f, "d")) == 22 and not journal_path(f).exists()
    assert f.read_bytes() != before


def _append_io(f, n_points):
    """Bytes read and written by the process during a 10-point append to a data set of n_points."""
    e = np.random.default_rng(0).normal(size=(n_points, 6))
    MaterialDataSet(e, e).save(f, "d")
    io0 = psutil.Process().io_counters()
    append_batch(f, "d", np.ones((10, 6)), np.ones((10, 6)))
    io1 = psutil.Process().io_counters()
    return io1.read_chars - io0.read_chars, io1.write_chars - io0.write_chars


def test_append_neither_reads_nor_rewrites_the_existing_points(tmp_path):
    """Before: every append copied the whole file (read and wrote 2 x 10 MB here). Now the I/O
    of a 10-point append is the same for 20k and 200k points: metadata and the last chunks."""
    small = _append_io(tmp_path / "small.h5", 20_000)
    large = _append_io(tmp_path / "large.h5", 200_000)
    size = (tmp_path / "large.h5").stat().st_size
    assert size > 20e6
    assert large[0] < 0.15 * size and large[1] < 0.15 * size, (large, size)
    assert large[0] < 1.2 * small[0] and large[1] < 1.2 * small[1], (small, large)


def test_append_keeps_mode_links_and_size(tmp_path):
    """Before: an append replaced the file by a copy (mode 0644 from the umask, a symbolic link
    replaced by a regular file: the data forked), and 59 appends tripled the file."""
    target = tmp_path / "store" / "d.h5"
    target.parent.mkdir()
    _ds(200).save(target, "d")
    target.chmod(0o640)
    link = tmp_path / "link.h5"
    link.symlink_to(target)
    hard = tmp_path / "hard.h5"
    os.link(target, hard)
    inode = target.stat().st_ino
    for i in range(59):
        append_batch(link if i % 2 else target, "d", np.ones((10, 6)), np.ones((10, 6)), iteration=i)
    assert link.is_symlink() and link.resolve() == target
    assert target.stat().st_ino == inode and (target.stat().st_mode & 0o777) == 0o640
    assert len(load_dataset(hard, "d")) == len(load_dataset(link, "d")) == 200 + 590
    assert not (tmp_path / "link.h5.lock").exists() and not (tmp_path / "link.h5.journal").exists()
    fresh = tmp_path / "fresh.h5"
    load_dataset(target, "d").save(fresh, "d")
    # each batch adds its points and about 4 KB (its provenance record in an HDF5 heap collection)
    assert target.stat().st_size < fresh.stat().st_size + 59 * 5000


def test_save_through_a_link_keeps_link_and_mode(tmp_path):
    target = tmp_path / "d.h5"
    _ds().save(target, "d")
    target.chmod(0o600)
    link = tmp_path / "link.h5"
    link.symlink_to(target)
    _ds(8, seed=3).save(link, "e")
    assert link.is_symlink() and (target.stat().st_mode & 0o777) == 0o600
    assert list_datasets(target) == ["d", "e"]


def test_file_of_an_earlier_version_is_made_appendable_once(tmp_path):
    """Contiguous arrays (as written before): the first append rewrites the file in the
    chunked layout, later ones append in place."""
    f = tmp_path / "old.h5"
    ds = _ds(40)
    with h5py.File(f, "w") as h:
        h.attrs["format"], h.attrs["format_version"] = "ddfenics-material-data", 1
        g = h.create_group("datasets/d")
        g.attrs["notation"], g.attrs["ncomp"], g.attrs["description"] = "mandel", 6, ""
        for k in ("strain", "stress", "path_id", "step", "batch"):
            g[k] = getattr(ds, k)
        g.create_dataset("provenance", data=[json.dumps(p) for p in ds.provenance], dtype=h5py.string_dtype())
    assert append_batch(f, "d", np.ones((3, 6)), np.ones((3, 6))) == 43
    with h5py.File(f) as h:
        assert h["datasets/d/strain"].chunks is not None and h["datasets/d"].attrs["next_path_id"] == 13
    assert append_batch(f, "d", np.ones((3, 6)), np.ones((3, 6))) == 46
    back = load_dataset(f, "d")
    assert np.array_equal(back.strain[:40], ds.strain) and np.array_equal(back.path_id[40:], [10, 11, 12, 13, 14, 15])


def test_integer_arrays_refuse_fractions():
    """Before: step=0.5 was accepted and truncated to 0."""
    with pytest.raises(ValueError, match=r"step must hold integers; row 1 is 0.5"):
        MaterialDataSet(np.zeros((2, 6)), np.zeros((2, 6)), step=[0, 0.5])
    with pytest.raises(ValueError, match=r"path_id must hold integers; row 0 is nan"):
        MaterialDataSet(np.zeros((2, 6)), np.zeros((2, 6)), path_id=[np.nan, 1])
    with pytest.raises(ValueError, match="step must hold integers"):
        _ds().appended(np.zeros((2, 6)), np.zeros((2, 6)), step=[0.25, 1])
    ds = MaterialDataSet(np.zeros((2, 6)), np.zeros((2, 6)), step=[0.0, 3.0])
    assert ds.step.dtype == np.int64 and list(ds.step) == [0, 3]


def test_nan_message_counts_rows_and_names_them():
    """Before: 'strain contains 4 NaN/inf value(s)' for 4 values in 2 rows, no row named."""
    e = np.zeros((30, 6))
    e[[3, 17], :2] = np.nan
    with pytest.raises(ValueError, match=r"^strain has NaN/inf values in 2 of 30 row\(s\): row\(s\) 3, 17$"):
        MaterialDataSet(e, np.zeros((30, 6)))
    e[:, 0] = np.inf
    with pytest.raises(ValueError, match=r"in 30 of 30 row\(s\): row\(s\) 0, 1, 2, 3, 4, \.\.\.$"):
        MaterialDataSet(e, np.zeros((30, 6)))


_TAGGED_WRITER = """
import sys, numpy as np
from ddfenics.data.dataset import append_batch
f, tag = sys.argv[1], int(sys.argv[2])
for i in range(12):
    rng = np.random.default_rng(1000 * tag + i)
    append_batch(f, "d", rng.normal(size=(300, 6)), rng.normal(size=(300, 6)), iteration=i, writer=tag)
"""


def test_concurrent_writers_serialise_and_readers_see_whole_batches(tmp_path):
    """Two writers append at once while this process reads in a loop: every read holds whole
    batches only, and in the end both writers' 12 batches are there, each intact."""
    f = tmp_path / "d.h5"
    MaterialDataSet(np.zeros((10, 6)), np.zeros((10, 6))).save(f, "d")
    procs = [subprocess.Popen([sys.executable, "-c", _TAGGED_WRITER, str(f), str(tag)], stderr=subprocess.PIPE)
             for tag in (1, 2)]
    reads = 0
    while any(p.poll() is None for p in procs):
        ds = load_dataset(f, "d")
        assert len(ds) == 10 + 300 * (len(ds.provenance) - 1)
        reads += 1
    assert all(p.returncode == 0 for p in procs), [p.stderr.read() for p in procs]
    ds = load_dataset(f, "d")
    assert sorted((p["writer"], p["iteration"]) for p in ds.provenance[1:]) == [(t, i) for t in (1, 2) for i in range(12)]
    for b, p in enumerate(ds.provenance[1:], start=1):
        rng = np.random.default_rng(1000 * p["writer"] + p["iteration"])
        rows = ds.batch == b
        assert np.array_equal(ds.strain[rows], rng.normal(size=(300, 6)))
    assert reads > 1


def test_empty_data_and_empty_batches_are_refused(tmp_path):
    """Before: an empty data set was accepted (and failed later, in Region), and an empty
    append_batch added a batch of 0 points to the file."""
    with pytest.raises(ValueError, match=r"^the data set is empty \(0 points\)"):
        MaterialDataSet(np.zeros((0, 6)), np.zeros((0, 6)))
    f = tmp_path / "d.h5"
    _ds().save(f, "d")
    before = f.read_bytes()
    for empty in (np.zeros((0, 6)), []):
        with pytest.raises(ValueError, match=r"^the batch is empty \(0 points\): nothing to append$"):
            append_batch(f, "d", empty, empty)
        with pytest.raises(ValueError, match=r"^the batch is empty"):
            _ds().appended(empty, empty)
    assert f.read_bytes() == before and len(load_dataset(f, "d").provenance) == 1


@pytest.mark.parametrize("bad", ["strain", "stress", "free_energy", "dissipation"])
def test_an_array_of_strings_is_named(tmp_path, bad):
    """Before: "could not convert string to float: np.str_('a')", without the array's name."""
    arrays = {"strain": np.zeros((2, 6)), "stress": np.zeros((2, 6)), "free_energy": np.zeros(2),
              "dissipation": np.zeros(2)}
    arrays[bad] = np.full(arrays[bad].shape, "a")
    with pytest.raises(ValueError, match=rf"^{bad} must hold numbers: could not convert string to float"):
        MaterialDataSet(**arrays)
    f = tmp_path / "d.h5"
    _ds(history=True).save(f, "d")
    with pytest.raises(ValueError, match=rf"^{bad} must hold numbers"):
        append_batch(f, "d", *arrays.values())
