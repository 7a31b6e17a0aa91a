"""What every mission solver returns, and the interface they share."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from planners.ssp.model import MissionSSP, MissionState


@dataclass
class Policy:
    """A (possibly partial) solution of a `MissionSSP`.

    value[sid]: expected cost to go in seconds (NaN where the solver never evaluated the state);
    action[sid]: the action id to take (-1 at goals and where unknown; see `model.py` for ids).
    complete: True when the solver finished within its budget (the exact sweep: every state up to
    the start's fuel level is optimal; SSiPP: the start state is labelled solved). An incomplete
    policy is still usable where `action >= 0`: it is the best the solver had when time ran out.
    table_values: values for every state (no NaN) that `queries.vertex_actions` uses to fill in a
    greedy action where `action` has none (SSiPP: its values, admissible lower bounds, with the
    travel-time bound where a lazy heuristic was never evaluated); None: `value` is used.
    """

    problem: MissionSSP
    value: np.ndarray
    action: np.ndarray
    start: int
    complete: bool
    solver: str
    stats: dict = field(default_factory=dict)
    table_values: np.ndarray | None = None

    @property
    def start_value(self) -> float:
        return float(self.value[self.start])

    def knows(self, sid: int) -> bool:
        return bool(self.action[sid] >= 0 or self.problem.is_goal(sid))


class MissionSolver(Protocol):
    """solve(problem, start, budget_s) -> Policy; `name` identifies the solver in stats and benches."""

    name: str

    def solve(self, problem: MissionSSP, start: MissionState | int, budget_s: float = float("inf")) -> Policy:
        ...
