"""The MDP leaf values (planners/abt/mdp.py) against independent answers: RockSample's V* against a
brute force over rock tours, Tag's against value iteration on the exact transition table; and the
"hypothesis" leaf (planners/abt/hypothesis.py) against hand-computed returns."""

import numpy as np
import pytest

from planners.abt.hypothesis import draw_hypotheses, hypothesis_rollouts
from planners.abt.mdp import MDPOptions, solve_mdp
from planners.abt.tree import BeliefTree
from planners.benchmarks import rocksample_rules as rs_rules
from planners.benchmarks import tag_rules
from planners.benchmarks.rocksample import RockSample
from planners.benchmarks.tag import Tag
from rocksample_support import best_tour

RS = RockSample()
G = RS.discount


@pytest.fixture(scope="module")
def rs_mdp():
    """Solved when a test needs it, not at collection: nothing compiles before the run's first test."""
    return solve_mdp(RS, np.random.default_rng(0))


def test_rocksample_values_equal_the_brute_force_tour(rs_mdp):
    rng = np.random.default_rng(1)
    assert rs_mdp.stochastic_pairs == 0  # RockSample's transitions are deterministic
    checked = 0
    for _ in range(60):
        x, y = int(rng.integers(0, 7)), int(rng.integers(0, 7))
        bits = rng.choice(8, size=int(rng.integers(0, 5)), replace=False)
        mask = int(sum(1 << int(b) for b in bits))
        state = np.array([[x, y, mask]], dtype=float)
        assert abs(rs_mdp.value_of(RS, state)[0] - best_tour(RS, x, y, mask)) < 1e-5, (x, y, mask)
        checked += 1
    assert checked == 60
    assert rs_mdp.value_of(RS, np.array([[7.0, 3.0, 255.0]]))[0] == 0.0  # exited: terminal


SMALL_TAG = Tag(floor=("...", ".#."))


def exact_tag_values(tag):
    """Value iteration on the exact table: the opponent's draw u matters only through which fifth
    of [0, 1) it falls in, so u = 0.1, 0.3, ..., 0.9 with probability 0.2 each is exact."""
    a = tag._arrays
    args = (tuple(a["cell_x"]), tuple(a["cell_y"]), tuple(a["cell_at"]), a["width"], a["height"], 10.0, -1.0)
    n, states = tag.num_cells, tag.enumerate_states().astype(int)
    table = {}
    for s, (rob, opp) in enumerate(states):
        for act in range(5):
            outcomes = [tag_rules.step_rules(rob, opp, act, u, *args) for u in (0.1, 0.3, 0.5, 0.7, 0.9)]
            table[s, act] = [(-1 if o[4] else o[0] * n + o[1], o[3]) for o in outcomes]
    v = np.zeros(len(states))
    for _ in range(2000):
        q = np.array([[sum(0.2 * (r + tag.discount * (v[t] if t >= 0 else 0.0)) for t, r in table[s, act])
                       for act in range(5)] for s in range(len(states))])
        v = q.max(axis=1)
    stochastic = sum(len({t for t, _ in table[key]}) > 1 for key in table)
    return v, stochastic


def test_tag_values_match_value_iteration_on_the_exact_table():
    exact, stochastic = exact_tag_values(SMALL_TAG)
    learnt = solve_mdp(SMALL_TAG, np.random.default_rng(2), MDPOptions(stochastic_samples=20000))
    assert learnt.stochastic_pairs == stochastic
    assert np.max(np.abs(learnt.values - exact)) < 0.1
    # Robot on the opponent: tagging at once (+10) is optimal.
    same = SMALL_TAG.state_index(np.array([[2.0, 2.0]]))[0]
    assert np.isclose(exact[same], 10.0) and np.argmax(learnt.q[same]) == tag_rules.TAG


def test_a_true_hypothesis_rollout_returns_v_star(rs_mdp):
    rng = np.random.default_rng(3)
    states = RS.sample_initial_states(300, rng)
    states[:, 0], states[:, 1] = rng.integers(0, 7, 300), rng.integers(0, 7, 300)
    greedy = np.argmax(rs_mdp.q, axis=1)
    values, steps = hypothesis_rollouts(RS, rs_mdp, greedy, states, states.copy(), np.full(300, 200), rng)
    assert steps > 300
    assert np.allclose(values, rs_mdp.value_of(RS, states), atol=1e-5)


def test_a_wrong_hypothesis_pays_for_the_bad_rock(rs_mdp):
    # At rock 0 (2, 0): the hypothesis says rock 0 alone is good, the state says none is. The
    # hypothesis's plan, sample then 5 steps east out, earns the state -10 + 10 * gamma^5.
    greedy = np.argmax(rs_mdp.q, axis=1)
    s, h = np.array([[2.0, 0.0, 0.0]]), np.array([[2.0, 0.0, 1.0]])
    values, _ = hypothesis_rollouts(RS, rs_mdp, greedy, s, h, np.array([50]), np.random.default_rng(4))
    assert np.isclose(values[0], -10 + 10 * G ** 5)


def test_hypotheses_agree_with_the_leaf_observation():
    # A node at rock 0's cell holds particles with rock 0 good and bad; a check there is perfect,
    # so the hypotheses of the leaf (check 0, observed good) all have rock 0 good.
    tree = BeliefTree(RS.num_actions, 1, particle_slots=8, state_dim=3)
    parent = tree.add_node(tree.root, rs_rules.NORTH, np.zeros(1))
    leaf = tree.add_node(parent, rs_rules.CHECK, np.array([float(rs_rules.OBS_GOOD)]))
    masks = [0, 1, 2, 3, 4, 5, 6, 7]
    tree.sample_states[parent] = [[2.0, 0.0, m] for m in masks]
    tree.sample_count[parent] = 8
    count = 400
    own = np.tile([[2.0, 0.0, 255.0]], (count, 1))
    h, found = draw_hypotheses(RS, tree, np.full(count, parent), np.full(count, rs_rules.CHECK),
                               np.full(count, leaf), own, np.random.default_rng(5))
    assert found.all() and np.all(h[:, 2].astype(int) & 1 == 1)
    assert set(h[:, 2].astype(int).tolist()) == {1, 3, 5, 7}  # every matching particle is drawn
    # Observed "bad" at a node whose particles all have the rock good: nothing matches, h = own.
    tree.obs_rep[leaf] = float(rs_rules.OBS_BAD)
    tree.sample_states[parent, :, 2] = 1.0
    h, found = draw_hypotheses(RS, tree, np.array([parent]), np.array([rs_rules.CHECK]), np.array([leaf]),
                               own[:1], np.random.default_rng(6))
    assert not found[0] and np.array_equal(h, own[:1])
