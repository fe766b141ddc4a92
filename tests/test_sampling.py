"""Adaptive goal-oriented sampling (paper §3, §4.1): coverage, DBSCAN, expansion, the loop."""

import json
import math

import numpy as np
import pytest
from sklearn.cluster import DBSCAN

from support import tagged_box, vector_space

from ddfenics.data.dataset import MaterialDataSet, load_datasets
from ddfenics.errors import RunFolderError
from ddfenics.method.metric import Metric
from ddfenics.oracle import LinearElasticOracle
from ddfenics.solve.problem import DDProblem
from ddfenics.method.projection import Region
from ddfenics.solve.reference import ErrorHistory, LinearElasticFE
from ddfenics.data.response import ResponsePath
from ddfenics.output.results import DDResults
from ddfenics.solve.run import run_dd
from ddfenics.sampling.analysis import Analysis
from ddfenics.sampling.clustering import Clustering, path_distance_matrix
from ddfenics.sampling.coverage import Coverage
from ddfenics.sampling.experiments import (ControlRule, control_mask, parse_control_changes, region_controls,
                                             state_path)
from ddfenics.sampling.expansion import expand
from ddfenics.sampling.orchestrator import AdaptiveSampling, RegionSampling, SamplingOptions
from ddfenics.cases.triaxial_loading import TriaxialTest

E, NU, P0, H = 100.0, 0.3, 10.0, 2.3
METRIC = Metric.isotropic(E, NU)


def test_dbscan_defaults_follow_the_paper():
    rng = np.random.default_rng(0)
    d = rng.random(137)
    r, s = Clustering().parameters(d)
    assert r == pytest.approx(0.1 * d.mean()) and s == math.ceil(137 / 10)
    # labels are sklearn's DBSCAN with those parameters; representative = member nearest the mean
    X = np.concatenate([rng.normal(0, 0.005, (60, 12)), rng.normal(1, 0.005, (50, 12)), rng.uniform(-3, 3, (27, 12))])
    c = Clustering().fit(X, np.full(len(X), 0.3))
    ref = DBSCAN(eps=0.03, min_samples=14).fit(X).labels_
    assert np.array_equal(c.labels, ref) and c.n_clusters == 2
    for rep, lab in zip(c.representatives, c.representative_label):
        members = np.flatnonzero(c.labels == lab)
        assert rep == members[np.argmin(((X[members] - X[members].mean(0)) ** 2).sum(1))]
    # noise policy "sample": the most poorly covered noise samples become representatives too
    dist = np.linspace(1, 2, len(X))
    c2 = Clustering(radius=0.03, min_samples=14, noise="sample", max_noise_samples=4).fit(X, dist)
    noise = np.flatnonzero(c2.labels < 0)
    assert list(c2.representatives[2:]) == list(noise[np.argsort(-dist[noise])][:4])
    with pytest.raises(ValueError, match="noise must be one of"):
        Clustering(noise="drop")



def test_a_cluster_of_members_tied_to_round_off_is_represented_by_its_first():
    """Mirror-symmetric members are equally near the cluster mean up to round-off, which the
    partition of an MPI run changes (issue 37): the first of them represents the cluster,
    not the one round-off puts nearest. A member nearer by more than round-off still wins."""
    centre = np.array([10.0, 5.0])
    X = centre + np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    X[3, 1] += 4e-15                                          # the last member nearer by round-off
    fit = Clustering(radius=2.0, min_samples=1).fit
    assert fit(X, np.ones(4)).representatives.tolist() == [0]
    X[3, 1] += 1e-3                                           # ... by more than round-off
    assert fit(X, np.ones(4)).representatives.tolist() == [3]

def test_path_metric_is_eq25():
    rng = np.random.default_rng(1)
    eps, sig = rng.normal(size=(5, 7, 6)), rng.normal(size=(5, 7, 6))
    D = path_distance_matrix(METRIC.whiten(eps, sig))
    for i in range(5):
        for j in range(5):
            d2 = METRIC.local_distance_sq(eps[i], sig[i], eps[j], sig[j]).sum()
            assert D[i, j] == pytest.approx(np.sqrt(d2), rel=1e-12)


def test_expansion_records_provenance_and_skips_duplicates():
    ds = MaterialDataSet(np.eye(6)[:3] * 0.01, np.eye(6)[:3] @ METRIC.C.T * 0.01)
    eps = np.array([[0, 0, 0, 0, 0, 0], ds.strain[1]])
    r1 = ResponsePath(eps, eps @ METRIC.C.T)                       # its end state exists already
    e2 = np.array([[0, 0, 0, 0, 0, 0], [0.02, 0, 0, 0, 0, 0]])
    r2, r3 = ResponsePath(e2, e2 @ METRIC.C.T), ResponsePath(e2, e2 @ METRIC.C.T)  # twins
    new, rep = expand(ds, [r1, r2, r3], METRIC, which="last", iteration=4, source="oracle:test")
    assert (rep.n_added, rep.n_duplicates) == (1, 2) and len(new) == 4
    assert new.provenance[-1]["iteration"] == 4 and new.provenance[-1]["source"] == "oracle:test"
    assert np.allclose(new.strain[-1], e2[1])


def test_coverage_threshold_and_path_distance(tmp_path):
    res = _small_run(tmp_path, MaterialDataSet(*_elastic(np.random.default_rng(3).uniform(-0.2, 0.05, (300, 6)))))
    r = DDResults(res)
    cov = Coverage.analyse(r, "state")
    d = r.field("cell_distance")
    assert cov.threshold == pytest.approx(np.median(d)) and cov.n_poorly_covered == int((d > np.median(d)).sum())
    covp = Coverage.analyse(r, "path", volume_weight="absolute")
    assert np.allclose(covp.distance, (r.cell_volume[None] * d).sum(axis=0))
    assert Coverage.analyse(r, "state", threshold="q0.9").n_poorly_covered < cov.n_poorly_covered
    with pytest.raises(ValueError, match="threshold"):
        Coverage.analyse(r, threshold="mean")


def _elastic(eps):
    return eps, eps @ METRIC.C.T


def _small_case():
    msh, ft = tagged_box((2, 2, 4), (1.0, 1.0, H))
    V = vector_space(msh)
    test = TriaxialTest(H, 1.0, P0, 0.15, n_isotropic=1, n_axial=4)
    bcs, loads = test.conditions()
    return V, ft, test, bcs, loads


def _small_run(tmp_path, data):
    V, ft, test, bcs, loads = _small_case()
    pb = DDProblem(V, [Region(data, METRIC, name="m")], bcs, loads, facet_tags=ft)
    return run_dd(pb, test.times(), tmp_path / "run", paraview=False, log=None)


def test_run_dd_passes_the_update_on(tmp_path):
    """run_dd's ``update`` reaches the solver: the accelerated run differs from the plain
    one on sparse data, and an unknown update is refused before anything is written."""
    data = MaterialDataSet(*_elastic(np.random.default_rng(5).uniform(-0.2, 0.05, (300, 6))))
    V, ft, test, bcs, loads = _small_case()
    pb = DDProblem(V, [Region(data, METRIC, name="m")], bcs, loads, facet_tags=ft)
    runs = {u: DDResults(run_dd(pb, test.times(), tmp_path / u, update=u, paraview=False, log=None))
            for u in ("plain", "accelerated")}
    assert not np.array_equal(runs["plain"].iterations, runs["accelerated"].iterations) or \
        not np.allclose(runs["plain"].global_distance, runs["accelerated"].global_distance)
    with pytest.raises(ValueError, match="unknown update 'fast'"):
        run_dd(pb, test.times(), tmp_path / "bad", update="fast", paraview=False, log=None)
    assert not (tmp_path / "bad" / "results.h5").exists()


def _loop(workdir, crash_at=None, iterations=6, radius_factor=0.3, run_options=None, sampling_metric=METRIC,
          oracle=None, consistency_tol=0.0):
    V, ft, test, bcs, loads = _small_case()
    times = test.times()

    def problem(d):
        return DDProblem(V, [Region(d, METRIC, name="m")], bcs, loads, facet_tags=ft)

    fe = LinearElasticFE(problem(MaterialDataSet(np.zeros((1, 6)), np.zeros((1, 6)))), METRIC.C)
    ref = []
    for t in times:
        sig = fe.solve(t)[1]
        ref.append((fe.u.x.array.copy(), sig))

    def simulate(datasets, k, out):
        if crash_at is not None and k == crash_at:
            raise KeyboardInterrupt("simulated crash")
        pb = problem(datasets["m"])
        err = ErrorHistory(pb, ref.__getitem__)
        path = run_dd(pb, times, out, paraview=False, log=None, writers=[err])
        (out / "errors.json").write_text(json.dumps(err.summary()))
        return path

    def evaluate(k, results, datasets):
        return json.loads((results.path.parent / "errors.json").read_text())

    rng = np.random.default_rng(0)
    centres = [test.exact_elastic(E, NU, t)[0] for t in (1.0, 1.6)]
    init = MaterialDataSet(*_elastic(np.concatenate([c + rng.normal(scale=0.015, size=(25, 6)) for c in centres])))
    mask = control_mask("zz")
    regions = {"m": RegionSampling(oracle or LinearElasticOracle(E, NU), sampling_metric,
                                   lambda it, step: np.ones(6, bool) if times[step] <= 1 else mask)}
    opts = SamplingOptions(max_iterations=iterations, consistency_tol=consistency_tol,
                           clustering=Clustering(radius_factor=radius_factor, min_samples_fraction=0.05))
    return AdaptiveSampling(workdir, simulate, regions, {"m": init}, opts, evaluate, log=lambda s: None,
                            run_options=run_options)


def test_adaptive_loop_lowers_distance_and_errors(tmp_path):
    loop = _loop(tmp_path / "a")
    rec = loop.run()
    gd = [r["global_distance"] for r in rec]
    eu = [r["displacement_error"] for r in rec]
    es = [r["stress_error"] for r in rec]
    print(f"\nglobal distance {gd}\nu-error {eu}\nsig-error {es}\nsizes {[r['database_size'] for r in rec]}")
    # observed on this problem over 6 iterations: distance /400, u-error /5.1, sig-error /2.5
    assert gd[-1] < gd[0] / 50
    assert eu[-1] < eu[0] / 3 and es[-1] < es[0] / 1.8
    # the consistency check (the oracle along the DD strain paths of 8 elements and the
    # representatives) falls with them, and its sample holds the representatives
    ec = [r["consistency_error"] for r in rec]
    print(f"consistency error {ec}")
    assert all(np.isfinite(ec)) and ec[-1] < ec[0] / 2
    assert rec[0]["consistency_experiments"] >= 8 and not rec[0]["consistency_failed"]
    assert rec[-1]["database_size"] > rec[0]["database_size"]
    # representatives come from poorly covered samples and are cluster members nearest the mean
    a = Analysis.load(loop.iteration_dir(0) / "analysis.npz")
    reps, samples = a.by_region["m"].representatives, a.by_region["m"].samples
    assert len(reps) == rec[0]["n_experiments"] > 0
    assert np.all(a.poorly_covered[reps]) and np.all(np.isin(reps, samples))
    assert set(a.cell[reps].tolist()) <= set(rec[0]["consistency_cells"]["m"])
    # the experiments' responses were appended with provenance of iteration 0
    ds1 = load_datasets(loop.iteration_dir(1) / "datasets.h5")["m"]
    assert ds1.provenance[-1]["iteration"] == 0 and ds1.provenance[-1]["source"] == "oracle:linear_elastic"


def test_the_loop_stops_when_the_consistency_error_meets_its_tolerance(tmp_path):
    """With consistency_tol between the first and the second iteration's consistency errors
    (measured by a loop without the rule, which it leaves alone otherwise), the loop stops after
    the second DD simulation, before running that iteration's experiments."""
    free = _loop(tmp_path / "free", iterations=3).run()
    ec = [r["consistency_error"] for r in free]
    assert ec[1] < ec[0] and free[1]["n_experiments"] > 0
    tol = 0.5 * (ec[0] + ec[1])
    loop = _loop(tmp_path / "tol", iterations=3, consistency_tol=tol)
    rec = loop.run()
    assert len(rec) == 2 and rec[1]["stop"] == f"consistency error {ec[1]:.3e} <= tolerance {tol:.3e}"
    assert rec[1]["consistency_error"] == pytest.approx(ec[1], rel=1e-12)
    assert rec[1]["n_experiments"] == 0 and rec[0]["n_experiments"] == free[0]["n_experiments"]
    assert not (loop.iteration_dir(1) / "responses").exists() and not loop.iteration_dir(2).exists()
    assert json.loads((tmp_path / "tol" / "summary.json").read_text())["options"]["sampling"]["consistency_tol"] == tol
    with pytest.raises(ValueError, match="stops on the consistency check"):
        AdaptiveSampling(tmp_path / "x", lambda *a: None, {}, {}, SamplingOptions(consistency_tol=0.1), consistency=None)


@pytest.mark.parametrize("kwargs, words", [
    (dict(threshold="mean"), "threshold must be 'median', 'q<quantile>' or a number, got 'mean'"),
    (dict(threshold="q1.5"), r"threshold quantile must lie in \[0, 1\], got 'q1.5'"),
    (dict(threshold="qx"), r"threshold quantile must lie in \[0, 1\], got 'qx'"),
    (dict(threshold=-1.0), "threshold must be a non-negative number, got -1.0"),
    (dict(volume_weight="volume"), "volume_weight must be 'relative' or 'absolute', got 'volume'"),
    (dict(global_distance_tol=float("nan")), "global_distance_tol must be a non-negative number"),
    (dict(duplicate_tolerance=-1e-9), "duplicate_tolerance must be a non-negative number"),
    (dict(mode="paths"), "mode must be 'state' or 'path', got 'paths'"),
    (dict(max_iterations=0), "max_iterations must be >= 1, got 0"),
    (dict(strain_paths=0), "strain_paths drives the representatives' DD strain paths: path mode only"),
    (dict(mode="path", strain_paths=-1), "strain_paths must be None or an iteration number >= 0, got -1"),
    (dict(consistency_tol=-0.1), "consistency_tol must be a non-negative number, got -0.1"),
])
def test_sampling_options_are_checked_when_made(kwargs, words):
    """A bad option fails at construction, not after the first DD run (issue 16, item 4)."""
    with pytest.raises(ValueError, match=words):
        SamplingOptions(**kwargs)


def test_sampling_options_are_frozen():
    opts = SamplingOptions(threshold="q0.75")
    with pytest.raises(AttributeError):
        opts.threshold = "median"


def test_sampling_refuses_a_metric_other_than_the_dd_runs(tmp_path):
    """The clustering and the duplicate check use the metric stored in the results file; a
    RegionSampling that declares another one is refused, naming the region and the file."""
    loop = _loop(tmp_path / "m", iterations=2, sampling_metric=Metric.isotropic(2 * E, NU))
    with pytest.raises(ValueError, match=r"iteration 0: the DD run .*results\.h5 used another metric in region 'm'"):
        loop.run()


def test_interrupted_run_resumes_to_the_same_result(tmp_path):
    full = _loop(tmp_path / "full", iterations=4).run()
    with pytest.raises(KeyboardInterrupt):
        _loop(tmp_path / "cut", crash_at=2, iterations=4).run()
    assert len(_loop(tmp_path / "cut", iterations=4).records()) == 2
    resumed = _loop(tmp_path / "cut", iterations=4).run()
    strip = lambda recs: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in recs]
    assert strip(resumed) == strip(full)
    a = load_datasets(tmp_path / "full/iterations/003/datasets.h5")["m"]
    b = load_datasets(tmp_path / "cut/iterations/003/datasets.h5")["m"]
    assert np.array_equal(a.strain, b.strain) and np.array_equal(a.stress, b.stress)


def test_elastic_oracle_follows_mixed_control():
    o = LinearElasticOracle(E, NU)
    target_eps = np.array([0.0, 0.0, -0.1, 0, 0, 0])
    target_sig = np.array([-10.0, -10.0, 0, 0, 0, 0])
    r = o.run(state_path(target_eps, target_sig, control_mask("zz")))
    assert r.strain[-1, 2] == pytest.approx(-0.1)
    assert np.allclose(r.stress[-1, [0, 1, 3, 4, 5]], [-10, -10, 0, 0, 0], atol=1e-12)
    assert np.allclose(r.stress[-1], METRIC.C @ r.strain[-1])
    with pytest.raises(ValueError, match="unknown component"):
        control_mask("zw")


def test_representative_path_is_closest_to_the_time_averaged_cluster_path():
    """Paths built so that the answer is known (§4.2.5): in cluster 0, path 4 is nearest the
    time-averaged cluster path, path 5 nearest it at the last step only (it strays at the
    steps before); in cluster 1, path 8 is the centre of a symmetric set."""
    steps, dim = 8, 12
    base = np.cumsum(np.random.default_rng(5).normal(size=(steps, dim)), axis=0)
    e = np.eye(dim)
    stray = np.zeros((steps, dim))
    stray[:-1] = 0.2 * e[4]
    paths = np.stack([base + 0.03 * e[1], base - 0.03 * e[1], base + 0.03 * e[2], base - 0.03 * e[2],
                      base + 0.01 * e[3], base + stray,
                      base + 5 + 0.05 * e[1], base + 5 - 0.05 * e[1], base + 5, base + 5 + 0.05 * e[2],
                      base + 5 - 0.05 * e[2]])
    c = Clustering(radius=1.0, min_samples=3).fit(paths, np.ones(len(paths)))
    assert c.labels.tolist() == [0] * 6 + [1] * 5
    assert c.representatives.tolist() == [4, 8] and c.representative_label.tolist() == [0, 1]
    D = path_distance_matrix(paths)                       # eq. (25) by hand for one pair
    assert D[5, 4] == pytest.approx(np.sqrt(7 * 0.2**2 + steps * 0.01**2), rel=1e-12)


def test_resume_with_changed_options_is_refused_and_a_damaged_summary_rebuilt(tmp_path):
    """Before: a resume with another control and radius factor went on silently (iterations
    0-2 with one mask, 3-5 with another), summary.json recorded no options, and a truncated
    summary.json made every later resume fail with JSONDecodeError."""
    w = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        _loop(w, crash_at=0, run_options={"control": "zz"}).run()
    recorded = json.loads((w / "run_options.json").read_text())["options"]
    assert recorded["sampling"]["clustering"]["radius_factor"] == 0.3 and recorded["caller"] == {"control": "zz"}
    assert recorded["regions"]["m"]["oracle"]["name"] == "linear_elastic"
    # nothing was computed yet: other options may still replace the record
    with pytest.raises(KeyboardInterrupt):
        _loop(w, crash_at=0, run_options={"control": "zz"}, radius_factor=0.2).run()
    with pytest.raises(KeyboardInterrupt):
        _loop(w, crash_at=0, run_options={"control": "zz"}).run()
    # an iteration on record (here a finished run): the options are fixed
    rec = {"iteration": 0, "database_size": 50, "global_distance": 1.0, "stop": "finished (test)"}
    (w / "iterations" / "000" / "record.json").write_text(json.dumps(rec))
    with pytest.raises(RunFolderError) as exc:
        _loop(w, run_options={"control": "all"}, radius_factor=0.05).run()
    msg = str(exc.value)
    assert 'caller.control: recorded "zz", now "all"' in msg
    assert "sampling.clustering.radius_factor: recorded 0.3, now 0.05" in msg
    (w / "summary.json").write_text('{"iterations": [{"iteration": 0, "datab')      # truncated by a crash
    loop = _loop(w, run_options={"control": "zz"})
    assert loop.run() == [rec]
    summary = json.loads((w / "summary.json").read_text())
    assert summary["iterations"] == [rec] and summary["options"] == recorded
    loop.write_summary(extra_field=[1, 2])
    assert json.loads((w / "summary.json").read_text())["extra_field"] == [1, 2]


def test_resume_with_another_oracle_of_the_same_name_is_refused(tmp_path):
    """Before: the loop recorded an oracle by its name only, and a run folder of one model,
    resumed with another of the same name, mixed the two models' data (issue 36, item 7).
    Now its class, model and parameters are recorded, and checked like the other options."""
    w = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        _loop(w, crash_at=0).run()
    recorded = json.loads((w / "run_options.json").read_text())["options"]["regions"]["m"]["oracle"]
    assert recorded == {"class": "ddfenics.oracle.LinearElasticOracle", "name": "linear_elastic",
                        "parameters": {"E": 100.0, "nu": 0.3, "gdim": 3}}
    rec = {"iteration": 0, "database_size": 50, "global_distance": 1.0, "stop": "finished (test)"}
    (w / "iterations" / "000" / "record.json").write_text(json.dumps(rec))
    with pytest.raises(RunFolderError) as exc:
        _loop(w, oracle=LinearElasticOracle(120.0, NU)).run()
    assert "regions.m.oracle.parameters.E: recorded 100.0, now 120.0" in str(exc.value)
    assert _loop(w).run() == [rec]          # the same oracle resumes


def test_a_model_where_an_oracle_belongs_is_refused_at_once():
    """Before: a material model passed as the oracle failed at run(), "no attribute 'name'"."""
    from ddfenics.materials import DruckerPrager
    with pytest.raises(TypeError, match=r"needs an oracle .*a DruckerPrager has no name.* wrap it"):
        RegionSampling(DruckerPrager(), METRIC)


def test_oracle_record_of_a_yade_cell_and_a_model_oracle():
    from ddfenics.materials import DruckerPrager, DruckerPragerOracle
    from ddfenics.sampling.orchestrator import oracle_record
    from micro_yade import YadeUnitCellOracle
    a, b = (oracle_record(DruckerPragerOracle(DruckerPrager(friction_angle=phi))) for phi in (30.0, 35.0))
    assert a["model"] == "ddfenics.materials.drucker_prager.DruckerPrager" and a["name"] == b["name"]
    assert a["parameters"]["friction_angle"] == 30.0 and b["parameters"]["friction_angle"] == 35.0
    cells = [oracle_record(YadeUnitCellOracle({"n_particles": n}, workdir="unused")) for n in (200, 300)]
    assert cells[0]["parameters"]["cell"]["n_particles"] == 200 and cells[0] != cells[1]
    json.dumps(cells)


def test_control_mask_names_one_or_several_strain_controlled_components():
    np.testing.assert_array_equal(control_mask("zz"), [True, True, False, True, True, True])
    np.testing.assert_array_equal(control_mask("zz,xx"), [False, True, False, True, True, True])
    np.testing.assert_array_equal(control_mask(["xx", "zx"]), [False, True, True, True, False, True])
    assert not control_mask("all").any() and not control_mask(None).any()
    with pytest.raises(ValueError, match="qq"):
        control_mask("zz,qq")


def test_control_rule_changes_the_control_from_an_iteration_on():
    """Mixed control (eps_zz) in iterations 0-1, pure strain control from 2, eps_xx from 4; the
    changes apply in iteration order whatever order they are given in; bad names, iterations
    and items are refused with the item named."""
    rule = ControlRule("zz", ((4, "xx"), (2, "all")))
    assert not RegionSampling(LinearElasticOracle(), Metric.isotropic(1.0, 0.3), rule).mask(2, 0).any()   # the form it takes
    for it, expected in ((0, control_mask("zz")), (1, control_mask("zz")), (2, np.zeros(6, bool)),
                         (3, np.zeros(6, bool)), (4, control_mask("xx")), (9, control_mask("xx"))):
        np.testing.assert_array_equal(rule(it, 5), expected)
    with pytest.raises(ValueError, match="qq"):
        ControlRule("zz", ((2, "qq"),))
    with pytest.raises(ValueError, match="iteration >= 0"):
        ControlRule("zz", ((-1, "all"),))
    regions = ["outside", "inside"]
    assert parse_control_changes(["2:inside=all", "4: inside = xz", "3:outside=zz,xx"], regions) == \
        {"outside": ((3, "zz,xx"),), "inside": ((2, "all"), (4, "xz"))}
    rules = region_controls({"outside": "zz", "inside": "xz"}, ["2:inside=all"])
    assert rules == {"outside": ControlRule("zz"), "inside": ControlRule("xz", ((2, "all"),))}
    for item, what in (("2inside=all", "ITER:REGION"), ("x:inside=all", "ITER:REGION"),
                       ("2:band=all", "no region 'band'"), ("2:inside=zw", "zw")):
        with pytest.raises(ValueError, match=what) as e:
            parse_control_changes([item], regions)
        assert item in str(e.value)
