"""`sm2p bench pomdp`: one JSON line per problem, runs resumed from runs.jsonl, the interval by
hand, seeds, and one-line user errors."""
import json

import numpy as np
import pytest

from companion.cli import main
from planners.abt import ABTPlanner, Budget
from planners.benchmarks.bench_runs import RunKey, RunRecord, prior_start_value, problem_of, start_value, true_state
from planners.benchmarks.pomdp_bench import PomdpBenchOptions, adjusted_mean, interval95, problem_line, run_keys
from planners.benchmarks.suite import PROBLEMS
from rocksample_support import best_tour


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


# ----- start states: stratified over the initial support, and the start-value adjustment ----------

def _support_of_sampling(problem, draws=20000):
    rows = problem.sample_initial_states(draws, np.random.default_rng(3))
    return {tuple(r) for r in rows}


@pytest.mark.parametrize("name", ["rocksample-7-8", "tag"])
def test_initial_support_is_what_sampling_draws(name):
    problem = PROBLEMS[name].make()
    support = problem.enumerate_initial_states()
    assert len({tuple(r) for r in support}) == len(support) == (256 if name == "rocksample-7-8" else 29 * 29)
    assert {tuple(r) for r in support} == _support_of_sampling(problem)


def test_stratified_runs_visit_every_start_state_once_and_seeds_differ():
    problem = PROBLEMS["rocksample-7-8"].make()

    def masks(seed, runs):
        return [int(true_state(problem, RunKey("rocksample-7-8", "abt", k, seed, 1.0, 90, "stratified"))[0][2])
                for k in runs]

    first = masks(0, range(256))
    assert sorted(first) == list(range(256))
    assert masks(0, range(256, 260)) == first[:4]            # a second pass repeats the order
    assert masks(1, range(256)) != first                      # another seed, another order
    assert masks(0, range(5)) == first[:5]
    # "sampled" keeps the bench lines of before: run k's own generator draws the state.
    key = RunKey("rocksample-7-8", "abt", 7, 0, 1.0, 90)
    assert key.starts == "sampled"
    expected = problem.sample_initial_states(1, np.random.default_rng([0, 7]))[0]
    assert np.array_equal(true_state(problem, key)[0], expected)
    # a stratified run plans with run k's own generator, untouched by the choice of its state
    b = true_state(problem, RunKey("rocksample-7-8", "abt", 7, 0, 1.0, 90, "stratified"))[1].random()
    assert b == np.random.default_rng([0, 7]).random()


def test_adjusted_mean_is_the_fitted_line_at_the_prior_start_value():
    from scipy.stats import linregress, t

    rng = np.random.default_rng(5)
    values = rng.normal(27.0, 4.0, size=40)
    returns = 1.1 * values - 9.0 + rng.normal(0.0, 2.0, size=40)
    mean, half = adjusted_mean(list(returns), list(values), 28.5)
    fit = linregress(values - 28.5, returns)  # the intercept is the line's value at the prior
    assert abs(mean - fit.intercept) < 1e-9
    assert abs(half - t.ppf(0.975, 38) * fit.intercept_stderr) < 1e-9
    assert abs(mean - (1.1 * 28.5 - 9.0)) < half < 0.7 * interval95(list(returns))
    assert adjusted_mean([1.0, 2.0], [3.0, 4.0], 3.5) is None
    assert adjusted_mean([1.0, 2.0, 3.0], [4.0, 4.0, 4.0], 3.5) is None


SMALL_RS_ROCKS = ((1, 1), (3, 2), (2, 4))


def _small_rocksample():
    from planners.benchmarks.rocksample import RockSample

    return RockSample(size=5, rocks=SMALL_RS_ROCKS, start=(0, 2))


def test_prior_start_value_is_the_mean_best_tour_over_the_rock_masks():
    problem = _small_rocksample()
    expected = np.mean([best_tour(problem, 0, 2, mask) for mask in range(8)])
    assert abs(prior_start_value(problem) - expected) < 1e-5
    state = np.array([0.0, 2.0, 5.0])
    assert abs(start_value(problem, state) - best_tour(problem, 0, 2, 5)) < 1e-5


def test_bench_line_carries_the_start_values_of_its_runs():
    records = [RunRecord(RunKey("rocksample-7-8", "abt", k, 0, 1.0, 90, "stratified"), ret, 10, True, 1, 1, 1.0,
                         0.5, 0.5, 1.0, start_value=v)
               for k, (ret, v) in enumerate([(12.0, 20.0), (21.0, 29.0), (17.0, 26.0), (25.0, 33.0)])]
    options = PomdpBenchOptions(problems=("rocksample-7-8",), runs=4, planners=("abt",))
    line = problem_line("rocksample-7-8", options, records)
    prior = prior_start_value(problem_of(PROBLEMS["rocksample-7-8"]))
    assert line["starts"] == "stratified" and line["abt"]["start_value_mean"] == 27.0
    assert line["abt"]["start_value_prior"] == round(prior, 3)
    mean, half = adjusted_mean([12.0, 21.0, 17.0, 25.0], [20.0, 29.0, 26.0, 33.0], prior)
    assert line["abt"]["return_mean_adjusted"] == round(mean, 3)
    assert line["abt"]["return_mean"] == 18.75 and line["target_met"] is False
    older = [RunRecord(**{**r.__dict__, "start_value": None}) for r in records]  # records from before
    assert "return_mean_adjusted" not in problem_line("rocksample-7-8", options, older)["abt"]
