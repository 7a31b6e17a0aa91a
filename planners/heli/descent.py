"""ABT's tree descent for the helicopter problems in one compiled call (the `fused_descent` hook).

The rule is exactly `ABTPlanner._descend`: UCB1 (ABT's `ucb_select`) at each episode's node, one
batched model step (`step_kernel`), the observation grouped into a child (`grid_find_or_add`),
the step recorded (`record_step`), until each episode ends. Done in Python, the five calls per
depth cost ~200 us for a batch of 16 -- more than the model steps themselves; fused, the tree runs
at the model's speed. The kernels are ABT's own, so the two paths cannot drift apart (tested:
same generator, same tree).
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from planners.abt.grid_kernels import grid_find_or_add
from planners.abt.kernels import record_step, ucb_select
from planners.heli.kernels import step_kernel

# The tree's action statistics ABT's UCB reads and its in-flight visit counts.
ActionStats = namedtuple("ActionStats", "q_sum q_count pending")
# How observations are grouped into children: the scale that normalises them, the grouping radius,
# the grid's neighbour offsets, the sibling count below which a list is searched linearly, the grid's
# arrays (grid_kernels.GridArrays).
Grouping = namedtuple("Grouping", "scale threshold offsets linear_max grid")
# The helicopter model as step_kernel takes it (problem.py builds Q, W, L, G).
StepModel = namedtuple("StepModel", "action_ids rates ctrl_sigma obs_sigma Q W L G")
# One batch's episodes as ABT's `_descend` records them, filled in here.
Scratch = namedtuple("Scratch", "st nd ac rw te lengths leaf")


@njit(cache=True, nogil=True)
def descend_kernel(states0, root, first_action, depth_cap, exploration, stats, nodes, size, grouping, model, rng,
                   scratch):
    """Returns (new tree size, hash slots used, model steps). `nodes` are the tree's node arrays
    (grid_kernels.TreeNodes), `size` its node count."""
    q_sum, q_count, pending = stats
    action_ids, rates, ctrl_sigma, obs_sigma, Q, W, L, G = model
    st, nd, ac, rw, te, lengths, leaf = scratch
    obs_scale = grouping.scale
    m, d = states0.shape
    k = obs_scale.shape[0]
    active = np.arange(m)
    at = np.full(m, root, dtype=np.int64)       # each episode's node
    states = states0.copy()
    slots = 0
    steps = 0
    for i in range(m):
        st[i, 0] = states0[i]
        nd[i, 0] = root
        lengths[i] = 1
        leaf[i] = False
        for t in range(depth_cap + 1):
            ac[i, t] = -1
            rw[i, t] = 0.0
            te[i, t] = False
    for t in range(depth_cap):
        n = active.shape[0]
        if t == 0 and first_action >= 0:
            actions = np.full(n, first_action, dtype=np.int64)
            expanded = np.full(n, q_count[root, first_action] == 0)
        else:
            tiebreak = np.empty(n)
            for i in range(n):
                tiebreak[i] = rng.random()
            actions, expanded = ucb_select(at, q_sum, q_count, pending, exploration, tiebreak)
        nxt = np.empty((n, d))
        obs = np.empty((n, k))
        rew = np.empty(n)
        term = np.empty(n, dtype=np.bool_)
        outcome = np.empty(n, dtype=np.int64)
        step_kernel(states, actions, action_ids, rates, ctrl_sigma, obs_sigma, rng, Q, W, L, G,
                    nxt, obs, rew, term, outcome)
        for i in range(n):
            for j in range(k):
                obs[i, j] /= obs_scale[j]
        children, size, used = grid_find_or_add(at, actions, obs, grouping.threshold, grouping.offsets,
                                                grouping.linear_max, True, nodes, size, grouping.grid)
        slots += used
        steps += n
        stop = record_step(t, active, actions, rew, nxt, children, term, expanded, st, nd, ac, rw, te,
                           lengths, depth_cap)
        kept = 0
        for i in range(n):
            if stop[i]:
                if not term[i]:
                    leaf[active[i]] = True
            else:
                kept += 1
        if kept == 0:
            break
        keep = np.flatnonzero(~stop)
        active, states, at = active[keep], nxt[keep], children[keep]
    return size, slots, steps
