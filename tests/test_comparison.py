"""ddfenics.comparison: two runs' summaries compared leaf by leaf, wall times aside."""

import json

from ddfenics.comparison import is_wall_time, main, run_differences, summary_differences


def _write(path, summary):
    path.mkdir(parents=True, exist_ok=True)
    (path / "summary.json").write_text(json.dumps(summary))


SUMMARY = {"iterations": [{"stress_error": 0.0827, "iterations_per_step": [3, 4], "wall_time_s": 12.0,
                           "stop": None}],
           "total_wall_time_s": 40.0, "options": {"case": "band"}}


def test_wall_times_are_left_out_and_round_off_accepted(tmp_path):
    other = json.loads(json.dumps(SUMMARY))
    other["iterations"][0] |= {"wall_time_s": 7.5, "stress_error": 0.0827 * (1 + 1e-12)}
    other["total_wall_time_s"] = 21.0
    _write(tmp_path / "a", SUMMARY)
    _write(tmp_path / "b", other)
    assert run_differences(tmp_path / "a", tmp_path / "b") == []
    assert main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0


def test_every_differing_leaf_is_listed(tmp_path):
    other = json.loads(json.dumps(SUMMARY))
    other["iterations"][0] |= {"stress_error": 0.0857, "iterations_per_step": [3, 5], "stop": "budget"}
    other["options"]["case"] = "localise"
    del other["total_wall_time_s"]     # a wall time: not compared, even when absent
    _write(tmp_path / "a", SUMMARY)
    _write(tmp_path / "b", other)
    diffs = summary_differences(tmp_path / "a" / "summary.json", tmp_path / "b" / "summary.json")
    assert sorted(d.split(":")[0] for d in diffs) == [
        "iterations[0].iterations_per_step[1]", "iterations[0].stop", "iterations[0].stress_error", "options.case"]
    assert summary_differences(tmp_path / "a" / "summary.json", tmp_path / "b" / "summary.json", rtol=0.1) == [
        d for d in diffs if "stress_error" not in d]
    assert main([str(tmp_path / "a"), str(tmp_path / "b")]) == 1


def test_a_missing_file_is_a_difference(tmp_path):
    _write(tmp_path / "a", SUMMARY)
    (tmp_path / "b").mkdir()
    assert run_differences(tmp_path / "a", tmp_path / "b") == [f"summary.json missing in {tmp_path / 'b'}"]


def test_wall_time_keys():
    assert all(map(is_wall_time, ["wall_time_s", "total_wall_time_s", "wall_s", "seconds"]))
    assert not any(map(is_wall_time, ["stress_error", "wallet", "n_steps", "time", "t"]))


def test_round_off_of_a_vanishing_quantity_agrees_and_nothing_larger(tmp_path):
    """Where the data hold the solution, a global distance of 1e-14 on one run is 1.4e-14 on
    another: both below ZERO (1e-12) agree; 1e-11 against 1.4e-11 do not, nor 0 against 1e-11."""
    for a, b, same in ((1.2e-14, 1.45e-14, True), (1e-11, 1.4e-11, False), (0.0, 1e-11, False)):
        _write(tmp_path / "a", {"global_distance": a})
        _write(tmp_path / "b", {"global_distance": b})
        assert (summary_differences(tmp_path / "a" / "summary.json", tmp_path / "b" / "summary.json") == []) is same
    assert summary_differences(tmp_path / "a" / "summary.json", tmp_path / "b" / "summary.json", zero=1e-10) == []
