"""Helicopter sections of `sm2p bench abt`: model steps per second inside ABT on the navigation POMDP
(tree and rollout steps together) and the belief update time (5,000 particles).

heli_steps_per_s: scenario 1's world, the navigation problem of the first leg (start -> Victim #1's
landing zone, straight-line guide), a belief of 1,000 particles around a cruise state 3 km into the
leg (60 m/s, 300 m MSL); ABT (max-backup, the on-line planner's settings) improves for
`HELI_SECONDS` after a warm-up, on HELI_REPEATS fresh trees (the median is reported, with min and
max); the steps are ABT's tree steps plus the rollout kernel's steps.

belief_update_ms: 5,000 particles propagated through one action, then `update(observation)` --
reweighting by eq. 3 and systematic resampling (forced: ESS threshold 1.0), median of 50.
filterpy's systematic resampler alone on the same weights is reported beside it for reference.
"""
from __future__ import annotations

import time

import numpy as np

from planners.abt import Budget

HELI_SECONDS = 3.0
HELI_REPEATS = 3
BELIEF_PARTICLES = 5000


def heli_setup(seed: int = 0):
    from planners.heli.abt_backup import MaxBackupABTPlanner
    from planners.heli.online import default_abt_config
    from planners.heli.problem import HeliPOMDP
    from planners.heli.straight_line import StraightLineGuide
    from scenarios.helicopter import make_state
    from scenarios.world import load_world

    world = load_world("1")
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    leg = guide.leg.points
    direction = (leg[-1, :2] - leg[0, :2]) / np.linalg.norm(leg[-1, :2] - leg[0, :2])
    pos = leg[0, :2] + 3000.0 * direction
    state = make_state(pos[0], pos[1], 300.0, float(np.arctan2(direction[1], direction[0])), 60.0,
                       world.scenario.fuel.full_kg, world.scenario.weather.ceiling_m)
    table = guide.table(guide.mission_action(state[None, :]))
    problem = HeliPOMDP(world, table, local_centre=(pos[0], pos[1]), rollout_seed=seed)
    rng = np.random.default_rng(seed)
    particles = np.repeat(state[None, :], 1000, axis=0)
    particles[:, :4] += rng.standard_normal((1000, 4)) * world.model.noise.observation_sigmas() * 0.5
    planner = MaxBackupABTPlanner(problem, default_abt_config(), rng=rng, root_particles=particles)
    return problem, planner


def _heli_once(seed: int) -> dict:
    problem, planner = heli_setup(seed)
    planner.improve(Budget(episodes=256))  # compiled kernels loaded, caches warm
    problem.rollout_steps = 0
    t0 = time.perf_counter()
    report = planner.improve(Budget(seconds=HELI_SECONDS))
    seconds = time.perf_counter() - t0
    tree, rollout = report.model_steps, problem.rollout_steps
    return {"seconds": seconds, "steps": (tree + rollout) / seconds, "tree": tree / seconds,
            "rollout": rollout / seconds, "episodes": report.episodes / seconds, "depth": report.mean_depth}


def heli_section(options) -> dict:
    # The median of HELI_REPEATS fresh trees: one 3 s run on these shared machines varies by up to 2x.
    runs = sorted((_heli_once(options.seed + k) for k in range(HELI_REPEATS)), key=lambda r: r["steps"])
    mid = runs[len(runs) // 2]
    return {
        "heli_problem": "scenario 1 navigation, leg 1, cruise (straight-line guide)",
        "heli_seconds": round(sum(r["seconds"] for r in runs), 2),
        "heli_repeats": len(runs),
        "heli_steps_per_s": round(mid["steps"]),
        "heli_steps_per_s_min": round(runs[0]["steps"]),
        "heli_steps_per_s_max": round(runs[-1]["steps"]),
        "heli_tree_steps_per_s": round(mid["tree"]),
        "heli_rollout_steps_per_s": round(mid["rollout"]),
        "heli_episodes_per_s": round(mid["episodes"]),
        "heli_mean_depth": round(mid["depth"], 2),
    }


def belief_section(options) -> dict:
    from planners.belief import BeliefConfig, SIRBelief, filterpy_resampler
    from scenarios.helicopter import HelicopterModel, make_state

    model = HelicopterModel()
    rng = np.random.default_rng(options.seed)
    truth = make_state(0.0, 0.0, 500.0, 0.3, 40.0, 100.0, 800.0)[None, :]
    config = BeliefConfig(num_particles=BELIEF_PARTICLES, ess_fraction=1.0)  # resample every update
    belief = SIRBelief.around(model, truth[0], config, rng=np.random.default_rng(options.seed + 1))
    update_ms, propagate_ms = [], []
    for k in range(60):
        action = int(rng.integers(0, 6))
        truth = model.step(truth, action, rng)
        obs = model.observe(truth, rng)[0]
        t0 = time.perf_counter()
        belief.propagate(action)
        t1 = time.perf_counter()
        belief.update(obs)
        t2 = time.perf_counter()
        if k >= 10:  # compiled kernels warm
            propagate_ms.append(1e3 * (t1 - t0))
            update_ms.append(1e3 * (t2 - t1))
    weights = belief.weights if np.ptp(belief.weights) > 0 else np.random.default_rng(0).dirichlet(np.ones(BELIEF_PARTICLES))
    fp = filterpy_resampler("systematic")
    fp_ms = []
    for _ in range(10):
        t0 = time.perf_counter()
        fp(weights, rng)
        fp_ms.append(1e3 * (time.perf_counter() - t0))
    return {
        "belief_particles": BELIEF_PARTICLES,
        "belief_update_ms": round(float(np.median(update_ms)), 3),
        "belief_propagate_ms": round(float(np.median(propagate_ms)), 3),
        "filterpy_systematic_resample_ms": round(float(np.median(fp_ms)), 3),
    }


HELI_SECTIONS = (heli_section, belief_section)
