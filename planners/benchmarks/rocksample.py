"""RockSample(n, k) (Smith & Simmons 2004) as a batched generative POMDP: the standard (7, 8)
layout by default, `rocksample_11_11()` for the standard (11, 11) one.

State [x, y, rock_mask] (float64; mask bit i set = rock i good; x = size once exited).
Observation [o] with o in {0 none, 1 good, 2 bad}. The rules are in `rocksample_rules.py`,
compiled here into batched numba kernels. Model changes: `RockSampleChange(cells)` blocks grid
cells; `with_change` returns the changed problem and `is_state_affected` marks states in them.
"""
from __future__ import annotations

import types
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from planners.benchmarks import rocksample_rules as rules
from planners.pomdp.problem import StepResult

# Smith & Simmons (2004) RockSample(7, 8); the same layout as POMCP's and DESPOT's Init_7_8.
STANDARD_7_8_ROCKS = ((2, 0), (0, 1), (3, 1), (6, 3), (2, 4), (3, 4), (5, 5), (1, 6))
STANDARD_7_8_START = (0, 3)
# RockSample(11, 11): the layout of POMCP's and DESPOT's Init_11_11 (RockSample_11_11.pomdpx).
STANDARD_11_11_ROCKS = ((0, 3), (0, 7), (1, 8), (2, 4), (3, 3), (3, 8), (4, 3), (5, 8), (6, 1), (9, 3), (9, 9))
STANDARD_11_11_START = (0, 5)


def _compile_rules() -> dict:
    """njit every rule, rebinding the helpers a rule calls to their compiled versions (numba
    resolves a callee through the caller's globals, which hold the plain Python function)."""
    compiled_globals = dict(vars(rules))
    compiled = {}
    for name in ("rock_at", "sensor_efficiency", "step_rules", "greedy_rollout_action", "greedy_tour_value"):
        py = getattr(rules, name)
        clone = types.FunctionType(py.__code__, compiled_globals, name, py.__defaults__, py.__closure__)
        compiled[name] = njit(cache=True)(clone)
        compiled_globals[name] = compiled[name]
    return compiled


_RULES = _compile_rules()
_step_rules = _RULES["step_rules"]
_sensor_efficiency = _RULES["sensor_efficiency"]
_greedy_action = _RULES["greedy_rollout_action"]
_tour_value = _RULES["greedy_tour_value"]


@njit(cache=True)
def _step_batch(states, actions, u, size, rock_x, rock_y, blocked, half, exit_r, good_r, bad_r):
    n = states.shape[0]
    nxt = np.empty((n, 3))
    obs = np.zeros((n, 1))
    rewards = np.zeros(n)
    terminal = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        x, y, mask = int(states[i, 0]), int(states[i, 1]), int(states[i, 2])
        if x >= size:  # already exited: absorbing, nothing happens
            nxt[i, 0], nxt[i, 1], nxt[i, 2] = x, y, mask
            terminal[i] = True
            continue
        nx, ny, nm, o, r, t = _step_rules(x, y, mask, actions[i], u[i], size, rock_x, rock_y, blocked,
                                          half, exit_r, good_r, bad_r)
        nxt[i, 0], nxt[i, 1], nxt[i, 2] = nx, ny, nm
        obs[i, 0] = o
        rewards[i] = r
        terminal[i] = t
    return nxt, obs, rewards, terminal


@njit(cache=True)
def _greedy_batch(states, size, rock_x, rock_y):
    n = states.shape[0]
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = _greedy_action(int(states[i, 0]), int(states[i, 1]), int(states[i, 2]), size, rock_x, rock_y)
    return out


@njit(cache=True)
def _greedy_rollout_batch(states, max_steps, u, size, rock_x, rock_y, blocked, half, exit_r, good_r, bad_r,
                          discount):
    """Fused rollouts of the greedy policy: the same rules and policy as the step-by-step loop
    of planners.pomdp.rollout, in one compiled call."""
    n = states.shape[0]
    values = np.zeros(n)
    steps = 0
    for i in range(n):
        x, y, mask = int(states[i, 0]), int(states[i, 1]), int(states[i, 2])
        if x >= size:
            continue
        weight = 1.0
        for t in range(max_steps[i]):
            a = _greedy_action(x, y, mask, size, rock_x, rock_y)
            x, y, mask, o, r, term = _step_rules(x, y, mask, a, u[i, t], size, rock_x, rock_y, blocked, half,
                                                 exit_r, good_r, bad_r)
            steps += 1
            values[i] += weight * r
            weight *= discount
            if term:
                break
    return values, steps


@njit(cache=True)
def _tour_batch(states, size, rock_x, rock_y, discount, exit_r, good_r):
    n = states.shape[0]
    out = np.empty(n)
    for i in range(n):
        if int(states[i, 0]) >= size:
            out[i] = 0.0
        else:
            out[i] = _tour_value(int(states[i, 0]), int(states[i, 1]), int(states[i, 2]), size,
                                 rock_x, rock_y, discount, exit_r, good_r)
    return out


@njit(cache=True)
def _likelihood_batch(states, actions, observation, rock_x, rock_y, half):
    n = states.shape[0]
    out = np.empty(n)
    for i in range(n):
        a = actions[i]
        if a < rules.CHECK:
            out[i] = 1.0 if observation == rules.OBS_NONE else 0.0
            continue
        rock = a - rules.CHECK
        eff = _sensor_efficiency(int(states[i, 0]), int(states[i, 1]), rock, rock_x, rock_y, half)
        good = (int(states[i, 2]) >> rock) & 1 == 1
        if observation == rules.OBS_NONE:
            out[i] = 0.0
        elif (observation == rules.OBS_GOOD) == good:
            out[i] = eff
        else:
            out[i] = 1.0 - eff
    return out


@dataclass(frozen=True)
class RockSampleChange:
    """Grid cells (x, y) that become blocked: the rover can no longer enter them."""

    cells: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class RockSample:
    size: int = 7
    rocks: tuple[tuple[int, int], ...] = STANDARD_7_8_ROCKS
    start: tuple[int, int] = STANDARD_7_8_START
    half_efficiency_distance: float = 20.0
    exit_reward: float = 10.0
    good_reward: float = 10.0
    bad_reward: float = -10.0
    discount: float = 0.95
    blocked_cells: tuple[tuple[int, int], ...] = ()

    state_dim: int = 3
    observation_dim: int = 1
    observation_is_discrete: bool = True
    _arrays: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        blocked = np.zeros(self.size * self.size, dtype=np.bool_)
        for x, y in self.blocked_cells:
            blocked[y * self.size + x] = True
        self._arrays.update(
            rock_x=np.array([r[0] for r in self.rocks], dtype=np.int64),
            rock_y=np.array([r[1] for r in self.rocks], dtype=np.int64),
            blocked=blocked,
        )

    @property
    def num_actions(self) -> int:
        return rules.CHECK + len(self.rocks)

    @property
    def num_rocks(self) -> int:
        return len(self.rocks)

    # ----- the generative model --------------------------------------------------------------
    def sample_initial_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        states = np.empty((n, 3))
        states[:, 0], states[:, 1] = self.start
        states[:, 2] = rng.integers(0, 1 << self.num_rocks, size=n)
        return states

    def enumerate_initial_states(self) -> np.ndarray:
        """The support of the initial distribution, each row equally likely: every rock mask at the
        start cell."""
        states = np.empty((1 << self.num_rocks, 3))
        states[:, 0], states[:, 1] = self.start
        states[:, 2] = np.arange(1 << self.num_rocks)
        return states

    def step(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> StepResult:
        a = self._arrays
        nxt, obs, rewards, terminal = _step_batch(
            states, np.asarray(actions, dtype=np.int64), rng.random(states.shape[0]), self.size, a["rock_x"],
            a["rock_y"], a["blocked"], self.half_efficiency_distance, self.exit_reward, self.good_reward,
            self.bad_reward)
        return StepResult(nxt, obs, rewards, terminal)

    def rollout_policy(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return _greedy_batch(states, self.size, self._arrays["rock_x"], self._arrays["rock_y"])

    def rollout_values(self, states: np.ndarray, max_steps: np.ndarray, rng: np.random.Generator):
        """Optional fused form of `rollout_policy` rollouts: (values [N], model steps)."""
        a = self._arrays
        max_steps = np.broadcast_to(np.asarray(max_steps, dtype=np.int64), (states.shape[0],))
        width = int(max_steps.max()) if states.shape[0] else 0
        values, steps = _greedy_rollout_batch(
            states, np.ascontiguousarray(max_steps), rng.random((states.shape[0], width)), self.size, a["rock_x"],
            a["rock_y"], a["blocked"], self.half_efficiency_distance, self.exit_reward, self.good_reward,
            self.bad_reward, self.discount)
        return values, int(steps)

    def heuristic_value(self, states: np.ndarray) -> np.ndarray:
        return _tour_batch(states, self.size, self._arrays["rock_x"], self._arrays["rock_y"], self.discount,
                           self.exit_reward, self.good_reward)

    def observation_likelihood(self, next_states: np.ndarray, actions: np.ndarray,
                               observation: np.ndarray) -> np.ndarray:
        o = int(np.asarray(observation).reshape(-1)[0])
        return _likelihood_batch(next_states, np.asarray(actions, dtype=np.int64), o, self._arrays["rock_x"],
                                 self._arrays["rock_y"], self.half_efficiency_distance)

    def legal_actions(self, states: np.ndarray) -> np.ndarray:
        """POMCP's legal actions (Silver & Veness's GenerateLegal): no move off the grid (east is
        always legal: it exits), nor into a blocked cell; sample only on a rock's cell. These
        actions change nothing, so ABT would only spend episodes on them."""
        x, y = states[:, 0].astype(np.int64), states[:, 1].astype(np.int64)
        n, size = states.shape[0], self.size
        blocked, rock_x, rock_y = self._arrays["blocked"], self._arrays["rock_x"], self._arrays["rock_y"]
        legal = np.ones((n, self.num_actions), dtype=bool)

        def free(cx, cy):
            inside = (cx >= 0) & (cy >= 0) & (cx < size) & (cy < size)
            return inside & ~blocked[np.where(inside, cy * size + cx, 0)]

        legal[:, rules.NORTH] = free(x, y + 1)
        legal[:, rules.EAST] = (x + 1 >= size) | free(x + 1, y)
        legal[:, rules.SOUTH] = free(x, y - 1)
        legal[:, rules.WEST] = free(x - 1, y)
        legal[:, rules.SAMPLE] = ((x[:, None] == rock_x[None, :]) & (y[:, None] == rock_y[None, :])).any(axis=1)
        return legal

    # ----- the state space (for solvers that enumerate it, e.g. planners.abt.mdp) -----------
    @property
    def num_states(self) -> int:
        """Non-terminal states: every cell with every rock mask (the exited rover is terminal)."""
        return self.size * self.size << self.num_rocks

    def enumerate_states(self) -> np.ndarray:
        """All non-terminal states, row i being the state whose `state_index` is i."""
        index = np.arange(self.num_states)
        cell, mask = index >> self.num_rocks, index & ((1 << self.num_rocks) - 1)
        return np.column_stack([cell % self.size, cell // self.size, mask]).astype(np.float64)

    def state_index(self, states: np.ndarray) -> np.ndarray:
        """Row of each state in `enumerate_states`, -1 for the terminal (exited) ones."""
        x, y, mask = (states[:, j].astype(np.int64) for j in range(3))
        index = ((y * self.size + x) << self.num_rocks) + mask
        return np.where(x >= self.size, -1, index)

    # ----- model change ----------------------------------------------------------------------
    def with_change(self, change: RockSampleChange) -> "RockSample":
        cells = tuple(sorted(set(self.blocked_cells) | set(change.cells)))
        return replace(self, blocked_cells=cells)

    def is_state_affected(self, states: np.ndarray, change: RockSampleChange) -> np.ndarray:
        cells = np.asarray(change.cells, dtype=np.float64).reshape(-1, 2)
        hit = (states[:, None, 0] == cells[None, :, 0]) & (states[:, None, 1] == cells[None, :, 1])
        return hit.any(axis=1)

    # ----- helpers for tests and the bench ---------------------------------------------------
    def true_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return self.sample_initial_states(1, rng)[0]


def rocksample_11_11() -> RockSample:
    return RockSample(size=11, rocks=STANDARD_11_11_ROCKS, start=STANDARD_11_11_START)
