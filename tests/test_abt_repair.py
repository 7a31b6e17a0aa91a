"""Model change: ABT repairs the affected episodes (history correction) instead of rebuilding."""
import time

import numpy as np
import pytest

from planners.abt import ABTConfig, ABTPlanner, Budget
from planners.benchmarks.rocksample import RockSample, RockSampleChange
from test_abt_core import assert_max_statistics_match_the_episodes, assert_mean_statistics_match_the_episodes

CHANGE = RockSampleChange(cells=((0, 4), (1, 4)))  # north of the start: ~20% of the episodes


def _planned(backup="mean", episodes=4000, seed=0):
    problem = RockSample()
    planner = ABTPlanner(problem, ABTConfig(exploration=4.0, max_depth=60, backup=backup),
                         rng=np.random.default_rng(seed))
    planner.improve(Budget(episodes=episodes))
    return problem, planner


def _states_in_cells(planner, cells):
    store = planner.store
    live = store.state[np.flatnonzero(store.live[: store.size])]
    return sum(int(np.sum((live[:, 0] == x) & (live[:, 1] == y))) for x, y in cells)


@pytest.mark.parametrize("backup", ["mean", "max"])
def test_no_episode_passes_through_the_blocked_cells_and_statistics_are_exact(backup):
    problem, planner = _planned(backup)
    before = _states_in_cells(planner, CHANGE.cells)
    assert before > 100
    episodes = planner.num_episodes
    report = planner.apply_change(CHANGE, problem=problem.with_change(CHANGE))
    assert not report.rebuilt and 0.05 * episodes < report.episodes_affected < 0.5 * episodes
    assert planner.num_episodes == episodes          # repaired, not dropped
    assert _states_in_cells(planner, CHANGE.cells) == 0
    if backup == "mean":
        assert_mean_statistics_match_the_episodes(planner)
    else:
        assert_max_statistics_match_the_episodes(planner)
    # The repaired tree keeps planning on the changed model.
    planner.improve(Budget(episodes=500))
    assert _states_in_cells(planner, CHANGE.cells) == 0


def test_repair_is_cheaper_than_rebuilding_to_the_same_episodes():
    problem, planner = _planned(episodes=6000)
    changed = problem.with_change(CHANGE)
    t0 = time.perf_counter()
    report = planner.apply_change(CHANGE, problem=changed)
    repair_seconds = time.perf_counter() - t0
    fresh = ABTPlanner(changed, planner.config, rng=np.random.default_rng(1), root_particles=planner.root_particles)
    t0 = time.perf_counter()
    rebuilt = fresh.improve(Budget(episodes=planner.num_episodes))
    rebuild_seconds = time.perf_counter() - t0
    assert report.seconds <= repair_seconds
    # The work, counted in generative-model steps (tree and rollouts): a count, not a timing, so a
    # loaded machine cannot fail it; the seconds are printed (timings are the benchmarks').
    assert 0 < report.model_steps < 0.7 * rebuilt.model_steps, (report.model_steps, rebuilt.model_steps)
    print(f"repair {repair_seconds:.3f} s for {report.episodes_affected} episodes; "
          f"rebuild {rebuild_seconds:.3f} s for {fresh.num_episodes}")


def test_a_change_touching_almost_everything_rebuilds():
    problem, planner = _planned(episodes=1000)
    everything = RockSampleChange(cells=tuple((x, y) for x in range(7) for y in range(7)))
    particles = planner.num_root_particles
    report = planner.apply_change(everything, problem=problem)
    assert report.rebuilt and planner.num_episodes == 0 and planner.num_root_particles == particles
    assert planner.improve(Budget(episodes=50)).episodes == 50


def test_a_change_touching_nothing_changes_nothing():
    problem, planner = _planned(episodes=500)
    far = RockSampleChange(cells=((6, 6),))
    assert _states_in_cells(planner, far.cells) == 0      # the far corner is not in the tree
    q_before = planner.tree.q_sum[: planner.tree.size].copy()
    report = planner.apply_change(far, problem=problem.with_change(far))
    assert report.episodes_affected == 0 and not report.rebuilt
    assert np.array_equal(q_before, planner.tree.q_sum[: planner.tree.size])
