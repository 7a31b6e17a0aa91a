"""The Tag of `tag.py` behind pomdp-py's interfaces, for POMCP.

The models call the very functions of `tag_rules.py` (plain Python on ints), so POMCP and ABT
play the same game. Rollouts follow a state -> action table (the MDP's greedy action, the same
knowledge ABT's MDP leaf value has). Observations are a function of the next state, so the
observation model needs no memo. As for RockSample, pomdp-py has no terminal states: a tagged
state is absorbing with reward 0, and `StepCounter.live_transitions` counts the comparable steps.
"""
from __future__ import annotations

import random
from typing import Sequence

import pomdp_py

from planners.benchmarks import tag_rules as rules
from planners.benchmarks.rocksample_pomdp_py import StepCounter
from planners.benchmarks.tag import Tag


class TagState(pomdp_py.State):
    __slots__ = ("rob", "opp", "_hash")

    def __init__(self, rob: int, opp: int) -> None:
        self.rob, self.opp = rob, opp
        self._hash = hash((rob, opp))

    @property
    def terminal(self) -> bool:
        return self.opp == rules.TAGGED

    def __hash__(self) -> int:
        return self._hash

    def __deepcopy__(self, memo) -> "TagState":
        return self  # immutable; POMCP deep-copies beliefs

    def __eq__(self, other) -> bool:
        return isinstance(other, TagState) and self.rob == other.rob and self.opp == other.opp

    def __repr__(self) -> str:
        return f"TagState({self.rob}, {self.opp})"


class TagAction(pomdp_py.Action):
    def __init__(self, index: int) -> None:
        self.index = index

    def __hash__(self) -> int:
        return self.index

    def __eq__(self, other) -> bool:
        return isinstance(other, TagAction) and self.index == other.index

    def __repr__(self) -> str:
        return f"TagAction({self.index})"


class TagObservation(pomdp_py.Observation):
    def __init__(self, value: int) -> None:
        self.value = value

    def __hash__(self) -> int:
        return self.value

    def __eq__(self, other) -> bool:
        return isinstance(other, TagObservation) and self.value == other.value

    def __repr__(self) -> str:
        return f"TagObservation({self.value})"


class _Floor:
    """The problem's floor as Python tuples (fast scalar access for the rules)."""

    def __init__(self, problem: Tag) -> None:
        a = problem._arrays
        self.p = problem
        self.cell_x, self.cell_y = tuple(a["cell_x"].tolist()), tuple(a["cell_y"].tolist())
        self.cell_at = tuple(a["cell_at"].tolist())
        self.width, self.height = int(a["width"]), int(a["height"])
        self.observations = tuple(TagObservation(v) for v in range(problem.num_cells + 1))

    def step(self, state: TagState, action: int, u: float):
        return rules.step_rules(state.rob, state.opp, action, u, self.cell_x, self.cell_y, self.cell_at,
                                self.width, self.height, self.p.tag_reward, self.p.move_reward)


class TagTransitionModel(pomdp_py.TransitionModel):
    def __init__(self, floor: _Floor, counter: StepCounter) -> None:
        self.f, self.counter = floor, counter
        self.last = None  # (state, action, next_state, reward) of the latest sample

    def sample(self, state: TagState, action: TagAction) -> TagState:
        self.counter.transitions += 1
        if state.terminal:
            self.last = (state, action, state, 0.0)
            return state
        self.counter.live_transitions += 1
        rob, opp, _, reward, _ = self.f.step(state, action.index, random.random())
        nxt = TagState(rob, opp)
        self.last = (state, action, nxt, reward)
        return nxt

    def probability(self, next_state, state, action):
        raise NotImplementedError("POMCP only samples")


class TagObservationModel(pomdp_py.ObservationModel):
    def __init__(self, floor: _Floor) -> None:
        self.f = floor

    def sample(self, next_state: TagState, action: TagAction) -> TagObservation:
        same = next_state.terminal or next_state.rob == next_state.opp
        return self.f.observations[self.f.p.num_cells if same else next_state.rob]

    def probability(self, observation, next_state, action):
        raise NotImplementedError("POMCP only samples")


class TagRewardModel(pomdp_py.RewardModel):
    def __init__(self, transitions: TagTransitionModel) -> None:
        self.t = transitions

    def sample(self, state: TagState, action: TagAction, next_state: TagState) -> float:
        last = self.t.last
        if last is not None and last[0] is state and last[1] is action and last[2] is next_state:
            return last[3]
        if state.terminal:
            return 0.0
        return self.t.f.step(state, action.index, 0.0)[3]  # the reward does not depend on the draw


class TagPolicyModel(pomdp_py.RolloutPolicy):
    """All actions in the tree; `rollout_actions[rob * num_cells + opp]` in rollouts."""

    def __init__(self, floor: _Floor, rollout_actions: Sequence[int]) -> None:
        self.n = floor.p.num_cells
        self.actions = [TagAction(i) for i in range(floor.p.num_actions)]
        self.table = tuple(self.actions[int(a)] for a in rollout_actions)

    def get_all_actions(self, state=None, history=None):
        return self.actions

    def sample(self, state, **kwargs):
        return random.choice(self.actions)

    def rollout(self, state: TagState, history=None) -> TagAction:
        if state.terminal:
            return self.actions[rules.TAG]
        return self.table[state.rob * self.n + state.opp]

    def probability(self, action, state, **kwargs):
        raise NotImplementedError("POMCP only samples its rollout policy")


def make_agent(problem: Tag, particles: list[TagState],
               rollout_actions: Sequence[int]) -> tuple[pomdp_py.Agent, StepCounter]:
    counter = StepCounter()
    floor = _Floor(problem)
    transitions = TagTransitionModel(floor, counter)
    agent = pomdp_py.Agent(pomdp_py.Particles(particles), TagPolicyModel(floor, rollout_actions), transitions,
                           TagObservationModel(floor), TagRewardModel(transitions))
    return agent, counter


def state_from_row(row) -> TagState:
    return TagState(int(row[0]), int(row[1]))
