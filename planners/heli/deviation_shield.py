"""The crash risk of each manoeuvre under a pilot who may fly another one, three steps deep, exactly.

ABT prices a deviation of the pilot only through the episodes that happened to sample one, so a fatal
run of deviations (a brake flown as an accelerate, then a climb flown as a turn, in front of a slope)
is seen a handful of times a step and the advice near rising ground is an argmax over noise there
(README, "A pilot who deviates"). Here the risk is enumerated instead of sampled.

For a state s and an advised manoeuvre a, with the pilot model of sim_bridge/pilot.py (the advice
flown w.p. 1 - p, else one of the other five uniformly):

    risk(s, a)  = sum over flown f of P(f | a) * middle(eq2(s, f))
    middle(s1)  = 1 if s1 hits the terrain, else min over advice b of sum over flown g of
                  P(g | b) * last(eq2(s1, g))
    last(s2)    = the same one level down, with leaf in place of last
    leaf(s3)    = 1 if s3 hits the terrain or no exact three-step recovery from it (climb, brake or
                  turn either way, then climb twice; or brake twice, then climb) stays clear, else 0

so risk is the probability of a crash when the pilot may deviate at this step and the two after it,
each advised for the best recovery. Steps are eq. 2 without its control noise; a hit is a terrain
clearance (the model's tangent-plane distance) below the collision sphere plus `margin_m`, which
stands for that noise. Obstacles and no-fly zones are left to the tree and the no-fly-zone shield:
every failure of the 0.2 flights was terrain.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from scenarios.collision import terrain_clearance_one
from scenarios.helicopter import eq2_step
from scenarios.jit import FASTMATH

ACCELERATE, DECELERATE, CLIMB, DESCEND, TURN_LEFT, TURN_RIGHT = range(6)
MANOEUVRES = 6
# The exact recoveries of leaf(): three manoeuvres each.
RECOVERIES = np.array([[CLIMB, CLIMB, CLIMB], [DECELERATE, CLIMB, CLIMB], [TURN_LEFT, CLIMB, CLIMB],
                       [TURN_RIGHT, CLIMB, CLIMB], [DECELERATE, DECELERATE, CLIMB]], dtype=np.int64)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _hits(x, T, limit):
    z, n0, e0, cell = T
    return terrain_clearance_one(z, n0, e0, cell, x[0, 0], x[0, 1], x[0, 2]) < limit


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _step(src, dst, a, rates, dt, vmax):
    eq2_step(src, dst, 0, rates[a, 0], rates[a, 1], rates[a, 2], dt, vmax, 0.0)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _best_advice(child, p):
    """min over advice b of sum over flown g of P(g | b) * child[g]."""
    total = 0.0
    for g in range(MANOEUVRES):
        total += child[g]
    best = 1.0
    for b in range(MANOEUVRES):
        best = min(best, (1.0 - p) * child[b] + p * (total - child[b]) / (MANOEUVRES - 1))
    return best


@njit(cache=True, fastmath=FASTMATH)
def _leaf(s, rates, dt, vmax, T, limit, recoveries, x, y):
    """1 if s hits or no exact recovery from it stays clear, else 0."""
    if _hits(s, T, limit):
        return 1.0
    for r in range(recoveries.shape[0]):
        src = s
        ok = True
        for j in range(recoveries.shape[1]):
            dst = x if j % 2 == 0 else y
            _step(src, dst, recoveries[r, j], rates, dt, vmax)
            if _hits(dst, T, limit):
                ok = False
                break
            src = dst
        if ok:
            return 0.0
    return 1.0


@njit(cache=True, fastmath=FASTMATH)
def _last(s, rates, dt, vmax, p, T, limit, recoveries, scratch, children):
    """The last deviation: min over advice of the flown mix of leaves."""
    if _hits(s, T, limit):
        return 1.0
    nxt, x, y = scratch[0:1], scratch[1:2], scratch[2:3]
    child = children[1]
    for g in range(MANOEUVRES):
        _step(s, nxt, g, rates, dt, vmax)
        child[g] = _leaf(nxt, rates, dt, vmax, T, limit, recoveries, x, y)
    return _best_advice(child, p)


@njit(cache=True, fastmath=FASTMATH)
def _middle(s, rates, dt, vmax, p, T, limit, recoveries, scratch, children):
    """The deviation before the last: min over advice of the flown mix of _last."""
    if _hits(s, T, limit):
        return 1.0
    nxt = scratch[3:4]
    child = children[0]
    for g in range(MANOEUVRES):
        _step(s, nxt, g, rates, dt, vmax)
        child[g] = _last(nxt, rates, dt, vmax, p, T, limit, recoveries, scratch, children)
    return _best_advice(child, p)


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def node_risks(states, rates, dt, vmax, p, T, limit, recoveries, out):
    """out[k, f] = the crash probability after flying manoeuvre f from states[k], with the pilot
    deviating at the two steps after it too, each advised for the best recovery, then an exact
    recovery (see the module docstring)."""
    d = states.shape[1]
    src = np.empty((1, d))
    s1 = np.empty((1, d))
    scratch = np.empty((4, d))
    children = np.empty((2, MANOEUVRES))   # the flown mixes of _middle and _last, one level each
    for k in range(states.shape[0]):
        for c in range(d):
            src[0, c] = states[k, c]
        for f in range(MANOEUVRES):
            _step(src, s1, f, rates, dt, vmax)
            out[k, f] = _middle(s1, rates, dt, vmax, p, T, limit, recoveries, scratch, children)


def manoeuvre_risks(states: np.ndarray, weights: np.ndarray, rates: np.ndarray, dt: float, v_max: float,
                    deviation_prob: float, terrain: tuple, limit_m: float) -> np.ndarray:
    """risk(a) [6] for the six manoeuvres (Action values 0-5), averaged over `states` with `weights`."""
    states = np.ascontiguousarray(states, dtype=np.float64)
    nodes = np.empty((states.shape[0], MANOEUVRES))
    node_risks(states, rates, float(dt), float(v_max), float(deviation_prob), terrain, float(limit_m), RECOVERIES,
               nodes)
    w = np.asarray(weights, dtype=np.float64)
    mean_node = (w / w.sum()) @ nodes                                 # [6]: E over the belief of node(f)
    p = float(deviation_prob)
    others = (mean_node.sum() - mean_node) / (MANOEUVRES - 1)
    return (1.0 - p) * mean_node + p * others
