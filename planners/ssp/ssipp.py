"""Labelled SSiPP (Trevizan & Veloso, "Short-Sighted Stochastic Shortest Path Problems", ICAPS 2012,
and the labelled variant of their AIJ 2014 paper): the paper's general on-line SSP solver.

Loop until the start state is labelled solved:
  trial: from s = start, repeatedly build the depth-t short-sighted SSP rooted at s (states within
  t steps; states at depth t are its artificial goals, valued by the current V), solve it to
  epsilon-consistency (Gauss-Seidel value iteration over its interior, reusing V and the solved
  labels), then execute its greedy policy -- sampling outcomes -- until a state outside its interior
  is reached, which becomes the next root. The trial stops at a goal or a solved state.
  labelling: walk the trial's states backwards and run LRTDP's check-solved on each: a state is
  solved when every state its greedy policy can reach (and is not solved yet) is
  epsilon-consistent; otherwise those states are backed up and the walk stops.
The policy returned holds greedy actions for the solved states and the states trials visited.
V starts at the heuristic (admissible), Bellman backups keep it admissible, so V(start) is a lower
bound that converges to V*. Nothing here depends on the fuel ordering; the interior is swept in
state-id order, which happens to be fuel order, only because that makes Gauss-Seidel converge in
one pass here.

Heuristics that are cheap for every state (`table()` not None) are read from a table; others are
evaluated lazily: the compiled kernels report the states they found without a value and Python
fills them in and resumes. The search works on flat arrays over the whole (enumerable) state space.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from planners.ssp.explicit import buffers, expand_state, greedy_actions, q_values
from planners.ssp.heuristics import Heuristic
from planners.ssp.model import MissionSSP, MissionState
from planners.ssp.policy import Policy


@njit(cache=True)
def _short_sighted_states(model, root, depth, solved, mark, stamp, where, max_actions):
    """Breadth-first states within `depth` steps of root (goals and solved states are not expanded).
    Returns (states, n_interior): states[:n_interior] lie at depth < `depth`."""
    n_m = model[3]
    n_v = model[2]
    goal = model[19]
    act, cost, ostart, osid, oprob = buffers(max_actions)
    states = np.empty(256, np.int64)
    states[0] = root
    mark[root] = stamp
    where[root] = 0
    tail = 1
    layer_start = 0
    n_interior = 0
    for layer in range(depth):
        layer_end = tail
        n_interior = layer_end
        for idx in range(layer_start, layer_end):
            s = states[idx]
            if solved[s] or goal[(s // n_m) % n_v, s % n_m]:
                continue
            na = expand_state(model, s, act, cost, ostart, osid, oprob)
            for j in range(ostart[na]):
                t = osid[j]
                if mark[t] != stamp:
                    mark[t] = stamp
                    if tail == states.shape[0]:
                        bigger = np.empty(states.shape[0] * 2, np.int64)
                        bigger[:tail] = states[:tail]
                        states = bigger
                    where[t] = tail
                    states[tail] = t
                    tail += 1
        layer_start = layer_end
    return states[:tail].copy(), n_interior


@njit(cache=True)
def _solve_short_sighted(model, interior, values, solved, epsilon, max_sweeps, max_actions):
    """Gauss-Seidel value iteration over the interior (sorted by id, i.e. by fuel) until the largest
    change is below epsilon. Tips, goals and solved states keep their values. Returns #backups."""
    n_m = model[3]
    n_v = model[2]
    goal = model[19]
    act, cost, ostart, osid, oprob = buffers(max_actions)
    q = np.empty(max_actions, np.float64)
    backups = 0
    for _ in range(max_sweeps):
        residual = 0.0
        for s in interior:
            if solved[s] or goal[(s // n_m) % n_v, s % n_m]:
                continue
            na = q_values(model, s, values, act, cost, ostart, osid, oprob, q)
            best = q[0]
            for i in range(1, na):
                if q[i] < best:
                    best = q[i]
            change = abs(best - values[s])
            if change > residual:
                residual = change
            values[s] = best
            backups += 1
        if residual < epsilon:
            break
    return backups


@njit(cache=True)
def _simulate(model, root, values, solved, mark, stamp, where, n_interior, uniforms, max_actions):
    """Follow the greedy policy from root, sampling outcomes, while inside the interior of the
    current short-sighted SSP. Returns (visited interior states, first state outside)."""
    n_m = model[3]
    n_v = model[2]
    goal = model[19]
    act, cost, ostart, osid, oprob = buffers(max_actions)
    q = np.empty(max_actions, np.float64)
    path = np.empty(uniforms.shape[0], np.int64)
    n = 0
    s = root
    while n < uniforms.shape[0]:
        if solved[s] or goal[(s // n_m) % n_v, s % n_m]:
            break
        if mark[s] != stamp or where[s] >= n_interior:
            break
        path[n] = s
        na = q_values(model, s, values, act, cost, ostart, osid, oprob, q)
        best = 0
        for i in range(1, na):
            if q[i] < q[best]:
                best = i
        u = uniforms[n]
        n += 1
        nxt = -1
        acc = 0.0
        for j in range(ostart[best], ostart[best + 1]):
            acc += oprob[j]
            nxt = osid[j]
            if u < acc:
                break
        if nxt < 0:  # give-up: the episode ends in the goal
            s = -1
            break
        s = nxt
    return path[:n].copy(), s


@njit(cache=True)
def _grown(array, used):
    bigger = np.empty(max(2 * array.shape[0], 16), array.dtype)
    bigger[:used] = array[:used]
    return bigger


@njit(cache=True)
def _check_solved(model, root, values, solved, epsilon, mark, stamp, max_actions, missing,
                  expand_inconsistent):
    """LRTDP's check-solved over the greedy graph below root. Returns (status, n_missing): 1 all
    epsilon-consistent and labelled solved, 0 not solved (closed states backed up), -1 some
    successor has no value yet (written to `missing`; nothing changed).

    The traversal is depth first and the closed states are kept in post-order, so a failed check
    backs them up children first (one pass propagates values bottom-up on acyclic parts).
    expand_inconsistent: keep traversing below an inconsistent state (as the labelled SSiPP of
    Trevizan's mdp-lib does) instead of stopping there (LRTDP), so one failed check backs up the
    whole current greedy envelope; on the mission SSP both choices cut the number of trials."""
    if solved[root]:
        return 1, 0
    act, cost, ostart, osid, oprob = buffers(max_actions)
    q = np.empty(max_actions, np.float64)
    stack = np.empty(64, np.int64)      # the DFS path
    next_child = np.empty(64, np.int64)  # per path entry: its next child in `pool`
    end_child = np.empty(64, np.int64)
    pool = np.empty(256, np.int64)      # greedy successors of the path entries, stacked
    closed = np.empty(256, np.int64)    # post-order
    depth = 0
    pool_top = 0
    n_closed = 0
    consistent = True
    n_missing = 0
    mark[root] = stamp
    pending = root
    while True:
        if pending >= 0:
            s = pending
            pending = -1
            if depth == stack.shape[0]:
                stack = _grown(stack, depth)
                next_child = _grown(next_child, depth)
                end_child = _grown(end_child, depth)
            stack[depth] = s
            next_child[depth] = pool_top
            pool, pool_top, n_missing, state_consistent = _push_greedy_successors(
                model, s, values, epsilon, expand_inconsistent, act, cost, ostart, osid, oprob, q, pool, pool_top,
                missing, n_missing)
            consistent = consistent and state_consistent
            end_child[depth] = pool_top
            depth += 1
        if depth == 0:
            break
        top = depth - 1
        if next_child[top] < end_child[top]:
            t = pool[next_child[top]]
            next_child[top] += 1
            if not solved[t] and mark[t] != stamp:
                mark[t] = stamp
                pending = t
        else:
            if n_closed == closed.shape[0]:
                closed = _grown(closed, n_closed)
            closed[n_closed] = stack[top]
            n_closed += 1
            depth -= 1
            pool_top = 0 if depth == 0 else end_child[top - 1]  # drop the popped entry's children
    if n_missing > 0:
        return -1, n_missing
    if consistent:
        for i in range(n_closed):
            solved[closed[i]] = True
        return 1, 0
    _back_up_post_order(model, closed, n_closed, values, act, cost, ostart, osid, oprob, q)
    return 0, 0


@njit(cache=True)
def _push_greedy_successors(model, s, values, epsilon, expand_inconsistent, act, cost, ostart, osid, oprob, q,
                            pool, pool_top, missing, n_missing):
    """One state of the check: a goal has no successors; a state with a successor of unknown value
    lists those in `missing`; otherwise its greedy action's outcomes go on `pool` (unless it is
    epsilon-inconsistent and `expand_inconsistent` is off). Returns (pool, pool_top, n_missing,
    whether s is consistent)."""
    n_m, n_v, goal = model[3], model[2], model[19]
    if goal[(s // n_m) % n_v, s % n_m]:
        return pool, pool_top, n_missing, True
    na = q_values(model, s, values, act, cost, ostart, osid, oprob, q)
    unknown = False
    for i in range(na):
        if np.isnan(q[i]):
            unknown = True
    if unknown:
        for j in range(ostart[na]):
            t = osid[j]
            if np.isnan(values[t]) and n_missing < missing.shape[0]:
                missing[n_missing] = t
                n_missing += 1
        return pool, pool_top, n_missing, True
    best = 0
    for i in range(1, na):
        if q[i] < q[best]:
            best = i
    consistent = not abs(q[best] - values[s]) > epsilon   # as written, so a NaN value counts as consistent
    if consistent or expand_inconsistent:
        for j in range(ostart[best], ostart[best + 1]):
            if pool_top == pool.shape[0]:
                pool = _grown(pool, pool_top)
            pool[pool_top] = osid[j]
            pool_top += 1
    return pool, pool_top, n_missing, consistent


@njit(cache=True)
def _back_up_post_order(model, closed, n_closed, values, act, cost, ostart, osid, oprob, q):
    """Bellman backups of the closed states in post-order: successors before the states that lead to them."""
    n_m, n_v, goal = model[3], model[2], model[19]
    for i in range(n_closed):
        s = closed[i]
        if goal[(s // n_m) % n_v, s % n_m]:
            continue
        na = q_values(model, s, values, act, cost, ostart, osid, oprob, q)
        best = q[0]
        for k in range(1, na):
            if q[k] < best:
                best = q[k]
        values[s] = best


@dataclass
class SSiPPMemory:
    """What SSiPP keeps between calls on the same problem (values and solved labels)."""

    values: np.ndarray
    solved: np.ndarray


class LabelledSSiPPSolver:
    """Labelled SSiPP with a pluggable admissible heuristic (see module docstring)."""

    name = "ssipp"

    def __init__(self, heuristic_factory, depth: int = 2, epsilon: float = 1e-2, seed: int = 0,
                 max_short_sighted_sweeps: int = 10_000, expand_inconsistent: bool = True):
        self.heuristic_factory = heuristic_factory
        self.depth = int(depth)
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(seed)
        self.max_short_sighted_sweeps = max_short_sighted_sweeps
        self.fill_chunk = 64
        self.expand_inconsistent = bool(expand_inconsistent)
        self.memory: SSiPPMemory | None = None
        self.heuristic: Heuristic | None = None
        self._problem: MissionSSP | None = None

    # ------------------------------------------------------------------ state kept across calls
    def reset(self, problem: MissionSSP, initial_values: np.ndarray | None = None) -> None:
        """Start afresh on `problem`; `initial_values` (admissible, NaN = unknown) seed V."""
        self._problem = problem
        self.heuristic = self.heuristic_factory(problem)
        table = self.heuristic.table()
        values = np.full(problem.n_states, np.nan) if table is None else np.asarray(table, np.float64).copy()
        if initial_values is not None:
            known = ~np.isnan(initial_values)
            # Both are admissible, so their maximum is too (and at least as informed).
            values[known] = np.fmax(values[known], initial_values[known])
        self.memory = SSiPPMemory(values=values, solved=np.zeros(problem.n_states, dtype=np.bool_))
        self._mark = np.zeros(problem.n_states, dtype=np.int64)
        self._where = np.zeros(problem.n_states, dtype=np.int64)
        self._touched = np.zeros(problem.n_states, dtype=np.bool_)
        self._stamp = 0
        self.heuristic_evaluations = 0
        self.heuristic_fallbacks = 0

    def _fill(self, sids: np.ndarray, deadline: float = np.inf) -> None:
        """Heuristic values for the states that have none, in chunks so an expensive heuristic
        cannot overrun the budget by much: past the deadline the rest get 0 (admissible too)."""
        values = self.memory.values
        sids = np.unique(sids)
        need = sids[np.isnan(values[sids])]
        for lo in range(0, len(need), self.fill_chunk):
            chunk = need[lo:lo + self.fill_chunk]
            if time.perf_counter() >= deadline:
                values[chunk] = 0.0
                self.heuristic_fallbacks += len(chunk)
                continue
            values[chunk] = self.heuristic.values(chunk)
            self.heuristic_evaluations += len(chunk)

    def _next_stamp(self) -> int:
        self._stamp += 1
        return self._stamp

    # ------------------------------------------------------------------ solve
    def solve(self, problem: MissionSSP, start: MissionState | int, budget_s: float = float("inf")) -> Policy:
        t0 = time.perf_counter()
        if self._problem is not problem or self.memory is None:
            self.reset(problem)
        sid = problem.encode(start)
        model = problem.kernel_model()
        values, solved = self.memory.values, self.memory.solved
        max_actions = problem.max_actions
        missing = np.empty(256, np.int64)  # bounds the LP work between two budget checks
        evaluations_before, fallbacks_before = self.heuristic_evaluations, self.heuristic_fallbacks
        trials = backups = short_sighted = 0
        self._fill(np.array([sid]))
        self._touched[sid] = True
        deadline = t0 + budget_s
        while not solved[sid] and time.perf_counter() < deadline:
            trials += 1
            visited = []
            s = sid
            while s >= 0 and not solved[s] and not problem.is_goal(s):
                stamp = self._next_stamp()
                states, n_interior = _short_sighted_states(model, s, self.depth, solved, self._mark, stamp,
                                                           self._where, max_actions)
                self._fill(states, deadline)
                interior = np.sort(states[:n_interior])
                backups += _solve_short_sighted(model, interior, values, solved, self.epsilon,
                                                self.max_short_sighted_sweeps, max_actions)
                short_sighted += 1
                path, s = _simulate(model, s, values, solved, self._mark, stamp, self._where, n_interior,
                                    self.rng.random(problem.n_levels + 1), max_actions)
                visited.extend(path.tolist())
                self._touched[path] = True
                if time.perf_counter() >= deadline:
                    break
            for state in reversed(visited):
                status = -1
                while status == -1 and time.perf_counter() < deadline:
                    status, n_missing = _check_solved(model, state, values, solved, self.epsilon, self._mark,
                                                      self._next_stamp(), max_actions, missing,
                                                      self.expand_inconsistent)
                    if status == -1:
                        self._fill(missing[:n_missing], deadline)
                if status != 1:
                    break
        policy = self._policy(problem, sid, complete=bool(solved[sid]))
        policy.stats.update({"seconds": time.perf_counter() - t0, "trials": trials, "backups": int(backups),
                             "short_sighted_ssps": short_sighted, "depth": self.depth,
                             "heuristic": self.heuristic.name,
                             "heuristic_evaluations": self.heuristic_evaluations - evaluations_before,
                             "heuristic_fallbacks": self.heuristic_fallbacks - fallbacks_before,
                             "states_valued": int(np.count_nonzero(~np.isnan(values))),
                             "states_solved": int(np.count_nonzero(solved))})
        return policy

    def _policy(self, problem: MissionSSP, sid: int, complete: bool) -> Policy:
        """Greedy actions where the search has been: solved states and the states its trials
        visited (where V holds more than the heuristic's guess); elsewhere -1 (replan there)."""
        values = self.memory.values
        known = np.nonzero((self.memory.solved | self._touched) & ~np.isnan(values))[0]
        greedy_a = np.empty(known.shape[0], np.int64)
        greedy_v = np.empty(known.shape[0], np.float64)
        greedy_actions(problem.kernel_model(), known, values, problem.max_actions, greedy_a, greedy_v)
        action = np.full(problem.n_states, -1, dtype=np.int32)
        action[known] = greedy_a
        return Policy(problem=problem, value=values.copy(), action=action, start=sid, complete=complete,
                      solver=self.name, stats={})
