"""A scenario made concrete: terrain, obstacles and no-fly zones in the local frame, the helicopter
model, the start state, the hospital and victims -- everything the planners and the SITL share.

`load_world(scenario, terrain=...)` also runs the checks that need the terrain: a start inside the
terrain, a victim at sea, an obstacle off the terrain.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from scenarios.collision import CollisionWorld, Hit
from scenarios.default_terrain import default_terrain
from scenarios.errors import UserError
from scenarios.geodesy import LocalFrame
from scenarios.helicopter import HelicopterModel, make_state
from scenarios.no_fly import NoFlyZone, ZoneSet
from scenarios.obstacles import Box, Capsule, Cylinder, ObstacleSet
from scenarios.scenario import NoFlyZoneSpec, ObstacleSpec, Scenario, load_scenario
from scenarios.terrain import Terrain
from scenarios.terrain_sources import load_terrain_file

TERRAIN_ENV = "SM2P_TERRAIN"


@dataclass(frozen=True)
class Site:
    """A named point of the mission in both frames."""

    name: str
    lat: float
    lon: float
    north: float
    east: float
    elevation: float
    announced_step: int = 0


@dataclass
class World:
    scenario: Scenario
    frame: LocalFrame
    terrain: Terrain
    obstacles: ObstacleSet
    zones: ZoneSet
    model: HelicopterModel
    start_state: np.ndarray
    hospital: Site
    victims: tuple[Site, ...]
    declared_zones: dict[str, NoFlyZone] = field(default_factory=dict)

    @cached_property
    def collision(self) -> CollisionWorld:
        return CollisionWorld(self.terrain, self.obstacles, self.zones, self.model.vehicle.radius_m)

    @cached_property
    def landing_zones(self):
        from scenarios.landing_zones import landing_zones

        return landing_zones(*self.terrain.mesh_arrays())   # no trimesh import: its arrays are enough

    def site_to_local(self, lat: float, lon: float) -> tuple[float, float]:
        n, e = self.frame.to_local(lat, lon)
        return float(n), float(e)


def choose_terrain_source(scenario: Scenario, flag: str | None) -> str:
    """--terrain FLAG beats $SM2P_TERRAIN beats the scenario's terrain.source."""
    if flag:
        return flag
    env = os.environ.get(TERRAIN_ENV)
    if env:
        return env
    src = scenario.terrain.source
    if src != "embedded" and scenario.path and not Path(src).is_absolute() and Path(scenario.path).exists():
        return str(Path(scenario.path).parent / src)
    return src


def build_terrain(scenario: Scenario, source: str) -> Terrain:
    frame = LocalFrame.for_bounds(scenario.map.bounds())
    if source == "embedded":
        return default_terrain(frame, scenario.map.bounds(), seed=scenario.terrain.seed)
    return load_terrain_file(source, frame, scenario.map.bounds())


def _obstacles(spec: ObstacleSpec, frame: LocalFrame, terrain: Terrain) -> list:
    if spec.kind == "power_line":
        lat = np.linspace(spec.start[0], spec.end[0], spec.pylons)
        lon = np.linspace(spec.start[1], spec.end[1], spec.pylons)
        n, e = frame.to_local(lat, lon)
        ground = terrain.surface(n, e)
        tops = ground + spec.height_m
        parts: list = [Cylinder(f"{spec.name} pylon {k + 1}", float(n[k]), float(e[k]), float(ground[k]) - 5.0,
                                float(tops[k]), spec.radius_m) for k in range(spec.pylons)]
        # The wire hangs a little below the pylon tops; modelled straight, as a capsule per span.
        parts += [Capsule(f"{spec.name} span {k + 1}", (float(n[k]), float(e[k]), float(tops[k]) - 1.0),
                          (float(n[k + 1]), float(e[k + 1]), float(tops[k + 1]) - 1.0), spec.wire_radius_m)
                  for k in range(spec.pylons - 1)]
        return parts
    n, e = (float(x) for x in frame.to_local(spec.lat, spec.lon))
    ground = float(terrain.surface(n, e))
    base = ground - 5.0  # founded below the surface so no gap appears where the ground slopes
    if spec.kind in ("mast", "tree"):
        return [Cylinder(spec.name, n, e, base, ground + spec.height_m, spec.radius_m)]
    return [Box(spec.name, n, e, base, ground + spec.height_m, spec.length_m, spec.width_m,
                float(np.radians(spec.heading_deg)))]


def zone_from_spec(spec: NoFlyZoneSpec, frame: LocalFrame) -> NoFlyZone:
    if spec.kind == "circle":
        n, e = frame.to_local(spec.lat, spec.lon)
        return NoFlyZone(spec.name, spec.floor_m, spec.ceiling_m, centre=(float(n), float(e)), radius=spec.radius_m)
    lat = np.array([p[0] for p in spec.points])
    lon = np.array([p[1] for p in spec.points])
    n, e = frame.to_local(lat, lon)
    return NoFlyZone(spec.name, spec.floor_m, spec.ceiling_m, outline=tuple(zip(n.tolist(), e.tolist())))


def load_world(scenario: Scenario | str, terrain: str | None = None, terrain_obj: Terrain | None = None) -> World:
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    s = scenario
    frame = LocalFrame.for_bounds(s.map.bounds())
    ter = terrain_obj or build_terrain(s, choose_terrain_source(s, terrain))
    parts = [p for spec in s.obstacles for p in _obstacles(spec, frame, ter)]
    obstacles = ObstacleSet.build(parts)
    zones = ZoneSet()
    declared = {}
    for spec in s.no_fly_zones:
        z = zone_from_spec(spec, frame)
        declared[spec.name] = z
        zones.add(z, active=spec.active_from_step == 0)
    model = HelicopterModel(s.vehicle, s.noise)

    def site(name, lat, lon, step=0) -> Site:
        n, e = frame.to_local(lat, lon)
        return Site(name, lat, lon, float(n), float(e), float(ter.elevation(n, e)), step)

    hospital = site(s.hospital.name, s.hospital.lat, s.hospital.lon)
    victims = tuple(site(v.name, v.lat, v.lon, v.announced_step) for v in s.victims)
    sn, se = frame.to_local(s.start.lat, s.start.lon)
    start = make_state(float(sn), float(se), s.start.alt_m, np.radians(s.start.heading_deg), s.start.speed_mps,
                       s.fuel.full_kg, s.weather.ceiling_m)
    world = World(s, frame, ter, obstacles, zones, model, start, hospital, victims, declared)
    _validate_against_terrain(world)
    return world


def _validate_against_terrain(w: World) -> None:
    f = w.scenario.label
    # The batch check is exact enough for a start point and avoids building the fcl terrain BVH here.
    hit = Hit(int(w.collision.check_batch(w.start_state[None, :])[0]))
    if hit != Hit.FREE:
        ground = float(w.terrain.surface(w.start_state[0], w.start_state[1]))
        what = {Hit.TERRAIN: "terrain", Hit.OBSTACLE: "an obstacle", Hit.NO_FLY_ZONE: "a no-fly zone"}[hit]
        raise UserError(f"{f}: start.alt_m: the start ({w.scenario.start.alt_m} m MSL) is inside {what} "
                        f"(surface {ground:.0f} m; collision radius {w.model.vehicle.radius_m} m)")
    for i, v in enumerate(w.victims):
        if v.elevation <= 0.0:
            raise UserError(f"{f}: victims[{i}] ({v.name}): ({v.lat}, {v.lon}) is at sea on terrain {w.terrain.source}")
    if not bool(w.terrain.contains(w.start_state[0], w.start_state[1])):
        raise UserError(f"{f}: start: outside the terrain's extent")
