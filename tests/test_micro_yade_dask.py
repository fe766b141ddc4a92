"""Campaigns over executors: the default local pool and a Dask LocalCluster give
the same responses, in order."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from ddfenics.data.loading_path import LoadingPath
from micro_yade import CampaignError, JobError, YadeUnitCellOracle, run_jobs
from yade_support import SPHERE_CELL, TRIAXIAL_MASK, YADE_MARKS, prepared_oracle

pytestmark = YADE_MARKS

CELL = SPHERE_CELL
FREE = TRIAXIAL_MASK


def paths():
    a = np.zeros((3, 6))
    a[:, 2] = -0.002                                 # triaxial compression
    b = np.zeros((3, 6))
    b[:, 4] = 0.002                                  # shear in xz, other stresses held
    mb = np.ones(6, bool)
    mb[4] = False
    return [LoadingPath(a, FREE, metadata={"k": 0}), LoadingPath(b, mb, metadata={"k": 1})]


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    return prepared_oracle(CELL, tmp_path_factory.getbasetemp() / "micro_yade")


@pytest.fixture(scope="module")
def pool_results(oracle):
    return oracle.run_many(paths())                  # default: local pool


def test_local_pool_preserves_order(pool_results):
    assert [r.metadata["k"] for r in pool_results] == [0, 1]
    assert pool_results[0].strain[-1, 2] == pytest.approx(-0.006, abs=1e-12)
    assert pool_results[1].strain[-1, 4] == pytest.approx(0.006, abs=1e-12)


def test_dask_local_cluster_gives_the_same_responses(oracle, pool_results):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, processes=False, threads_per_worker=1,
                                  dashboard_address="127.0.0.1:0",
                                  worker_dashboard_address="127.0.0.1:0") as cluster, \
            distributed.Client(cluster) as client:
        o = YadeUnitCellOracle(CELL, workdir=oracle.workdir, executor=client, retries=0)
        got = o.run_many(paths())
    for a, b in zip(got, pool_results):
        assert np.array_equal(a.stress, b.stress) and np.array_equal(a.strain, b.strain)
        assert np.array_equal(a.dissipation, b.dissipation)


def test_any_executor_and_partial_failure(oracle, pool_results, capsys):
    twin = LoadingPath(paths()[0].increments, FREE, metadata={"k": "twin"})   # its own folder
    ok, bad = oracle.job_files([paths()[0], twin])
    (bad.parent / "path.json").write_text("{not json")
    capsys.readouterr()
    with ThreadPoolExecutor(2) as ex:
        res = run_jobs([ok, bad], ex, retries=0)
    assert res[0].ok and not res[1].ok and res[1].error.kind == "spec"
    # one progress line per finished job (not a terminal: plain lines), the last with nothing left
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and all(line.startswith("campaign: job ") for line in lines), lines
    assert sorted(line.split()[3] for line in lines) == ["FAILED", "done"]
    assert lines[-1].startswith("campaign: job 2/2 ") and lines[-1].endswith("about 0:00:00 left")
    assert np.array_equal(res[0].response.stress, pool_results[0].stress)
    with pytest.raises(TypeError, match="Executor"):
        run_jobs([ok], executor="not an executor")


def test_failed_jobs_cost_one_experiment_each(oracle, tmp_path):
    o = YadeUnitCellOracle(CELL, workdir=oracle.workdir, retries=0,
                           control={"max_hold_strain": 0.005})
    inc = np.zeros((2, 6))
    inc[:, 2] = -400.0                               # unreachable axial stress
    good, bad = paths()[0], LoadingPath(inc, np.ones(6, bool))
    outcomes = o.run_many([good, bad])            # the Oracle protocol: failures in place
    assert not isinstance(outcomes[0], Exception) and isinstance(outcomes[1], JobError)
    assert outcomes[1].kind == "infeasible"
    with pytest.raises(CampaignError) as exc:      # run_all raises, good responses kept
        o.run_all([good, bad])
    e = exc.value
    assert e.results[0] is not None and e.results[1] is None
    assert list(e.failures) == [1] and e.failures[1].kind == "infeasible"
