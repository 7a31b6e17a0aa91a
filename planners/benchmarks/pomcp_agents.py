"""pomdp-py agents for POMCP on the suite's problems (dev only: imports pomdp-py).

RockSample's rollouts follow the greedy tour rule of rocksample_rules (its value is within 0.5 of
the MDP's V* at the start); Tag's follow the MDP's greedy action, i.e. the knowledge ABT's MDP leaf
value has, from the same solution (planners.abt.mdp.cached_mdp).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


@dataclass
class PomcpAgent:
    agent: Any                           # pomdp_py.Agent
    counter: Any                         # StepCounter of its transition model
    observation: Callable[[int], Any]    # observation value -> pomdp-py Observation
    state_from_row: Callable[[Any], Any]


def make_pomcp_agent(name: str, problem: Any, particle_rows: np.ndarray) -> PomcpAgent:
    if name.startswith("rocksample"):
        from planners.benchmarks import rocksample_pomdp_py as adapter

        agent, counter = adapter.make_agent(problem, [adapter.state_from_row(r) for r in particle_rows])
        return PomcpAgent(agent, counter, lambda o: adapter.OBSERVATIONS[o], adapter.state_from_row)
    if name == "tag":
        from planners.abt.mdp import cached_mdp
        from planners.benchmarks import tag_pomdp_py as adapter

        actions = np.argmax(cached_mdp(problem).q, axis=1).tolist()
        agent, counter = adapter.make_agent(problem, [adapter.state_from_row(r) for r in particle_rows], actions)
        observations = agent.observation_model.f.observations
        return PomcpAgent(agent, counter, lambda o: observations[o], adapter.state_from_row)
    raise ValueError(f"no POMCP agent for problem {name!r}")
