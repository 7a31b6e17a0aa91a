"""Compiled hot loops of the helicopter POMDPs: one model step of a batch, and whole rollouts.

Both reuse the foundation's kernels (eq. 2 with its control noise, `noisy_eq2_step`; the collision
distance kernels behind `CollisionWorld.check_batch`; the landing-zone locator) so there is one model. Arguments are grouped
into tuples built by `problem.py`:

  W (world)   terrain raster, packed obstacles + grid, packed active no-fly zones
  L (locator) the target landing zone's point-in-zone grid (empty arrays: no landing target)
  G (guide)   GuideTable arrays: sites, targets, landing, ctg_steps
  Q           float parameters (STEP_PARAMS_DTYPE below), P steering parameters (config.STEERING_DTYPE)

All kernels are `nogil`: a thread running them lets the other Python threads go on (online.py).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from planners.heli.guide import discounted_value, nearest_site, steps_to_go_one
from planners.heli.steering import LAND, ground_at, over_zone, steer_one, zone_shield
from scenarios.collision import terrain_clearance_kernel
from scenarios.helicopter import noisy_eq2_step
from scenarios.jit import FASTMATH
from scenarios.no_fly import zone_clearance
from scenarios.obstacles import obstacle_clearance

# The model's float parameters as the kernels read them (Q.gamma, Q.step, ...): one float64 record,
# built by problem.py (`HeliPOMDP._make_q`).
STEP_PARAMS_DTYPE = np.dtype([(name, np.float64) for name in (
    "gamma", "step", "ceiling", "collision", "goal", "land_ok", "land_fail", "fuel_out", "goal_n",
    "goal_e", "goal_h", "goal_r", "goal_on", "land_agl", "land_speed", "map_n", "map_e", "map_half",
    "final_reward", "capture", "can_land", "metric_3d", "radius", "cruise", "climb", "dt", "vmax",
    "fuel_burn", "tail", "final_top", "turn_step", "pilot_dev")])
NUM_MANOEUVRES = 6  # Action values 0-5: the navigation actions a pilot may fly instead of the advised one

# Why an episode ended (diagnostics, tests, the closed loop's failure reasons).
OUT_NONE, OUT_COLLISION, OUT_GOAL, OUT_LANDED, OUT_LAND_FAILED, OUT_FUEL, OUT_MAP_EXIT = range(7)
OUTCOME_NAMES = ("none", "collision", "goal", "landed", "land_failed", "fuel", "map_exit")


@njit(cache=True, nogil=True)
def hit_codes(points, W, radius):
    """scenarios.collision.CollisionWorld.check_batch on rows [N, >=3]: 0 free, 1 terrain, 2 obstacle,
    3 no-fly zone, in the same order of precedence (terrain over obstacle over zone)."""
    z, zn0, ze0, zcell, opk, oorg, ocell, orows, ocols, ostart, oitems, circ, verts, offs, lims, boxes = W
    m = points.shape[0]
    out = np.zeros(m, dtype=np.int8)
    if circ.shape[0] + offs.shape[0] - 1 > 0:
        zc = zone_clearance(points, circ, verts, offs, lims, boxes, radius)
        for k in range(m):
            if zc[k] < radius:
                out[k] = 3
    if opk.shape[0] > 0:
        oc = obstacle_clearance(points, opk, oorg, ocell, orows, ocols, ostart, oitems, radius)
        for k in range(m):
            if oc[k] < radius:
                out[k] = 2
    tc = terrain_clearance_kernel(z, zn0, ze0, zcell, points)
    for k in range(m):
        if tc[k] < radius:
            out[k] = 1
    return out


@njit(cache=True, inline="always")
def terrain_of(W):
    """The terrain raster of the world tuple, as steering takes it."""
    return W[0], W[1], W[2], W[3]


@njit(cache=True, inline="always")
def zones_of(W):
    """The active no-fly zones of the world tuple, as steering takes them."""
    return W[11], W[12], W[13], W[14], W[15]


@njit(cache=True, fastmath=FASTMATH, inline="always")
def value_to_go(n, e, h, yaw, Q, G):
    sites, targets, landing, ctg = G
    steps = steps_to_go_one(sites, targets, ctg, Q.metric_3d > 0.5, Q.final_top, n, e, h, yaw, True,
                            Q.cruise, Q.climb, Q.dt, Q.turn_step)
    return discounted_value(steps, Q.gamma, Q.step, Q.final_reward)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def transition_reward(src, k, dst, j, action, hit, Q, W, L, G):
    """Reward, terminal flag and outcome of src[k] --action--> dst[j] (hit = collision code of dst[j])."""
    if action == LAND:
        n, e = src[k, 0], src[k, 1]
        agl = src[k, 2] - ground_at(terrain_of(W), n, e)
        ok = src[k, 4] < Q.land_speed and agl <= Q.land_agl and over_zone(L, n, e)
        if ok:
            return Q.land_ok, True, OUT_LANDED
        return Q.land_fail, True, OUT_LAND_FAILED
    r = Q.step
    if dst[j, 2] > dst[j, 6]:
        r += Q.ceiling
    if hit != 0:
        return r + Q.collision, True, OUT_COLLISION
    if dst[j, 5] <= 0.0:
        return r + Q.fuel_out, True, OUT_FUEL
    if Q.goal_on > 0.5:
        gn = dst[j, 0] - Q.goal_n
        ge = dst[j, 1] - Q.goal_e
        gh = dst[j, 2] - Q.goal_h
        if gn * gn + ge * ge + gh * gh <= Q.goal_r * Q.goal_r:
            return r + Q.goal, True, OUT_GOAL
    half = Q.map_half
    if abs(dst[j, 0] - Q.map_n) > half or abs(dst[j, 1] - Q.map_e) > half:
        return r + Q.gamma * value_to_go(dst[j, 0], dst[j, 1], dst[j, 2], dst[j, 3], Q, G), True, OUT_MAP_EXIT
    return r, False, OUT_NONE


@njit(cache=True, fastmath=FASTMATH, inline="always")
def flown_action(advised, deviation_prob, rng):
    """The action the pilot flies: with `deviation_prob` another manoeuvre than the advised one,
    uniformly, as sim_bridge/pilot.py's pilot does: one of the six manoeuvres other than an advised
    manoeuvre, any of the six instead of a hold or a land (a pilot never lands by mistake, but may not
    land when told). No draw at all when the probability is 0, so a model without a pilot keeps its
    streams."""
    if deviation_prob <= 0.0 or rng.random() >= deviation_prob:
        return advised
    if advised >= NUM_MANOEUVRES:
        return rng.integers(0, NUM_MANOEUVRES)
    other = rng.integers(0, NUM_MANOEUVRES - 1)
    return other + 1 if other >= advised else other


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def step_kernel(states, actions, action_ids, rates, ctrl_sigma, obs_sigma, rng, Q, W, L, G,
                out_states, out_obs, out_reward, out_terminal, out_outcome):
    """One noisy eq. 2 step of every row (ABT action indices mapped to Action values by action_ids),
    then eq. 3 observations, collision codes, rewards and terminal flags."""
    m = states.shape[0]
    dt, vmax, burn = Q.dt, Q.vmax, Q.fuel_burn
    flown = np.empty(m, np.int64)  # the reward is the flown action's (a land the pilot did not fly lands nothing)
    for k in range(m):
        a = flown_action(action_ids[actions[k]], Q.pilot_dev, rng)
        flown[k] = a
        if a == LAND:  # a vertical touch-down where the aircraft is: the state is held
            for c in range(states.shape[1]):
                out_states[k, c] = states[k, c]
        else:
            noisy_eq2_step(states, out_states, k, a, rates, ctrl_sigma, rng, dt, vmax, burn)
    hits = hit_codes(out_states, W, Q.radius)
    two_pi = 2.0 * np.pi
    for k in range(m):
        r, term, outcome = transition_reward(states, k, out_states, k, flown[k], hits[k], Q, W, L, G)
        out_reward[k] = r
        out_terminal[k] = term
        out_outcome[k] = outcome
        out_obs[k, 0] = out_states[k, 0] + obs_sigma[0] * rng.standard_normal()
        out_obs[k, 1] = out_states[k, 1] + obs_sigma[1] * rng.standard_normal()
        out_obs[k, 2] = out_states[k, 2] + obs_sigma[2] * rng.standard_normal()
        y = out_states[k, 3] + obs_sigma[3] * rng.standard_normal() + np.pi
        out_obs[k, 3] = y - two_pi * np.floor(y / two_pi) - np.pi


@njit(cache=True, fastmath=FASTMATH, inline="always")
def policy_one(states, k, Q, W, L, G, P):
    """The rollout policy at row k: the region's target, then the steering controller (Action value)."""
    sites, targets, landing, ctg = G
    i, _ = nearest_site(sites, Q.metric_3d > 0.5, states[k, 0], states[k, 1], states[k, 2])
    return steer_one(states[k, 0], states[k, 1], states[k, 2], states[k, 3], states[k, 4],
                     targets[i, 0], targets[i, 1], targets[i, 2], landing[i], Q.can_land > 0.5, Q.capture,
                     terrain_of(W), L, zones_of(W), P)


@njit(cache=True, nogil=True)
def policy_kernel(states, Q, W, L, G, P, out):
    for k in range(states.shape[0]):
        out[k] = policy_one(states, k, Q, W, L, G, P)


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def rollout_kernel(states, depth, rates, ctrl_sigma, rng, Q, W, L, G, P, out_values, out_outcome):
    """Discounted return of the rollout policy from every row for at most `depth` steps, plus the
    value-to-go of the last state when the depth runs out (navigation; Q.tail = 0: nothing). Depth-major so that each depth's collision
    check is one batched call. Returns the number of model steps simulated."""
    m = states.shape[0]
    cur = states.copy()
    buf = np.empty_like(cur)
    alive = np.arange(m)
    acts = np.empty(m, dtype=np.int64)
    weight = np.ones(m)
    gamma = Q.gamma
    dt, vmax, burn = Q.dt, Q.vmax, Q.fuel_burn
    n_alive = m
    steps = 0
    for k in range(m):
        out_values[k] = 0.0
        out_outcome[k] = OUT_NONE
    for _ in range(depth):
        if n_alive == 0:
            break
        for j in range(n_alive):
            k = alive[j]
            a = policy_one(cur, k, Q, W, L, G, P)
            for c in range(cur.shape[1]):
                buf[j, c] = cur[k, c]
            a = flown_action(a, Q.pilot_dev, rng)
            acts[j] = a
            if a != LAND:
                noisy_eq2_step(buf, buf, j, a, rates, ctrl_sigma, rng, dt, vmax, burn)
        hits = hit_codes(buf[:n_alive], W, Q.radius)
        kept = 0
        for j in range(n_alive):
            k = alive[j]
            r, term, outcome = transition_reward(cur, k, buf, j, acts[j], hits[j], Q, W, L, G)
            out_values[k] += weight[k] * r
            weight[k] *= gamma
            steps += 1
            if term:
                out_outcome[k] = outcome
            else:
                for c in range(cur.shape[1]):
                    cur[k, c] = buf[j, c]
                alive[kept] = k
                kept += 1
        n_alive = kept
    if Q.tail > 0.5:
        for j in range(n_alive):
            k = alive[j]
            out_values[k] += weight[k] * value_to_go(cur[k, 0], cur[k, 1], cur[k, 2], cur[k, 3], Q, G)
    return steps


@njit(cache=True, nogil=True)
def shield_refusals(states, action, W, P, out):
    """out[k]: would steering.zone_shield refuse `action` (an Action value) at row k -- fly the
    aircraft where it could no longer stop clear of an active no-fly zone, and closer to it?"""
    Z = zones_of(W)
    for k in range(states.shape[0]):
        out[k] = zone_shield(action, states[k, 0], states[k, 1], states[k, 2], states[k, 3], states[k, 4],
                             Z, P) != action
