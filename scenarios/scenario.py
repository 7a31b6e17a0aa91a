"""Scenario files (TOML): what a mission is, as data. A user adds a scenario without writing Python.

`load_scenario("1")` reads the shipped `scenarios/data/scenario1.toml`; any other value is a path.
Structural problems (unknown keys, wrong types, points off the map, bad events) are caught here; the
checks that need the terrain (start inside terrain, a victim at sea) are in `scenarios.world`.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

from scenarios.errors import UserError
from scenarios.geodesy import CAP_CORSE, MapBounds
from scenarios.helicopter import NoiseParams, VehicleParams
from scenarios.schema import read_table

SHIPPED = {"1": "scenario1.toml", "2": "scenario2.toml", "3": "scenario3.toml"}


@dataclass(frozen=True)
class MapSpec:
    south: float = CAP_CORSE.south
    north: float = CAP_CORSE.north
    west: float = CAP_CORSE.west
    east: float = CAP_CORSE.east

    def bounds(self) -> MapBounds:
        return MapBounds(self.south, self.north, self.west, self.east)

    def __post_init__(self) -> None:
        if not (self.south < self.north and self.west < self.east):
            raise ValueError("south < north and west < east are required")


@dataclass(frozen=True)
class TerrainSpec:
    source: str = "embedded"   # "embedded", or a path (relative to the scenario file) to .obj or .hgt
    seed: int = 7              # the embedded relief's seed


@dataclass(frozen=True)
class StartSpec:
    lat: float
    lon: float
    alt_m: float               # metres above mean sea level
    heading_deg: float = 0.0
    speed_mps: float = 0.0
    patients_on_board: int = 1


@dataclass(frozen=True)
class HospitalSpec:
    lat: float
    lon: float
    name: str = "hospital"
    goal_radius_m: float = 1000.0


@dataclass(frozen=True)
class VictimSpec:
    name: str
    lat: float
    lon: float
    announced_step: int = 0    # mission control reports the victim at this step (0 = known at start)


@dataclass(frozen=True)
class CeilingReport:
    step: int
    ceiling_m: float


@dataclass(frozen=True)
class WeatherSpec:
    ceiling_m: float = 800.0
    levels_m: tuple[float, ...] = (600.0, 700.0, 800.0, 900.0)
    reports: tuple[CeilingReport, ...] = ()


@dataclass(frozen=True)
class FuelSpec:
    full_kg: float = 100.0     # the tank at start
    level_kg: float = 1.0      # the mission SSP's fuel discretisation (consumption rounded up to levels)


@dataclass(frozen=True)
class ObstacleSpec:
    """kind: power_line (from/to, height_m = pylon height), mast, tree (lat/lon, height_m, radius_m),
    building (lat/lon, length_m, width_m, height_m, heading_deg). Heights are above the ground."""

    kind: str
    name: str
    lat: float | None = None
    lon: float | None = None
    start: tuple[float, float] | None = None   # power line: [lat, lon] of its first pylon
    end: tuple[float, float] | None = None     # ... and of its last pylon
    height_m: float = 30.0
    radius_m: float = 2.0
    length_m: float = 20.0
    width_m: float = 10.0
    heading_deg: float = 0.0
    wire_radius_m: float = 0.5
    pylons: int = 2

    def __post_init__(self) -> None:
        if self.kind not in ("power_line", "mast", "tree", "building"):
            raise ValueError(f"obstacle {self.name!r}: kind must be power_line, mast, tree or building")
        if self.kind == "power_line":
            if self.start is None or self.end is None:
                raise ValueError(f"obstacle {self.name!r}: a power_line needs start and end [lat, lon]")
            if self.pylons < 2:
                raise ValueError(f"obstacle {self.name!r}: a power_line needs at least 2 pylons")
        elif self.lat is None or self.lon is None:
            raise ValueError(f"obstacle {self.name!r}: needs lat and lon")
        if min(self.height_m, self.radius_m, self.length_m, self.width_m, self.wire_radius_m) <= 0:
            raise ValueError(f"obstacle {self.name!r}: sizes must be positive")


@dataclass(frozen=True)
class NoFlyZoneSpec:
    """A circle (lat, lon, radius_m) or a polygon (points = [[lat, lon], ...]), between floor_m and
    ceiling_m (MSL), active from `active_from_step` (0 = from the start)."""

    name: str
    kind: str = "circle"
    lat: float | None = None
    lon: float | None = None
    radius_m: float | None = None
    points: tuple[tuple[float, float], ...] = ()
    floor_m: float = -1000.0
    ceiling_m: float = 10000.0
    active_from_step: int = 0

    def __post_init__(self) -> None:
        if self.kind == "circle":
            if self.lat is None or self.lon is None or not self.radius_m or self.radius_m <= 0:
                raise ValueError(f"no-fly zone {self.name!r}: a circle needs lat, lon and a positive radius_m")
        elif self.kind == "polygon":
            if len(self.points) < 3:
                raise ValueError(f"no-fly zone {self.name!r}: a polygon needs at least 3 points")
        else:
            raise ValueError(f"no-fly zone {self.name!r}: kind must be circle or polygon")
        if self.floor_m >= self.ceiling_m:
            raise ValueError(f"no-fly zone {self.name!r}: floor_m must be below ceiling_m")


@dataclass(frozen=True)
class EventSpec:
    """A scenario event played by mission control at `step`.

    kind = "no_fly_zone": a zone appears. With placement = "block_current_leg" mission control puts a
    circle of `radius_m` across the aircraft's current mission leg (the paper's scenario 2);
    with placement = "declared" it activates the declared zone `zone`.
    kind = "remove_mission_edge": the paper's protocol for scenario 2 -- the roadmap edge between the
    aircraft's region and the target of its current move is removed from the mission planner's graph
    (no physical zone). It is a planner-side event: the model's closed loop (`sm2p plan`) plays it;
    mission control over MAVLink cannot name a companion's roadmap edge and logs it as not played.
    """

    step: int
    kind: str
    placement: str = "declared"
    zone: str | None = None
    radius_m: float = 500.0
    floor_m: float = -1000.0
    ceiling_m: float = 10000.0

    def __post_init__(self) -> None:
        if self.step < 0:
            raise ValueError("event step must be >= 0")
        if self.kind not in ("no_fly_zone", "remove_mission_edge"):
            raise ValueError(f"event kind {self.kind!r} unknown: no_fly_zone or remove_mission_edge (victims are "
                             "announced by victims.announced_step, ceiling changes by weather.reports)")
        if self.kind == "remove_mission_edge":
            return
        if self.placement not in ("declared", "block_current_leg"):
            raise ValueError("event placement must be declared or block_current_leg")
        if self.placement == "declared" and not self.zone:
            raise ValueError("a declared no_fly_zone event needs zone = <name of a no_fly_zones entry>")


@dataclass(frozen=True)
class Scenario:
    name: str
    start: StartSpec
    hospital: HospitalSpec
    victims: tuple[VictimSpec, ...] = ()
    description: str = ""
    seed: int = 0
    max_steps: int = 400
    map: MapSpec = field(default_factory=MapSpec)
    terrain: TerrainSpec = field(default_factory=TerrainSpec)
    weather: WeatherSpec = field(default_factory=WeatherSpec)
    fuel: FuelSpec = field(default_factory=FuelSpec)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    obstacles: tuple[ObstacleSpec, ...] = ()
    no_fly_zones: tuple[NoFlyZoneSpec, ...] = ()
    events: tuple[EventSpec, ...] = ()
    path: str = ""             # where it was read from (set by the loader)

    @property
    def label(self) -> str:
        return self.path or self.name


def _resolve_path(name_or_path: str) -> tuple[str, str]:
    """(display name, TOML text) for '1'|'2'|'3' or a path."""
    if name_or_path in SHIPPED:
        res = resources.files("scenarios") / "data" / SHIPPED[name_or_path]
        return SHIPPED[name_or_path], res.read_text(encoding="utf-8")
    p = Path(name_or_path)
    if not p.exists():
        raise UserError(f"{p}: scenario file not found (use 1, 2, 3 or a path to a .toml file)")
    try:
        return str(p), p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{p}: cannot read scenario file ({exc.__class__.__name__})") from None


def parse_scenario(text: str, label: str) -> Scenario:
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{label}: not valid TOML ({exc})") from None
    if "path" in table:  # set by the loader, not by the file
        raise UserError(f"{label}: path: unknown key")
    scenario = replace(read_table(Scenario, table, "", label), path=label)
    validate_structure(scenario)
    return scenario


def load_scenario(name_or_path: str) -> Scenario:
    label, text = _resolve_path(str(name_or_path))
    return parse_scenario(text, label)


def validate_structure(s: Scenario) -> None:
    """Checks that need only the file: points on the map, names unique, steps within the mission."""
    f = s.label
    bounds = s.map.bounds()

    def on_map(where: str, lat: float, lon: float) -> None:
        if not bool(bounds.contains(lat, lon)):
            raise UserError(f"{f}: {where}: ({lat}, {lon}) is off the map "
                            f"({bounds.south}..{bounds.north} N, {bounds.west}..{bounds.east} E)")

    on_map("start", s.start.lat, s.start.lon)
    on_map("hospital", s.hospital.lat, s.hospital.lon)
    for i, v in enumerate(s.victims):
        on_map(f"victims[{i}] ({v.name})", v.lat, v.lon)
        if not 0 <= v.announced_step < s.max_steps:
            raise UserError(f"{f}: victims[{i}].announced_step: must be within 0..max_steps-1")
    names = [v.name for v in s.victims]
    if len(set(names)) != len(names):
        raise UserError(f"{f}: victims: names must be unique")
    for i, o in enumerate(s.obstacles):
        pts = [(o.lat, o.lon)] if o.kind != "power_line" else [o.start, o.end]
        for p in pts:
            on_map(f"obstacles[{i}] ({o.name})", *p)
    zone_names = [z.name for z in s.no_fly_zones]
    if len(set(zone_names)) != len(zone_names):
        raise UserError(f"{f}: no_fly_zones: names must be unique")
    for i, z in enumerate(s.no_fly_zones):
        for p in ([(z.lat, z.lon)] if z.kind == "circle" else z.points):
            on_map(f"no_fly_zones[{i}] ({z.name})", *p)
    for i, e in enumerate(s.events):
        if e.step >= s.max_steps:
            raise UserError(f"{f}: events[{i}].step: beyond max_steps ({s.max_steps})")
        if e.kind == "no_fly_zone" and e.placement == "declared" and e.zone not in zone_names:
            raise UserError(f"{f}: events[{i}].zone: no no_fly_zones entry named {e.zone!r}")
    levels = s.weather.levels_m
    if list(levels) != sorted(levels) or len(levels) < 1:
        raise UserError(f"{f}: weather.levels_m: must be increasing")
    for i, c in enumerate((s.weather.ceiling_m, *(r.ceiling_m for r in s.weather.reports))):
        if c not in levels:
            raise UserError(f"{f}: weather: ceiling {c} m is not one of weather.levels_m {list(levels)}")
    if s.fuel.full_kg <= 0 or s.fuel.level_kg <= 0 or s.fuel.level_kg > s.fuel.full_kg:
        raise UserError(f"{f}: fuel: full_kg and level_kg must be positive, level_kg <= full_kg")
    if s.max_steps <= 0:
        raise UserError(f"{f}: max_steps: must be positive")
    if s.vehicle.dt_s <= 0 or s.vehicle.v_max <= 0 or s.vehicle.radius_m <= 0:
        raise UserError(f"{f}: vehicle: dt_s, v_max and radius_m must be positive")
    if min(s.noise.accel, s.noise.climb, s.noise.turn_deg) < 0 or min(
            s.noise.obs_horizontal_m, s.noise.obs_vertical_m, s.noise.obs_heading_deg) <= 0:
        raise UserError(f"{f}: noise: control sigmas must be >= 0 and observation sigmas > 0")
    if not 0 <= s.start.speed_mps <= s.vehicle.v_max:
        raise UserError(f"{f}: start.speed_mps: must be within 0..vehicle.v_max")
