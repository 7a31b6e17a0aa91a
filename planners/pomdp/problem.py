"""The generative, batched POMDP interface every planner in `planners/` consumes.

Conventions (all arrays are numpy, rows are particles/samples):
  states        float64 [N, state_dim]
  actions       int64   [N], values in range(num_actions)
  observations  float64 [N, observation_dim]
  rewards       float64 [N]
  terminal      bool    [N]  (True where the *next* state is terminal: no action is taken from it)

A problem is any object with the attributes and methods of `GenerativePOMDP`; the optional hooks
are looked up with `getattr`, so a problem only writes what it has. Batching is the point: one
`step` call advances every particle of a rollout (or every episode of an ABT batch) at once, so the
per-call Python overhead is paid once per depth, not once per particle.
"""
from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np


class StepResult(NamedTuple):
    """One batched model step. Unpacks as `next_states, observations, rewards, terminal`."""

    next_states: np.ndarray   # float64 [N, state_dim]
    observations: np.ndarray  # float64 [N, observation_dim]
    rewards: np.ndarray       # float64 [N]
    terminal: np.ndarray      # bool [N]


@runtime_checkable
class GenerativePOMDP(Protocol):
    """Required part of the interface.

    Observation grouping: when `observation_is_discrete` is True, observations are matched
    exactly (row equality). Otherwise `observation_scale` (float [observation_dim]) normalises
    them, `z = o / observation_scale`, and a planner groups two observations whose normalised
    Euclidean distance is within its threshold (`observation_threshold`, default 1.0).
    """

    num_actions: int
    discount: float
    state_dim: int
    observation_dim: int
    observation_is_discrete: bool

    def sample_initial_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """`n` states drawn from the initial belief, float64 [n, state_dim]."""
        ...

    def step(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> StepResult:
        """Sample s' ~ T(s, a, .), o ~ Z(s', a, .), r = R(s, a, s') for every row."""
        ...


# Optional hooks (duck-typed, see `has_hook`):
#   observation_scale: np.ndarray [observation_dim]        continuous grouping scale
#   observation_threshold: float                           default grouping radius (normalised)
#   rollout_policy(states, rng) -> int64 [N]               default policy for leaf rollouts
#   rollout_values(states, max_steps[N], rng) -> (values [N], steps)
#                                                          the same rollouts fused in one call
#                                                          (e.g. numba); used when present
#   heuristic_value(states) -> float64 [N]                 leaf value without simulation
#   is_state_affected(states, change) -> bool [N]          model change touches these states:
#                                                          True where a state lies in the changed
#                                                          region or its outgoing step may differ
#                                                          (ABT re-simulates from the step leading
#                                                          into the first such state)
#   observation_likelihood(next_states, actions, observation[k]) -> float64 [N]
#                                                          Z(o | s', a), for importance resampling
#   legal_actions(states) -> bool [N, num_actions]        the actions worth considering (as POMCP's
#                                                          GenerateLegal: no move off the grid); must
#                                                          be the same for all states of a belief node
#                                                          (a function of the history), ABT's generic
#                                                          descent takes it from the node's first state
#   enumerate_states() -> float64 [S, state_dim]           the non-terminal states, and
#   state_index(states) -> int64 [N]                       each state's row there (-1 terminal): ABT's
#                                                          MDP leaf values (planners/abt/mdp.py)
#   fused_descent(states, tree, index, config, first_action, rng) -> (scratch, steps)
#                                                          ABT's tree descent of one batch in one
#                                                          compiled call (continuous observations;
#                                                          see ABTPlanner._descend for the contract)
OPTIONAL_HOOKS = (
    "rollout_policy",
    "rollout_values",
    "heuristic_value",
    "is_state_affected",
    "observation_likelihood",
    "fused_descent",
    "legal_actions",
    "enumerate_states",
    "state_index",
)


def has_hook(problem: Any, name: str) -> bool:
    """True when `problem` provides the optional callable hook `name`."""
    return callable(getattr(problem, name, None))


def observation_scale(problem: Any) -> np.ndarray:
    """The normalising scale of a continuous-observation problem, validated."""
    scale = getattr(problem, "observation_scale", None)
    if scale is None:
        return np.ones(problem.observation_dim)
    scale = np.asarray(scale, dtype=np.float64).reshape(-1)
    if scale.shape[0] != problem.observation_dim or np.any(scale <= 0):
        raise ValueError(
            f"observation_scale must be {problem.observation_dim} positive numbers, got {scale!r}")
    return scale


def check_step_result(problem: Any, states: np.ndarray, result: StepResult) -> None:
    """Assert that a step result follows the array conventions (used by tests of new problems)."""
    n = states.shape[0]
    next_states, observations, rewards, terminal = result
    assert next_states.shape == (n, problem.state_dim), next_states.shape
    assert observations.shape == (n, problem.observation_dim), observations.shape
    assert rewards.shape == (n,), rewards.shape
    assert terminal.shape == (n,) and terminal.dtype == np.bool_, (terminal.shape, terminal.dtype)
    assert next_states.dtype == np.float64 and observations.dtype == np.float64
