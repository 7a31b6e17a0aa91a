"""What the SM2P plans contain: victims, the hospital and no-fly zones as standard MAVLink plan items.

The contract between mission control (or any ground station) and the companion / SITL:
- Victims: mission plan (MAV_MISSION_TYPE_MISSION) items MAV_CMD_NAV_LAND ("land at location": the
  pick-up site), frame MAV_FRAME_GLOBAL, x/y = victim latitude/longitude (degE7), z = the ground
  elevation there (m MSL), param1..4 = 0, 0, 0, NaN (no abort altitude, no precision landing, any yaw).
  Items with other commands (e.g. the home waypoint a ground station adds as item 0) are not victims.
  A new victim is announced by uploading the whole list again with the new one appended: earlier
  victims keep their seq.
- Hospital: rally plan (MAV_MISSION_TYPE_RALLY) item MAV_CMD_NAV_RALLY_POINT, frame MAV_FRAME_GLOBAL,
  x/y = hospital latitude/longitude, z = its ground elevation (m MSL). The goal area is the sphere of
  the scenario's radius (1,000 m) around that point.
- No-fly zones: fence plan (MAV_MISSION_TYPE_FENCE) exclusion items: MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
  (param1 = radius m, x/y = centre) and MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION (param1 = vertex
  count, x/y = vertex; the vertices of a polygon consecutive). MAVLink fence items carry no altitude
  limits: a zone received this way spans all altitudes. Inclusion fences and the return point are
  accepted and kept but are not no-fly zones. A fence upload replaces the whole fence.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from companion.mavlink.mission_protocol import (ACCEPTED, FENCE, GLOBAL_FRAMES, MISSION, RALLY, UNSUPPORTED, PlanItem,
                                           renumber)
from companion.mavlink.enums import (MAV_CMD_NAV_LAND, MAV_CMD_NAV_RALLY_POINT, MAV_FRAME_GLOBAL,
                                     MAV_MISSION_INVALID_PARAM1, MAV_MISSION_UNSUPPORTED_FRAME)

FENCE_RETURN_POINT = 5000
FENCE_POLYGON_INCLUSION = 5001
FENCE_POLYGON_EXCLUSION = 5002
FENCE_CIRCLE_INCLUSION = 5003
FENCE_CIRCLE_EXCLUSION = 5004
FENCE_COMMANDS = frozenset({FENCE_RETURN_POINT, FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION,
                            FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION})



def degE7(deg: float) -> int:
    return int(round(float(deg) * 1e7))


@dataclass(frozen=True)
class Victim:
    seq: int
    lat: float
    lon: float
    ground_alt_m: float
    number: int | None = None     # the victim's own number ("Victim #N") when the item carries one (param3)


def victim_label(v: Victim) -> str:
    """How the companion names a victim: as a ground station shows the mission plan -- the item's
    number (its seq, as MAVProxy's `wp list` numbers items) -- with the victim's own number when the
    upload carries one: "Victim #2 (item 0)", else "item 0"."""
    return f"Victim #{v.number} (item {v.seq})" if v.number is not None else f"item {v.seq}"


def victim_number(name: str, index: int) -> int:
    """The number a victim's name carries ("Victim #3" -> 3), else its 1-based place in the list."""
    m = re.search(r"#\s*(\d+)\s*$", name or "")
    return int(m.group(1)) if m else index + 1


@dataclass(frozen=True)
class FenceShape:
    """A fence area in geodetic coordinates: a circle (one point + radius) or a polygon."""

    kind: str                                  # "circle" or "polygon"
    exclusion: bool
    points: tuple[tuple[float, float], ...]    # (lat, lon) degrees
    radius_m: float = 0.0


# -- encoding ---------------------------------------------------------------------------------------

def victim_items(victims) -> tuple[PlanItem, ...]:
    """victims: iterable of (lat, lon, ground_alt_m) or (lat, lon, ground_alt_m, number): the victim's
    number goes in param3 of its NAV_LAND item (a parameter common.xml leaves empty for NAV_LAND, which
    ground stations show and autopilots ignore), so that the companion names it as mission control does."""
    items = []
    for v in victims:
        lat, lon, alt = v[:3]
        number = float(v[3]) if len(v) > 3 and v[3] is not None else 0.0
        items.append(PlanItem(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_LAND, 0.0, 0.0, number, math.nan, degE7(lat),
                              degE7(lon), float(alt)))
    return renumber(items, MISSION)


def rally_items(points) -> tuple[PlanItem, ...]:
    """points: iterable of (lat, lon, ground_alt_m)."""
    return renumber([PlanItem(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_RALLY_POINT, x=degE7(lat), y=degE7(lon), z=float(alt))
                     for lat, lon, alt in points], RALLY)


def fence_items(shapes) -> tuple[PlanItem, ...]:
    items = []
    for s in shapes:
        if s.kind == "circle":
            cmd = FENCE_CIRCLE_EXCLUSION if s.exclusion else FENCE_CIRCLE_INCLUSION
            lat, lon = s.points[0]
            items.append(PlanItem(0, MAV_FRAME_GLOBAL, cmd, float(s.radius_m), x=degE7(lat), y=degE7(lon)))
        else:
            cmd = FENCE_POLYGON_EXCLUSION if s.exclusion else FENCE_POLYGON_INCLUSION
            items += [PlanItem(0, MAV_FRAME_GLOBAL, cmd, float(len(s.points)), x=degE7(lat), y=degE7(lon))
                      for lat, lon in s.points]
    return renumber(items, FENCE)


# -- decoding and validation ------------------------------------------------------------------------

class PlanError(ValueError):
    def __init__(self, result: int, message: str):
        super().__init__(message)
        self.result = result


def decode_fence(items) -> list[FenceShape]:
    """The fence areas of a fence plan (the return point is skipped); PlanError if malformed."""
    shapes: list[FenceShape] = []
    k = 0
    items = list(items)
    while k < len(items):
        it = items[k]
        if it.command not in FENCE_COMMANDS:
            raise PlanError(UNSUPPORTED, f"fence item {it.seq}: command {it.command} is not a fence item")
        if it.frame not in GLOBAL_FRAMES:
            raise PlanError(MAV_MISSION_UNSUPPORTED_FRAME, f"fence item {it.seq}: frame {it.frame} is not global")
        if it.command == FENCE_RETURN_POINT:
            k += 1
        elif it.command in (FENCE_CIRCLE_EXCLUSION, FENCE_CIRCLE_INCLUSION):
            if not it.param1 > 0:
                raise PlanError(MAV_MISSION_INVALID_PARAM1, f"fence item {it.seq}: circle radius must be > 0")
            shapes.append(FenceShape("circle", it.command == FENCE_CIRCLE_EXCLUSION, ((it.lat, it.lon),),
                                     float(it.param1)))
            k += 1
        else:
            n = int(it.param1)
            run = items[k:k + n]
            if n < 3 or len(run) < n or any(v.command != it.command or int(v.param1) != n for v in run):
                raise PlanError(MAV_MISSION_INVALID_PARAM1,
                                f"fence item {it.seq}: polygon of {it.param1:g} vertices is not {max(n, 3)} "
                                "consecutive vertices with that count")
            shapes.append(FenceShape("polygon", it.command == FENCE_POLYGON_EXCLUSION,
                                     tuple((v.lat, v.lon) for v in run)))
            k += n
    return shapes


def validate_fence(items) -> int:
    try:
        decode_fence(items)
    except PlanError as exc:
        return exc.result
    return ACCEPTED


def decode_victims(items) -> list[Victim]:
    """The NAV_LAND items of a mission plan in global frames (others, e.g. a home waypoint, skipped)."""
    return [Victim(it.seq, it.lat, it.lon, it.z, _carried_number(it.param3)) for it in items
            if it.command == MAV_CMD_NAV_LAND and it.frame in GLOBAL_FRAMES]


def _carried_number(p3: float) -> int | None:
    """A victim number in NAV_LAND's param3: a positive whole number below 65536 (anything else: none)."""
    if math.isfinite(p3) and p3 >= 1.0 and p3 == int(p3) and p3 < 65536:
        return int(p3)
    return None


def decode_rally(items) -> list[tuple[float, float, float]]:
    return [(it.lat, it.lon, it.z) for it in items if it.command == MAV_CMD_NAV_RALLY_POINT
            and it.frame in GLOBAL_FRAMES]


def validate_plan(mission_type: int, items) -> int:
    """A validator for PlanReceiver: fences must decode; missions and rally points are kept as sent."""
    if mission_type == FENCE:
        return validate_fence(items)
    if mission_type in (MISSION, RALLY):
        return ACCEPTED
    return UNSUPPORTED


# -- plan files a ground station loads by hand ------------------------------------------------------

def write_qgc_wpl(path, items) -> None:
    """Write a plan as a "QGC WPL 110" text file: what MAVProxy's `wp load`, `fence load` and
    `rally load` (and QGroundControl / Mission Planner) read. Latitude/longitude in degrees with 7
    decimals (the degE7 resolution), so loading it back gives the same MISSION_ITEM_INT values."""
    lines = ["QGC WPL 110"]
    for it in items:
        x = f"{it.lat:.7f}" if it.frame in GLOBAL_FRAMES else f"{it.x * 1e-4:.4f}"
        y = f"{it.lon:.7f}" if it.frame in GLOBAL_FRAMES else f"{it.y * 1e-4:.4f}"
        params = "\t".join(f"{p:.6f}" if math.isfinite(p) else "nan" for p in (it.param1, it.param2, it.param3,
                                                                                  it.param4))
        lines.append(f"{it.seq}\t{it.current}\t{it.frame}\t{it.command}\t{params}\t{x}\t{y}\t{it.z:.3f}\t"
                     f"{it.autocontinue}")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")


def read_qgc_wpl(path, mission_type: int) -> tuple[PlanItem, ...]:
    with open(path, encoding="utf-8") as fh:
        if fh.readline().strip() != "QGC WPL 110":
            raise PlanError(UNSUPPORTED, f"{path}: not a QGC WPL 110 file")
        items = []
        for line in fh:
            a = line.split()
            if not a or line.startswith("#"):
                continue
            frame = int(a[2])
            scale = 1e7 if frame in GLOBAL_FRAMES else 1e4
            items.append(PlanItem(int(a[0]), frame, int(a[3]), *(float(v) for v in a[4:8]),
                                  x=int(round(float(a[8]) * scale)), y=int(round(float(a[9]) * scale)),
                                  z=float(a[10]), current=int(a[1]), autocontinue=int(a[11])))
    return renumber(items, mission_type)
