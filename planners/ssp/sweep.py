"""The exact solver: one sweep over fuel levels.

Every action burns at least one fuel level (see `model.py`), so no state can reach a state with the
same or more fuel: the state graph is acyclic in fuel and V* at level f depends only on levels < f.
Sweeping levels from empty to full, each level is solved exactly in one pass that is vectorised
(compiled) over vertices x ceilings x flag combinations. The give-up action bounds every value by d.

Budget: the sweep runs in chunks of levels and checks the clock between chunks. If time runs out
after level f, every state with more fuel gets the policy and value of level f ("fly as if you had
only f"). That policy is still proper and its value is an upper bound: more fuel never removes an
action (applicability only asks for enough fuel), so V* is non-increasing in fuel, and by induction
acting as at level f from any higher level costs at most V*(f).
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit

from planners.ssp.model import MissionSSP, MissionState
from planners.ssp.policy import Policy


@njit(cache=True, nogil=True)  # the mission worker replans beside the decision thread
def _sweep_levels(model, lo, hi, values, actions, expect):
    """Solve levels lo..hi-1 in place. values/actions/expect are [levels, ceilings, vertices, flags];
    expect[f, c] = E[V(f, c', ., .)] over the next ceiling c' (all actions move the ceiling alike)."""
    (n_lv, n_c, n_v, n_m, out_start, e_src, e_dst, e_lv, e_cost, c_next, c_prob, vic_v, k_s, k_f,
     pick_cost, p_move, p_pick, retry, dead_cost, goal) = model
    n_moves = e_src.shape[0]
    n_vic = vic_v.shape[0]
    giveup = n_moves + n_vic
    need = max(k_s, k_f)
    for f in range(lo, hi):
        val = values[f]
        act = actions[f]
        val[:] = dead_cost
        act[:] = giveup
        # Goal states are overwritten after the level: no action of level f reads level f, so the
        # inner loops can stay branch-free over flag combinations.
        for e in range(n_moves):
            k = e_lv[e]
            if k > f:
                continue
            u = e_src[e]
            w = e_dst[e]
            nxt = expect[f - k]
            for c in range(n_c):
                cost = e_cost[e, c]
                best = val[c, u]
                best_a = act[c, u]
                there = nxt[c, w]
                here = nxt[c, u]
                for m in range(n_m):
                    q = cost + p_move * there[m] + (1.0 - p_move) * here[m]
                    if q < best[m]:
                        best[m] = q
                        best_a[m] = e
        if f >= need:
            win = expect[f - k_s]
            lose = expect[f - k_f]
            for i in range(n_vic):
                u = vic_v[i]
                bit = 1 << (1 + i)
                for m in range(n_m):
                    if (m & 1) != 0:
                        continue
                    if (not retry) and (m & bit) != 0:
                        continue
                    tried = m | bit
                    for c in range(n_c):
                        q = pick_cost + p_pick * win[c, u, tried | 1] + (1.0 - p_pick) * lose[c, u, tried]
                        if q < val[c, u, m]:
                            val[c, u, m] = q
                            act[c, u, m] = n_moves + i
        for v in range(n_v):
            for m in range(n_m):
                if goal[v, m]:
                    for c in range(n_c):
                        val[c, v, m] = 0.0
                        act[c, v, m] = -1
        ex = expect[f]
        ex[:] = 0.0
        for c in range(n_c):
            for j in range(3):
                p = c_prob[c, j]
                if p == 0.0:
                    continue
                src = val[c_next[c, j]]
                dst = ex[c]
                for v in range(n_v):
                    for m in range(n_m):
                        dst[v, m] += p * src[v, m]


class FuelSweepSolver:
    """Exact, budgeted fuel-ordered sweep (the default on-line mission solver)."""

    name = "sweep"

    def __init__(self, chunk_levels: int = 4):
        self.chunk_levels = max(1, int(chunk_levels))

    def solve(self, problem: MissionSSP, start: MissionState | int, budget_s: float = float("inf")) -> Policy:
        t0 = time.perf_counter()
        sid = problem.encode(start)
        top = int(problem.components(sid)[0])
        values = np.empty(problem.shape, dtype=np.float64)
        actions = np.empty(problem.shape, dtype=np.int32)
        expect = np.empty(problem.shape, dtype=np.float64)
        model = problem.kernel_model()
        done = 0  # levels [0, done) are solved
        while done <= top:
            hi = min(done + self.chunk_levels, top + 1)
            _sweep_levels(model, done, hi, values, actions, expect)
            done = hi
            if done <= top and time.perf_counter() - t0 > budget_s:
                break
        complete = done > top
        if done < problem.n_levels:
            # Levels above the last solved one act as that level (proper, upper-bound values).
            values[done:] = values[done - 1]
            actions[done:] = actions[done - 1]
        elapsed = time.perf_counter() - t0
        return Policy(problem=problem, value=values.reshape(-1), action=actions.reshape(-1), start=sid,
                      complete=complete, solver=self.name,
                      stats={"seconds": elapsed, "levels_solved": done, "levels_needed": top + 1,
                             "states": problem.n_states})
