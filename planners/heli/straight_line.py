"""A mission guide without the roadmap: straight legs between waypoints (start -> victim's landing
zone -> hospital), detoured around active no-fly zones.

It stands in for the SSP + roadmap guide (roadmap_guide.py) so the trajectory planner can be run and
tested on its own. Each leg is sampled every `sample_m`; a sample is a region site whose target is the
point `pursuit_m` further along the leg (pure pursuit), so a state off the line steers back onto it,
and whose cost-to-go is the time to fly the rest of the leg at cruise speed, climbing where the
terrain needs it. Near a pick-up (within `pickup_radius_m` of the touchdown point) the mission action
is `pickup`: the landing POMDP and a landing table (every site steers to the touchdown point).

Victim choice (scenario 3: room for one more patient): the pending victim with the shortest
straight route aircraft -> its landing zone -> hospital. The real choice is the SSP's.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import LineString, Point

from planners.heli.config import HeliPOMDPConfig, SteeringParams
from planners.heli.guide import GuideTable, MissionAction, belief_region
from scenarios.errors import UserError


@dataclass(frozen=True)
class StraightLineConfig:
    sample_m: float = 100.0          # spacing of the region sites along a leg
    pursuit_m: float = 600.0         # a site's target lies this far ahead along the leg
    pickup_radius_m: float = 1500.0  # closer than this to the touchdown point, the mission says pick-up
    deliver_agl_m: float = 300.0     # the hospital target's height above the hospital's ground
    zone_ring_m: float = 400.0       # detours keep this far from a no-fly zone (graph nodes)
    zone_check_m: float = 200.0      # a detour segment must stay this far from a zone
    region_mode: str = "mass"        # belief region: "mass" (most particles) or "mean" (paper)


@dataclass
class Leg:
    kind: str                        # "pickup" (ends at the touchdown point) or "deliver" (hospital)
    points: np.ndarray               # [K, 3] waypoints, the last one the objective
    victim: int | None = None
    zone_id: int = -1
    capture_m: float = 30.0


@dataclass
class StraightLineGuide:
    world: object
    legs: list[Leg]
    config: StraightLineConfig = field(default_factory=StraightLineConfig)
    pomdp: HeliPOMDPConfig = field(default_factory=HeliPOMDPConfig)
    steering: SteeringParams = field(default_factory=SteeringParams)

    def __post_init__(self) -> None:
        if not self.legs:
            raise ValueError("StraightLineGuide needs at least one leg")
        self._tables: dict = {}

    # ----- construction -----------------------------------------------------------------------
    @classmethod
    def plan(cls, world, position: np.ndarray, pending_victims: list[int], room: int,
             config: StraightLineConfig | None = None, pomdp: HeliPOMDPConfig | None = None,
             steering: SteeringParams | None = None) -> "StraightLineGuide":
        """Legs from `position` [>=3]: to the best pending victim's landing zone when there is room,
        then to the hospital; detoured around the active no-fly zones."""
        config = config or StraightLineConfig()
        pomdp = pomdp or HeliPOMDPConfig()
        steering = steering or SteeringParams()
        start = np.asarray(position, dtype=np.float64)[:3]
        h = world.hospital
        hospital = np.array([h.north, h.east, h.elevation + config.deliver_agl_m])
        legs: list[Leg] = []
        if room > 0 and pending_victims:
            best, best_len, best_leg = None, np.inf, None
            for v in pending_victims:
                leg = pickup_leg(world, v, start, steering)
                length = (np.hypot(*(leg.points[-1, :2] - start[:2])) + np.hypot(*(hospital[:2] - leg.points[-1, :2])))
                if length < best_len:
                    best, best_len, best_leg = v, length, leg
            legs.append(best_leg)
            legs.append(Leg("deliver", np.array([best_leg.points[-1], hospital])))
        else:
            legs.append(Leg("deliver", np.array([start, hospital])))
        legs = [detour_leg(world, leg, config) for leg in legs]
        return cls(world, legs, config, pomdp, steering)

    # ----- the MissionGuide protocol ------------------------------------------------------------
    @property
    def leg(self) -> Leg:
        return self.legs[0]

    def mission_action(self, particles: np.ndarray) -> MissionAction:
        leg = self.leg
        nav = self._table(leg, "navigate")
        region = belief_region(nav.sites, nav.metric_3d, particles, self.config.region_mode)
        objective = tuple(float(x) for x in leg.points[-1])
        if leg.kind == "pickup" and bool(nav.landing[region]):
            return MissionAction("pickup", objective, leg.victim, region, leg.zone_id)
        return MissionAction("move" if leg.kind == "pickup" else "deliver", objective, leg.victim, region,
                             leg.zone_id if leg.kind == "pickup" else -1)

    def table(self, action: MissionAction) -> GuideTable:
        return self._table(self.leg, "land" if action.kind == "pickup" else "navigate")

    def target_for(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._table(self.leg, "navigate").target_for(states)

    def leg_path(self, action: MissionAction, position: np.ndarray) -> np.ndarray:
        """The rest of the current leg: its waypoints after the first."""
        return self.leg.points[1:, :2].copy()

    def advance(self) -> None:
        """The current leg is done (the victim was picked up): fly the next one."""
        if len(self.legs) > 1:
            self.legs = self.legs[1:]

    # ----- tables -------------------------------------------------------------------------------
    def _table(self, leg: Leg, mode: str) -> GuideTable:
        key = (id(leg), mode)
        if key not in self._tables:
            self._tables[key] = build_leg_table(self.world, leg, mode, self.config, self.pomdp, self.steering)
        return self._tables[key]


def pickup_leg(world, victim: int, start: np.ndarray, steering: SteeringParams) -> Leg:
    site = world.victims[victim]
    zone = world.landing_zones.zone_for(site.north, site.east)
    tn, te = zone.touchdown_ne
    ground = float(world.terrain.surface(tn, te))
    touchdown = np.array([tn, te, ground + steering.final_clearance_m])
    capture = float(np.clip(0.6 * zone.inscribed_radius_m, 5.0, 40.0))
    return Leg("pickup", np.array([start, touchdown]), victim, int(zone.id), capture)


def _polyline_samples(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples [S, 3] every `spacing` along the horizontal polyline (altitude interpolated), and
    their arc lengths [S]."""
    seg = np.diff(points, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    total = cum[-1]
    s = np.linspace(0.0, total, max(int(np.ceil(total / spacing)) + 1, 2))
    out = np.column_stack([np.interp(s, cum, points[:, c]) for c in range(3)])
    return out, s


def build_leg_table(world, leg: Leg, mode: str, config: StraightLineConfig, pomdp: HeliPOMDPConfig,
                    steering: SteeringParams) -> GuideTable:
    """mode "navigate": pursuit targets, landing sites near a pick-up's touchdown point;
    mode "land": every site steers to the touchdown point (the landing POMDP)."""
    v = world.model.vehicle
    samples, arc = _polyline_samples(leg.points, config.sample_m)
    total = arc[-1]
    # Required altitude at each sample: the leg's altitude, or the highest surface within the
    # lookahead window ahead plus the cruise clearance (what the controller will climb to).
    ground = world.terrain.surface(samples[:, 0], samples[:, 1])
    window = max(int(np.ceil(steering.lookahead_m / config.sample_m)), 1)
    ahead = np.array([ground[i:i + window + 1].max() for i in range(ground.shape[0])])
    required = np.maximum(samples[:, 2], ahead + steering.cruise_clearance_m)
    if leg.kind == "pickup":
        required[-1] = samples[-1, 2]
    ds = np.diff(arc)
    dz = np.abs(np.diff(required))
    seg_steps = np.maximum(ds / (steering.cruise_speed_mps * v.dt_s), dz / (v.climb_rate * v.dt_s))
    ctg = np.concatenate([np.cumsum(seg_steps[::-1])[::-1], [0.0]])
    sites = np.column_stack([samples[:, :2], required])
    objective = leg.points[-1]
    pursuit = np.minimum(arc + config.pursuit_m, total)
    targets = np.column_stack([np.interp(pursuit, arc, samples[:, c]) for c in range(3)])
    landing = np.zeros(samples.shape[0], dtype=bool)
    rewards = pomdp.rewards
    if leg.kind == "pickup":
        ctg = ctg + pomdp.landing_steps
        near = np.hypot(samples[:, 0] - objective[0], samples[:, 1] - objective[1]) <= config.pickup_radius_m
        if mode == "land":
            near[:] = True
        landing = near
        targets[near] = objective
        final = rewards.land_success
        # The touchdown point is `final_clearance_m` above the zone; land needs <= land_max_agl_m.
        top = objective[2] - steering.final_clearance_m + pomdp.land_max_agl_m
    else:
        final = rewards.goal
        top = goal_entry_top(world, pomdp)
    return GuideTable(sites, targets, landing, ctg, metric_3d=False, final_reward=final,
                      landing_zone_id=leg.zone_id if leg.kind == "pickup" else -1, capture_m=leg.capture_m,
                      final_top_m=float(top))


def goal_entry_top(world, pomdp: HeliPOMDPConfig) -> float:
    """How high the goal sphere (radius r around the hospital's ground point) is entered at most:
    r / sqrt(2) above the hospital, i.e. on its 45-degree line -- higher, the entry point lies
    almost over the hospital and the approach must still descend."""
    return float(world.hospital.elevation + pomdp.goal_radius_m / np.sqrt(2.0))


def detour_leg(world, leg: Leg, config: StraightLineConfig) -> Leg:
    """The leg with waypoints inserted so that no segment passes within `zone_check_m` of an active
    no-fly zone: shortest path over a visibility graph of points `zone_ring_m` around the zones."""
    zones = world.zones.active_zones()
    if not zones:
        return leg
    blocked = shapely.union_all([z.shape().buffer(config.zone_check_m) for z in zones])
    points = [leg.points[0]]
    for a, b in zip(leg.points[:-1], leg.points[1:]):
        points.extend(_route(a, b, blocked, zones, config)[1:])
    return Leg(leg.kind, np.array(points), leg.victim, leg.zone_id, leg.capture_m)


def _route(a: np.ndarray, b: np.ndarray, blocked, zones, config: StraightLineConfig) -> list[np.ndarray]:
    if not LineString([a[:2], b[:2]]).intersects(blocked):
        return [a, b]
    ring = shapely.union_all([z.shape().buffer(config.zone_ring_m, quad_segs=4) for z in zones])
    nodes = [a[:2], b[:2]]
    for poly in getattr(ring, "geoms", [ring]):
        nodes.extend(np.asarray(poly.exterior.coords)[:-1])
    nodes = np.array(nodes)
    # An end point inside the check buffer (the aircraft close to a zone) must still be able to leave
    # it: then only the zones themselves block.
    obstacle = blocked
    if any(blocked.contains(Point(p[:2])) for p in (a, b)):
        obstacle = shapely.union_all([z.shape() for z in zones])
    k = nodes.shape[0]
    rows, cols, weights = [], [], []
    for i in range(k):
        for j in range(i + 1, k):
            seg = LineString([nodes[i], nodes[j]])
            if seg.intersection(obstacle).length > 1e-6:  # touching the outline is allowed
                continue
            rows += [i, j]
            cols += [j, i]
            weights += [float(seg.length)] * 2
    graph = csr_matrix((weights, (rows, cols)), shape=(k, k))
    dist, pred = dijkstra(graph, indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        raise UserError("no detour around the active no-fly zones joins this leg (zones block it completely)")
    path = [1]
    while path[-1] != 0:
        path.append(int(pred[path[-1]]))
    path = path[::-1]
    out = [a]
    total = dist[1]
    for idx in path[1:-1]:
        frac = dist[idx] / total if total > 0 else 0.0
        out.append(np.array([nodes[idx, 0], nodes[idx, 1], a[2] + frac * (b[2] - a[2])]))
    out.append(b)
    return out


class StraightLineMission:
    """The straight-line guide as a `MissionGuide` with events: every event re-plans the legs from the
    belief's mean for the mission status (pending victims, room left)."""

    def __init__(self, world, status, config: StraightLineConfig | None = None, pomdp: HeliPOMDPConfig | None = None,
                 steering: SteeringParams | None = None, particles: np.ndarray | None = None) -> None:
        self.world, self.status = world, status
        self.config = config or StraightLineConfig()
        self.pomdp = pomdp or HeliPOMDPConfig()
        self.steering = steering or SteeringParams()
        self.replan(world.start_state[None, :] if particles is None else particles)

    def replan(self, particles: np.ndarray) -> None:
        room = self.status.capacity - len(self.status.on_board)
        self.guide = StraightLineGuide.plan(self.world, particles[:, :3].mean(axis=0), self.status.pending(), room,
                                            self.config, self.pomdp, self.steering)

    def mission_action(self, particles: np.ndarray) -> MissionAction:
        return self.guide.mission_action(particles)

    def table(self, action: MissionAction) -> GuideTable:
        return self.guide.table(action)

    def target_for(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.guide.target_for(states)

    def leg_path(self, action: MissionAction, position: np.ndarray) -> np.ndarray:
        return self.guide.leg_path(action, position)

    def on_zones(self, zones: list, particles: np.ndarray) -> None:
        self.replan(particles)

    def on_victim(self, victim: int, particles: np.ndarray) -> None:
        self.replan(particles)

    def on_pickup(self, victim: int, particles: np.ndarray) -> None:
        self.replan(particles)

    def on_ceiling(self, ceiling_m: float, particles: np.ndarray) -> None:
        """Nothing to re-plan: the legs' altitudes come from the terrain alone; the new ceiling reaches
        the POMDPs through the state's ceiling column (the above-ceiling penalty), set by the caller."""
