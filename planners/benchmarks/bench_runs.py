"""One benchmark run (one episode of one planner on one problem), as a task a worker process runs.

Run k of a problem draws its true initial state from `default_rng([seed, k])`, the same for ABT
and POMCP, so the two are compared on the same start states. Both planners get the same time per
step, initial belief size and rules. "model steps" are generative steps, tree and rollout alike;
for POMCP only steps from non-terminal states count (pomdp-py simulates an ended game to its
depth). "episodes" are ABT's episodes and POMCP's simulations.
"""
from __future__ import annotations

import contextlib
import io
import os
import random
import time
from dataclasses import asdict, dataclass

import numpy as np

from planners.benchmarks.suite import PROBLEMS, ProblemSpec


@dataclass(frozen=True)
class RunKey:
    problem: str
    planner: str              # "abt" | "pomcp"
    run: int
    seed: int
    seconds_per_step: float
    max_steps: int

    def as_tuple(self) -> tuple:
        return (self.problem, self.planner, self.run, self.seed, self.seconds_per_step, self.max_steps)


@dataclass
class RunRecord:
    key: RunKey
    discounted_return: float
    steps: int                # real steps taken
    terminated: bool
    model_steps: int
    episodes: int
    planning_seconds: float
    load_before: float        # 1-minute load average when the run started and ended
    load_after: float
    wall_seconds: float
    deprivations: int = 0     # POMCP restarts from the external particle filter

    def as_dict(self) -> dict:
        out = asdict(self)
        out["key"] = asdict(self.key)
        return out

    @staticmethod
    def from_dict(d: dict) -> "RunRecord":
        return RunRecord(**{**d, "key": RunKey(**d["key"])})


_PROBLEMS: dict = {}


def problem_of(spec: ProblemSpec):
    """One problem object per process (its MDP solution is cached with it), warmed up once: the
    compiled kernels are loaded (or compiled) and the MDP solved before any timed planning."""
    if spec.name not in _PROBLEMS:
        from planners.abt import ABTPlanner, Budget

        problem = spec.make()
        rng = np.random.default_rng(0)
        planner = ABTPlanner(problem, spec.abt, rng=rng, num_initial_particles=16)
        planner.improve(Budget(episodes=64))
        action = planner.best_action()
        _, obs, _, _ = problem.step(problem.sample_initial_states(1, rng), np.array([action]), rng)
        planner.update(action, obs[0])
        planner.improve(Budget(episodes=64))
        _PROBLEMS[spec.name] = problem
    return _PROBLEMS[spec.name]


def true_state(problem, key: RunKey) -> tuple[np.ndarray, np.random.Generator]:
    rng = np.random.default_rng([key.seed, key.run])
    return problem.sample_initial_states(1, rng)[0], rng


def run_one(key: RunKey) -> RunRecord:
    """The task: a worker runs one key and returns its record."""
    spec = PROBLEMS[key.problem]
    load_before, t0 = os.getloadavg()[0], time.perf_counter()
    runner = run_abt if key.planner == "abt" else run_pomcp
    fields = runner(spec, key)
    return RunRecord(key=key, load_before=load_before, load_after=os.getloadavg()[0],
                     wall_seconds=time.perf_counter() - t0, **fields)


def run_abt(spec: ProblemSpec, key: RunKey) -> dict:
    from planners.abt import ABTPlanner, Budget
    from planners.pomdp.simulate import run_episode

    problem = problem_of(spec)
    truth, rng = true_state(problem, key)
    planner = ABTPlanner(problem, spec.abt, rng=rng, num_initial_particles=spec.particles)
    result = run_episode(problem, planner, truth, Budget(seconds=key.seconds_per_step), key.max_steps, rng)
    return {"discounted_return": result.discounted_return, "steps": result.steps, "terminated": result.terminated,
            "model_steps": result.model_steps, "episodes": planner.stats.episodes_total,
            "planning_seconds": result.planning_seconds}


def run_pomcp(spec: ProblemSpec, key: RunKey) -> dict:
    import pomdp_py

    from planners.benchmarks.pomcp_agents import make_pomcp_agent
    from planners.pomdp.belief import SIRUpdater

    problem = problem_of(spec)
    truth, rng = true_state(problem, key)
    random.seed(key.seed * 100003 + key.run)  # pomdp-py samples with the `random` module
    pa = make_pomcp_agent(spec.name, problem, problem.sample_initial_states(spec.particles, rng))
    # POMCP raises on particle deprivation; like ABT's reset_root, it then restarts from an
    # external SIR belief run alongside (not timed).
    sir = SIRUpdater(problem, spec.particles)
    belief = sir.initial(rng)
    planner = pomdp_py.POMCP(max_depth=spec.max_depth, discount_factor=problem.discount,
                             planning_time=key.seconds_per_step, exploration_const=spec.exploration,
                             rollout_policy=pa.agent.policy_model, num_visits_init=0)
    state, out = truth.reshape(1, -1), {"discounted_return": 0.0, "steps": 0, "terminated": False,
                                        "model_steps": 0, "episodes": 0, "planning_seconds": 0.0,
                                        "deprivations": 0}
    weight = 1.0
    for _ in range(key.max_steps):
        pa.counter.reset()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):  # pomdp-py prints reinvigoration notes
            action = planner.plan(pa.agent)
        out["planning_seconds"] += time.perf_counter() - t0
        out["model_steps"] += pa.counter.live_transitions
        out["episodes"] += planner.last_num_sims
        state, obs, reward, terminal = problem.step(state, np.array([action.index]), rng)
        out["discounted_return"] += weight * float(reward[0])
        out["steps"] += 1
        weight *= problem.discount
        if terminal[0]:
            out["terminated"] = True
            break
        observation = pa.observation(int(obs[0, 0]))
        belief = sir.update(belief, action.index, obs[0], rng)
        pa.agent.update_history(action, observation)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                planner.update(pa.agent, action, observation)
        except ValueError:  # "Particle deprivation."
            out["deprivations"] += 1
            pa.agent.set_belief(pomdp_py.Particles([pa.state_from_row(r) for r in belief.states]))
            pa.agent.tree = None
    return out
