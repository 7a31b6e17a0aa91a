"""`sm2p bench mission`: build a roadmap on the real terrain, then time the mission planner on it.

One roadmap serves the three scenarios (its sites are the start, the hospital and the union of the
scenarios' victims). The SSP numbers come from `planners.ssp.benchmark.mission_benchmark`:

- scenario 1: the initial policy, and Labelled SSiPP with its heuristics against it;
- scenario 2: scenario 1's mission after a no-fly zone (the scenario's event radius and altitude
  limits) is placed on the first leg of the initial policy's path: centred on the leg's midpoint, on
  the first leg whose zone keeps every mission site outside it; every edge the zone cuts (with the
  helicopter's collision radius as margin) is removed;
- scenario 3: Victim #2 known at the start; Victim #3 announced at the state the initial policy's
  most likely path reaches after 20 steps of 5 s (100 s of flight at the SSP's cruise speed).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenarios.machine import load_1min, machine_info

REPO = Path(__file__).resolve().parents[2]
REAL_TERRAIN = REPO.parent / "shared" / "data" / "corsica_terrain" / "corsica_lonlat.obj"


@dataclass(frozen=True)
class MissionBenchOptions:
    terrain: str | None = None
    seconds: float = 60.0
    seed: int = 0
    ssipp_budget_s: float = 60.0
    victim_announce_step: int = 20
    step_s: float = 5.0


def choose_terrain(flag: str | None) -> tuple[str | None, str]:
    """(the --terrain value to use, its label in the JSON)."""
    if flag:
        return flag, flag
    if REAL_TERRAIN.exists():
        return str(REAL_TERRAIN), "corsica (real)"
    return None, "embedded (real terrain not found)"


def zone_on_first_leg(roadmap, path_vertices, radius_m: float, floor_m: float, ceiling_m: float,
                      keep_clear: np.ndarray, margin_m: float):
    """A circular zone centred on the midpoint of the first leg of the path whose zone leaves every
    `keep_clear` position (plan view) outside it; (zone, leg index) or (None, -1)."""
    from scenarios.no_fly import NoFlyZone

    pos = roadmap.positions
    for i, (u, v) in enumerate(zip(path_vertices[:-1], path_vertices[1:])):
        if u == v:
            continue
        mid = 0.5 * (pos[u, :2] + pos[v, :2])
        if np.all(np.linalg.norm(keep_clear[:, :2] - mid, axis=1) > radius_m + margin_m):
            return NoFlyZone("bench: zone on the first leg", floor_m, ceiling_m, centre=(float(mid[0]), float(mid[1])),
                             radius=radius_m), i
    return None, -1


def state_after(problem, path, seconds: float) -> int:
    """The state of the most likely path when `seconds` of flight (moves at cruise speed; a pick-up
    takes its cost) have passed."""
    elapsed = 0.0
    for k, action in enumerate(path.actions):
        if elapsed >= seconds:
            return path.states[k]
        if action.kind == "move":
            elapsed += float(problem.edge_time_s[action.action_id])
        elif action.kind == "pick-up":
            elapsed += float(problem.spec.pickup_cost_s)
    return path.states[min(len(path.actions), len(path.states) - 1)]


def run_mission_bench(options: MissionBenchOptions) -> dict:
    from planners.roadmap.config import RoadmapConfig
    from planners.roadmap.mission import mission_graph
    from planners.roadmap.roadmap import build_roadmap, world_sites
    from scenarios.world import load_world

    terrain_flag, terrain_label = choose_terrain(options.terrain)
    t0 = time.perf_counter()
    w1 = load_world("1", terrain=terrain_flag)
    w2 = load_world("2", terrain_obj=w1.terrain)
    w3 = load_world("3", terrain_obj=w1.terrain)
    load_s = time.perf_counter() - t0

    config = RoadmapConfig(seed=options.seed, seconds=options.seconds)
    t0 = time.perf_counter()
    roadmap = build_roadmap(w1, config, victims=world_sites([w1, w2, w3]))
    build_s = time.perf_counter() - t0
    graph = mission_graph(roadmap, w1)
    bench1, leg = _zone_bench(roadmap, graph, w1, w2, options)
    bench3, announce_vertex, choice = _new_victim_bench(roadmap, graph, w3, options)

    alt = roadmap.positions[:, 2]
    keys = ("ssp_states", "initial_s", "replan_edge_s", "ssipp_initial_s", "ssipp_heuristic", "ssipp_complete",
            "ssipp_replan_edge_s", "ssipp_replan_complete", "hroc_ms_per_state", "hroc_mean_s", "travel_mean_s",
            "vstar_mean_s", "solver", "value_gap", "edges_cut", "replan_step_overhead_ms", "replan_step_base_ms",
            "replan_step_contention_ms", "worker_replan_s")
    return {
        "bench": "mission",
        "terrain": terrain_label,
        "vertices": roadmap.n_vertices,
        "edges": roadmap.n_edges,
        "vertices_below_600m": int((alt < 600).sum()),
        "vertices_above_900m": int((alt > 900).sum()),
        "build_s": round(build_s, 3),
        "build_stop": roadmap.meta.get("stop"),
        "dense_milestones": roadmap.meta.get("dense_milestones"),
        **{k: bench1[k] for k in keys if k in bench1},
        "replan_victim_s": bench3["replan_victim_s"],
        "zone_leg": leg,
        "scenario3": {"ssp_states": bench3["ssp_states"], "initial_s": bench3["initial_s"],
                      "announce_vertex": announce_vertex, "chosen_victim": choice},
        "world_load_s": round(load_s, 3),
        "compile_s": round(bench1.get("compile_s", 0.0) + bench3.get("compile_s", 0.0), 3),
        "roadmap_seed": options.seed,
        "load_1min": load_1min(),
        "machine": machine_info(),
    }


def _zone_bench(roadmap, graph, w1, w2, options: MissionBenchOptions) -> tuple[dict, int | None]:
    """Scenarios 1 and 2: the mission benchmark with scenario 2's zone cut across the first leg of
    scenario 1's initial route (the first move's edge when no leg is clear of the sites), and the leg."""
    from planners.roadmap.mission import mission_spec, mission_start
    from planners.roadmap.regions import edge_pairs_crossing_zones
    from planners.ssp.benchmark import mission_benchmark

    spec1 = mission_spec(roadmap, w1)
    start1 = mission_start(roadmap, w1, spec1)
    _, path1 = _initial_route(graph, spec1, start1)
    event = next(e for e in w2.scenario.events if e.kind == "no_fly_zone")
    radius = float(event.radius_m or 600.0)
    margin = float(w1.model.vehicle.radius_m)
    sites = roadmap.positions[roadmap.site_vertices]
    zone, leg = zone_on_first_leg(roadmap, list(path1.vertices), radius, float(event.floor_m), float(event.ceiling_m),
                                  sites, margin)
    if zone is not None:
        cut = edge_pairs_crossing_zones(roadmap, zone, margin_m=margin)
    else:
        cut = np.array([path1.vertices[:2]], dtype=np.int64)
    bench = mission_benchmark(graph, spec1, start1, no_fly_edges=cut, ssipp_budget_s=options.ssipp_budget_s,
                              seed=options.seed)
    return bench, leg


def _new_victim_bench(roadmap, graph, w3, options: MissionBenchOptions) -> tuple[dict, int, str | None]:
    """Scenario 3: the mission benchmark with its announced victim called in at the announce step along
    the initial route; also the vertex it is announced at and the victim the new policy chooses."""
    from planners.roadmap.mission import mission_spec, mission_start, mission_victim
    from planners.ssp.benchmark import mission_benchmark

    spec3 = mission_spec(roadmap, w3)
    start3 = mission_start(roadmap, w3, spec3)
    problem3, path3 = _initial_route(graph, spec3, start3)
    newcomer = next((v for v in w3.victims if v.announced_step > 0), None)
    if newcomer is None:
        raise ValueError("sm2p bench mission: scenario 3 announces no victim mid-flight")
    victim_state = problem3.decode(state_after(problem3, path3, options.victim_announce_step * options.step_s))
    new_victim = mission_victim(roadmap, w3, newcomer)
    bench = mission_benchmark(graph, spec3, start3, no_fly_edges=np.array([path3.vertices[:2]]),
                              new_victim=new_victim, victim_state=victim_state, ssipp_heuristics=("travel",),
                              ssipp_budget_s=options.ssipp_budget_s, seed=options.seed)
    choice = _chosen_victim(graph, spec3, start3, new_victim, victim_state)
    return bench, int(victim_state.vertex), choice


def _initial_route(graph, spec, start):
    """The mission problem and the most likely path of its exact policy from `start`."""
    from planners.ssp.model import MissionSSP
    from planners.ssp.queries import policy_path
    from planners.ssp.sweep import FuelSweepSolver

    problem = MissionSSP(graph, spec)
    s0 = problem.encode(start)
    return problem, policy_path(FuelSweepSolver().solve(problem, s0), s0)


def _chosen_victim(graph, spec, start, victim, state) -> str | None:
    """Which victim the replanned scenario-3 policy goes to pick up first from the announce state."""
    from planners.ssp.queries import policy_path
    from planners.ssp.replan import MissionPlanner

    planner = MissionPlanner(graph, spec, solver="sweep")
    planner.plan(start)
    policy = planner.add_victim(victim, state)
    sid = planner.problem.encode(type(state)(vertex=state.vertex, fuel_kg=state.fuel_kg, ceiling_m=state.ceiling_m,
                                             at_capacity=state.at_capacity,
                                             attempted=frozenset(state.attempted) - {victim.victim_id}))
    for action in policy_path(policy, sid).actions:
        if action.kind == "pick-up":
            return action.victim_id
    return None
