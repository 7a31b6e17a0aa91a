"""The weighted particle filter (planners.pomdp.belief.SIRUpdater with resample_below < 1) and ABT's
own root belief (ABTConfig.belief_particles), against RockSample's exact posterior: its rocks are
independent a priori and a check informs only its own rock, so the posterior is a product of
per-rock Bayes updates, computed here by hand."""
import math

import numpy as np
import pytest

from planners.abt import ABTConfig, ABTPlanner, Budget
from planners.benchmarks.rocksample import RockSample, RockSampleChange
from planners.pomdp.belief import ParticleBelief, SIRUpdater, effective_sample_size

NORTH, EAST, CHECK = 0, 1, 5
GOOD, BAD, NONE = 1.0, 2.0, 0.0
# (action, observation) from RockSample(7,8)'s start (0, 3): weak checks from afar, a contradiction,
# and two moves, so the posterior leaves most of the 256 masks plausible.
SCRIPT = ((CHECK + 0, GOOD), (CHECK + 3, BAD), (EAST, NONE), (CHECK + 3, GOOD), (CHECK + 3, GOOD),
          (CHECK + 7, BAD), (NORTH, NONE), (CHECK + 4, GOOD), (CHECK + 6, BAD))


def exact_marginals(problem, script):
    """P(rock i good | script), rock by rock: prior 1/2, each check of rock i at distance d is right
    with probability (1 + 2^(-d/20)) / 2."""
    x, y = problem.start
    p = np.full(problem.num_rocks, 0.5)
    for action, obs in script:
        if action == NORTH:
            y += 1
        elif action == EAST:
            x += 1
        elif action >= CHECK:
            i = action - CHECK
            rx, ry = problem.rocks[i]
            right = 0.5 * (1.0 + 2.0 ** (-math.hypot(x - rx, y - ry) / 20.0))
            like_good, like_bad = (right, 1 - right) if obs == GOOD else (1 - right, right)
            p[i] = p[i] * like_good / (p[i] * like_good + (1 - p[i]) * like_bad)
    return p


def marginals(states, weights=None):
    bits = (states[:, 2].astype(np.int64)[:, None] >> np.arange(8)) & 1
    w = np.full(states.shape[0], 1.0 / states.shape[0]) if weights is None else weights
    return w @ bits


def run_filter(problem, n, resample_below, seed=0):
    rng = np.random.default_rng(seed)
    sir = SIRUpdater(problem, n, resample_below)
    belief = sir.initial(rng)
    resampled = []
    for action, obs in SCRIPT:
        belief = sir.update(belief, action, np.array([obs]), rng)
        resampled.append(belief.weights is None)
    return belief, resampled


def test_weighted_filter_matches_the_exact_posterior():
    problem = RockSample()
    exact = exact_marginals(problem, SCRIPT)
    assert exact[3] > 0.5 > exact[7] and exact[4] > 0.95  # the script's answer is not the prior's
    # Never resampled (pure importance sampling): a marginal's standard error is sqrt(p(1-p)/ESS).
    belief, _ = run_filter(problem, 20_000, 0.0)
    ess = effective_sample_size(belief.normalised_weights())
    assert ess > 500
    error = np.abs(marginals(belief.states, belief.normalised_weights()) - exact)
    assert np.all(error < 4 * np.sqrt(exact * (1 - exact) / ess) + 1e-3)
    # Resampled below half the particles: each resample adds its own noise, so a looser bound,
    # still far tighter than the distance between the prior and the answer (over 0.4 on five rocks).
    runs = [run_filter(problem, 20_000, 0.5, seed=seed) for seed in (0, 1)]
    for resampled, flags in runs:
        assert any(flags)
        assert np.max(np.abs(marginals(resampled.states, resampled.normalised_weights()) - exact)) < 0.1
    assert not np.array_equal(runs[0][0].states, runs[1][0].states)  # another seed, other particles


def test_weights_are_carried_until_the_effective_size_falls_below_the_threshold():
    problem = RockSample()
    rng = np.random.default_rng(3)
    sir = SIRUpdater(problem, 4_000, resample_below=0.5)
    start = sir.initial(rng)
    moved = sir.update(start, EAST, np.array([NONE]), rng)  # a move: every particle as likely
    assert moved.weights is not None and np.allclose(moved.weights, 1 / 4_000)
    assert np.array_equal(moved.states[:, 2], start.states[:, 2])  # the same particles, none drawn again
    # Rock 0 checked from (1, 3), sqrt(10) cells away: right with p = (1 + 2^(-sqrt(10)/20)) / 2.
    checked = sir.update(moved, CHECK + 0, np.array([GOOD]), rng)
    right = 0.5 * (1 + 2 ** (-math.sqrt(10) / 20))
    like = np.where(moved.states[:, 2].astype(np.int64) & 1 == 1, right, 1 - right)
    ess = like.sum() ** 2 / np.dot(like, like)
    assert 0.5 * 4_000 < ess < 0.6 * 4_000  # about 0.55 N: kept with its weights, not resampled
    assert checked.weights is not None and np.allclose(checked.weights, like / like.sum())
    # A run of checks brings the effective size below half: then the filter resamples, to N rows.
    _, resampled = run_filter(problem, 4_000, 0.5)
    assert any(resampled) and not all(resampled)
    classic, always = run_filter(problem, 4_000, 1.0)
    assert all(always) and classic.states.shape[0] == 4_000


def test_resampling_every_step_loses_the_masks_that_the_weights_keep():
    # The drift the weights avoid: rock 3 checked from six cells away (right with p = 0.91), the
    # answers alternating, so the exact posterior is the prior again after every second check.
    # Resampled after each check, 600 particles over 256 masks keep a fraction of their masks;
    # with the weights carried (the effective size about 0.6 N, well above 0.5 N), every particle stays.
    problem = RockSample()
    script = [(CHECK + 3, GOOD), (CHECK + 3, BAD)] * 30

    def after(resample_below):
        rng = np.random.default_rng(5)
        sir = SIRUpdater(problem, 600, resample_below)
        belief = start = sir.initial(rng)
        for action, obs in script:
            belief = sir.update(belief, action, np.array([obs]), rng)
        return start, belief

    start, classic = after(1.0)
    _, weighted = after(0.5)
    masks = np.unique(start.states[:, 2]).shape[0]
    assert masks > 200
    assert np.array_equal(weighted.states, start.states)
    assert np.allclose(weighted.normalised_weights(), 1 / 600)
    assert np.unique(classic.states[:, 2]).shape[0] < 0.5 * masks


def _filtered_planner(problem, seed=0, n=20_000):
    config = ABTConfig(exploration=4.0, max_depth=40, leaf_value="mdp", belief_particles=n)
    return ABTPlanner(problem, config, rng=np.random.default_rng(seed))


def test_abt_root_belief_follows_the_exact_posterior_with_its_own_filter():
    problem = RockSample()
    exact = exact_marginals(problem, SCRIPT)
    planner = _filtered_planner(problem)
    tree_only = ABTPlanner(problem, ABTConfig(exploration=4.0, max_depth=40, leaf_value="mdp"),
                           rng=np.random.default_rng(0))
    assert planner.num_root_particles == 20_000  # the initial belief is the filter's size
    for action, obs in SCRIPT:
        for p in (planner, tree_only):
            p.improve(Budget(episodes=200))
        report = planner.update(action, np.array([obs]))
        tree_only.update(action, np.array([obs]))
        assert report.particles_from_filter == 20_000 and report.particles_from_tree == 0
        assert not report.deprived and report.particles_replenished == 0
    assert np.max(np.abs(marginals(planner.root_particles) - exact)) < 0.1
    # The plausible masks stay in the root; the tree's own belief keeps only the few states its
    # episodes happened to draw, and its marginals are far from the answer.
    distinct = np.unique(planner.root_particles[:, 2]).shape[0]
    assert distinct > 100 and distinct > 10 * np.unique(tree_only.root_particles[:, 2]).shape[0]
    assert np.max(np.abs(marginals(tree_only.root_particles) - exact)) > 0.3


def test_rebuild_keeps_the_filter_and_reset_root_restarts_it():
    problem = RockSample()
    planner, twin = _filtered_planner(problem, n=2_000), _filtered_planner(problem, n=2_000)
    for p in (planner, twin):
        p.improve(Budget(episodes=100))
        p.update(CHECK + 0, np.array([GOOD]))  # effective size about 0.56 N: the weights are carried
    assert planner._belief.weights is not None
    kept = planner.root_particles.copy()
    planner.rebuild()
    assert np.array_equal(planner.root_particles, kept) and planner.num_episodes == 0
    # The rebuilt planner's next root comes from the same weighted filter as its twin's: had the
    # rebuild restarted the filter from the drawn states, the draws would differ.
    for p in (planner, twin):
        p.update(EAST, np.array([NONE]))
    assert np.array_equal(planner.root_particles, twin.root_particles)
    # An external belief with every rock bad: the filter starts from it, so the next root does too.
    all_bad = problem.sample_initial_states(500, np.random.default_rng(1))
    all_bad[:, 2] = 0
    planner.reset_root(all_bad)
    planner.improve(Budget(episodes=100))
    planner.update(EAST, np.array([NONE]))
    assert planner.num_root_particles == 2_000 and np.all(planner.root_particles[:, 2] == 0)


def test_added_root_particles_join_the_filter():
    problem = RockSample()
    planner = _filtered_planner(problem, n=2_000)
    all_bad = problem.sample_initial_states(2_000, np.random.default_rng(1))
    all_bad[:, 2] = 0
    planner.add_root_particles(all_bad)
    planner.improve(Budget(episodes=100))
    planner.update(EAST, np.array([NONE]))
    # Half the filter's weight is now on the added states (plus the prior's own 1/256 of mask 0).
    share = np.mean(planner.root_particles[:, 2] == 0)
    assert abs(share - (0.5 + 0.5 / 256)) < 0.05


def test_an_impossible_observation_falls_back_to_the_tree_and_reports_deprivation():
    problem = RockSample()
    planner = _filtered_planner(problem, n=2_000)
    planner.improve(Budget(episodes=300))
    report = planner.update(CHECK + 0, np.array([NONE]))  # a check never answers "none"
    assert report.deprived and report.particles_from_filter == 0
    assert planner.num_root_particles == 0
    # Without a reset it stays deprived: the filter does not go on from the belief before that step.
    report = planner.update(EAST, np.array([NONE]))
    assert report.deprived and report.particles_from_filter == 0
    fallback = problem.sample_initial_states(300, np.random.default_rng(2))
    planner.reset_root(fallback)
    report = planner.update(EAST, np.array([NONE]))
    assert not report.deprived and report.particles_from_filter == 2_000


def test_a_filter_with_no_live_particle_restarts_from_the_trees_states():
    problem = RockSample()
    planner = _filtered_planner(problem, n=2_000)
    planner.improve(Budget(episodes=300))
    exited = problem.sample_initial_states(50, np.random.default_rng(3))
    exited[:, 0] = problem.size  # every filter particle has left the grid: none can explain a step
    planner._belief = ParticleBelief(exited, np.ones(50, bool))
    report = planner.update(EAST, np.array([NONE]))
    assert not report.deprived and report.particles_from_filter == 0
    assert report.particles_from_tree + report.particles_replenished == planner.num_root_particles > 0
    tree_states = planner.root_particles.copy()
    report = planner.update(NORTH, np.array([NONE]))
    assert report.particles_from_filter == 2_000
    assert set(np.unique(planner.root_particles[:, 2])) <= set(np.unique(tree_states[:, 2]))


def test_filter_settings_are_validated():
    with pytest.raises(ValueError, match="belief_particles"):
        ABTConfig(belief_particles=-1)
    with pytest.raises(ValueError, match="belief_resample_below"):
        ABTConfig(belief_resample_below=1.5)
    with pytest.raises(ValueError, match="resample_below"):
        SIRUpdater(RockSample(), 10, resample_below=-0.1)

    class NoLikelihood(RockSample):
        observation_likelihood = None

    with pytest.raises(ValueError, match="observation_likelihood"):
        ABTPlanner(NoLikelihood(), ABTConfig(belief_particles=10), rng=np.random.default_rng(0))
    planner = ABTPlanner(RockSample(), ABTConfig(belief_particles=10), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="observation_likelihood"):
        planner.apply_change(RockSampleChange(((1, 3),)), problem=NoLikelihood())
    assert np.array_equal(ParticleBelief(np.zeros((4, 3)), np.zeros(4, bool)).normalised_weights(), np.full(4, 0.25))
