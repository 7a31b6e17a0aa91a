"""One benchmark run (one episode of one planner on one problem), as a task a worker process runs.

Run k of a problem starts ABT and POMCP from the same true state, so the two are compared on the
same start states: with `starts="sampled"` the state is drawn from `default_rng([seed, k])`; with
`starts="stratified"` it is row `order[k mod M]` of the initial distribution's M equally likely
states (`enumerate_initial_states`), `order` a permutation drawn from the seed, so M runs visit
every start state once and fewer runs sample them without replacement. Both planners get the same time per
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
    starts: str = "sampled"   # "sampled" | "stratified" (records written before the field: sampled)

    def as_tuple(self) -> tuple:
        return (self.problem, self.planner, self.run, self.seed, self.seconds_per_step, self.max_steps,
                self.starts)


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
    start_value: float | None = None  # V*(start state) of the fully observed MDP, where it is solved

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


STARTS = ("stratified", "sampled")
_ORDER_STREAM = 0x5354  # the permutation's own stream, apart from every run's default_rng([seed, k])


def true_state(problem, key: RunKey) -> tuple[np.ndarray, np.random.Generator]:
    rng = np.random.default_rng([key.seed, key.run])
    if key.starts == "sampled":
        return problem.sample_initial_states(1, rng)[0], rng
    if key.starts != "stratified":
        raise ValueError(f"starts must be one of {STARTS}, not {key.starts!r}")
    support = problem.enumerate_initial_states()
    order = np.random.default_rng([key.seed, _ORDER_STREAM]).permutation(len(support))
    return support[order[key.run % len(support)]].copy(), rng


def start_value(problem, state: np.ndarray) -> float | None:
    """V*(state) of the problem's fully observed MDP (the run's control variate), None where the
    problem does not enumerate its states."""
    from planners.abt.mdp import cached_mdp, supports_mdp

    if not supports_mdp(problem):
        return None
    return float(cached_mdp(problem).value_of(problem, state.reshape(1, -1))[0])


def prior_start_value(problem) -> float | None:
    """E[V*(s0)] over the initial distribution, exactly (the mean over its equally likely support)."""
    from planners.abt.mdp import cached_mdp, supports_mdp

    if not supports_mdp(problem) or not hasattr(problem, "enumerate_initial_states"):
        return None
    return float(np.mean(cached_mdp(problem).value_of(problem, problem.enumerate_initial_states())))


def run_one(key: RunKey) -> RunRecord:
    """The task: a worker runs one key and returns its record."""
    spec = PROBLEMS[key.problem]
    load_before, t0 = os.getloadavg()[0], time.perf_counter()
    runner = run_abt if key.planner == "abt" else run_pomcp
    fields = runner(spec, key)
    problem = problem_of(spec)
    return RunRecord(key=key, load_before=load_before, load_after=os.getloadavg()[0],
                     wall_seconds=time.perf_counter() - t0,
                     start_value=start_value(problem, true_state(problem, key)[0]), **fields)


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
