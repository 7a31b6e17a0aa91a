"""The paper's mission guide: the SSP's policy over the SPARS roadmap (planners.ssp, planners.roadmap).

Each step the belief's mission state is its Voronoi region of the roadmap (3-D nearest vertex of the
particles holding most mass, or of the mean state: `region_mode`), its mean fuel and ceiling and the
mission status (at capacity, attempted victims). The SSP's policy from that state decides *what*
(which victim, or deliver) and *which way* (the route over the roadmap, read as the most likely
outcome of each action: `policy_path`). The rollouts fly that route as a corridor, not as a string
of 3-D points:

- horizontally, along the route's polyline (pure pursuit, as the straight-line guide's legs), with
  the route pulled taut where a straight segment stays as low as the route itself (or below the
  ceiling) and clear of the active no-fly zones (`corridor`): SPARS's stretch bound t = 2 lets a
  route double back, and the vertices' altitudes are random samples of the free space;
- vertically, in the band between terrain clearance and the ceiling: the leg table asks for the
  terrain ahead plus the cruise clearance, never for a vertex's sampled altitude;
- near the victim, the leg's last 1.5 km are landing sites: the mission action becomes `pick-up`
  (the landing POMDP) exactly as with the straight-line legs.

The route is re-read from the policy when the policy changes (a new version: zone, victim, ceiling
report, an unflyable edge), when the mission status changes (a pick-up), when the policy's objective
from the current region changes, or when the belief has left the corridor (`off_route_m`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from planners.heli.config import HeliPOMDPConfig, SteeringParams
from planners.heli.corridor import pull_taut
from planners.heli.guide import GuideTable, MissionAction
from planners.heli.straight_line import (Leg, StraightLineConfig, StraightLineGuide, detour_leg, pickup_leg)
from scenarios.helicopter import CEILING, FUEL


@dataclass(frozen=True)
class RouteObjective:
    """What the policy's route from a mission state leads to."""

    victim: int | None              # index into world.victims of the first pick-up, None: deliver
    to_objective: tuple[int, ...]   # vertices up to the victim's vertex (or to the hospital)
    after: tuple[int, ...]          # vertices from the victim's vertex to the hospital (pick-up routes)
    end: str                        # policy_path's end: "goal", "give-up", "unknown", "max-steps"


@dataclass
class Route:
    objective: RouteObjective
    guide: StraightLineGuide        # the corridor legs, tabulated
    version: int                    # the policy version it was read from
    status_key: tuple


ROUTES_KEPT = 4   # routes a mission action may still name (a pick-up in progress names an older one)


class RoadmapGuide:
    def __init__(self, world, roadmap, status, *, pomdp: HeliPOMDPConfig | None = None,
                 steering: SteeringParams | None = None, region_mode: str = "mass", solver: str = "sweep",
                 budget_s: float | None = None, legs: StraightLineConfig | None = None,
                 off_route_m: float = 1500.0, label: str | None = None, synchronous: bool = True) -> None:
        from planners.roadmap.mission import mission_graph, mission_spec
        from planners.roadmap.regions import VoronoiRegions
        from planners.ssp.replan import MissionPlanner
        from planners.ssp.worker import MissionWorker

        if region_mode not in ("mass", "mean"):
            raise ValueError(f"region mode must be 'mass' or 'mean', got {region_mode!r}")
        self.world, self.roadmap, self.status = world, roadmap, status
        self.roadmap_label = label
        self.pomdp = pomdp or HeliPOMDPConfig()
        self.steering = steering or SteeringParams()
        self.legs = replace(legs or StraightLineConfig(), region_mode=region_mode)
        # The exact sweep needs no budget (0.05-0.2 s, measured), and a budget can cut it short when
        # its first call also compiles its kernel on a loaded machine: an incomplete policy gives up.
        # SSiPP gets 60 s a replan unless told otherwise.
        if budget_s is None:
            budget_s = math.inf if solver == "sweep" else 60.0
        self.region_mode, self.budget_s, self.off_route_m = region_mode, budget_s, off_route_m
        self.regions = VoronoiRegions(roadmap.positions)
        self.positions = np.asarray(roadmap.positions, dtype=np.float64)
        h = world.hospital
        self.hospital_target = np.array([h.north, h.east, h.elevation + self.legs.deliver_agl_m])
        victims = [world.victims[i] for i in sorted(status.known)]
        planner = MissionPlanner(mission_graph(roadmap, world, self.steering.cruise_clearance_m), mission_spec(roadmap, world, victims=victims), solver=solver)
        self._index_of = {v.name: i for i, v in enumerate(world.victims)}
        self.removed_edges: list[tuple[int, int]] = []
        self.unflyable_reports: list[tuple[int, int]] = []
        self._route: Route | None = None
        # The last few routes by serial: a mission action names the route it was read from, and its
        # table comes from that route even when a newer policy has replaced the current one since.
        self._routes: dict[int, Route] = {}
        self._route_serial = 0
        self.route_reads: dict[str, int] = {}   # why the route was read from the policy, counted
        self._objective_memo: tuple | None = None   # (snapshot, state id, RouteObjective) of the last query
        # The mission planner beside the decision loop (SPEC 9): events go to it, it publishes
        # versioned policies; a step keeps the snapshot it started with. synchronous=True replans in
        # the caller's thread (reproducible runs: a fixed number of episodes a step).
        self.worker = MissionWorker(planner, self.mission_state(world.start_state[None, :]), budget_s=budget_s,
                                    synchronous=synchronous)
        self.snapshot = self.worker.wait(1)
        self.victims_version = 1   # the first policy version that knows every victim announced so far

    # ----- the mission state of a belief -------------------------------------------------------
    def region(self, particles: np.ndarray) -> int:
        if self.region_mode == "mean":
            return self.regions.mean_state_region(particles)
        return self.regions.max_mass_region(particles)

    def mission_state(self, particles: np.ndarray):
        from planners.ssp.model import MissionState

        st = self.status
        return MissionState(vertex=self.region(particles), fuel_kg=float(np.mean(particles[:, FUEL])),
                            ceiling_m=float(np.mean(particles[:, CEILING])),
                            at_capacity=len(st.on_board) >= st.capacity,
                            attempted=frozenset(self.world.victims[i].name for i in st.attempted))

    def _status_key(self) -> tuple:
        st = self.status
        return (frozenset(st.known), frozenset(st.attempted), frozenset(st.on_board))

    # ----- reading the policy ------------------------------------------------------------------
    @property
    def policy_version(self) -> int:
        return int(self.snapshot.version)

    def _take_newest(self) -> None:
        """The newest published policy (never waits for a replan); a failed replan is raised here,
        in the decision loop that reports it."""
        self.worker.check()
        newest = self.worker.latest()
        if newest is not None:
            self.snapshot = newest

    def objective(self, state) -> RouteObjective:
        """The route the policy implies from `state`: the vertices to its first pick-up (or to the
        hospital), and on from the victim to the hospital. A function of the policy snapshot and the
        state's id only, so the last one is kept (the state id changes every few steps)."""
        sid = self.snapshot.problem.encode(state)
        memo = self._objective_memo
        if memo is not None and memo[0] is self.snapshot and memo[1] == sid:
            return memo[2]
        objective = self._objective_of(state)
        self._objective_memo = (self.snapshot, sid, objective)
        return objective

    def _objective_of(self, state) -> RouteObjective:
        from planners.ssp.queries import policy_path

        policy = self.snapshot.policy
        path = policy_path(policy, state)
        vertices = _without_repeats(path.vertices)
        actions = [(a.kind, a.target_vertex, a.victim_id) for a in path.actions]
        end = path.end
        if end == "unknown":   # SSiPP never reached this state: walk its (hole-free) table instead
            vertices, actions, end = self._table_walk(state)
        for kind, target, victim_id in actions:
            if kind == "pick-up":
                k = vertices.index(int(target))
                return RouteObjective(self._index_of[victim_id], tuple(vertices[:k + 1]), tuple(vertices[k:]), end)
        return RouteObjective(None, tuple(vertices), (), end)

    def _table_walk(self, state) -> tuple[list[int], list[tuple], str]:
        """The route by the policy tabulated at the state's fuel, ceiling and flags (what the rollouts'
        table of the paper reads), flags updated after a pick-up; no step may revisit a vertex."""
        from planners.ssp.queries import describe_action, table_indices, vertex_actions

        problem = self.snapshot.problem
        level, cidx, flags = table_indices(problem, state)
        v = int(state.vertex)
        vertices, actions, seen = [v], [], {(v, flags)}
        for _ in range(problem.n_vertices + len(problem.spec.victims) + 1):
            acts, _ = vertex_actions(self.snapshot, level, cidx, flags)
            a = int(acts[v])
            described = describe_action(problem, a, 0)
            if a < 0:
                return vertices, actions, "goal"
            if described.kind == "give-up":
                return vertices, actions, "give-up"
            actions.append((described.kind, described.target_vertex, described.victim_id))
            if described.kind == "pick-up":
                flags |= 1 | (1 << (1 + a - problem.n_moves))
            else:
                v = int(described.target_vertex)
                vertices.append(v)
            if (v, flags) in seen:
                return vertices, actions, "loop"
            seen.add((v, flags))
        return vertices, actions, "max-steps"

    def _build_route(self, particles: np.ndarray, objective: RouteObjective) -> Route:
        ceiling = float(np.mean(particles[:, CEILING]))
        mean = particles[:, :3].mean(axis=0)
        zones = self.world.zones.active_zones()
        legs: list[Leg] = []
        if objective.victim is not None:
            pick = pickup_leg(self.world, objective.victim, mean, self.steering)
            pts = self._corridor([mean, *self.positions[list(objective.to_objective)], pick.points[-1]], ceiling, zones)
            legs.append(Leg("pickup", pts, pick.victim, pick.zone_id, pick.capture_m))
            after = [pick.points[-1], *self.positions[list(objective.after)], self.hospital_target]
            legs.append(Leg("deliver", self._corridor(after, ceiling, zones)))
        else:
            through = list(objective.to_objective) if objective.end == "goal" else []  # give-up: straight home
            legs.append(Leg("deliver", self._corridor([mean, *self.positions[through], self.hospital_target],
                                                      ceiling, zones)))
        legs = [detour_leg(self.world, leg, self.legs) for leg in legs]
        guide = StraightLineGuide(self.world, legs, self.legs, self.pomdp, self.steering)
        return Route(objective, guide, self.policy_version, self._status_key())

    def _corridor(self, points, ceiling_m: float, zones) -> np.ndarray:
        pts = np.array(points, dtype=np.float64)
        ground = self.world.terrain.surface(pts[1:-1, 0], pts[1:-1, 1])
        pts[1:-1, 2] = ground   # inner points ask for terrain clearance only (the leg table adds it)
        return pull_taut(self.world, pts, ceiling_m, self.steering, zones, self.legs.zone_check_m)

    def _route_for(self, particles: np.ndarray, state=None) -> Route:
        """The current route (read again from the newest policy when it is stale); `state` is the
        particles' mission state when the caller has it (it costs a region query of every particle)."""
        self._take_newest()
        state = self.mission_state(particles) if state is None else state
        objective = self.objective(state)
        reason = self._stale_reason(self._route, objective, particles)
        if reason is not None:
            self.route_reads[reason] = self.route_reads.get(reason, 0) + 1
            self._route = self._build_route(particles, objective)
            self._route_serial += 1
            self._routes[self._route_serial] = self._route
            for old in [k for k in self._routes if k <= self._route_serial - ROUTES_KEPT]:
                del self._routes[old]
        return self._route

    def _stale_reason(self, r: Route | None, objective: RouteObjective, particles: np.ndarray) -> str | None:
        """Why the current route must be read again from the policy (None: it stands)."""
        if r is None:
            return "first" if not self.route_reads else "status"
        if r.version != self.policy_version:
            return "policy"
        if r.status_key != self._status_key():
            return "status"
        if r.objective.victim != objective.victim:
            return "objective"
        if self._off_route(r, particles):
            return "off_corridor"
        return None

    def _off_route(self, route: Route, particles: np.ndarray) -> bool:
        from shapely.geometry import LineString, Point

        mean = particles[:, :2].mean(axis=0)
        line = LineString(route.guide.leg.points[:, :2])
        return line.distance(Point(mean)) > self.off_route_m

    # ----- MissionGuide ------------------------------------------------------------------------
    def mission_action(self, particles: np.ndarray) -> MissionAction:
        state = self.mission_state(particles)
        route = self._route_for(particles, state)
        action = route.guide.mission_action(particles)
        sid = self.snapshot.problem.encode(state)
        detail = {"ssp_region": state.vertex, "fuel_kg": state.fuel_kg, "ceiling_m": state.ceiling_m,
                  "expected_cost_s": float(self.snapshot.policy.value[sid]), "policy_version": self.policy_version,
                  "route": list(route.objective.to_objective), "route_end": route.objective.end,
                  "victim_chosen": route.objective.victim, "route_serial": self._route_serial}
        nxt = [v for v in route.objective.to_objective if v != state.vertex]
        if nxt:
            detail["target_vertex"] = int(nxt[0])
        return replace(action, region=state.vertex if action.kind != "pickup" else action.region, detail=detail)

    def table(self, action: MissionAction) -> GuideTable:
        """The table of the route `action` was read from (the current one for an action of no route)."""
        route = self._routes.get(action.detail.get("route_serial", -1), self._route)
        return route.guide.table(action)

    def target_for(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._route_for(states).guide.target_for(states)

    def leg_path(self, action: MissionAction, position: np.ndarray) -> np.ndarray:
        """The rest of the current corridor leg (horizontal waypoints)."""
        return self._route.guide.leg_path(action, position)

    def current_move(self, particles: np.ndarray) -> tuple[int, int] | None:
        """The roadmap edge of the current move: (region vertex, next vertex of the route) when the
        belief's region is on the route, else the route's edge nearest to the belief mean (the
        corridor is pulled taut, so the aircraft can fly through regions off the vertex list)."""
        from shapely.geometry import LineString, Point

        state = self.mission_state(particles)
        path = list(self._route_for(particles, state).objective.to_objective)
        if len(path) < 2:
            return None
        if state.vertex in path[:-1]:
            return state.vertex, path[path.index(state.vertex) + 1]
        mean = Point(particles[:, :2].mean(axis=0))
        pairs = list(zip(path[:-1], path[1:]))
        d = [LineString([self.positions[u, :2], self.positions[v, :2]]).distance(mean) for u, v in pairs]
        return pairs[int(np.argmin(d))]

    # ----- events: to the mission planner beside the loop ------------------------------------------
    @property
    def planner(self):
        """The mission planner (owned by the worker's thread: read `snapshot` from the decision loop)."""
        return self.worker.planner

    def on_zones(self, zones: list, particles: np.ndarray) -> None:
        from planners.roadmap.regions import edge_pairs_crossing_zones

        pairs = edge_pairs_crossing_zones(self.roadmap, zones, margin_m=self.world.model.vehicle.radius_m)
        self.remove_edges(pairs, particles)

    def remove_edges(self, pairs, particles: np.ndarray, reason: str = "no-fly zone") -> int:
        pairs = [tuple(int(x) for x in p) for p in pairs]
        self.removed_edges.extend(pairs)
        return self.worker.remove_edges(pairs, self.mission_state(particles), reason)

    def report_unflyable(self, u: int, v: int, particles: np.ndarray) -> int:
        """The trajectory planner cannot fly edge u-v (the paper's feedback loop): removed, replanned."""
        self.unflyable_reports.append((int(u), int(v)))
        self._route = None
        return self.worker.report_unflyable(int(u), int(v), self.mission_state(particles))

    def on_victim(self, victim: int, particles: np.ndarray) -> None:
        from planners.roadmap.mission import mission_victim

        v = mission_victim(self.roadmap, self.world, self.world.victims[victim])
        # The companion's world grows as mission control announces victims: a name the guide has
        # not seen must map to its index before a policy that chooses it is read.
        self._index_of[v.victim_id] = int(victim)
        self.victims_version = self.worker.add_victim(v, self.mission_state(particles))

    def on_pickup(self, victim: int, particles: np.ndarray) -> None:
        self._route = None   # the status changed: the next step reads the route on from here

    def on_ceiling(self, ceiling_m: float, particles: np.ndarray) -> None:
        self.worker.report_ceiling(ceiling_m, self.mission_state(particles))

    def close(self) -> None:
        self.worker.close()


def _without_repeats(vertices) -> list[int]:
    out: list[int] = []
    for v in vertices:
        if not out or out[-1] != int(v):
            out.append(int(v))
    return out
