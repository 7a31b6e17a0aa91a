"""The SSP as an explicit successor function, compiled with numba.

Value iteration and Labelled SSiPP work state by state through `expand_state`; the exact sweep has
its own structured kernel (`sweep.py`). Both read the same `MissionSSP.kernel_model()` arrays, so
the tests that compare the solvers also check the two readings of the model against each other.
"""
from __future__ import annotations

import numpy as np
from numba import njit

MAX_OUTCOMES = 6  # 2 location (or capacity) outcomes x 3 ceiling outcomes


@njit(cache=True, inline="always")
def encode(model, level, ceiling, vertex, flags):
    n_c = model[1]
    n_v = model[2]
    n_m = model[3]
    return ((level * n_c + ceiling) * n_v + vertex) * n_m + flags


@njit(cache=True)
def expand_state(model, sid, act, cost, ostart, osid, oprob):
    """Write the applicable actions of state `sid` with their costs and outcome distributions.

    act[i], cost[i]: action id and cost; outcomes of action i are osid/oprob[ostart[i]:ostart[i+1]].
    The give-up action (always last) has no outcome: it ends in the goal. Goal states have no
    action (returns 0). Returns the number of actions.
    """
    (n_lv, n_c, n_v, n_m, out_start, e_src, e_dst, e_lv, e_cost, c_next, c_prob, vic_v, k_s, k_f,
     pick_cost, p_move, p_pick, retry, dead_cost, goal) = model
    flags = sid % n_m
    rest = sid // n_m
    vertex = rest % n_v
    rest = rest // n_v
    ceiling = rest % n_c
    level = rest // n_c
    if goal[vertex, flags]:
        return 0
    n_moves = e_src.shape[0]
    n_vic = vic_v.shape[0]
    na = 0
    no = 0
    for e in range(out_start[vertex], out_start[vertex + 1]):
        k = e_lv[e]
        if k > level:
            continue
        act[na] = e
        cost[na] = e_cost[e, ceiling]
        ostart[na] = no
        nl = level - k
        w = e_dst[e]
        for j in range(3):
            pc = c_prob[ceiling, j]
            if pc == 0.0:
                continue
            c2 = c_next[ceiling, j]
            osid[no] = ((nl * n_c + c2) * n_v + w) * n_m + flags
            oprob[no] = p_move * pc
            no += 1
            if p_move < 1.0:
                osid[no] = ((nl * n_c + c2) * n_v + vertex) * n_m + flags
                oprob[no] = (1.0 - p_move) * pc
                no += 1
        na += 1
    if (flags & 1) == 0:
        need = max(k_s, k_f)
        for i in range(n_vic):
            if vic_v[i] != vertex or level < need:
                continue
            bit = 1 << (1 + i)
            if (not retry) and (flags & bit) != 0:
                continue
            tried = flags | bit
            act[na] = n_moves + i
            cost[na] = pick_cost
            ostart[na] = no
            for j in range(3):
                pc = c_prob[ceiling, j]
                if pc == 0.0:
                    continue
                c2 = c_next[ceiling, j]
                osid[no] = (((level - k_s) * n_c + c2) * n_v + vertex) * n_m + (tried | 1)
                oprob[no] = p_pick * pc
                no += 1
                if p_pick < 1.0:
                    osid[no] = (((level - k_f) * n_c + c2) * n_v + vertex) * n_m + tried
                    oprob[no] = (1.0 - p_pick) * pc
                    no += 1
            na += 1
    act[na] = n_moves + n_vic
    cost[na] = dead_cost
    ostart[na] = no
    na += 1
    ostart[na] = no
    return na


@njit(cache=True)
def q_values(model, sid, values, act, cost, ostart, osid, oprob, q):
    """Q(sid, a) for every applicable action under `values` (NaN successors make NaN Q's)."""
    na = expand_state(model, sid, act, cost, ostart, osid, oprob)
    for i in range(na):
        total = cost[i]
        for j in range(ostart[i], ostart[i + 1]):
            total += oprob[j] * values[osid[j]]
        q[i] = total
    return na


@njit(cache=True)
def greedy_actions(model, sids, values, max_actions, out_action, out_value):
    """Greedy action and its Q for each state (-1 / 0 for goals; -1 / NaN if a successor is unknown).
    Ties go to the lowest action id, which is the order the sweep uses too."""
    act, cost, ostart, osid, oprob = buffers(max_actions)
    q = np.empty(max_actions, np.float64)
    for idx in range(sids.shape[0]):
        na = q_values(model, sids[idx], values, act, cost, ostart, osid, oprob, q)
        if na == 0:
            out_action[idx] = -1
            out_value[idx] = 0.0
            continue
        best = 0
        unknown = False
        for i in range(na):
            if np.isnan(q[i]):
                unknown = True
                break
            if q[i] < q[best]:
                best = i
        if unknown:
            out_action[idx] = -1
            out_value[idx] = np.nan
        else:
            out_action[idx] = act[best]
            out_value[idx] = q[best]


@njit(cache=True)
def reachable_states(model, start, n_states, max_actions):
    """All states reachable from `start` under any action (breadth first), in discovery order."""
    seen = np.zeros(n_states, dtype=np.bool_)
    queue = np.empty(1024, dtype=np.int64)
    act, cost, ostart, osid, oprob = buffers(max_actions)
    head = 0
    tail = 0
    queue[tail] = start
    tail += 1
    seen[start] = True
    while head < tail:
        s = queue[head]
        head += 1
        na = expand_state(model, s, act, cost, ostart, osid, oprob)
        for j in range(ostart[na] if na > 0 else 0):
            t = osid[j]
            if not seen[t]:
                seen[t] = True
                if tail == queue.shape[0]:
                    bigger = np.empty(queue.shape[0] * 2, dtype=np.int64)
                    bigger[:tail] = queue[:tail]
                    queue = bigger
                queue[tail] = t
                tail += 1
    return queue[:tail].copy()


@njit(cache=True)
def buffers(max_actions):
    """Scratch arrays (act, cost, ostart, osid, oprob) for `expand_state` / `q_values`."""
    return (np.empty(max_actions, np.int64), np.empty(max_actions, np.float64),
            np.empty(max_actions + 1, np.int64), np.empty(max_actions * MAX_OUTCOMES, np.int64),
            np.empty(max_actions * MAX_OUTCOMES, np.float64))
