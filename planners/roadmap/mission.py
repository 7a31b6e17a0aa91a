"""The roadmap as the mission SSP sees it: `planners.ssp.model.MissionGraph` and `MissionSpec`.

The hospital's vertex is its site guard; a victim's vertex is the vertex whose Voronoi region holds
the point above the victim where the roadmap placed its site (the site guard itself when the
roadmap was built with that victim; the nearest vertex otherwise, e.g. for a victim reported in
flight). The start vertex is the region of the aircraft's position.

A vertex's altitude in the mission graph is the altitude the trajectory planner flies in its region:
the terrain under the vertex plus the cruise clearance (`flight_altitudes`), not the altitude SPARS
sampled it at. The SSP's cloud penalty ("+900 s when the vertex left is above the ceiling") then
charges the regions where the terrain forces the aircraft into cloud, and an edge's travel time is
that of the flight: a random vertex altitude above the ceiling would otherwise make the SSP detour
around a region the aircraft crosses well below the cloud (measured: scenario 1's delivery route on
roadmap seed 0 went 2 km north and back to avoid a vertex sampled at 1,315 m over ground at 131 m).
"""
from __future__ import annotations

import numpy as np

from planners.roadmap.regions import VoronoiRegions
from planners.roadmap.roadmap import Roadmap
from planners.ssp.model import MissionGraph, MissionSpec, MissionState, Victim
from scenarios.helicopter import FUEL


# The trajectory planner's cruise clearance above the terrain (planners.heli.config.SteeringParams,
# which passes its own value; a test pins the two equal).
CRUISE_CLEARANCE_M = 120.0


def flight_altitudes(roadmap: Roadmap, world, clearance_m: float = CRUISE_CLEARANCE_M) -> np.ndarray:
    """Terrain under each vertex plus the cruise clearance [V]."""
    p = np.asarray(roadmap.positions, dtype=np.float64)
    return np.asarray(world.terrain.surface(p[:, 0], p[:, 1]), dtype=np.float64) + clearance_m


def mission_graph(roadmap: Roadmap, world=None, clearance_m: float = CRUISE_CLEARANCE_M) -> MissionGraph:
    """The SSP's graph. With the world, vertex altitudes are the flight altitudes (module docstring)
    and edge lengths are measured between them; without it, SPARS's own positions and lengths."""
    if world is None:
        return MissionGraph(roadmap.positions, roadmap.edges, roadmap.lengths)
    positions = np.array(roadmap.positions, dtype=np.float64)
    positions[:, 2] = flight_altitudes(roadmap, world, clearance_m)
    edges = np.asarray(roadmap.edges, dtype=np.int64).reshape(-1, 2)
    lengths = np.linalg.norm(positions[edges[:, 0]] - positions[edges[:, 1]], axis=1)
    return MissionGraph(positions, edges, np.maximum(lengths, 1e-6))


def site_vertex_at(roadmap: Roadmap, world, name: str, north: float, east: float,
                   regions: VoronoiRegions | None = None, tolerance_m: float = 1.0) -> int:
    """The vertex of a ground site: the roadmap's guard of that site when one stands above this very
    point (matched by position, not by name: a companion names victims by upload order), else the
    region of the point site_agl_m above it."""
    if name in roadmap.site_names:
        v = roadmap.site_vertex(name)
        if np.hypot(roadmap.positions[v, 0] - north, roadmap.positions[v, 1] - east) <= tolerance_m:
            return v
    for v in roadmap.site_vertices:
        if np.hypot(roadmap.positions[v, 0] - north, roadmap.positions[v, 1] - east) <= tolerance_m:
            return int(v)
    regions = regions or VoronoiRegions(roadmap.positions)
    ground = float(world.terrain.surface(north, east))
    return regions.region_of((north, east, ground + roadmap.config.site_agl_m))


def victim_vertex(roadmap: Roadmap, world, victim, regions: VoronoiRegions | None = None) -> int:
    """The vertex closest to a victim (a `scenarios.world.Site`)."""
    return site_vertex_at(roadmap, world, victim.name, victim.north, victim.east, regions)


def mission_victim(roadmap: Roadmap, world, victim, regions: VoronoiRegions | None = None) -> Victim:
    return Victim(victim.name, victim_vertex(roadmap, world, victim, regions))


def mission_spec(roadmap: Roadmap, world, victims=None, **overrides) -> MissionSpec:
    """The scenario's mission over this roadmap. `victims` (Sites) default to those the scenario
    knows at the start (announced_step 0); the tank, fuel levels and ceilings are the scenario's."""
    s = world.scenario
    regions = VoronoiRegions(roadmap.positions)
    if victims is None:
        victims = [v for v in world.victims if v.announced_step == 0]
    levels = tuple(int(round(c)) for c in s.weather.levels_m)
    initial = min(levels, key=lambda c: abs(c - s.weather.ceiling_m))
    h = world.hospital
    values = dict(hospital_vertex=site_vertex_at(roadmap, world, "hospital", h.north, h.east, regions),
                  victims=tuple(mission_victim(roadmap, world, v, regions) for v in victims),
                  full_tank_kg=float(s.fuel.full_kg), fuel_level_kg=float(s.fuel.level_kg),
                  initial_ceiling_m=int(initial), ceiling_levels_m=levels)
    values.update(overrides)
    return MissionSpec(**values)


def start_vertex(roadmap: Roadmap, world) -> int:
    if "start" in roadmap.site_names:
        start = roadmap.positions[roadmap.site_vertex("start")]
        if np.allclose(start, world.start_state[:3]):
            return roadmap.site_vertex("start")
    return VoronoiRegions(roadmap.positions).region_of(world.start_state[:3])


def mission_start(roadmap: Roadmap, world, spec: MissionSpec) -> MissionState:
    """The paper's initial state: the aircraft's region, full tank, the initial ceiling, nobody
    attempted, room for one patient."""
    return MissionState(vertex=start_vertex(roadmap, world), fuel_kg=float(world.start_state[FUEL]),
                        ceiling_m=float(spec.initial_ceiling_m))


def policy_route(roadmap: Roadmap, world) -> list[int]:
    """The vertex path of the scenario's initial mission policy (exact fuel sweep), following the
    most likely outcome of each action from the start: what the map draws as the mission path."""
    from planners.ssp.model import MissionSSP
    from planners.ssp.queries import policy_path
    from planners.ssp.sweep import FuelSweepSolver

    spec = mission_spec(roadmap, world)
    problem = MissionSSP(mission_graph(roadmap, world), spec)
    s0 = problem.encode(mission_start(roadmap, world, spec))
    path = policy_path(FuelSweepSolver().solve(problem, s0), s0)
    route = [int(v) for v in path.vertices]
    return [v for i, v in enumerate(route) if i == 0 or v != route[i - 1]]  # failed moves repeat a vertex
