"""Tag: the standard floor, a hand-checked transition and observation table on a small floor, the
batched kernel against the scalar rules, and the pomdp-py adapter on the same rules."""
import numpy as np
import pytest

from planners.benchmarks import tag_rules as rules
from planners.benchmarks.tag import Tag
from planners.pomdp.problem import check_step_result

# A small floor, rows from y = 0:   y=1  3 # 4
#                                   y=0  0 1 2
SMALL = Tag(floor=("...", ".#."))
N = 40000


def test_standard_floor_is_despots_29_cells():
    tag = Tag()
    assert tag.num_cells == 29 and tag.num_states == 29 * 29 and tag.num_actions == 5
    assert tag.cell(5, 0) == 0 and tag.cell(7, 2) == 8 and tag.cell(0, 3) == 9 and tag.cell(9, 4) == 28
    assert tag.cell(4, 0) == -1 and tag.cell(8, 1) == -1
    states = tag.sample_initial_states(29000, np.random.default_rng(0))
    for j in range(2):  # robot and opponent each uniform over the 29 cells
        counts = np.bincount(states[:, j].astype(int), minlength=29)
        assert counts.min() > 800 and counts.max() < 1200


def _distribution(tag, rob, opp, action, seed=0):
    states = np.tile([[float(rob), float(opp)]], (N, 1))
    result = tag.step(states, np.full(N, action), np.random.default_rng(seed))
    check_step_result(tag, states, result)
    outcomes = {}
    for (r, o), ob in zip(result.next_states.astype(int).tolist(), result.observations[:, 0].astype(int)):
        outcomes[(r, o, int(ob))] = outcomes.get((r, o, int(ob)), 0) + 1
    return {k: v / N for k, v in outcomes.items()}, result


# (robot, opponent, action) -> {(robot', opponent', observation): probability}, worked out by hand
# from the rules (opponent moves away from the robot's current cell; walls and the border are stays).
HAND_TABLE = {
    # Opponent east of the robot on its row: east 0.4 (to 2); north is the wall, south the border:
    # both stays (0.2 + 0.2) plus the stay 0.2. The robot goes north to 3, which it observes.
    (0, 1, rules.NORTH): {(3, 2, 3): 0.4, (3, 1, 3): 0.6},
    # Opponent at 4, east of the robot at 3: east is the border (stay 0.4), same row: north border
    # (stay 0.2), south to 2 (0.2), stay 0.2. East of 3 is the wall: the robot stays.
    (3, 4, rules.EAST): {(3, 4, 3): 0.8, (3, 2, 3): 0.2},
    # Same cell 1: same column, so 0.2 east (2) and 0.2 west (0); same row, north wall and south
    # border are stays; stay 0.2. The robot moves west to 0: "same cell" (5, the number of cells)
    # when the opponent did too.
    (1, 1, rules.WEST): {(0, 2, 0): 0.2, (0, 0, 5): 0.2, (0, 1, 0): 0.6},
    # A failed tag: the robot stays at 0; the opponent at 2 (east, same row): east border stay 0.4,
    # north to 4 (0.2), south border stay 0.2, stay 0.2.
    (0, 2, rules.TAG): {(0, 2, 0): 0.8, (0, 4, 0): 0.2},
}


@pytest.mark.parametrize("case", sorted(HAND_TABLE))
def test_transitions_and_observations_match_the_hand_table(case):
    rob, opp, action = case
    got, result = _distribution(SMALL, rob, opp, action)
    assert set(got) == set(HAND_TABLE[case]), got
    for outcome, p in HAND_TABLE[case].items():
        assert abs(got[outcome] - p) < 4 * np.sqrt(p * (1 - p) / N) + 1e-9, (outcome, got[outcome], p)
    expected_reward = -10.0 if action == rules.TAG else -1.0
    assert np.all(result.rewards == expected_reward) and not result.terminal.any()


def test_a_successful_tag_ends_the_game_and_stays_ended():
    states = np.array([[2.0, 2.0], [4.0, 4.0]])
    result = SMALL.step(states, np.full(2, rules.TAG), np.random.default_rng(0))
    assert result.rewards.tolist() == [10.0, 10.0] and result.terminal.all()
    assert result.next_states[:, 1].tolist() == [rules.TAGGED, rules.TAGGED]
    again = SMALL.step(result.next_states, np.zeros(2, np.int64), np.random.default_rng(1))
    assert again.rewards.tolist() == [0.0, 0.0] and again.terminal.all()
    assert SMALL.state_index(result.next_states).tolist() == [-1, -1]


def test_likelihood_is_one_exactly_where_the_observation_matches():
    rng = np.random.default_rng(3)
    states = SMALL.sample_initial_states(2000, rng)
    result = SMALL.step(states, rng.integers(0, 4, 2000), rng)
    for o in range(SMALL.num_cells + 1):
        lik = SMALL.observation_likelihood(result.next_states, np.zeros(2000, np.int64), np.array([o]))
        assert np.array_equal(lik == 1.0, result.observations[:, 0] == o)


def test_batched_kernel_equals_the_scalar_rules():
    tag = Tag()
    a = tag._arrays
    rng = np.random.default_rng(1)
    n = 3000
    states = rng.integers(0, tag.num_cells, size=(n, 2)).astype(float)
    actions = rng.integers(0, 5, n)
    u = rng.random(n)

    class Replay:
        def random(self, k):
            assert k == n
            return u

    result = tag.step(states, actions, Replay())
    args = (tuple(a["cell_x"]), tuple(a["cell_y"]), tuple(a["cell_at"]), a["width"], a["height"], 10.0, -1.0)
    for i in range(n):
        expect = rules.step_rules(int(states[i, 0]), int(states[i, 1]), int(actions[i]), u[i], *args)
        got = (*result.next_states[i].astype(int), int(result.observations[i, 0]), result.rewards[i],
               bool(result.terminal[i]))
        assert got == tuple(expect), (i, got, expect)


def test_state_index_enumerates_the_states():
    states = SMALL.enumerate_states()
    assert states.shape == (25, 2)
    assert np.array_equal(SMALL.state_index(states), np.arange(25))


def test_pomdp_py_adapter_uses_the_same_rules():
    pytest.importorskip("pomdp_py")
    from planners.benchmarks import tag_pomdp_py as adapter

    agent, counter = adapter.make_agent(SMALL, [adapter.TagState(0, 1)], [rules.EAST] * 25)
    s = adapter.TagState(1, 1)
    tagged = agent.transition_model.sample(s, adapter.TagAction(rules.TAG))
    assert tagged.terminal and agent.reward_model.sample(s, adapter.TagAction(rules.TAG), tagged) == 10.0
    outcomes = {}
    for _ in range(4000):
        nxt = agent.transition_model.sample(adapter.TagState(0, 1), adapter.TagAction(rules.NORTH))
        obs = agent.observation_model.sample(nxt, adapter.TagAction(rules.NORTH)).value
        outcomes[(nxt.rob, nxt.opp, obs)] = outcomes.get((nxt.rob, nxt.opp, obs), 0) + 1
    assert set(outcomes) == set(HAND_TABLE[(0, 1, rules.NORTH)])
    assert abs(outcomes[(3, 2, 3)] / 4000 - 0.4) < 0.04
    assert counter.live_transitions == 4001
    assert agent.policy_model.rollout(adapter.TagState(2, 3)).index == rules.EAST
