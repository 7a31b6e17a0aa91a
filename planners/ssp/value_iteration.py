"""Plain (Jacobi) value iteration over the states reachable from the start: the reference solver.

It knows nothing about the fuel ordering: it enumerates the reachable states with the explicit
successor function and iterates Bellman backups from V = 0 until the largest change is below
epsilon. Meant for tests on small instances.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit

from planners.ssp.explicit import buffers, expand_state, greedy_actions, reachable_states
from planners.ssp.model import MissionSSP, MissionState
from planners.ssp.policy import Policy


@njit(cache=True)
def _build_tables(model, states, n_states, max_actions):
    """CSR tables of the reachable sub-SSP: per state its actions, per action its outcomes."""
    local = np.full(n_states, -1, np.int64)
    for i in range(states.shape[0]):
        local[states[i]] = i
    act, cost, ostart, osid, oprob = buffers(max_actions)
    n_act = 0
    n_out = 0
    for i in range(states.shape[0]):
        na = expand_state(model, states[i], act, cost, ostart, osid, oprob)
        n_act += na
        n_out += ostart[na] if na > 0 else 0
    state_ptr = np.zeros(states.shape[0] + 1, np.int64)
    action_cost = np.empty(n_act, np.float64)
    out_ptr = np.zeros(n_act + 1, np.int64)
    out_state = np.empty(n_out, np.int64)
    out_prob = np.empty(n_out, np.float64)
    a_pos = 0
    o_pos = 0
    for i in range(states.shape[0]):
        na = expand_state(model, states[i], act, cost, ostart, osid, oprob)
        for a in range(na):
            action_cost[a_pos] = cost[a]
            for j in range(ostart[a], ostart[a + 1]):
                out_state[o_pos] = local[osid[j]]
                out_prob[o_pos] = oprob[j]
                o_pos += 1
            a_pos += 1
            out_ptr[a_pos] = o_pos
        state_ptr[i + 1] = a_pos
    return state_ptr, action_cost, out_ptr, out_state, out_prob


@njit(cache=True)
def _iterate(state_ptr, action_cost, out_ptr, out_state, out_prob, epsilon, max_sweeps):
    n = state_ptr.shape[0] - 1
    values = np.zeros(n, np.float64)
    fresh = np.zeros(n, np.float64)
    sweeps = 0
    residual = np.inf
    while sweeps < max_sweeps:
        residual = 0.0
        for i in range(n):
            best = 0.0
            if state_ptr[i + 1] > state_ptr[i]:  # goals have no action and keep V = 0
                best = np.inf
                for a in range(state_ptr[i], state_ptr[i + 1]):
                    q = action_cost[a]
                    for j in range(out_ptr[a], out_ptr[a + 1]):
                        q += out_prob[j] * values[out_state[j]]
                    if q < best:
                        best = q
            fresh[i] = best
            change = abs(best - values[i])
            if change > residual:
                residual = change
        values, fresh = fresh, values
        sweeps += 1
        if residual < epsilon:
            break
    return values, sweeps, residual


class ValueIterationSolver:
    """Reference solver for tests: exact up to `epsilon` on the reachable states."""

    name = "value-iteration"

    def __init__(self, epsilon: float = 1e-9, max_sweeps: int = 100_000):
        self.epsilon = epsilon
        self.max_sweeps = max_sweeps

    def solve(self, problem: MissionSSP, start: MissionState | int, budget_s: float = float("inf")) -> Policy:
        t0 = time.perf_counter()
        sid = problem.encode(start)
        model = problem.kernel_model()
        states = reachable_states(model, sid, problem.n_states, problem.max_actions)
        tables = _build_tables(model, states, problem.n_states, problem.max_actions)
        local_values, sweeps, residual = _iterate(*tables, self.epsilon, self.max_sweeps)
        value = np.full(problem.n_states, np.nan)
        value[states] = local_values
        action = np.full(problem.n_states, -1, dtype=np.int32)
        greedy_a = np.empty(states.shape[0], np.int64)
        greedy_v = np.empty(states.shape[0], np.float64)
        greedy_actions(model, states, value, problem.max_actions, greedy_a, greedy_v)
        action[states] = greedy_a
        return Policy(problem=problem, value=value, action=action, start=sid,
                      complete=bool(residual < self.epsilon), solver=self.name,
                      stats={"seconds": time.perf_counter() - t0, "states": int(states.shape[0]),
                             "sweeps": int(sweeps), "residual": float(residual)})
