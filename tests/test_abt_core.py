"""ABT internals: UCB selection, observation grouping, episode bookkeeping, budgets, statistics."""
import numpy as np
import pytest

from planners.abt import ABTConfig, ABTPlanner, Budget
from planners.abt.kernels import ucb_select
from planners.abt.observation_index import GridObservationIndex
from planners.abt.tree import BeliefTree
from planners.benchmarks.rocksample import RockSample
from planners.benchmarks.tiger import Tiger
from planners.pomdp.problem import StepResult, check_step_result


def test_ucb_takes_untried_actions_first_and_spreads_a_batch():
    tree = BeliefTree(num_actions=3, observation_dim=1)
    tree.q_count[0] = [5, 0, 0]
    tree.q_sum[0] = [50.0, 0, 0]
    nodes = np.zeros(4, dtype=np.int64)
    actions, expanded = ucb_select(nodes, tree.q_sum, tree.q_count, tree.pending, 1.0, np.zeros(4))
    assert actions[:2].tolist() == [1, 2]        # the two untried ones, one episode each
    assert expanded.all()                        # still counted as expansions
    assert not tree.pending.any()                # scratch restored


def test_ucb_matches_the_ucb1_formula():
    tree = BeliefTree(num_actions=3, observation_dim=1)
    counts = np.array([10, 3, 1])
    sums = np.array([10 * 1.0, 3 * 0.5, 1 * 0.2])
    tree.q_count[0], tree.q_sum[0] = counts, sums
    for c in (0.0, 0.5, 5.0):
        expected = np.argmax(sums / counts + c * np.sqrt(np.log(counts.sum()) / counts))
        actions, expanded = ucb_select(np.zeros(1, np.int64), tree.q_sum, tree.q_count, tree.pending, c, np.zeros(1))
        assert actions[0] == expected and not expanded[0]


def test_grid_index_groups_by_distance_with_neighbour_cells():
    tree = BeliefTree(num_actions=1, observation_dim=2)
    index = GridObservationIndex(scale=np.array([10.0, 10.0]), threshold=1.0)
    rng = np.random.default_rng(0)
    points = rng.uniform(-50, 50, size=(400, 2))
    parents = np.zeros(400, dtype=np.int64)
    actions = np.zeros(400, dtype=np.int64)
    children = index.find_or_add(tree, parents, actions, points)
    reps = tree.obs_rep[: tree.size]
    # Brute force: each point's child is within the threshold, and a new child was opened only
    # when no earlier representative was within it.
    seen = []
    for i, p in enumerate(points / 10.0):
        d = np.linalg.norm(reps[children[i]] - p)
        assert d <= 1.0 + 1e-12
        if children[i] not in seen:
            assert all(np.linalg.norm(reps[c] - p) > 1.0 for c in seen)
            seen.append(children[i])
    # A point just across a cell border joins the representative in the neighbouring cell.
    tree2 = BeliefTree(num_actions=1, observation_dim=2)
    index2 = GridObservationIndex(scale=np.ones(2), threshold=1.0)
    a = index2.find_or_add(tree2, np.zeros(1, np.int64), np.zeros(1, np.int64), np.array([[0.95, 0.5]]))
    b = index2.find_or_add(tree2, np.zeros(1, np.int64), np.zeros(1, np.int64), np.array([[1.05, 0.5]]))
    assert a[0] == b[0]
    assert index2.find(tree2, 0, 0, np.array([2.5, 0.5])) == -1


def test_budget_counts_episodes_exactly_and_statistics_are_consistent():
    problem = RockSample()
    planner = ABTPlanner(problem, ABTConfig(exploration=10.0, max_depth=30, episodes_per_batch=7, backup="mean"),
                         rng=np.random.default_rng(1))
    report = planner.improve(Budget(episodes=200))
    assert report.episodes == 200 and planner.num_episodes == 200
    tree, store = planner.tree, planner.store
    assert tree.q_count[tree.root].sum() == 200
    assert report.model_steps >= report.rollout_steps > 0
    assert_mean_statistics_match_the_episodes(planner)


def assert_mean_statistics_match_the_episodes(planner):
    """Q-hat ("mean") is the mean of the stored returns: recompute every return from the rewards
    and the leaf value of the live episodes."""
    tree, store, gamma = planner.tree, planner.store, planner.problem.discount
    recomputed_sum = np.zeros_like(tree.q_sum[: tree.size])
    recomputed_count = np.zeros_like(tree.q_count[: tree.size])
    for ep in store.live_episode_ids():
        s, n = store.ep_start[ep], store.ep_length[ep]
        g = store.ret[s + n - 1]
        for e in range(s + n - 2, s - 1, -1):
            g = store.reward[e] + gamma * g
            recomputed_sum[store.node[e], store.action[e]] += g
            recomputed_count[store.node[e], store.action[e]] += 1
    assert np.array_equal(recomputed_count, tree.q_count[: tree.size])
    assert np.allclose(recomputed_sum, tree.q_sum[: tree.size])


def test_max_estimator_equals_a_fresh_bellman_backup_of_the_stored_episodes():
    problem = Tiger(horizon=6)
    planner = ABTPlanner(problem, ABTConfig(exploration=100.0, backup="max"), rng=np.random.default_rng(5))
    planner.improve(Budget(episodes=1500))
    planner.update(0, np.array([1.0]))
    planner.improve(Budget(episodes=500))
    assert_max_statistics_match_the_episodes(planner)


def assert_max_statistics_match_the_episodes(planner):
    """Recompute the "max" estimator from scratch (Bellman backup over the stored episodes)."""
    tree, store, gamma = planner.tree, planner.store, planner.problem.discount
    num_actions = planner.problem.num_actions
    n = tree.size
    # From scratch: particles, terminal particles, leaf sums, immediate-reward sums and the
    # successor node of every entry.
    parts = np.zeros(n)
    terms = np.zeros(n)
    leaf = np.zeros(n)
    count = np.zeros((n, num_actions))
    rsum = np.zeros((n, num_actions))
    succ = {}
    for ep in store.live_episode_ids():
        s, L = store.ep_start[ep], store.ep_length[ep]
        for e in range(s, s + L):
            c = store.node[e]
            parts[c] += 1
            terms[c] += store.terminal[e]
            if e < s + L - 1:
                a = store.action[e]
                count[c, a] += 1
                rsum[c, a] += store.reward[e]
                succ.setdefault((c, a), []).append(store.node[e + 1])
            elif not store.terminal[e]:
                leaf[c] += store.ret[e]
    value = np.zeros(n)
    qsum = np.zeros((n, num_actions))
    for c in range(n - 1, -1, -1):  # children have larger ids than parents
        for a in range(num_actions):
            if count[c, a]:
                qsum[c, a] = rsum[c, a] + gamma * sum(value[x] for x in succ[(c, a)])
        tried = count[c] > 0
        if parts[c] == 0:
            value[c] = 0.0
        elif tried.any():
            value[c] = np.max(qsum[c][tried] / count[c][tried]) * (parts[c] - terms[c]) / parts[c]
        else:
            value[c] = leaf[c] / parts[c]
    live = parts > 0
    assert np.array_equal(count[live], tree.q_count[:n][live])
    assert np.allclose(qsum[live], tree.q_sum[:n][live])
    assert np.allclose(value[live], tree.value[:n][live])


def test_time_budget_stops_and_first_action_is_fixed():
    problem = Tiger(horizon=5)
    planner = ABTPlanner(problem, ABTConfig(exploration=20.0), rng=np.random.default_rng(2))
    report = planner.improve(Budget(seconds=0.05))
    assert report.episodes > 0 and report.seconds < 1.0
    before = planner.action_values()[1].copy()
    planner.improve(Budget(episodes=100), first_action=2)
    after = planner.action_values()[1]
    assert after[2] - before[2] == 100 and np.array_equal(after[:2], before[:2])
    with pytest.raises(ValueError):
        planner.improve(Budget(episodes=1), first_action=3)


def test_single_episode_batches_work():
    planner = ABTPlanner(Tiger(horizon=5), ABTConfig(exploration=100.0, episodes_per_batch=1, backup="max"),
                         rng=np.random.default_rng(3))
    planner.improve(Budget(episodes=1000))
    assert planner.num_episodes == 1000 and planner.best_action() == 0


class NoisyCorridor:
    """1-D continuous toy: move left/right by 1 with noise, observe the position with noise;
    +10 and terminal on reaching x >= 5. Exercises continuous observation grouping."""

    num_actions = 2
    discount = 0.95
    state_dim = 1
    observation_dim = 1
    observation_is_discrete = False
    observation_scale = np.array([0.5])

    def sample_initial_states(self, n, rng):
        return rng.normal(0.0, 0.5, size=(n, 1))

    def step(self, states, actions, rng):
        nxt = states + np.where(actions == 1, 1.0, -1.0)[:, None] + rng.normal(0, 0.1, size=states.shape)
        obs = nxt + rng.normal(0, 0.3, size=states.shape)
        terminal = nxt[:, 0] >= 5.0
        return StepResult(nxt, obs, np.where(terminal, 10.0, -1.0), terminal)

    def observation_likelihood(self, next_states, actions, observation):
        return np.exp(-0.5 * ((next_states[:, 0] - observation[0]) / 0.3) ** 2)


def test_continuous_observations_are_grouped_and_followed():
    problem = NoisyCorridor()
    rng = np.random.default_rng(4)
    check_step_result(problem, problem.sample_initial_states(5, rng),
                      problem.step(problem.sample_initial_states(5, rng), np.ones(5, np.int64), rng))
    planner = ABTPlanner(problem, ABTConfig(exploration=5.0, max_depth=20, min_root_particles=50), rng=rng)
    planner.improve(Budget(episodes=2000))
    assert planner.best_action() == 1
    root = planner.tree.root
    children = np.flatnonzero(planner.tree.parent[: planner.tree.size] == root)
    # Observation noise spans ~ +-1 around x = +-1: a handful of groups of radius 0.5, not 2000.
    assert 2 <= children.shape[0] <= 40
    report = planner.update(1, np.array([1.1]))
    assert report.found_child and not report.deprived
    assert np.all(np.abs(planner.root_particles[:, 0] - 1.1) < 1.5)


def test_grid_lookup_in_4d_with_many_children_agrees_with_brute_force():
    tree = BeliefTree(num_actions=1, observation_dim=4)
    index = GridObservationIndex(scale=np.array([10.0, 10.0, 10.0, 2.0]), threshold=1.0)
    rng = np.random.default_rng(6)
    reps = rng.uniform(-200, 200, size=(5000, 4)) * np.array([1, 1, 1, 0.2])
    index.find_or_add(tree, np.zeros(5000, np.int64), np.zeros(5000, np.int64), reps)
    children = np.flatnonzero(tree.parent[: tree.size] == 0)
    assert children.shape[0] > 1000                     # the grid path, not the small-set path
    z_reps = tree.obs_rep[children]
    queries = reps[rng.integers(0, 5000, 300)] + rng.normal(0, 8.0, size=(300, 4)) * np.array([1, 1, 1, 0.2])
    for q in queries:
        z = q / index.scale
        d = np.linalg.norm(z_reps - z, axis=1)
        found = index.find(tree, 0, 0, q)
        if d.min() <= 1.0:
            assert found >= 0 and np.linalg.norm(tree.obs_rep[found] - z) <= 1.0
        else:
            assert found == -1


def test_a_planner_needs_a_seeded_generator():
    """No draw from the OS's entropy in a product path: the caller's seed decides."""
    with pytest.raises(TypeError, match="seeded"):
        ABTPlanner(Tiger(horizon=3), ABTConfig())
