"""The simulated truth: one helicopter flying eq. 2 in a scenario's world, and what ends its mission.

`Aircraft` has no I/O. Each 5 s step k it holds the true state s_k and the eq. 3 observation o_k drawn
once at the start of the step (every telemetry sample of the step shows o_k). `apply(action)` integrates
the step with the pilot's action and decides, in this order along the step's straight path (eq. 2 moves
the position along the heading held over the step, so the path is a segment):

- landing (action LAND): success over a landing zone with height above terrain <= 75 m and speed
  < 10 m/s: the aircraft sits on the zone (altitude = ground, speed 0) and takes the nearest waiting
  victim on board; it takes off with the next CLIMB. Otherwise the landing fails and the run ends.
- collision with terrain (sea included), an obstacle or an active no-fly zone anywhere on the segment:
  the compiled batch check screens samples every few metres, fcl/shapely (`check_exact`) decides;
- the hospital goal: the segment enters the sphere of the goal radius around the hospital point at its
  ground elevation, with the mission's goal conditions met (a victim picked up, or every announced
  victim attempted) -- before any collision on the same segment;
- fuel at or below zero; the scenario's step limit.

The reward is the paper's navigation reward (SPEC section 4), discounted with gamma = 0.98 from step 0:
-10 per step, -10 more when the state reached is above the cloud ceiling, +10,000 on entering the goal
area, -50,000 on a collision, a failed landing or entering a no-fly zone. A successful landing's
+10,000 belongs to the landing POMDP and is reported separately (`landing_bonus`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from scenarios.collision import Hit
from scenarios.fence import fence_zones
from scenarios.helicopter import ALT, CEILING, EAST, FUEL, NORTH, SPEED, YAW, Action
from scenarios.no_fly import NoFlyZone
from scenarios.world import World

GOAL_REWARD = 10_000.0
CRASH_REWARD = -50_000.0
STEP_REWARD = -10.0
ABOVE_CEILING_REWARD = -10.0
LANDING_BONUS = 10_000.0


@dataclass(frozen=True)
class TruthConfig:
    gamma: float = 0.98
    landing_max_height_m: float = 75.0     # SPEC 4: height above terrain at touch-down
    landing_max_speed_mps: float = 10.0    # SPEC 4: speed below this
    pickup_radius_m: float = 1000.0        # a landing this close to a waiting victim picks it up
    room_for_patients: int = 1             # paper: room for one more patient
    sweep_spacing_m: float = 5.0           # collision samples along a step's path
    terrain_band_m: float = 5.0            # batch/exact disagreement band re-checked exactly


@dataclass(frozen=True)
class Outcome:
    outcome: str          # "success" | "failure" | "interrupted"
    cause: str            # goal | terrain | obstacle | no_fly_zone | landing_failed | fuel | step_limit | signal
    detail: str
    step: int             # steps flown when the run ended


@dataclass
class RewardLedger:
    gamma: float = 0.98
    discounted: float = 0.0
    total: float = 0.0
    landing_bonus_discounted: float = 0.0
    components: dict = field(default_factory=lambda: {"step": 0.0, "above_ceiling": 0.0, "goal": 0.0,
                                                      "crash": 0.0})

    def add(self, step: int, kind: str, r: float) -> None:
        self.discounted += self.gamma ** step * r
        self.total += r
        self.components[kind] += r

    def to_dict(self) -> dict:
        return {"gamma": self.gamma, "discounted": self.discounted, "total": self.total,
                "components": dict(self.components),
                "landing_bonus_discounted": self.landing_bonus_discounted,
                "discounted_with_landing_bonus": self.discounted + self.landing_bonus_discounted}


def segment_sphere_entry(a: np.ndarray, b: np.ndarray, centre: np.ndarray, radius: float) -> float | None:
    """Smallest t in [0, 1] with |a + t (b - a) - centre| <= radius, or None."""
    d = b - a
    f = a - centre
    c = float(f @ f) - radius * radius
    if c <= 0.0:
        return 0.0
    qa = float(d @ d)
    qb = 2.0 * float(f @ d)
    disc = qb * qb - 4.0 * qa * c
    if qa == 0.0 or disc < 0.0:
        return None
    t = (-qb - math.sqrt(disc)) / (2.0 * qa)
    return t if 0.0 <= t <= 1.0 else None


class Aircraft:
    """The truth of one run. `rng_motion` draws eq. 2's control noise, `rng_sensor` eq. 3's."""

    def __init__(self, world: World, rng_motion: np.random.Generator, rng_sensor: np.random.Generator,
                 config: TruthConfig = TruthConfig()):
        self.world = world
        self.cfg = config
        self.rng_motion = rng_motion
        self.rng_sensor = rng_sensor
        s = world.scenario
        self.max_steps = s.max_steps
        self.state = world.start_state.copy()
        self.step = 0
        self.on_ground = False
        self.patients = s.start.patients_on_board
        self.picked_up: list[str] = []
        self.attempted: set[str] = set()
        self.announced: set[str] = set()
        self.ledger = RewardLedger(config.gamma)
        self.events: list[dict] = []
        self.outcome: Outcome | None = None
        self.last_action = int(Action.HOLD)
        self.fence_zones: list[NoFlyZone] = []
        self.declared_active: dict[str, NoFlyZone] = {}
        self.goal_centre = np.array([world.hospital.north, world.hospital.east, world.hospital.elevation])
        self.goal_radius = s.hospital.goal_radius_m
        self._zone_steps = self._declared_zone_schedule()
        self._sync_zones()
        self.observation = np.zeros(4)
        self.previous_observation = None
        self._begin_step()

    # -- schedule ------------------------------------------------------------------------------
    def _declared_zone_schedule(self) -> dict[int, list[str]]:
        """Declared zones switch on at their active_from_step and at "declared" events."""
        sched: dict[int, list[str]] = {}
        for spec in self.world.scenario.no_fly_zones:
            sched.setdefault(spec.active_from_step, []).append(spec.name)
        for ev in self.world.scenario.events:
            if ev.kind == "no_fly_zone" and ev.placement == "declared":
                sched.setdefault(ev.step, []).append(ev.zone)
        return sched

    def _sync_zones(self) -> None:
        self.world.zones.replace_all(list(self.declared_active.values()) + self.fence_zones)

    def event(self, kind: str, **data) -> None:
        self.events.append({"step": self.step, "t_s": self.step * self.world.model.vehicle.dt_s, "kind": kind,
                            **data})

    def _begin_step(self) -> None:
        k = self.step
        s = self.world.scenario
        for name in self._zone_steps.get(k, ()):
            if name not in self.declared_active:
                self.declared_active[name] = self.world.declared_zones[name]
                self._sync_zones()
                self.event("no_fly_zone_active", zone=name, source="scenario")
        for rep in s.weather.reports:
            if rep.step == k and rep.ceiling_m != self.state[CEILING]:
                self.event("ceiling_changed", ceiling_m=rep.ceiling_m, previous_m=float(self.state[CEILING]))
                self.state[CEILING] = rep.ceiling_m
        for v in self.world.victims:
            if v.announced_step == k:
                self.announced.add(v.name)
                if k > 0:
                    self.event("victim_announced", victim=v.name)
        self.previous_observation = self.observation.copy() if k > 0 else None
        self.observation = self.world.model.observe(self.state[None, :], self.rng_sensor)[0]

    # -- fences from the MAVLink fence protocol ------------------------------------------------
    def set_fence(self, shapes) -> None:
        """Exclusion areas uploaded to the autopilot become no-fly zones of the truth (all altitudes)."""
        zones = fence_zones(shapes, self.world.frame)
        self.fence_zones = zones
        self._sync_zones()
        self.event("fence_applied", zones=[z.name for z in zones])

    # -- mission state -------------------------------------------------------------------------
    @property
    def goal_conditions_met(self) -> bool:
        return bool(self.picked_up) or self.announced <= self.attempted

    @property
    def terminal(self) -> bool:
        return self.outcome is not None

    def _end(self, outcome: str, cause: str, detail: str) -> Outcome:
        self.outcome = Outcome(outcome, cause, detail, self.step)
        self.event("outcome", outcome=outcome, cause=cause, detail=detail)
        return self.outcome

    # -- one step ------------------------------------------------------------------------------
    def apply(self, action: int) -> Outcome | None:
        """Fly step k with `action`; returns the outcome when the run ends, else None (now at k + 1)."""
        if self.outcome is not None:
            raise RuntimeError("the run has ended")
        action = int(action)
        k = self.step
        s = self.state
        model = self.world.model
        burn = model.vehicle.fuel_per_step_kg
        self.last_action = action
        self.ledger.add(k, "step", STEP_REWARD)
        sweep = True
        if self.on_ground:
            if action == Action.CLIMB:
                nxt = model.step(s[None, :], action, self.rng_motion)[0]
                self.on_ground = False
                self.event("takeoff")
            else:
                nxt = s.copy()
                nxt[FUEL] -= burn
            sweep = False  # sitting on (or lifting vertically off) a landing zone
        elif action == Action.LAND:
            ok, why = self._landing_ok(s)
            if not ok:
                self.state = s.copy()
                self.ledger.add(k, "crash", CRASH_REWARD)
                self.step = k + 1
                return self._end("failure", "landing_failed", why)
            nxt = s.copy()
            nxt[ALT] = float(self.world.terrain.surface(s[NORTH], s[EAST]))
            nxt[SPEED] = 0.0
            nxt[FUEL] -= burn
            self.on_ground = True
            self._pick_up(s)
            sweep = False
        else:
            nxt = model.step(s[None, :], action, self.rng_motion)[0]
        if not self.on_ground and nxt[ALT] > nxt[CEILING]:
            self.ledger.add(k, "above_ceiling", ABOVE_CEILING_REWARD)
        t_goal = segment_sphere_entry(s[:3], nxt[:3], self.goal_centre, self.goal_radius) \
            if self.goal_conditions_met else None
        hit = self._sweep(s, nxt) if sweep else self._exact_end(nxt)
        self.state = nxt
        self.step = k + 1
        if t_goal is not None and (hit is None or t_goal <= hit[0]):
            self.ledger.add(k, "goal", GOAL_REWARD)
            return self._end("success", "goal", f"entered the goal area of {self.world.hospital.name}")
        if hit is not None:
            _, code, name = hit
            self.ledger.add(k, "crash", CRASH_REWARD)
            cause = {Hit.TERRAIN: "terrain", Hit.OBSTACLE: "obstacle", Hit.NO_FLY_ZONE: "no_fly_zone"}[code]
            return self._end("failure", cause, f"hit {name}" if cause != "no_fly_zone" else f"entered {name}")
        if nxt[FUEL] <= 0.0:
            return self._end("failure", "fuel", "out of fuel")
        if self.step >= self.max_steps:
            return self._end("failure", "step_limit", f"step limit {self.max_steps} reached")
        self._begin_step()
        return None

    def _landing_ok(self, s: np.ndarray) -> tuple[bool, str]:
        n, e = float(s[NORTH]), float(s[EAST])
        agl = float(s[ALT] - self.world.terrain.surface(n, e))
        over = bool(self.world.landing_zones.over_landing_zone(np.array([n]), np.array([e]))[0])
        if not over:
            return False, "landed outside every landing zone"
        if agl > self.cfg.landing_max_height_m:
            return False, f"landing attempted {agl:.0f} m above the terrain (max {self.cfg.landing_max_height_m:g})"
        if s[SPEED] >= self.cfg.landing_max_speed_mps:
            return False, f"landing attempted at {s[SPEED]:.1f} m/s (max {self.cfg.landing_max_speed_mps:g})"
        return True, ""

    def _pick_up(self, s: np.ndarray) -> None:
        lz = self.world.landing_zones
        n, e = float(s[NORTH]), float(s[EAST])
        zone_id = int(lz.zone_ids_at(np.array([n]), np.array([e]))[0])
        best, best_d = None, math.inf
        for v in self.world.victims:
            if v.name not in self.announced or v.name in self.picked_up:
                continue
            d = math.hypot(v.north - n, v.east - e)
            if (d <= self.cfg.pickup_radius_m or lz.zone_for(v.north, v.east).id == zone_id) and d < best_d:
                best, best_d = v, d
        if best is None:
            self.event("landed", zone=zone_id, victim=None)
            return
        self.attempted.add(best.name)
        if len(self.picked_up) >= self.cfg.room_for_patients:
            self.event("landed", zone=zone_id, victim=best.name, picked_up=False, reason="no room on board")
            return
        self.picked_up.append(best.name)
        self.patients += 1
        self.ledger.landing_bonus_discounted += self.cfg.gamma ** self.step * LANDING_BONUS
        self.event("landed", zone=zone_id, victim=best.name, picked_up=True, distance_m=round(best_d, 1))

    def _exact_end(self, nxt: np.ndarray):
        if self.on_ground:
            return None
        code, name = self.world.collision.check_exact(nxt)
        return None if code == Hit.FREE else (1.0, code, name)

    def _sweep(self, a: np.ndarray, b: np.ndarray):
        """First collision on the segment a -> b as (t, Hit, name), or None.

        Samples every `sweep_spacing_m`; the compiled distance kernels (the same geometry as fcl, the
        terrain as its raster) screen them, and `check_exact` (fcl mesh, fcl obstacles, shapely zones)
        decides every sample that comes within `terrain_band_m` of contact. Farther than that the two
        cannot disagree (the raster follows the mesh within 1 m), so a free sample is free.
        """
        coll = self.world.collision
        length = float(np.linalg.norm(b[:3] - a[:3]))
        m = max(1, int(math.ceil(length / self.cfg.sweep_spacing_m)))
        t = np.arange(1, m + 1) / m
        pts = a[:3] + t[:, None] * (b[:3] - a[:3])
        near_m = coll.radius_m + self.cfg.terrain_band_m
        near = coll.terrain_clearance(pts) < near_m
        if len(coll.obstacles):
            near |= coll.obstacles.distances(pts, near_m) < near_m
        if self.world.zones.active_zones():
            near |= coll.zones.clearance(pts, margin=near_m) < near_m
        for i in np.flatnonzero(near):
            code, name = coll.check_exact(pts[i])
            if code != Hit.FREE:
                return float(t[i]), code, name
        return None

    # -- reporting -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        s = self.state
        lat, lon = self.world.frame.to_geodetic(s[NORTH], s[EAST])
        return {"north_m": float(s[NORTH]), "east_m": float(s[EAST]), "lat": float(lat), "lon": float(lon),
                "alt_m": float(s[ALT]), "heading_deg": float(np.degrees(s[YAW]) % 360.0), "speed_mps": float(s[SPEED]),
                "fuel_kg": float(s[FUEL]), "ceiling_m": float(s[CEILING]), "on_ground": self.on_ground}
