"""`mission_benchmark`: the mission planner's numbers on a given roadmap (for `sm2p bench mission`)."""
from __future__ import annotations

import math
import time

import numpy as np

from planners.ssp.hroc import HRocHeuristic
from planners.ssp.heuristics import TravelTimeHeuristic
from planners.ssp.model import MissionGraph, MissionSpec, MissionSSP, MissionState, Victim
from planners.ssp.queries import policy_path
from planners.ssp.replan import MissionPlanner, heuristic_factory
from planners.ssp.ssipp import LabelledSSiPPSolver
from planners.ssp.sweep import FuelSweepSolver
from planners.ssp.synthetic import random_geometric_graph
from planners.ssp.worker import MissionWorker


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel on a tiny problem; returns seconds."""
    t0 = time.perf_counter()
    graph = random_geometric_graph(6, np.random.default_rng(0), extent_m=(3000.0, 3000.0), mean_degree=3)
    spec = MissionSpec(hospital_vertex=5, victims=(Victim("w", 2),), full_tank_kg=30.0, fuel_level_kg=2.0)
    problem = MissionSSP(graph, spec)
    start = problem.start_state(0)
    FuelSweepSolver().solve(problem, start)
    LabelledSSiPPSolver(TravelTimeHeuristic, depth=2).solve(problem, start)
    LabelledSSiPPSolver(HRocHeuristic, depth=1).solve(problem, start)
    return time.perf_counter() - t0


def _timed(fn, repeats: int):
    """Median wall time of `repeats` calls and the last result."""
    times, result = [], None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def step_overhead_benchmark(graph: MissionGraph, spec: MissionSpec, start: MissionState | int, no_fly_edges, *,
                            repeats: int = 21, solver: str = "sweep", budget_s: float = 10.0,
                            step_gap_s: float = 0.001) -> dict:
    """What a replan costs the decision step that receives it, with the worker threaded.

    A step here is the mission part of a decision step: `latest()` and the rollout table of the
    snapshot (`table_indices` + `vertex_actions` at the start's fuel, ceiling and flags). Each repeat
    submits an event (alternately the zone's edges removed and restored) and keeps stepping, one step
    every `step_gap_s` (the rest of a real step runs in compiled code without the GIL), until the new
    version shows up. replan_step_overhead_ms: median over repeats of (the step that first reads the
    new snapshot) - (the step right after it, same snapshot). replan_step_contention_ms: what sharing
    the GIL with the replan costs a step: per step, its lateness (how much later than asked the
    thread got the interpreter back after the gap) plus its own time; per repeat the worst step while
    the replan ran; the median over repeats, minus the median of the same measure with no replan
    running. worker_replan_s: the median replan time in the worker.
    """
    no_fly_edges = np.asarray(no_fly_edges, dtype=np.int64).reshape(-1, 2)
    planner = MissionPlanner(graph, spec, solver=solver)
    worker = MissionWorker(planner, start, budget_s=budget_s)
    try:
        worker.wait(1, timeout=max(60.0, 10 * budget_s))

        def step():
            t0 = time.perf_counter()
            snap = worker.latest()
            snap.vertex_actions(*snap.table_indices(start))
            return time.perf_counter() - t0, snap.version

        def late_step():
            t0 = time.perf_counter()
            time.sleep(step_gap_s)
            late = time.perf_counter() - t0 - step_gap_s
            seconds, seen = step()
            return late + seconds, seconds, seen

        for _ in range(5):
            step()  # warm
        steady = float(np.median([step()[0] for _ in range(51)]))
        idle = float(np.median([late_step()[0] for _ in range(51)]))
        overheads, contention, replans, steps_during = [], [], [], []
        for r in range(max(1, repeats)):
            if r % 2 == 0:
                version = worker.remove_edges(no_fly_edges, start, "bench zone")
            else:
                version = worker.restore_edges(no_fly_edges, start)
            during = []
            while True:
                delay, seconds, seen = late_step()
                during.append(delay)
                if seen >= version:
                    break
                worker.check()
            after, _ = step()
            overheads.append(seconds - after)
            contention.append(max(during) - idle)
            steps_during.append(len(during))
            replans.append(worker.latest().replan_s)
        worker.check()
    finally:
        worker.close()
    return {"replan_step_overhead_ms": 1e3 * float(np.median(overheads)),
            "replan_step_base_ms": 1e3 * steady,
            "replan_step_idle_delay_ms": 1e3 * idle,
            "replan_step_contention_ms": 1e3 * float(np.median(contention)),
            "replan_step_steps_during": float(np.median(steps_during)),
            "worker_replan_s": float(np.median(replans)),
            "worker_solver": solver}


def mission_benchmark(graph: MissionGraph, spec: MissionSpec, start: MissionState | int | None = None, *,
                      no_fly_edges=None, new_victim: Victim | None = None, victim_state: MissionState | None = None,
                      victim_after_steps: int = 3, ssipp_heuristics: tuple[str, ...] = ("travel", "max", "hroc"),
                      ssipp_depth: int = 2, ssipp_budget_s: float = 60.0, hroc_samples: int = 100,
                      repeats: int = 3, measure_fresh_replan: bool = True, measure_step_overhead: bool = True,
                      seed: int = 0) -> dict:
    """Measure the mission planner on `graph`.

    start: the initial state (default: vertex 0 with the spec's full tank and initial ceiling).
    no_fly_edges: undirected edges [k,2] cut by a no-fly zone (default: the paper's variant, the edge
    of the first move of the initial policy). new_victim / victim_state: the victim announced
    mid-flight and the state at which it is (default: a victim at the vertex farthest from the
    hospital among the non-victim vertices, announced after `victim_after_steps` most-likely steps).
    SSiPP is run with each heuristic in `ssipp_heuristics` (budget `ssipp_budget_s` each); the
    fastest to a complete policy is "its best heuristic". measure_fresh_replan: also time the edge
    replan of SSiPP without its old values (to show what the reuse buys). measure_step_overhead: the
    threaded worker's cost to the decision step (`step_overhead_benchmark`, on the same cut).
    """
    rng = np.random.default_rng(seed)
    compile_s = warm_up()
    problem = MissionSSP(graph, spec)
    start = problem.start_state(0) if start is None else start
    s0 = problem.encode(start)
    sweep = FuelSweepSolver()
    initial_s, policy = _timed(lambda: sweep.solve(problem, s0), repeats)
    exact_value = policy.start_value
    path = policy_path(policy, s0)
    no_fly_edges = _first_move_cut(path) if no_fly_edges is None else no_fly_edges
    no_fly_edges = np.asarray(no_fly_edges, dtype=np.int64).reshape(-1, 2)
    if victim_state is None:
        victim_state = problem.decode(path.states[min(victim_after_steps, len(path.states) - 1)])
    new_victim = _farthest_new_victim(graph, spec) if new_victim is None else new_victim

    def replan_s(event) -> float:
        """Median time of `event(planner)` on a planner that has just planned from s0 with the sweep."""
        def once() -> float:
            planner = MissionPlanner(graph, spec, solver="sweep")
            planner.plan(s0)
            t0 = time.perf_counter()
            event(planner)
            return time.perf_counter() - t0
        return float(np.median([once() for _ in range(max(1, repeats))]))

    replan_edge_s = replan_s(lambda planner: planner.remove_edges(no_fly_edges, s0))
    step_overhead = (step_overhead_benchmark(graph, spec, s0, no_fly_edges) if measure_step_overhead else {})
    replan_victim_s = replan_s(lambda planner: planner.add_victim(new_victim, victim_state))
    ssipp_runs = _ssipp_runs(problem, s0, exact_value, ssipp_heuristics, ssipp_depth, ssipp_budget_s, seed)
    best = _best_heuristic(ssipp_runs)
    replan = _ssipp_edge_replan(graph, spec, s0, no_fly_edges, best, ssipp_runs[best]["depth"], ssipp_budget_s,
                                seed, measure_fresh_replan)
    replanned = replan.pop("replanned")
    sample = _search_states(problem, replanned, rng, hroc_samples)
    heuristics = _heuristics_on(problem, policy, sample)
    return {
        "ssp_states": int(problem.n_states),
        "vertices": graph.n_vertices,
        "edges": graph.n_edges,
        "fuel_levels": problem.n_levels,
        "victims": problem.n_victims,
        "initial_s": initial_s,
        "initial_value_s": exact_value,
        "replan_edge_s": replan_edge_s,
        "edges_cut": int(no_fly_edges.shape[0]),
        "replan_victim_s": replan_victim_s,
        "ssipp_initial_s": ssipp_runs[best]["seconds"],
        "ssipp_heuristic": best,
        "ssipp_complete": ssipp_runs[best]["complete"],
        **replan,
        "ssipp_runs": ssipp_runs,
        "hroc_ms_per_state": heuristics.pop("hroc_ms_per_state"),
        "hroc_ms_per_state_in_search": (1e3 * ssipp_runs["hroc"]["lp_seconds"] / max(ssipp_runs["hroc"]["lp_solves"], 1)
                                        if "hroc" in ssipp_runs else math.nan),
        **heuristics,
        "solver": _faster_solver(initial_s, ssipp_runs[best], exact_value),
        "value_gap": ssipp_runs[best]["value_gap"],
        "compile_s": compile_s,
        **step_overhead,
    }


def _first_move_cut(path) -> list[tuple[int, int]]:
    """The paper's no-fly variant: the edge of the initial policy's first move."""
    moves = [(a, b) for a, b in zip(path.vertices, path.vertices[1:]) if a != b]
    if not moves:
        raise ValueError("mission_benchmark: the initial policy has no move to cut; pass no_fly_edges")
    return [moves[0]]


def _farthest_new_victim(graph: MissionGraph, spec: MissionSpec) -> Victim:
    """A victim at the vertex farthest from the hospital that is neither the hospital nor a victim's."""
    taken = {spec.hospital_vertex, *(v.vertex for v in spec.victims)}
    home = graph.positions[spec.hospital_vertex, :2]
    far = np.argsort(-np.linalg.norm(graph.positions[:, :2] - home, axis=1))
    new_vertex = int(next(v for v in far if int(v) not in taken))
    return Victim(f"new-{new_vertex}", new_vertex)


def _ssipp_runs(problem: MissionSSP, s0: int, exact_value: float, heuristics: tuple[str, ...], depth: int,
                budget_s: float, seed: int) -> dict[str, dict]:
    """Labelled SSiPP from s0 with each heuristic: time, completeness, value gap and search counts."""
    runs = {}
    for name in heuristics:
        solver = LabelledSSiPPSolver(heuristic_factory(name), depth=1 if name != "travel" else depth, seed=seed)
        t0 = time.perf_counter()
        result = solver.solve(problem, s0, budget_s)
        runs[name] = {"seconds": time.perf_counter() - t0, "complete": result.complete,
                      "value_gap": result.start_value - exact_value, "depth": solver.depth,
                      "heuristic_evaluations": result.stats["heuristic_evaluations"],
                      "states_solved": result.stats["states_solved"]}
        if hasattr(solver.heuristic, "stats"):
            runs[name].update({k: v for k, v in solver.heuristic.stats().items() if k in ("lp_solves", "lp_seconds")})
    return runs


def _best_heuristic(runs: dict[str, dict]) -> str:
    """The fastest heuristic among those that reached a complete policy (among all when none did)."""
    pool = {k: v for k, v in runs.items() if v["complete"]} or runs
    return min(pool, key=lambda k: pool[k]["seconds"])


def _ssipp_edge_replan(graph: MissionGraph, spec: MissionSpec, s0: int, no_fly_edges: np.ndarray, best: str,
                       depth: int, budget_s: float, seed: int, measure_fresh: bool) -> dict:
    """SSiPP's replan after the cut, reusing its values, against the exact value of the cut graph; with
    `measure_fresh`, the same replan without the old values for comparison. Also returns the replanned
    solution under "replanned"."""
    planner = MissionPlanner(graph, spec, solver="ssipp", heuristic=best, ssipp_depth=depth, seed=seed)
    planner.plan(s0, budget_s)
    t0 = time.perf_counter()
    replanned = planner.remove_edges(no_fly_edges, s0, budget_s)
    replan_s = time.perf_counter() - t0
    cut_problem = MissionSSP(graph.without_edges(no_fly_edges), spec)
    exact_after = FuelSweepSolver().solve(cut_problem, s0).start_value
    fresh_s = math.nan
    if measure_fresh:
        fresh = LabelledSSiPPSolver(heuristic_factory(best), depth=depth, seed=seed)
        t0 = time.perf_counter()
        fresh.solve(MissionSSP(graph.without_edges(no_fly_edges), spec), s0, budget_s)
        fresh_s = time.perf_counter() - t0
    return {"ssipp_replan_edge_s": replan_s, "ssipp_replan_complete": replanned.complete,
            "ssipp_replan_edge_fresh_s": fresh_s, "ssipp_replan_value_gap": replanned.start_value - exact_after,
            "replanned": replanned}


def _search_states(problem: MissionSSP, replanned, rng: np.random.Generator, samples: int) -> np.ndarray:
    """Up to `samples` non-goal states the replan's search valued, in random order."""
    candidates = np.nonzero(~np.isnan(replanned.value))[0]
    _, _, cand_vertex, cand_flags = problem.components(candidates)
    candidates = candidates[~problem.goal[cand_vertex, cand_flags]]
    return rng.choice(candidates, size=min(samples, len(candidates)), replace=False)


def _heuristics_on(problem: MissionSSP, policy, sample: np.ndarray) -> dict:
    """h-roc's cost per state without its fuel cache, and the mean of h-roc, travel time and V* on `sample`."""
    hroc = HRocHeuristic(problem, cache=False)
    travel = TravelTimeHeuristic(problem)
    t0 = time.perf_counter()
    hroc_values = hroc.values(sample)
    hroc_ms = (time.perf_counter() - t0) / max(len(sample), 1) * 1e3
    some = len(sample) > 0
    return {"hroc_ms_per_state": hroc_ms,
            "hroc_mean_s": float(np.mean(hroc_values)) if some else math.nan,
            "travel_mean_s": float(np.mean(travel.values(sample))) if some else math.nan,
            "vstar_mean_s": float(np.mean(policy.value[sample])) if some else math.nan}


def _faster_solver(sweep_s: float, best_run: dict, exact_value: float) -> str:
    """"ssipp" only when its best heuristic reached a complete policy of the sweep's value sooner."""
    same_quality = abs(best_run["value_gap"]) <= 1e-2 * max(1.0, abs(exact_value))
    return "ssipp" if (sweep_s > best_run["seconds"] and same_quality and best_run["complete"]) else "sweep"
