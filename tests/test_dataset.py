"""Material data set files: round trip, validation of malformed input, atomic appends."""

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from ddfenics.dataset import (MaterialDataSet, append_batch, list_datasets, load_dataset, load_datasets,
                              save_datasets)
from ddfenics.errors import FormatError
from ddfenics.notation import SQRT2, from_mandel, to_mandel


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
    new = append_batch(f, "inside", np.ones((3, 6)), 2 * np.ones((3, 6)), path_id=[7, 7, 9], step=[0, 1, 0],
                       iteration=2, source="oracle:linear_elastic", produced_by="test")
    back = load_datasets(f)
    assert len(back["inside"]) == 11 and len(back["outside"]) == 12
    assert np.array_equal(back["inside"].strain, new.strain)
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
    ("missing", "missing array 'stress'"), ("shape", "stress must have shape"), ("nan", "strain contains 1 NaN"),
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
from ddfenics.dataset import append_batch
f = sys.argv[1]
rng = np.random.default_rng(0)
i = 0
while True:
    n = 200_000
    append_batch(f, "d", rng.normal(size=(n, 6)), rng.normal(size=(n, 6)), iteration=i)
    i += 1
    print(i, flush=True)
"""


def test_killed_writer_never_corrupts(tmp_path):
    """SIGKILL a process that appends large batches in a loop, at several moments: the file
    always loads, with a whole number of batches."""
    f = tmp_path / "d.h5"
    MaterialDataSet(np.zeros((10, 6)), np.zeros((10, 6))).save(f, "d")
    script = tmp_path / "writer.py"
    script.write_text(_WRITER)
    seen_sizes = set()
    for delay in (0.9, 1.3, 1.7, 2.2):
        p = subprocess.Popen([sys.executable, str(script), str(f)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, env=os.environ | {"PYTHONUNBUFFERED": "1"})
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        ds = load_dataset(f, "d")
        assert (len(ds) - 10) % 200_000 == 0
        assert len(ds.provenance) == 1 + (len(ds) - 10) // 200_000
        seen_sizes.add(len(ds))
        json.dumps(ds.provenance)
    assert max(seen_sizes) > 10, "the writer never completed an append: the test did not exercise appends"
    # a later append still works and removes the killed writers' temporary copies
    append_batch(f, "d", np.ones((1, 6)), np.ones((1, 6)))
    assert len(load_dataset(f, "d")) == max(seen_sizes) + 1
    assert not list(tmp_path.glob(".d.h5.*.tmp"))
