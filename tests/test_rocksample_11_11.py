"""RockSample(11, 11): the standard layout (POMCP's and DESPOT's Init_11_11), its state index, and
V* of the learnt MDP against a brute force over rock tours."""

import numpy as np
import pytest

from planners.abt.mdp import solve_mdp
from planners.benchmarks.rocksample import rocksample_11_11
from rocksample_support import best_tour


def test_standard_layout_and_state_index():
    rs = rocksample_11_11()
    assert rs.size == 11 and rs.num_rocks == 11 and rs.num_actions == 16 and rs.start == (0, 5)
    assert rs.rocks == ((0, 3), (0, 7), (1, 8), (2, 4), (3, 3), (3, 8), (4, 3), (5, 8), (6, 1), (9, 3), (9, 9))
    assert rs.half_efficiency_distance == 20 and rs.discount == 0.95
    states = rs.enumerate_states()
    assert states.shape == (121 * 2048, 3)
    rng = np.random.default_rng(0)
    rows = rng.integers(0, states.shape[0], 500)
    assert np.array_equal(rs.state_index(states[rows]), rows)
    assert rs.state_index(np.array([[11.0, 4.0, 7.0]]))[0] == -1  # exited
    start = rs.sample_initial_states(3, rng)
    assert np.all(start[:, :2] == [0, 5]) and len(set(start[:, 2].tolist())) == 3


@pytest.mark.slow
def test_v_star_equals_the_brute_force_tour():
    rs = rocksample_11_11()
    solution = solve_mdp(rs, np.random.default_rng(1))
    rng = np.random.default_rng(2)
    for _ in range(40):
        x, y = (int(v) for v in rng.integers(0, 11, 2))
        mask = int(sum(1 << int(b) for b in rng.choice(11, size=int(rng.integers(0, 4)), replace=False)))
        assert abs(solution.value_of(rs, np.array([[x, y, mask]], float))[0] - best_tour(rs, x, y, mask)) < 1e-5
