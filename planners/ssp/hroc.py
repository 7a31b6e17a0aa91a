"""h-roc: the regrouped operator-counting heuristic of Trevizan, Thiebaux & Haslum (ICAPS 2017)
for the mission SSP, as one LP over the occupation measures of the atomic projections.

One flow system per state variable -- vertex, fuel, ceiling, at-capacity, attempted_i -- each
written as "occupation out of value x minus expected occupation into x, plus the probability of
terminating at x, equals [x is the state's value]". The projections are tied together by sharing
one occupation variable per action label (its expected number of executions), so an optimal policy
of the real SSP always gives a feasible point and the LP optimum is an admissible lower bound.

Regrouping: in a projection the LP only needs to know how a label changes that one variable, so
labels that act alike on it share columns -- the fuel projection has one column per (level, fuel
drop) instead of per (level, edge), the ceiling projection one per (ceiling, ceiling precondition
class). Moves whose source altitude lies between ceiling levels are split in two labels, penalised
(ceiling below the source) and free, with that ceiling precondition, so the 900 s penalty is
priced through the ceiling projection instead of being dropped.

The disjunctive goal "at the hospital and (at capacity or all attempted)" is compiled as in
classical planning with two zero-cost finishing labels, finish-capacity and finish-all, plus the
give-up label (cost d) that ends anywhere. What h-roc cannot see, by construction, are prevail
conditions: pick-up_i needs "at victim i's vertex" but does not change the vertex, so the vertex
projection does not force a visit there (a known weakness measured in the tests and report).

The LP is built once and kept in one HiGHS instance; evaluating a state only moves the right-hand
side 1 between rows (the state's vertex, fuel level, ceiling and flags), and HiGHS re-solves from
the previous optimal basis with the dual simplex (the costs do not change, so the old basis stays
dual feasible). h-roc is non-increasing in fuel (shifting the fuel flow up keeps it feasible), so
the optional cache answers h(f) = h(full) for every f at or above a level where the two were
found equal, without an LP.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import highspy
import numpy as np
from scipy.sparse import coo_matrix

from planners.ssp.model import CAPACITY_BIT, MissionSSP

_SAFETY_REL = 1e-7  # LP tolerances: report slightly less than the optimum to stay admissible
_SAFETY_ABS = 1e-6


class _LpBuilder:
    def __init__(self) -> None:
        self.n_rows = 0
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.costs: list[float] = []

    def new_rows(self, count: int) -> np.ndarray:
        start = self.n_rows
        self.n_rows += count
        return np.arange(start, start + count)

    def add_col(self, cost: float, entries: list[tuple[int, float]]) -> int:
        col = len(self.costs)
        self.costs.append(float(cost))
        if entries:
            r, v = zip(*entries)
            self.rows.append(np.asarray(r, np.int64))
            self.vals.append(np.asarray(v, np.float64))
            self.cols.append(np.full(len(r), col, np.int64))
        return col

    def add_cols(self, costs: np.ndarray, rows: np.ndarray, vals: np.ndarray) -> np.ndarray:
        """Many columns with the same number of entries: rows/vals are [n_cols, k]."""
        start = len(self.costs)
        n = len(costs)
        self.costs.extend(np.asarray(costs, np.float64).tolist())
        cols = np.repeat(np.arange(start, start + n), rows.shape[1])
        self.rows.append(rows.reshape(-1).astype(np.int64))
        self.vals.append(vals.reshape(-1).astype(np.float64))
        self.cols.append(cols)
        return np.arange(start, start + n)

    def matrix(self):
        rows = np.concatenate(self.rows) if self.rows else np.zeros(0, np.int64)
        cols = np.concatenate(self.cols) if self.cols else np.zeros(0, np.int64)
        vals = np.concatenate(self.vals) if self.vals else np.zeros(0)
        keep = vals != 0.0
        a = coo_matrix((vals[keep], (rows[keep], cols[keep])), shape=(self.n_rows, len(self.costs))).tocsc()
        a.sum_duplicates()
        return a


@dataclass
class _HRocRows:
    """The LP's rows: one per vertex, fuel level and ceiling level; capacity [F, T]; attempted [i, F/T];
    and the tie rows that couple the projections (one per fuel drop, one for the pick-ups, one per
    ceiling precondition class, and the give-up and finish ties)."""

    vertex: np.ndarray
    fuel: np.ndarray
    ceiling: np.ndarray
    cap: np.ndarray
    att: np.ndarray
    fuel_tie: dict[int, int]
    pick_tie: int
    # Ceiling precondition classes: ("any", 0) = any ceiling; ("free", j) = index >= j; ("pen", j) = index < j.
    ceiling_class: dict[tuple[str, int], int]
    giveup_vertex_tie: int
    giveup_cap_tie: int
    giveup_att_tie: np.ndarray
    finish_att_tie: np.ndarray

    @classmethod
    def allocate(cls, b: "_LpBuilder", p: MissionSSP) -> "_HRocRows":
        n_vic = p.n_victims
        vertex, fuel, ceiling = b.new_rows(p.n_vertices), b.new_rows(p.n_levels), b.new_rows(p.n_ceilings)
        cap = b.new_rows(2) if n_vic else np.zeros(0, np.int64)
        att = b.new_rows(2 * n_vic).reshape(n_vic, 2)
        drops = np.unique(p.edge_levels)
        fuel_tie = dict(zip(drops.tolist(), b.new_rows(len(drops)).tolist()))
        pick_tie = int(b.new_rows(1)[0]) if n_vic else -1
        ceiling_class = {("any", 0): int(b.new_rows(1)[0])}
        giveup_vertex_tie = int(b.new_rows(1)[0])
        giveup_cap_tie = int(b.new_rows(1)[0]) if n_vic else -1
        return cls(vertex, fuel, ceiling, cap, att, fuel_tie, pick_tie, ceiling_class, giveup_vertex_tie,
                   giveup_cap_tie, b.new_rows(n_vic), b.new_rows(n_vic))


def _add_move_columns(b: "_LpBuilder", rows: _HRocRows, p: MissionSSP) -> None:
    """Moves, split by whether the ceiling decides the cloud penalty of their source vertex (a new
    ceiling class gets its tie row the first time it is met)."""
    spec, n_c = p.spec, p.n_ceilings
    below = np.searchsorted(p.ceilings_m, p.graph.altitudes[p.edge_source], side="left")
    pm = spec.move_success
    costs, entries, vals = [], [], []
    for j in np.unique(below):
        sel = np.nonzero(below == j)[0]
        if j == 0 or j == n_c:
            variants = [("any", 0, float(spec.cloud_penalty_s) * (j == n_c))]
        else:
            variants = [("free", int(j), 0.0), ("pen", int(j), float(spec.cloud_penalty_s))]
        for kind, jj, penalty in variants:
            key = (kind, jj)
            if key not in rows.ceiling_class:
                rows.ceiling_class[key] = int(b.new_rows(1)[0])
            tie = np.array([rows.fuel_tie[int(k)] for k in p.edge_levels[sel]])
            costs.append(p.edge_time_s[sel] + penalty)
            entries.append(np.column_stack([rows.vertex[p.edge_source[sel]], rows.vertex[p.edge_target[sel]],
                                            tie, np.full(len(sel), rows.ceiling_class[key])]))
            vals.append(np.tile([pm, -pm, -1.0, -1.0], (len(sel), 1)))
    if costs:
        b.add_cols(np.concatenate(costs), np.concatenate(entries), np.concatenate(vals))


def _add_pickup_columns(b: "_LpBuilder", rows: _HRocRows, p: MissionSSP) -> None:
    spec = p.spec
    if not p.n_victims:
        return
    pp = spec.pickup_capacity_success
    cap_f, cap_t = int(rows.cap[0]), int(rows.cap[1])
    for i in range(p.n_victims):
        shared = [(cap_f, pp), (cap_t, -pp), (rows.pick_tie, -1.0), (rows.ceiling_class[("any", 0)], -1.0)]
        b.add_col(spec.pickup_cost_s, shared + [(int(rows.att[i, 0]), 1.0), (int(rows.att[i, 1]), -1.0)])
        if spec.retry_failed_pickup:
            b.add_col(spec.pickup_cost_s, shared)  # attempted already: no attempted_i change


def _add_termination_columns(b: "_LpBuilder", rows: _HRocRows, p: MissionSSP) -> None:
    """Give-up anywhere (cost d), finishing only at the hospital."""
    spec, n_vic = p.spec, p.n_victims
    hospital = int(rows.vertex[spec.hospital_vertex])
    b.add_col(spec.dead_end_cost_s, [(rows.giveup_vertex_tie, -1.0)]
              + ([(rows.giveup_cap_tie, -1.0)] if n_vic else []) + [(int(r), -1.0) for r in rows.giveup_att_tie])
    for v in range(p.n_vertices):
        b.add_col(0.0, [(int(rows.vertex[v]), 1.0), (rows.giveup_vertex_tie, 1.0)])
    if n_vic == 0:
        b.add_col(0.0, [(hospital, 1.0)])
        return
    cap_f, cap_t = int(rows.cap[0]), int(rows.cap[1])
    b.add_col(0.0, [(hospital, 1.0), (cap_t, 1.0)] + [(int(r), -1.0) for r in rows.finish_att_tie])
    b.add_col(0.0, [(hospital, 1.0), (cap_f, 1.0)] + [(int(rows.att[i, 1]), 1.0) for i in range(n_vic)])
    b.add_col(0.0, [(cap_f, 1.0), (rows.giveup_cap_tie, 1.0)])
    b.add_col(0.0, [(cap_t, 1.0), (rows.giveup_cap_tie, 1.0)])
    for i in range(n_vic):
        for value_row in rows.att[i]:
            b.add_col(0.0, [(int(value_row), 1.0), (int(rows.giveup_att_tie[i]), 1.0)])
            b.add_col(0.0, [(int(value_row), 1.0), (int(rows.finish_att_tie[i]), 1.0)])


def _add_fuel_projection(b: "_LpBuilder", rows: _HRocRows, p: MissionSSP) -> None:
    """One column per (level, drop); pick-ups drop k_s or k_f."""
    n_lv = p.n_levels
    fuel = rows.fuel
    for k, tie in rows.fuel_tie.items():
        levels = np.arange(k, n_lv)
        if len(levels):
            b.add_cols(np.zeros(len(levels)), np.column_stack([fuel[levels], fuel[levels - k],
                                                               np.full(len(levels), tie)]),
                       np.tile([1.0, -1.0, 1.0], (len(levels), 1)))
    if p.n_victims:
        pp = p.spec.pickup_capacity_success
        ks, kf = p.pickup_levels_success, p.pickup_levels_failure
        for f in range(p.pickup_min_level, n_lv):
            entries = [(int(fuel[f]), 1.0), (rows.pick_tie, 1.0)]
            if ks == kf:
                entries.append((int(fuel[f - ks]), -1.0))
            else:
                entries += [(int(fuel[f - ks]), -pp), (int(fuel[f - kf]), -(1.0 - pp))]
            b.add_col(0.0, entries)
    for f in range(n_lv):
        b.add_col(0.0, [(int(fuel[f]), 1.0)])


def _add_ceiling_projection(b: "_LpBuilder", rows: _HRocRows, p: MissionSSP) -> None:
    """Every action moves the ceiling alike; columns per (ceiling, class)."""
    n_c, pc = p.n_ceilings, p.ceiling_matrix
    for (kind, j), tie in rows.ceiling_class.items():
        allowed = range(n_c) if kind == "any" else (range(j, n_c) if kind == "free" else range(0, j))
        for c in allowed:
            entries = [(int(rows.ceiling[c2]), (1.0 if c2 == c else 0.0) - pc[c, c2]) for c2 in range(n_c)]
            b.add_col(0.0, entries + [(tie, 1.0)])
    for c in range(n_c):
        b.add_col(0.0, [(int(rows.ceiling[c]), 1.0)])


def _highs_model(a, costs) -> "highspy._Highs":
    """HiGHS holding min c x s.t. A x = 0, x >= 0 (the right-hand side is set per query)."""
    lp = highspy.HighsLp()
    lp.num_col_ = a.shape[1]
    lp.num_row_ = a.shape[0]
    lp.col_cost_ = np.asarray(costs, np.float64)
    lp.col_lower_ = np.zeros(a.shape[1])
    lp.col_upper_ = np.full(a.shape[1], highspy.kHighsInf)
    lp.row_lower_ = np.zeros(a.shape[0])
    lp.row_upper_ = np.zeros(a.shape[0])
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = a.indptr.astype(np.int32)
    lp.a_matrix_.index_ = a.indices.astype(np.int32)
    lp.a_matrix_.value_ = a.data.astype(np.float64)
    # The core class: the Python wrapper's constructor prints a banner on stdout, which would
    # corrupt one-JSON-line benchmark output; the methods used here are the same.
    highs = highspy._Highs()
    for option, value in (("output_flag", False), ("presolve", "off"), ("solver", "simplex"),
                          ("threads", 1), ("random_seed", 0)):
        highs.setOptionValue(option, value)
    highs.passModel(lp)
    return highs


class HRocHeuristic:
    """h-roc over a persistent, warm-started HiGHS model (see module docstring)."""

    name = "hroc"

    def __init__(self, problem: MissionSSP, cache: bool = True):
        self.problem = problem
        self.cache = cache
        self.lp_solves = 0
        self.lp_seconds = 0.0
        self.lp_failures = 0
        self._build()
        shape = (problem.n_ceilings, problem.n_vertices, problem.n_flags)
        self._top_value = np.full(shape, np.nan)
        self._saturated_from = np.full(shape, problem.n_levels, dtype=np.int64)

    # ------------------------------------------------------------------ LP
    def _build(self) -> None:
        b = _LpBuilder()
        rows = _HRocRows.allocate(b, self.problem)
        _add_move_columns(b, rows, self.problem)
        _add_pickup_columns(b, rows, self.problem)
        _add_termination_columns(b, rows, self.problem)
        _add_fuel_projection(b, rows, self.problem)
        _add_ceiling_projection(b, rows, self.problem)
        a = b.matrix()
        self._highs = _highs_model(a, b.costs)
        self.n_lp_rows, self.n_lp_cols = a.shape
        self._vertex_rows, self._fuel_rows, self._ceiling_rows = rows.vertex, rows.fuel, rows.ceiling
        self._cap_rows, self._att_rows = rows.cap, rows.att
        self._active_rows = np.zeros(0, dtype=np.int32)

    def _rhs_rows(self, sid: int) -> np.ndarray:
        level, ceiling, vertex, flags = (int(x) for x in self.problem.components(sid))
        rows = [self._vertex_rows[vertex], self._fuel_rows[level], self._ceiling_rows[ceiling]]
        if self.problem.n_victims:
            rows.append(self._cap_rows[1 if flags & CAPACITY_BIT else 0])
            for i in range(self.problem.n_victims):
                rows.append(self._att_rows[i, (flags >> (1 + i)) & 1])
        return np.asarray(rows, dtype=np.int32)

    def lp_value(self, sid: int) -> float:
        """Solve the LP for one state (no cache), warm-started from the previous basis."""
        t0 = time.perf_counter()
        rows = self._rhs_rows(sid)
        old = np.setdiff1d(self._active_rows, rows).astype(np.int32)
        new = np.setdiff1d(rows, self._active_rows).astype(np.int32)
        h = self._highs
        if len(old):
            h.changeRowsBounds(len(old), old, np.zeros(len(old)), np.zeros(len(old)))
        if len(new):
            h.changeRowsBounds(len(new), new, np.ones(len(new)), np.ones(len(new)))
        self._active_rows = rows
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            h.clearSolver()  # drop a basis that went bad and solve from scratch once
            h.run()
        self.lp_solves += 1
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            self.lp_failures += 1
            value = 0.0  # trivially admissible
        else:
            objective = h.getInfo().objective_function_value
            value = max(0.0, objective - _SAFETY_REL * abs(objective) - _SAFETY_ABS)
        self.lp_seconds += time.perf_counter() - t0
        return min(value, self.problem.spec.dead_end_cost_s)

    # ------------------------------------------------------------------ Heuristic interface
    def value(self, sid: int) -> float:
        p = self.problem
        level, ceiling, vertex, flags = (int(x) for x in p.components(sid))
        if p.goal[vertex, flags]:
            return 0.0
        if not self.cache:
            return self.lp_value(sid)
        key = (ceiling, vertex, flags)
        if np.isnan(self._top_value[key]):
            top_sid = int(np.ravel_multi_index((p.n_levels - 1, ceiling, vertex, flags), p.shape))
            self._top_value[key] = self.lp_value(top_sid)
            self._saturated_from[key] = p.n_levels - 1
        top = self._top_value[key]
        if level >= self._saturated_from[key]:
            return float(top)
        value = self.lp_value(sid)
        if value <= top + 1e-6 * max(1.0, abs(top)):
            self._saturated_from[key] = level
            return float(top)
        return value

    def values(self, sids) -> np.ndarray:
        sids = np.asarray(sids, dtype=np.int64).reshape(-1)
        return np.array([self.value(int(s)) for s in sids], dtype=np.float64)

    def table(self) -> None:
        return None

    def stats(self) -> dict:
        return {"lp_solves": self.lp_solves, "lp_seconds": self.lp_seconds, "lp_failures": self.lp_failures,
                "lp_rows": self.n_lp_rows, "lp_cols": self.n_lp_cols}
