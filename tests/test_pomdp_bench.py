"""`sm2p bench pomdp`: one JSON line per problem, runs resumed from runs.jsonl, the interval by
hand, seeds, and one-line user errors."""
import json

import numpy as np
import pytest

from companion.cli import main
from planners.abt import ABTConfig, ABTPlanner, Budget
from planners.benchmarks.bench_runs import RunKey, problem_of, true_state
from planners.benchmarks.pomdp_bench import PomdpBenchOptions, interval95, run_keys
from planners.benchmarks.suite import PROBLEMS


def test_interval_is_the_student_t_half_width():
    # mean 2.5, sd 1.2910 (ddof 1), n 4: t(0.975, 3) = 3.1824 from the table -> 3.1824 * 1.2910 / 2
    assert abs(interval95([1.0, 2.0, 3.0, 4.0]) - 2.0543) < 1e-3
    assert interval95([5.0]) is None


def test_abt_and_pomcp_of_a_run_share_the_true_state_and_seeds_differ():
    keys = run_keys(PomdpBenchOptions(problems=("rocksample-7-8",), runs=3, planners=("abt", "pomcp")))
    assert [(k.run, k.planner) for k in keys] == [(0, "abt"), (0, "pomcp"), (1, "abt"), (1, "pomcp"),
                                                  (2, "abt"), (2, "pomcp")]
    fewer = run_keys(PomdpBenchOptions(problems=("tag",), runs=3, pomcp_runs=1))
    assert [(k.run, k.planner) for k in fewer] == [(0, "abt"), (0, "pomcp"), (1, "abt"), (2, "abt")]
    later = run_keys(PomdpBenchOptions(problems=("tag",), runs=3, planners=("abt",), first_run=1))
    assert [k.run for k in later] == [1, 2]
    problem = PROBLEMS["rocksample-7-8"].make()
    a, _ = true_state(problem, keys[0])
    b, _ = true_state(problem, keys[1])
    assert np.array_equal(a, b)
    masks = {int(true_state(problem, RunKey("rocksample-7-8", "abt", k, seed, 1.0, 90))[0][2])
             for seed in (0, 1) for k in range(4)}
    assert len(masks) > 4  # another seed, other start states


def test_abt_hypothesis_planning_is_seeded():
    spec = PROBLEMS["rocksample-7-8"]
    problem = problem_of(spec)

    def root_values(seed):
        planner = ABTPlanner(problem, spec.abt, rng=np.random.default_rng(seed))
        planner.improve(Budget(episodes=600))
        return planner.action_values()

    q0, n0 = root_values(0)
    q1, n1 = root_values(0)
    q2, n2 = root_values(1)
    assert np.array_equal(n0, n1) and np.allclose(q0, q1, equal_nan=True)
    assert not (np.array_equal(n0, n2) and np.allclose(q0, q2, equal_nan=True))


@pytest.mark.slow
def test_bench_prints_one_line_per_problem_and_resumes(tmp_path, capsys):
    pytest.importorskip("pomdp_py")
    argv = ["bench", "pomdp", "--problem", "tag", "--problem", "rocksample-7-8", "--runs", "2",
            "--seconds-per-step", "0.02", "--max-steps", "3", "--workers", "1", "--out", str(tmp_path)]
    assert main(argv) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    first = [json.loads(line) for line in lines]
    assert [x["problem"] for x in first] == ["Tag", "RockSample(7,8)"]
    for out in first:
        for planner in ("abt", "pomcp"):
            assert out[planner]["runs"] == 2 and out[planner]["model_steps_per_s"] > 0
            assert out[planner]["steps_mean"] <= 3
        assert "model_steps_ratio" in out and "return_ci95" in out["abt"] and out["discount"] == 0.95
    stored = (tmp_path / "runs.jsonl").read_text().splitlines()
    assert len(stored) == 8
    # A torn last line (a kill mid-write) is ignored; nothing is run again.
    with (tmp_path / "runs.jsonl").open("a") as f:
        f.write('{"key": {"problem": "tag"')
    assert main(argv) == 0
    again = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert [x["abt"] for x in again] == [x["abt"] for x in first]
    assert len((tmp_path / "runs.jsonl").read_text().splitlines()) == 9


@pytest.mark.parametrize("argv, flag", [
    (["--problem", "tag", "--runs", "0"], "--runs"),
    (["--problem", "tag", "--planners", "abt,despot"], "--planners"),
    (["--problem", "rocksample-5-5"], "--problem"),
    (["--problem", "tag", "--seconds-per-step", "-1"], "--seconds-per-step"),
    (["--problem", "tag", "--first-run", "-2"], "--first-run"),
])
def test_bench_rejects_bad_flags_in_one_line(argv, flag, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "pomdp", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0]
