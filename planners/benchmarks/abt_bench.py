"""`sm2p bench abt`: ABT against pomdp-py's POMCP on the standard RockSample(7, 8).

Both planners get the same true initial states, the same time per step, the same rules and the
same greedy rollout policy. "sims" are generative-model steps (tree and rollout together) per
second of planning; for POMCP only steps from non-terminal states count, because pomdp-py keeps
simulating an exited rover to its max depth. Episodes (POMCP's "simulations") are reported too.

The bench is a list of sections, each `section(options) -> dict`, merged into one JSON object:
other layers add their own fields (helicopter steps/s, belief update time) by passing sections.
"""
from __future__ import annotations

import contextlib
import io
import random
import time
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from planners.abt import ABTConfig, ABTPlanner, Budget
from planners.benchmarks.rocksample import RockSample
from planners.pomdp.belief import ParticleBelief, SIRUpdater
from planners.pomdp.simulate import run_episode
from scenarios.machine import load_1min, machine_info


@dataclass(frozen=True)
class AbtBenchOptions:
    runs: int = 2                   # RockSample episodes per planner
    seconds_per_step: float = 1.0   # planning time per real step, both planners
    max_steps: int = 50             # cap on real steps per episode
    seed: int = 0
    exploration: float = 4.0        # UCB constant, both planners (tuned for ABT on RockSample)
    max_depth: int = 60             # simulation depth, both planners
    particles: int = 1000           # initial belief size, both planners


Section = Callable[[AbtBenchOptions], dict]


def machine_section(options: AbtBenchOptions) -> dict:
    import numba

    return {"machine": machine_info(), "load_1min": load_1min(), "numpy": np.__version__,
            "numba": numba.__version__}


def abt_config(options: AbtBenchOptions) -> ABTConfig:
    return ABTConfig(exploration=options.exploration, max_depth=options.max_depth, leaf_value="rollout")


def warm_up_abt(problem: RockSample) -> None:
    """Load the compiled kernels (numba) outside the timed runs."""
    rng = np.random.default_rng(0)
    planner = ABTPlanner(problem, ABTConfig(max_depth=10), rng=rng, num_initial_particles=10)
    planner.improve(Budget(episodes=64))
    planner.update(planner.best_action(), np.zeros(1))
    problem.heuristic_value(problem.sample_initial_states(1, rng))


def run_abt_rocksample(options: AbtBenchOptions, problem: RockSample | None = None) -> dict:
    problem = problem or RockSample()
    warm_up_abt(problem)
    returns, steps, episodes, seconds = [], 0, 0, 0.0
    for k in range(options.runs):
        rng = np.random.default_rng([options.seed, k])
        truth = problem.true_initial_state(rng)
        planner = ABTPlanner(problem, abt_config(options), rng=rng, num_initial_particles=options.particles)
        result = run_episode(problem, planner, truth, Budget(seconds=options.seconds_per_step),
                             options.max_steps, rng)
        returns.append(result.discounted_return)
        steps += result.model_steps
        episodes += planner.stats.episodes_total
        seconds += result.planning_seconds
    return {"returns": returns, "model_steps": steps, "episodes": episodes, "seconds": seconds}


def run_pomcp_rocksample(options: AbtBenchOptions, problem: RockSample | None = None) -> dict:
    import pomdp_py

    from planners.benchmarks import rocksample_pomdp_py as adapter

    problem = problem or RockSample()
    returns, steps, episodes, seconds, deprivations = [], 0, 0, 0.0, 0
    for k in range(options.runs):
        rng = np.random.default_rng([options.seed, k])  # same true state as the ABT run k
        truth = problem.true_initial_state(rng)
        random.seed(options.seed * 1000 + k)  # pomdp-py samples with the `random` module
        particles = [adapter.state_from_row(row) for row in problem.sample_initial_states(options.particles, rng)]
        agent, counter = adapter.make_agent(problem, particles)
        # POMCP raises on particle deprivation; like ABT's reset_root, it then restarts from an
        # external SIR belief run alongside (not timed).
        sir = SIRUpdater(problem, options.particles)
        belief = ParticleBelief(problem.sample_initial_states(options.particles, rng), np.zeros(options.particles, bool))
        planner = pomdp_py.POMCP(max_depth=options.max_depth, discount_factor=problem.discount,
                                 planning_time=options.seconds_per_step, exploration_const=options.exploration,
                                 rollout_policy=agent.policy_model, num_visits_init=0)
        state, ret, weight = truth.reshape(1, -1), 0.0, 1.0
        for _ in range(options.max_steps):
            counter.reset()
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):  # pomdp-py prints reinvigoration notes
                action = planner.plan(agent)
            seconds += time.perf_counter() - t0
            steps += counter.live_transitions
            episodes += planner.last_num_sims
            state, obs, reward, terminal = problem.step(state, np.array([action.index]), rng)
            ret += weight * float(reward[0])
            weight *= problem.discount
            if terminal[0]:
                break
            observation = adapter.OBSERVATIONS[int(obs[0, 0])]
            belief = sir.update(belief, action.index, obs[0], rng)
            agent.update_history(action, observation)
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    planner.update(agent, action, observation)
            except ValueError:  # "Particle deprivation."
                deprivations += 1
                agent.set_belief(pomdp_py.Particles([adapter.state_from_row(r) for r in belief.states]))
                agent.tree = None
        returns.append(ret)
    return {"returns": returns, "model_steps": steps, "episodes": episodes, "seconds": seconds,
            "deprivations": deprivations}


def rocksample_section(options: AbtBenchOptions) -> dict:
    abt = run_abt_rocksample(options)
    pomcp = run_pomcp_rocksample(options)

    def rate(x: dict, key: str) -> float:
        return x[key] / x["seconds"] if x["seconds"] > 0 else 0.0

    def se(values: list[float]) -> float:
        return round(float(np.std(values, ddof=1) / np.sqrt(len(values))), 2) if len(values) > 1 else None

    abt_sims, pomcp_sims = rate(abt, "model_steps"), rate(pomcp, "model_steps")
    abt_eps, pomcp_eps = rate(abt, "episodes"), rate(pomcp, "episodes")
    return {
        "problem": "RockSample(7,8)",
        "runs": options.runs,
        "seconds_per_step": options.seconds_per_step,
        "abt_sims_per_s": round(abt_sims),
        "pomcp_sims_per_s": round(pomcp_sims),
        "sims_ratio": round(abt_sims / pomcp_sims, 2) if pomcp_sims > 0 else None,
        "abt_episodes_per_s": round(abt_eps),
        "pomcp_episodes_per_s": round(pomcp_eps),
        "episodes_ratio": round(abt_eps / pomcp_eps, 2) if pomcp_eps > 0 else None,
        "abt_return": round(float(np.mean(abt["returns"])), 2),
        "abt_return_se": se(abt["returns"]),
        "pomcp_return": round(float(np.mean(pomcp["returns"])), 2),
        "pomcp_return_se": se(pomcp["returns"]),
        "pomcp_deprivations": pomcp["deprivations"],
    }


DEFAULT_SECTIONS: tuple[Section, ...] = (machine_section, rocksample_section)


def run_abt_bench(options: AbtBenchOptions, extra_sections: Iterable[Section] = ()) -> dict:
    out: dict = {"bench": "abt"}
    t0 = time.perf_counter()
    for section in (*DEFAULT_SECTIONS, *extra_sections):
        out.update(section(options))
    out["bench_seconds"] = round(time.perf_counter() - t0, 1)
    return out
