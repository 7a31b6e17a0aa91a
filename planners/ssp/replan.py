"""On-line mission planning: the current problem and policy, replanned on events.

Events and what stays valid:
- edges removed (a no-fly zone cuts every edge crossing it; the paper's variant is the one edge of
  the current move): the state space is unchanged and costs can only rise, so every value SSiPP
  has is still an admissible lower bound and seeds the new search (its solved labels are not:
  they are dropped). The exact sweep simply re-sweeps (measured in the tens of milliseconds).
- a victim added (scenario 3): a new attempted flag, so a new state space; the new initial state
  is the current vertex, fuel, ceiling and flags with attempted = false for the newcomer. When a
  failed pick-up is final (`retry_failed_pickup=False`), the old problem is exactly the new one
  restricted to "newcomer attempted", so its values seed those states; otherwise SSiPP restarts
  from its heuristic. The sweep re-sweeps.
- a ceiling report: only the initial state changes. The sweep's policy already covers every
  ceiling; SSiPP keeps its values and labels and continues from the new state.
- edges restored (a no-fly zone removed: its edges come back) and a new hospital: costs can fall,
  so old values are no longer lower bounds; every solver replans from scratch (SSiPP from its
  heuristic).
Every call takes a time budget; a solver that runs out returns its best policy flagged incomplete.

Solvers (`MISSION_SOLVERS`): "sweep" (exact, the default), "ssipp" (Labelled SSiPP with the cheap
travel-time heuristic unless `heuristic` says otherwise) and "ssipp-hroc" (Labelled SSiPP with h-roc,
the paper's solver). SSiPP policies also carry `table_values` (see `Policy`), so a rollout table over
every vertex (`queries.vertex_actions`) has no holes where SSiPP's trials never went.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from planners.ssp.heuristics import MaxHeuristic, TravelTimeHeuristic, ZeroHeuristic
from planners.ssp.hroc import HRocHeuristic
from planners.ssp.model import MissionGraph, MissionSpec, MissionSSP, MissionState, Victim
from planners.ssp.policy import Policy
from planners.ssp.queries import MissionAction, best_action
from planners.ssp.ssipp import LabelledSSiPPSolver
from planners.ssp.sweep import FuelSweepSolver

HEURISTICS = {
    "zero": ZeroHeuristic,
    "travel": TravelTimeHeuristic,
    "hroc": HRocHeuristic,
    "max": lambda problem: MaxHeuristic(TravelTimeHeuristic(problem), HRocHeuristic(problem)),
}
MISSION_SOLVERS = ("sweep", "ssipp", "ssipp-hroc")
SOLVERS = MISSION_SOLVERS  # the old name
_SOLVER_HEURISTIC = {"ssipp": "travel", "ssipp-hroc": "hroc"}


def heuristic_factory(name: str):
    try:
        return HEURISTICS[name]
    except KeyError:
        raise ValueError(f"unknown mission heuristic {name!r}; choose from {sorted(HEURISTICS)}") from None


class MissionPlanner:
    """Owns the roadmap, the mission spec, the compiled SSP and the latest policy.

    solver: one of `MISSION_SOLVERS`. heuristic: SSiPP's heuristic (a `HEURISTICS` name; default
    "travel" for "ssipp", and "ssipp-hroc" means h-roc). ssipp_depth: SSiPP's short-sighted depth
    (default 2 with the travel heuristic, 1 with the expensive ones, as the benchmark found best).
    `base_graph` is the roadmap as given: `restore_edges` can only bring back its edges.
    """

    def __init__(self, graph: MissionGraph, spec: MissionSpec, solver: str = "sweep", heuristic: str | None = None,
                 ssipp_depth: int | None = None, epsilon: float = 1e-3, seed: int = 0):
        if solver not in MISSION_SOLVERS:
            raise ValueError(f"unknown mission solver {solver!r}; choose from {', '.join(MISSION_SOLVERS)}")
        if solver == "ssipp-hroc" and heuristic not in (None, "hroc"):
            raise ValueError(f"mission solver 'ssipp-hroc' uses the h-roc heuristic, not {heuristic!r}")
        self.base_graph = graph
        self._present = np.ones(graph.n_edges, dtype=bool)  # which of base_graph's edges are in `graph`
        self.graph = graph
        self.spec = spec
        self.problem = MissionSSP(graph, spec)
        self.solver_name = solver
        self._sweep = FuelSweepSolver()
        self._ssipp = None
        self._fill_table: tuple[MissionSSP, np.ndarray] | None = None
        if solver != "sweep":
            heuristic = heuristic or _SOLVER_HEURISTIC[solver]
            factory = heuristic_factory(heuristic)
            depth = (2 if heuristic == "travel" else 1) if ssipp_depth is None else int(ssipp_depth)
            self._ssipp = LabelledSSiPPSolver(factory, depth=depth, epsilon=epsilon, seed=seed)
        self.heuristic_name = heuristic if solver != "sweep" else None
        self.policy: Policy | None = None

    def _solve(self, state: MissionState | int, budget_s: float, event: str, t0: float) -> Policy:
        remaining = max(0.0, budget_s - (time.perf_counter() - t0))
        solver = self._sweep if self._ssipp is None else self._ssipp
        policy = solver.solve(self.problem, state, remaining)
        if self._ssipp is not None:
            policy.table_values = self._table_values(policy)
        policy.stats.update({"event": event, "replan_seconds": time.perf_counter() - t0})
        self.policy = policy
        return policy

    def _table_values(self, policy: Policy) -> np.ndarray:
        """SSiPP's values (its memory at the end of the solve: admissible lower bounds, the heuristic
        where no trial went) completed where a lazy heuristic (h-roc) was never evaluated by the cheap
        travel-time bound, which is admissible too; the greedy fill of `vertex_actions` reads them."""
        values = policy.value  # already a copy of SSiPP's memory
        missing = np.isnan(values)
        if not missing.any():
            return values
        if self._fill_table is None or self._fill_table[0] is not self.problem:
            self._fill_table = (self.problem, TravelTimeHeuristic(self.problem).table())
        filled = values.copy()
        filled[missing] = self._fill_table[1][missing]
        return filled

    def _set_edges(self, present: np.ndarray) -> int:
        """Make `graph` the base graph's edges where `present`; returns the change in edge count."""
        before = self.graph.n_edges
        self._present = present
        base = self.base_graph
        self.graph = MissionGraph(base.positions, base.edges[present], base.lengths[present])
        self.problem = MissionSSP(self.graph, self.spec)
        return self.graph.n_edges - before

    def plan(self, state: MissionState | int, budget_s: float = math.inf) -> Policy:
        return self._solve(state, budget_s, "plan", time.perf_counter())

    def remove_edges(self, pairs, state: MissionState | int, budget_s: float = math.inf) -> Policy:
        """Remove undirected edges (e.g. all crossing a new no-fly zone) and replan from `state`."""
        t0 = time.perf_counter()
        sid = self.problem.encode(state)
        index = self.base_graph.edge_indices(pairs)
        present = self._present.copy()
        present[index[index >= 0]] = False
        removed = -self._set_edges(present)
        if self._ssipp is not None and self._ssipp.memory is not None:
            # Same state space, costs can only rise: old values stay admissible lower bounds.
            self._ssipp.reset(self.problem, initial_values=self._ssipp.memory.values)
        policy = self._solve(sid, budget_s, "edges-removed", t0)
        policy.stats["edges_removed"] = removed
        return policy

    def restore_edges(self, pairs, state: MissionState | int, budget_s: float = math.inf) -> Policy:
        """Bring back removed edges of `base_graph` (e.g. those of a no-fly zone that was lifted; pairs
        that are not base edges, or are present, are ignored) and replan from scratch from `state`:
        costs can fall, so old values are no longer lower bounds."""
        t0 = time.perf_counter()
        sid = self.problem.encode(state)
        index = self.base_graph.edge_indices(pairs)
        present = self._present.copy()
        present[index[index >= 0]] = True
        restored = self._set_edges(present)
        if self._ssipp is not None:
            self._ssipp.reset(self.problem)
        policy = self._solve(sid, budget_s, "edges-restored", t0)
        policy.stats["edges_restored"] = restored
        return policy

    def set_hospital(self, vertex: int, state: MissionState, budget_s: float = math.inf) -> Policy:
        """A new hospital (goal) vertex: a new spec and problem, replanned from scratch from `state`."""
        t0 = time.perf_counter()
        spec = replace(self.spec, hospital_vertex=int(vertex))
        problem = MissionSSP(self.graph, spec)  # validates the vertex before anything changes
        self.spec, self.problem = spec, problem
        if self._ssipp is not None:
            self._ssipp.reset(self.problem)
        return self._solve(state, budget_s, "hospital-changed", t0)

    def add_victim(self, victim: Victim, state: MissionState, budget_s: float = math.inf) -> Policy:
        """Announce a victim; `state` is the current state (the newcomer is not attempted)."""
        t0 = time.perf_counter()
        old_problem = self.problem
        spec = self.spec.with_victim(victim)
        problem = MissionSSP(self.graph, spec)  # validates the victim before anything changes
        self.spec, self.problem = spec, problem
        state = replace(state, attempted=frozenset(state.attempted) - {victim.victim_id})
        if self._ssipp is not None:
            seed_values = None
            if not self.spec.retry_failed_pickup and self._ssipp.memory is not None:
                seed_values = _lift_values(old_problem, self.problem, self._ssipp.memory.values)
            self._ssipp.reset(self.problem, initial_values=seed_values)
        return self._solve(state, budget_s, "victim-added", t0)

    def report_ceiling(self, ceiling_m: float, state: MissionState, budget_s: float = math.inf) -> Policy:
        """A new ceiling report: replan from the same state at the reported ceiling."""
        t0 = time.perf_counter()
        state = replace(state, ceiling_m=float(ceiling_m))
        sid = self.problem.encode(state)
        policy = self.policy
        if (self._ssipp is None and policy is not None and policy.problem is self.problem and policy.complete
                and self.problem.components(sid)[0] < policy.stats.get("levels_solved", 0)):
            # The sweep's policy is optimal for every ceiling at this fuel: nothing to compute.
            self.policy = Policy(problem=policy.problem, value=policy.value, action=policy.action, start=sid,
                                 complete=True, solver=policy.solver, table_values=policy.table_values,
                                 stats={**policy.stats, "event": "ceiling-report",
                                        "replan_seconds": time.perf_counter() - t0, "reused": True})
            return self.policy
        return self._solve(sid, budget_s, "ceiling-report", t0)

    def advise(self, state: MissionState | int, budget_s: float = 1.0) -> MissionAction:
        """The mission action for the current state, replanning from it if the policy has none."""
        sid = self.problem.encode(state)
        if self.policy is None or self.policy.problem is not self.problem or not self.policy.knows(sid):
            self._solve(sid, budget_s, "advise", time.perf_counter())
        return best_action(self.policy, sid)


def _lift_values(old: MissionSSP, new: MissionSSP, values: np.ndarray) -> np.ndarray:
    """Old values placed on the new states whose newcomer flag is set (exact there when a failed
    pick-up is final: the newcomer's pick-up is then inapplicable and the goals coincide)."""
    lifted = np.full(new.shape, np.nan)
    old_values = values.reshape(old.shape)
    bit = 1 << new.n_victims  # the newcomer is the last victim: bit 1 + (n_new - 1)
    if old.n_victims == 0:
        # The old problem had no capacity flag: its goal was the hospital, as now with either value.
        for capacity in (0, 1):
            lifted[..., bit | capacity] = old_values[..., 0]
    else:
        for flags in range(old.n_flags):
            lifted[..., flags | bit] = old_values[..., flags]
    return lifted.reshape(-1)
