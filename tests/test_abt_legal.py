"""Legal actions: RockSample's (POMCP's GenerateLegal) by hand, UCB over legal actions only, and an
ABT tree that never takes an illegal one."""
import numpy as np

from planners.abt import ABTConfig, ABTPlanner, Budget
from planners.abt.kernels import ucb_select, ucb_select_legal
from planners.benchmarks import rocksample_rules as rules
from planners.benchmarks.rocksample import RockSample


def test_rocksample_legal_actions_by_hand():
    rs = RockSample(blocked_cells=((1, 3),))
    legal = rs.legal_actions(np.array([[0.0, 3.0, 0.0],     # start: west is the border, east blocked
                                       [6.0, 3.0, 255.0],   # rock 3's cell on the east edge
                                       [6.0, 6.0, 0.0],     # north-east corner
                                       [2.0, 0.0, 1.0]]))   # rock 0's cell on the south edge
    n, e, s, w, sample = rules.NORTH, rules.EAST, rules.SOUTH, rules.WEST, rules.SAMPLE
    expect = [{n, s}, {n, e, s, w, sample}, {e, s, w}, {n, e, w, sample}]
    for row, moves in zip(legal, expect):
        assert {a for a in range(5) if row[a]} == moves
        assert row[rules.CHECK:].all()  # checks are always allowed


def test_ucb_over_legal_actions_equals_ucb_when_all_are_legal_and_skips_the_others():
    rng = np.random.default_rng(0)
    q_count = rng.integers(1, 50, size=(3, 5))
    q_sum = rng.normal(size=(3, 5)) * q_count
    nodes = np.array([0, 1, 2, 0, 1, 2])
    tiebreak = rng.random(6)
    pending = np.zeros((3, 5), dtype=np.int64)
    plain = ucb_select(nodes, q_sum, q_count, pending, 2.0, tiebreak)
    legal = np.ones((3, 5), dtype=bool)
    assert all(np.array_equal(x, y) for x, y in zip(plain, ucb_select_legal(nodes, q_sum, q_count, pending,
                                                                            legal, 2.0, tiebreak)))
    legal[:, plain[0][:3]] = False  # forbid each node's first choice
    actions, _ = ucb_select_legal(nodes, q_sum, q_count, pending, legal, 2.0, tiebreak)
    assert all(legal[nd, a] for nd, a in zip(nodes, actions))
    untried = np.zeros((1, 5), dtype=np.int64)
    only = np.zeros((1, 5), dtype=bool)
    only[0, 3] = True  # untried actions: only the legal one is expanded
    acts, expanded = ucb_select_legal(np.zeros(4, np.int64), np.zeros((1, 5)), untried, untried.copy(), only,
                                      2.0, rng.random(4))
    assert acts.tolist() == [3, 3, 3, 3] and expanded.all()


def test_abt_never_takes_an_illegal_action():
    rs = RockSample()
    planner = ABTPlanner(rs, ABTConfig(exploration=4.0, max_depth=30, leaf_value="mdp"),
                         rng=np.random.default_rng(1), num_initial_particles=200)
    planner.improve(Budget(episodes=3000))
    store, n = planner.store, planner.store.size
    taken = store.action[:n] >= 0
    legal = rs.legal_actions(store.state[:n][taken])
    assert legal[np.arange(legal.shape[0]), store.action[:n][taken]].all()
    q, counts = planner.action_values()
    assert counts[rules.WEST] == 0 and counts[rules.SAMPLE] == 0 and counts.sum() == 3000
