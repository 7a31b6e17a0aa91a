"""No-fly zones: polygons or circles with altitude limits, switched on and off at run time.

A `ZoneSet` is the live list (mission control adds zones as MAVLink fences arrive; a scenario may
declare zones that switch on at a step). Its `version` increases on every change so planners can tell
their model changed. Violation means the helicopter's sphere reaches into the zone's prism.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from numba import njit
from shapely.geometry import Point, Polygon

from scenarios.jit import FASTMATH


@dataclass(frozen=True)
class NoFlyZone:
    """`outline` is [M, 2] (north, east) metres for a polygon; a circle has `centre` and `radius`."""

    name: str
    floor_m: float = -1e9     # MSL altitudes between which the zone applies
    ceiling_m: float = 1e9
    outline: tuple[tuple[float, float], ...] | None = None
    centre: tuple[float, float] | None = None
    radius: float | None = None

    def __post_init__(self) -> None:
        if (self.outline is None) == (self.centre is None):
            raise ValueError(f"no-fly zone {self.name!r}: give either an outline or a centre and radius")
        if self.outline is not None and len(self.outline) < 3:
            raise ValueError(f"no-fly zone {self.name!r}: a polygon needs at least 3 vertices")
        if self.centre is not None and not (self.radius and self.radius > 0):
            raise ValueError(f"no-fly zone {self.name!r}: a circle needs a positive radius")
        if self.floor_m >= self.ceiling_m:
            raise ValueError(f"no-fly zone {self.name!r}: floor must be below ceiling")

    @property
    def is_circle(self) -> bool:
        return self.centre is not None

    def shape(self):
        """Shapely geometry in (north, east) coordinates."""
        if self.is_circle:
            return Point(self.centre).buffer(self.radius, quad_segs=32)
        return Polygon(self.outline)

    def clearance(self, north: float, east: float, alt: float) -> float:
        """Exact distance from a point to the zone's prism (<= 0 inside), for the SITL's truth."""
        if self.is_circle:
            horizontal = float(np.hypot(north - self.centre[0], east - self.centre[1]) - self.radius)
        else:
            poly = Polygon(self.outline)
            p = Point(north, east)
            d = poly.exterior.distance(p)
            horizontal = -d if poly.contains(p) else d
        vertical = max(self.floor_m - alt, alt - self.ceiling_m)
        if horizontal <= 0 and vertical <= 0:
            return max(horizontal, vertical)
        return float(np.hypot(max(horizontal, 0.0), max(vertical, 0.0)))


@dataclass
class ZoneSet:
    zones: list[NoFlyZone] = field(default_factory=list)
    active: list[bool] = field(default_factory=list)
    version: int = 0
    _packed: tuple | None = field(default=None, repr=False)

    def add(self, zone: NoFlyZone, active: bool = True) -> None:
        if any(z.name == zone.name for z in self.zones):
            raise ValueError(f"no-fly zone {zone.name!r} exists already")
        self.zones.append(zone)
        self.active.append(active)
        self._changed()

    def set_active(self, name: str, active: bool) -> None:
        self.active[self._index(name)] = active
        self._changed()

    def replace_all(self, zones: list[NoFlyZone]) -> None:
        """A fence upload replaces the whole set (the MAVLink fence protocol's semantics)."""
        self.zones = list(zones)
        self.active = [True] * len(zones)
        self._changed()

    def active_zones(self) -> list[NoFlyZone]:
        return [z for z, a in zip(self.zones, self.active) if a]

    def _index(self, name: str) -> int:
        for k, z in enumerate(self.zones):
            if z.name == name:
                return k
        raise KeyError(name)

    def _changed(self) -> None:
        self.version += 1
        self._packed = None

    def packed(self):
        """Arrays for the compiled check: circles [C, 5] (n, e, r, floor, ceil); polygons as concatenated
        vertices with offsets and their [P, 2] floor/ceiling."""
        if self._packed is None:
            act = self.active_zones()
            circles = np.array([[*z.centre, z.radius, z.floor_m, z.ceiling_m] for z in act if z.is_circle],
                               dtype=float).reshape(-1, 5)
            polys = [z for z in act if not z.is_circle]
            verts = np.array([v for z in polys for v in z.outline], dtype=float).reshape(-1, 2)
            offsets = np.zeros(len(polys) + 1, dtype=np.int64)
            offsets[1:] = np.cumsum([len(z.outline) for z in polys])
            limits = np.array([[z.floor_m, z.ceiling_m] for z in polys], dtype=float).reshape(-1, 2)
            boxes = np.array([[*np.min(z.outline, axis=0), *np.max(z.outline, axis=0)] for z in polys],
                             dtype=float).reshape(-1, 4)
            self._packed = (circles, verts, offsets, limits, boxes)
        return self._packed

    def clearance(self, points: np.ndarray, margin: float = np.inf) -> np.ndarray:
        """Distance from each point [N, >=3] to the nearest active zone's prism (<= 0 inside; +inf if
        none). Beyond `margin` a polygon's distance is only bounded below (its bounding box), which is
        all a collision check needs and skips the edge loop for far particles."""
        circles, verts, offsets, limits, boxes = self.packed()
        return zone_clearance(np.ascontiguousarray(points[:, :3], dtype=np.float64), circles, verts, offsets, limits,
                              boxes, margin)

    def exact_clearance(self, north: float, east: float, alt: float) -> tuple[float, str | None]:
        best, name = np.inf, None
        for z in self.active_zones():
            d = z.clearance(north, east, alt)
            if d < best:
                best, name = d, z.name
        return best, name

    def union_shape(self):
        act = self.active_zones()
        return shapely.union_all([z.shape() for z in act]) if act else None


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _prism(horizontal, alt, floor, ceil):
    vertical = max(floor - alt, alt - ceil)
    if horizontal <= 0.0 and vertical <= 0.0:
        return max(horizontal, vertical)
    return np.hypot(max(horizontal, 0.0), max(vertical, 0.0))


@njit(cache=True, fastmath=FASTMATH, inline="always")
def zone_clearance_one(n, e, h, circles, verts, offsets, limits, boxes, margin):
    """Distance from one point to the nearest packed zone (negative inside); a polygon whose
    bounding box lies farther than `margin` counts with that box distance."""
    best = np.inf
    for c in range(circles.shape[0]):
        d = _prism(np.hypot(n - circles[c, 0], e - circles[c, 1]) - circles[c, 2], h, circles[c, 3], circles[c, 4])
        best = min(best, d)
    for p in range(offsets.shape[0] - 1):
        box_gap = max(boxes[p, 0] - n, n - boxes[p, 2], boxes[p, 1] - e, e - boxes[p, 3], 0.0)
        if box_gap > margin:
            best = min(best, box_gap)
            continue
        lo, hi = offsets[p], offsets[p + 1]
        inside = False
        dmin = np.inf
        for i in range(lo, hi):
            j = i + 1 if i + 1 < hi else lo
            an, ae, bn, be = verts[i, 0], verts[i, 1], verts[j, 0], verts[j, 1]
            if (ae > e) != (be > e):  # ray cast along +north
                if n < an + (e - ae) * (bn - an) / (be - ae):
                    inside = not inside
            dn, de = bn - an, be - ae
            L = dn * dn + de * de
            t = 0.0 if L <= 0 else min(max(((n - an) * dn + (e - ae) * de) / L, 0.0), 1.0)
            dmin = min(dmin, np.hypot(n - an - t * dn, e - ae - t * de))
        best = min(best, _prism(-dmin if inside else dmin, h, limits[p, 0], limits[p, 1]))
    return best


@njit(cache=True, fastmath=FASTMATH)
def zone_clearance(points, circles, verts, offsets, limits, boxes, margin):
    out = np.full(points.shape[0], np.inf)
    for k in range(points.shape[0]):
        out[k] = zone_clearance_one(points[k, 0], points[k, 1], points[k, 2], circles, verts, offsets, limits,
                                    boxes, margin)
    return out
