"""Tag (Pineau, Gordon & Thrun 2003) as a batched generative POMDP, DESPOT's version of it.

State [robot cell, opponent cell] (float64; opponent -1 once tagged: terminal). Observation [o]:
the robot's cell, or `num_cells` when the robot shares its cell with the opponent. The initial
belief, and the true start state, are uniform over robot and opponent cells (DESPOT's Tag). The
rules are in `tag_rules.py`, compiled here into batched numba kernels. The standard floor is 29
cells: two full rows of 10 (y = 3, 4) and a 3-wide corridor (x = 5..7) below them (y = 0..2),
numbered row by row from y = 0 as in DESPOT.
"""
from __future__ import annotations

import types
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from planners.benchmarks import tag_rules as rules
from planners.pomdp.problem import StepResult

# DESPOT's map, first line y = 0: "#####...##" three times, then two rows of ten cells.
STANDARD_MAP = ("#####...##", "#####...##", "#####...##", "..........", "..........")


def _compile_rules() -> dict:
    """njit every rule, rebinding the helpers a rule calls to their compiled versions."""
    compiled_globals = dict(vars(rules))
    compiled = {}
    for name in ("cell_after", "robot_after", "opponent_after", "step_rules"):
        py = getattr(rules, name)
        clone = types.FunctionType(py.__code__, compiled_globals, name, py.__defaults__, py.__closure__)
        compiled[name] = njit(cache=True)(clone)
        compiled_globals[name] = compiled[name]
    return compiled


_step_rules = _compile_rules()["step_rules"]


@njit(cache=True)
def _step_batch(states, actions, u, cell_x, cell_y, cell_at, width, height, tag_r, move_r):
    n = states.shape[0]
    nxt = np.empty((n, 2))
    obs = np.empty((n, 1))
    rewards = np.zeros(n)
    terminal = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        rob, opp = int(states[i, 0]), int(states[i, 1])
        if opp < 0:  # tagged: absorbing
            nxt[i, 0], nxt[i, 1] = rob, opp
            obs[i, 0] = cell_x.shape[0]
            terminal[i] = True
            continue
        nr, no, o, r, t = _step_rules(rob, opp, actions[i], u[i], cell_x, cell_y, cell_at, width, height,
                                      tag_r, move_r)
        nxt[i, 0], nxt[i, 1] = nr, no
        obs[i, 0] = o
        rewards[i] = r
        terminal[i] = t
    return nxt, obs, rewards, terminal


@dataclass(frozen=True)
class Tag:
    floor: tuple[str, ...] = STANDARD_MAP   # rows from y = 0; '.' a cell, '#' a wall
    tag_reward: float = 10.0
    move_reward: float = -1.0
    discount: float = 0.95

    num_actions: int = 5
    state_dim: int = 2
    observation_dim: int = 1
    observation_is_discrete: bool = True
    _arrays: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        height, width = len(self.floor), len(self.floor[0])
        if any(len(row) != width for row in self.floor):
            raise ValueError("Tag floor rows must have the same width")
        cells = [(x, y) for y, row in enumerate(self.floor) for x, c in enumerate(row) if c == "."]
        cell_at = np.full(width * height, -1, dtype=np.int64)
        for i, (x, y) in enumerate(cells):
            cell_at[y * width + x] = i
        self._arrays.update(cell_x=np.array([c[0] for c in cells], dtype=np.int64),
                            cell_y=np.array([c[1] for c in cells], dtype=np.int64),
                            cell_at=cell_at, width=width, height=height)

    @property
    def num_cells(self) -> int:
        return int(self._arrays["cell_x"].shape[0])

    @property
    def same_cell_observation(self) -> int:
        return self.num_cells

    def cell(self, x: int, y: int) -> int:
        """Index of the cell at (x, y), -1 if that is a wall."""
        a = self._arrays
        return int(a["cell_at"][y * a["width"] + x])

    # ----- the generative model --------------------------------------------------------------
    def sample_initial_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.integers(0, self.num_cells, size=(n, 2)).astype(np.float64)

    def enumerate_initial_states(self) -> np.ndarray:
        """The support of the initial distribution, each row equally likely: robot and opponent in
        any two cells, independently."""
        return self.enumerate_states()

    def step(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> StepResult:
        a = self._arrays
        nxt, obs, rewards, terminal = _step_batch(
            states, np.asarray(actions, dtype=np.int64), rng.random(states.shape[0]), a["cell_x"], a["cell_y"],
            a["cell_at"], a["width"], a["height"], self.tag_reward, self.move_reward)
        return StepResult(nxt, obs, rewards, terminal)

    def observation_likelihood(self, next_states: np.ndarray, actions: np.ndarray,
                               observation: np.ndarray) -> np.ndarray:
        """Z(o | s', a): the observation is a function of s' (1 where it matches, else 0)."""
        o = int(np.asarray(observation).reshape(-1)[0])
        rob, opp = next_states[:, 0].astype(np.int64), next_states[:, 1].astype(np.int64)
        expected = np.where(rob == opp, self.num_cells, rob)
        return np.where((opp >= 0) & (expected == o), 1.0, 0.0)

    # ----- the state space (for solvers that enumerate it, e.g. planners.abt.mdp) -----------
    @property
    def num_states(self) -> int:
        return self.num_cells * self.num_cells

    def enumerate_states(self) -> np.ndarray:
        index = np.arange(self.num_states)
        return np.column_stack([index // self.num_cells, index % self.num_cells]).astype(np.float64)

    def state_index(self, states: np.ndarray) -> np.ndarray:
        rob, opp = states[:, 0].astype(np.int64), states[:, 1].astype(np.int64)
        return np.where(opp < 0, -1, rob * self.num_cells + opp)

    def true_initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return self.sample_initial_states(1, rng)[0]
