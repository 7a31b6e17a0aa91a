"""Compiled hot loops of the helicopter POMDPs: one model step of a batch, and whole rollouts.

Both reuse the foundation's kernels (eq. 2 `eq2_step`, the collision distance kernels behind
`CollisionWorld.check_batch`, the landing-zone locator) so there is one model. Arguments are grouped
into tuples built by `problem.py`:

  W (world)   terrain raster, packed obstacles + grid, packed active no-fly zones
  L (locator) the target landing zone's point-in-zone grid (empty arrays: no landing target)
  G (guide)   GuideTable arrays: sites, targets, landing, ctg_steps
  Q           float parameters (Q_* indices below), P steering parameters (config.S_*)

All kernels are `nogil`: a thread running them lets the other Python threads go on (online.py).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from planners.heli.guide import discounted_value, nearest_site, steps_to_go_one
from planners.heli.steering import LAND, ground_at, over_zone, steer_one, zone_shield
from scenarios.collision import terrain_clearance_kernel
from scenarios.helicopter import eq2_step
from scenarios.jit import FASTMATH
from scenarios.no_fly import zone_clearance
from scenarios.obstacles import obstacle_clearance

(Q_GAMMA, Q_STEP, Q_CEILING, Q_COLLISION, Q_GOAL, Q_LAND_OK, Q_LAND_FAIL, Q_FUEL_OUT,
 Q_GOAL_N, Q_GOAL_E, Q_GOAL_H, Q_GOAL_R, Q_GOAL_ON, Q_LAND_AGL, Q_LAND_SPEED,
 Q_MAP_N, Q_MAP_E, Q_MAP_HALF, Q_FINAL_REWARD, Q_CAPTURE, Q_CAN_LAND, Q_METRIC_3D, Q_RADIUS,
 Q_CRUISE, Q_CLIMB, Q_DT, Q_VMAX, Q_FUEL_BURN, Q_TAIL, Q_FINAL_TOP, Q_TURN_STEP, Q_PILOT_DEV, Q_COUNT) = range(33)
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
    steps = steps_to_go_one(sites, targets, ctg, Q[Q_METRIC_3D] > 0.5, Q[Q_FINAL_TOP], n, e, h, yaw, True,
                            Q[Q_CRUISE], Q[Q_CLIMB], Q[Q_DT], Q[Q_TURN_STEP])
    return discounted_value(steps, Q[Q_GAMMA], Q[Q_STEP], Q[Q_FINAL_REWARD])


@njit(cache=True, fastmath=FASTMATH, inline="always")
def transition_reward(src, k, dst, j, action, hit, Q, W, L, G):
    """Reward, terminal flag and outcome of src[k] --action--> dst[j] (hit = collision code of dst[j])."""
    if action == LAND:
        n, e = src[k, 0], src[k, 1]
        agl = src[k, 2] - ground_at(terrain_of(W), n, e)
        ok = src[k, 4] < Q[Q_LAND_SPEED] and agl <= Q[Q_LAND_AGL] and over_zone(L, n, e)
        if ok:
            return Q[Q_LAND_OK], True, OUT_LANDED
        return Q[Q_LAND_FAIL], True, OUT_LAND_FAILED
    r = Q[Q_STEP]
    if dst[j, 2] > dst[j, 6]:
        r += Q[Q_CEILING]
    if hit != 0:
        return r + Q[Q_COLLISION], True, OUT_COLLISION
    if dst[j, 5] <= 0.0:
        return r + Q[Q_FUEL_OUT], True, OUT_FUEL
    if Q[Q_GOAL_ON] > 0.5:
        gn = dst[j, 0] - Q[Q_GOAL_N]
        ge = dst[j, 1] - Q[Q_GOAL_E]
        gh = dst[j, 2] - Q[Q_GOAL_H]
        if gn * gn + ge * ge + gh * gh <= Q[Q_GOAL_R] * Q[Q_GOAL_R]:
            return r + Q[Q_GOAL], True, OUT_GOAL
    half = Q[Q_MAP_HALF]
    if abs(dst[j, 0] - Q[Q_MAP_N]) > half or abs(dst[j, 1] - Q[Q_MAP_E]) > half:
        return r + Q[Q_GAMMA] * value_to_go(dst[j, 0], dst[j, 1], dst[j, 2], dst[j, 3], Q, G), True, OUT_MAP_EXIT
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
    dt, vmax, burn = Q[Q_DT], Q[Q_VMAX], Q[Q_FUEL_BURN]
    flown = np.empty(m, np.int64)  # the reward is the flown action's (a land the pilot did not fly lands nothing)
    for k in range(m):
        a = flown_action(action_ids[actions[k]], Q[Q_PILOT_DEV], rng)
        flown[k] = a
        if a == LAND:  # a vertical touch-down where the aircraft is: the state is held
            for c in range(states.shape[1]):
                out_states[k, c] = states[k, c]
        else:
            alpha = rates[a, 0] + ctrl_sigma[0] * rng.standard_normal()
            dh = rates[a, 1] + ctrl_sigma[1] * rng.standard_normal()
            dth = rates[a, 2] + ctrl_sigma[2] * rng.standard_normal()
            eq2_step(states, out_states, k, alpha, dh, dth, dt, vmax, burn)
    hits = hit_codes(out_states, W, Q[Q_RADIUS])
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
    i, _ = nearest_site(sites, Q[Q_METRIC_3D] > 0.5, states[k, 0], states[k, 1], states[k, 2])
    return steer_one(states[k, 0], states[k, 1], states[k, 2], states[k, 3], states[k, 4],
                     targets[i, 0], targets[i, 1], targets[i, 2], landing[i], Q[Q_CAN_LAND] > 0.5, Q[Q_CAPTURE],
                     terrain_of(W), L, zones_of(W), P)


@njit(cache=True, nogil=True)
def policy_kernel(states, Q, W, L, G, P, out):
    for k in range(states.shape[0]):
        out[k] = policy_one(states, k, Q, W, L, G, P)


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def rollout_kernel(states, depth, rates, ctrl_sigma, rng, Q, W, L, G, P, out_values, out_outcome):
    """Discounted return of the rollout policy from every row for at most `depth` steps, plus the
    value-to-go of the last state when the depth runs out (navigation; Q_TAIL = 0: nothing). Depth-major so that each depth's collision
    check is one batched call. Returns the number of model steps simulated."""
    m = states.shape[0]
    cur = states.copy()
    buf = np.empty_like(cur)
    alive = np.arange(m)
    acts = np.empty(m, dtype=np.int64)
    weight = np.ones(m)
    gamma = Q[Q_GAMMA]
    dt, vmax, burn = Q[Q_DT], Q[Q_VMAX], Q[Q_FUEL_BURN]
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
            a = flown_action(a, Q[Q_PILOT_DEV], rng)
            acts[j] = a
            if a != LAND:
                alpha = rates[a, 0] + ctrl_sigma[0] * rng.standard_normal()
                dh = rates[a, 1] + ctrl_sigma[1] * rng.standard_normal()
                dth = rates[a, 2] + ctrl_sigma[2] * rng.standard_normal()
                eq2_step(buf, buf, j, alpha, dh, dth, dt, vmax, burn)
        hits = hit_codes(buf[:n_alive], W, Q[Q_RADIUS])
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
    if Q[Q_TAIL] > 0.5:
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
