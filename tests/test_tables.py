"""Material data tables (ddfenics.data.tables): CSV, NPY, NPZ; positional and named layouts;
Mandel, Voigt and tensor shear; clear errors for malformed tables."""

import numpy as np
import pytest

from ddfenics import MaterialDataSet
from ddfenics.errors import FormatError
from ddfenics.data.tables import column_names

SQ2 = np.sqrt(2.0)
HEAD2 = "eps_xx,eps_yy,eps_xy,sig_xx,sig_yy,sig_xy\n"


def _data(ncomp=6, n=7, seed=0, history=False, paths=False):
    rng = np.random.default_rng(seed)
    kw = {}
    if history:
        kw |= {"free_energy": rng.uniform(0, 1, n), "dissipation": rng.uniform(0, 1, n)}
    if paths:
        kw |= {"path_id": np.repeat(np.arange((n + 1) // 2), 2)[:n], "step": np.tile([0, 1], n)[:n]}
    return MaterialDataSet(rng.normal(size=(n, ncomp)), rng.normal(size=(n, ncomp)), **kw)


def _same(a, b):
    assert np.array_equal(a.strain, b.strain) and np.array_equal(a.stress, b.stress)
    for k in ("free_energy", "dissipation", "path_id", "step"):
        va, vb = getattr(a, k), getattr(b, k)
        assert (va is None and vb is None) or np.array_equal(va, vb), k


@pytest.mark.parametrize("suffix", [".csv", ".npy", ".npz"])
@pytest.mark.parametrize("ncomp", [3, 6])
@pytest.mark.parametrize("notation", ["mandel", "voigt", "tensor"])
def test_round_trip_is_exact(tmp_path, suffix, ncomp, notation):
    ds = _data(ncomp)
    path = ds.to_table(tmp_path / f"t{suffix}", notation)
    back = MaterialDataSet.from_table(path, notation)
    if notation == "mandel":
        _same(ds, back)
    else:   # the shear components pass through x and / sqrt2 (or 2): round-off only
        assert np.allclose(back.strain, ds.strain, rtol=1e-15, atol=0) and np.allclose(back.stress, ds.stress,
                                                                                      rtol=1e-15, atol=0)
    assert back.provenance[0]["source"] == "table" and str(path) in back.provenance[0]["produced_by"]


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip_keeps_energies_and_paths(tmp_path, suffix):
    ds = _data(6, history=True, paths=True)
    _same(ds, MaterialDataSet.from_table(ds.to_table(tmp_path / f"h{suffix}")))
    with pytest.raises(ValueError, match="NPY table holds strain and stress only.*dissipation"):
        ds.to_table(tmp_path / "h.npy")


def test_csv_header_is_the_positional_layout(tmp_path):
    path = _data(3).to_table(tmp_path / "t.csv")
    assert path.read_text().splitlines()[0] == "eps_xx,eps_yy,eps_xy,sig_xx,sig_yy,sig_xy"
    assert column_names(6)[3:7] == ["eps_yz", "eps_xz", "eps_xy", "sig_xx"]


def test_voigt_means_engineering_shear_strain_and_plain_shear_stress(tmp_path):
    """A 2D Voigt row (exx, eyy, gamma_xy, sxx, syy, sxy): Mandel shear = gamma/sqrt2 and
    sqrt2 * sxy; the work eps:sig is the plain dot product in both notations."""
    (tmp_path / "v.csv").write_text(HEAD2 + "0.1,0.2,0.3,4,5,6\n")
    ds = MaterialDataSet.from_table(tmp_path / "v.csv", notation="voigt")
    assert np.allclose(ds.strain, [[0.1, 0.2, 0.3 / SQ2]], rtol=1e-15)
    assert np.allclose(ds.stress, [[4.0, 5.0, 6.0 * SQ2]], rtol=1e-15)
    assert float(ds.strain[0] @ ds.stress[0]) == pytest.approx(0.1 * 4 + 0.2 * 5 + 0.3 * 6, rel=1e-15)
    # and back: the Voigt table written holds the engineering values
    back = np.loadtxt(ds.to_table(tmp_path / "w.csv", "voigt"), delimiter=",", skiprows=1)
    assert np.allclose(back, [0.1, 0.2, 0.3, 4, 5, 6], rtol=1e-15)


def test_named_columns_in_any_order_and_spelling(tmp_path):
    ds = _data(6, n=4)
    names = ["stress12", "SIG.yz", "Sigma_31", "s_zz", "sig_yy", "sig-xx",
             "strain_11", "eps22", "e.zz", "epsilon_zy", "EPS_ZX", "eps_yx", "label"]
    comps = ["xx", "yy", "zz", "yz", "xz", "xy"]
    cols = [ds.stress[:, comps.index(c)] for c in ("xy", "yz", "xz", "zz", "yy", "xx")]
    cols += [ds.strain[:, comps.index(c)] for c in comps]
    lines = [",".join(names)] + [",".join(f"{v:.17g}" for v in row) + f",pt{i}" for i, row in
                                 enumerate(np.stack(cols, axis=1))]
    (tmp_path / "named.csv").write_text("\n".join(lines) + "\n")
    _same(ds, MaterialDataSet.from_table(tmp_path / "named.csv", ignore=["label"]))
    with pytest.raises(FormatError, match=r"unknown column name\(s\) \['label'\]"):
        MaterialDataSet.from_table(tmp_path / "named.csv")


def test_npy_and_npz_layouts(tmp_path):
    ds = _data(3, n=5)
    table = np.concatenate([ds.strain, ds.stress], axis=1)
    np.save(tmp_path / "pos.npy", table)
    _same(ds, MaterialDataSet.from_table(tmp_path / "pos.npy"))
    order = [3, 0, 4, 1, 5, 2]
    names = [column_names(3)[j] for j in order]
    np.save(tmp_path / "named.npy", table[:, order])
    _same(ds, MaterialDataSet.from_table(tmp_path / "named.npy", columns=names))
    np.savez(tmp_path / "data.npz", data=table[:, order], columns=np.array(names))
    _same(ds, MaterialDataSet.from_table(tmp_path / "data.npz"))
    np.savez(tmp_path / "cols.npz", **{n: table[:, j] for n, j in zip(names, order)})
    _same(ds, MaterialDataSet.from_table(tmp_path / "cols.npz"))
    (tmp_path / "hash.csv").write_text("# " + ",".join(column_names(3)) + "\n" +
                                       "\n".join(",".join(f"{v:.17g}" for v in r) for r in table) + "\n")
    _same(ds, MaterialDataSet.from_table(tmp_path / "hash.csv"))
    np.savetxt(tmp_path / "bare.csv", table, delimiter=",", fmt="%.17g")
    _same(ds, MaterialDataSet.from_table(tmp_path / "bare.csv"))


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("name, text, message", [
    ("t.txt", "1,2\n", "unknown table suffix '.txt'"),
    ("e.csv", "\n\n", "the file is empty"),
    ("h.csv", HEAD2, "no data rows"),
    ("r.csv", HEAD2 + "1,2,3,4,5,6\n1,2,3,4,5\n", "line 3 has 5 fields, the table 6"),
    ("x.csv", HEAD2 + "1,2,3,4,5,6\n1,2,abc,4,5,6\n", "line 3, column 'eps_xy': 'abc' is not a number"),
    ("p.csv", "1,2,3,4,5\n", "without column names must have 6 columns \\(2D\\) or 12 \\(3D\\), got 5"),
    ("d.csv", "eps_xx,eps_yy,eps_xy,eps_yx,sig_xx,sig_yy,sig_xy\n1,2,3,3,4,5,6\n",
     "columns 'eps_xy' and 'eps_yx' are the same strain component xy"),
    ("z.csv", "eps_xx,eps_yy,eps_xy,sig_xx,sig_yy,sig_xy,sig_zz\n1,2,3,4,5,6,7\n",
     "stress columns \\['xx', 'xy', 'yy', 'zz'\\]"),
    ("m.csv", "eps_xx,eps_yy,eps_xy,sig_xx,sig_yy\n1,2,3,4,5\n", "a 2D \\(plane strain\\) table has xx, yy, xy"),
    ("n.csv", HEAD2 + "1,2,3,4,5,6\n1,nan,3,4,5,6\n", "strain is NaN or inf in 1 row\\(s\\), the first data row 2"),
    ("i.csv", HEAD2[:-1] + ",path_id\n1,2,3,4,5,6,0.5\n", "column 'path_id' must hold integers"),
    ("f.csv", HEAD2[:-1] + ",free_energy\n1,2,3,4,5,6,1\n", "free_energy and dissipation must be given together"),
    ("u.csv", HEAD2[:-1] + ",step,step\n1,2,3,4,5,6,0,0\n", "column 'step' appears twice"),
])
def test_malformed_tables_get_clear_errors(tmp_path, name, text, message):
    p = _write(tmp_path, name, text)
    with pytest.raises(FormatError, match=message) as err:
        MaterialDataSet.from_table(p)
    assert str(p) in str(err.value)


def test_malformed_binary_tables_and_arguments(tmp_path):
    with pytest.raises(FormatError, match="file does not exist"):
        MaterialDataSet.from_table(tmp_path / "missing.csv")
    np.save(tmp_path / "one.npy", np.zeros(6))
    with pytest.raises(FormatError, match="must be 2D"):
        MaterialDataSet.from_table(tmp_path / "one.npy")
    np.save(tmp_path / "str.npy", np.array([["a"] * 6]))
    with pytest.raises(FormatError, match="real numbers"):
        MaterialDataSet.from_table(tmp_path / "str.npy")
    np.save(tmp_path / "six.npy", np.zeros((2, 6)))
    with pytest.raises(FormatError, match="5 column names for 6 columns"):
        MaterialDataSet.from_table(tmp_path / "six.npy", columns=column_names(3)[:5])
    np.savez(tmp_path / "odd.npz", strain=np.zeros((2, 3)), stress=np.zeros((2, 3)), temperature=np.zeros(2))
    with pytest.raises(FormatError, match="strain, stress and optionally"):
        MaterialDataSet.from_table(tmp_path / "odd.npz")
    np.savez(tmp_path / "mis.npz", strain=np.zeros((2, 3)), stress=np.zeros((2, 6)))
    with pytest.raises(FormatError, match="must both have shape"):
        MaterialDataSet.from_table(tmp_path / "mis.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(FormatError, match="not a readable NPZ file"):
        MaterialDataSet.from_table(tmp_path / "junk.npz")
    p = _write(tmp_path, "hd.csv", HEAD2 + "1,2,3,4,5,6\n")
    with pytest.raises(FormatError, match="has a header row; columns= is for tables without one"):
        MaterialDataSet.from_table(p, columns=column_names(3))
    with pytest.raises(ValueError, match="unknown notation 'engineering'"):
        MaterialDataSet.from_table(p, notation="engineering")
    with pytest.raises(ValueError, match="unknown table suffix"):
        _data(3).to_table(tmp_path / "t.xlsx")
