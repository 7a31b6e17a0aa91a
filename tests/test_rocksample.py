"""RockSample(7, 8): the standard layout and rules, the batched kernels against the scalar rules,
the greedy rollout against its closed-form value, and ABT's return."""
import numpy as np
import pytest

from planners.abt import ABTConfig, ABTPlanner, Budget
from planners.benchmarks import rocksample_rules as rules
from planners.benchmarks.rocksample import RockSample
from planners.pomdp.problem import check_step_result
from planners.pomdp.rollout import rollout_values
from planners.pomdp.simulate import run_episode

ALL_GOOD = float((1 << 8) - 1)


def test_standard_layout():
    rs = RockSample()
    assert rs.size == 7 and rs.num_rocks == 8 and rs.num_actions == 13
    assert rs.rocks == ((2, 0), (0, 1), (3, 1), (6, 3), (2, 4), (3, 4), (5, 5), (1, 6))
    assert rs.start == (0, 3) and rs.half_efficiency_distance == 20 and rs.discount == 0.95
    states = rs.sample_initial_states(4000, np.random.default_rng(0))
    assert np.all(states[:, :2] == [0, 3])
    bits = (states[:, 2].astype(np.int64)[:, None] >> np.arange(8)) & 1
    assert np.allclose(bits.mean(axis=0), 0.5, atol=0.04)  # each rock good with probability 1/2


def _one(rs, state, action, u=0.0):
    return rs.step(np.array([state], dtype=float), np.array([action]), _FixedUniform(u))


class _FixedUniform:
    def __init__(self, u):
        self.u = u

    def random(self, n):
        return np.full(n, self.u)


def test_rules_exit_sample_check_walls_and_blocked_cells():
    rs = RockSample()
    nxt, obs, r, term = _one(rs, [6, 2, 0], rules.EAST)
    assert r[0] == 10 and term[0] and nxt[0, 0] == 7                     # exit east
    nxt, obs, r, term = _one(rs, [2, 0, 1], rules.SAMPLE)                # rock 0 good
    assert r[0] == 10 and nxt[0, 2] == 0 and not term[0]
    assert _one(rs, nxt[0], rules.SAMPLE)[2][0] == -10                   # now bad
    assert _one(rs, [1, 1, 255], rules.SAMPLE)[2][0] == 0                # no rock: nothing
    nxt, obs, r, term = _one(rs, [0, 0, 0], rules.WEST)                  # wall: stay, no cost
    assert nxt[0].tolist() == [0, 0, 0] and r[0] == 0
    assert _one(rs, [2, 0, 1], rules.CHECK + 0, u=0.999)[1][0, 0] == rules.OBS_GOOD  # at the rock: perfect
    eff = rules.sensor_efficiency(0, 3, 3, (2, 0, 3, 6), (0, 1, 1, 3), 20.0)
    assert np.isclose(eff, 0.5 * (1 + 2 ** (-6 / 20)))
    assert _one(rs, [0, 3, 8], rules.CHECK + 3, u=eff - 1e-9)[1][0, 0] == rules.OBS_GOOD
    assert _one(rs, [0, 3, 8], rules.CHECK + 3, u=eff + 1e-9)[1][0, 0] == rules.OBS_BAD
    blocked = RockSample(blocked_cells=((1, 3),))
    assert _one(blocked, [0, 3, 0], rules.EAST)[0][0].tolist() == [0, 3, 0]


def test_batched_kernel_equals_the_scalar_rules():
    rs = RockSample(blocked_cells=((3, 3),))
    rng = np.random.default_rng(1)
    n = 3000
    states = np.column_stack([rng.integers(0, 7, n), rng.integers(0, 7, n), rng.integers(0, 256, n)]).astype(float)
    actions = rng.integers(0, rs.num_actions, n)
    u = rng.random(n)
    result = rs.step(states, actions, _Replay(u))
    check_step_result(rs, states, result)
    rock_x = tuple(r[0] for r in rs.rocks)
    rock_y = tuple(r[1] for r in rs.rocks)
    blocked = tuple(bool(b) for b in rs._arrays["blocked"])
    for i in range(n):
        expect = rules.step_rules(int(states[i, 0]), int(states[i, 1]), int(states[i, 2]), int(actions[i]), u[i],
                                  7, rock_x, rock_y, blocked, 20.0, 10.0, 10.0, -10.0)
        got = (*result.next_states[i].astype(int), int(result.observations[i, 0]), result.rewards[i],
               bool(result.terminal[i]))
        assert got == tuple(expect), (i, got, expect)


class _Replay:
    def __init__(self, u):
        self.u = u

    def random(self, n):
        assert n == self.u.shape[0]
        return self.u


def test_greedy_rollout_value_equals_the_closed_form_tour():
    rs = RockSample()
    rng = np.random.default_rng(2)
    states = rs.sample_initial_states(500, rng)
    states[:, 0] = rng.integers(0, 7, 500)
    states[:, 1] = rng.integers(0, 7, 500)
    values, steps = rollout_values(rs, rs.rollout_policy, states, 200, rng)
    assert steps > 500
    assert np.allclose(values, rs.heuristic_value(states))
    assert np.isclose(rs.heuristic_value(np.array([[6, 0, 0.0]]))[0], 10.0)


def test_likelihood_matches_the_sensor():
    rs = RockSample()
    rng = np.random.default_rng(3)
    states = np.tile([[0.0, 3.0, ALL_GOOD]], (20000, 1))
    obs = rs.step(states, np.full(20000, rules.CHECK + 3), rng).observations[:, 0]
    lik = rs.observation_likelihood(states[:1], np.array([rules.CHECK + 3]), np.array([1.0]))[0]
    assert abs(np.mean(obs == rules.OBS_GOOD) - lik) < 0.01
    assert rs.observation_likelihood(states[:1], np.array([rules.NORTH]), np.array([1.0]))[0] == 0.0


@pytest.mark.slow
def test_abt_collects_rocks_and_exits():
    """A short budget (4000 episodes a step, ~0.15 s, TAPIR's greedy-tour leaf heuristic) must
    beat exiting at once (10 * 0.95^6 = 7.4) clearly, sampling good rocks and hardly any bad
    one; published ABT/POMCP at 1 s a step reach about 20."""
    rs = RockSample()
    returns, good, bad = [], 0, 0
    for k in range(3):
        rng = np.random.default_rng(50 + k)
        truth = rs.true_initial_state(rng)
        planner = ABTPlanner(rs, ABTConfig(exploration=4.0, max_depth=60, leaf_value="heuristic"), rng=rng)
        result = run_episode(rs, planner, truth, Budget(episodes=4000), 60, rng)
        assert result.terminated and result.rewards[-1] == rs.exit_reward
        samples = [r for a, r in zip(result.actions, result.rewards) if a == rules.SAMPLE]
        good += samples.count(rs.good_reward)
        bad += samples.count(rs.bad_reward)
        returns.append(result.discounted_return)
    assert np.mean(returns) > 12.0 and good >= 4 and bad <= 1, (returns, good, bad)


def test_pomdp_py_adapter_uses_the_same_rules():
    pytest.importorskip("pomdp_py")
    from planners.benchmarks import rocksample_pomdp_py as adapter

    rs = RockSample()
    agent, counter = adapter.make_agent(rs, [adapter.RSState(0, 3, 5, False)])
    s = adapter.RSState(2, 0, 1, False)
    a = adapter.RSAction(rules.SAMPLE)
    nxt = agent.transition_model.sample(s, a)
    assert (nxt.x, nxt.y, nxt.mask, nxt.terminal) == (2, 0, 0, False)
    assert agent.reward_model.sample(s, a, nxt) == 10.0
    assert agent.observation_model.sample(nxt, a).value == rules.OBS_NONE
    exit_state = agent.transition_model.sample(adapter.RSState(6, 1, 0, False), adapter.RSAction(rules.EAST))
    assert exit_state.terminal and counter.live_transitions == 2
    agent.transition_model.sample(exit_state, adapter.RSAction(rules.EAST))
    assert counter.transitions == 3 and counter.live_transitions == 2   # absorbing steps not counted
    rollout = agent.policy_model.rollout(adapter.RSState(0, 3, 1 << 4, False))
    assert rollout.index == rules.greedy_rollout_action(0, 3, 1 << 4, 7, (2, 0, 3, 6, 2, 3, 5, 1),
                                                        (0, 1, 1, 3, 4, 4, 5, 6))


def test_fused_rollouts_equal_the_step_by_step_loop():
    rs = RockSample(blocked_cells=((2, 3),))
    rng = np.random.default_rng(7)
    states = rs.sample_initial_states(300, rng)
    states[:, 0] = rng.integers(0, 7, 300)
    budgets = rng.integers(0, 40, 300)
    loop_values, loop_steps = rollout_values(rs, rs.rollout_policy, states, budgets, rng)
    fused_values, fused_steps = rs.rollout_values(states, budgets, rng)
    assert np.allclose(loop_values, fused_values) and loop_steps == fused_steps
