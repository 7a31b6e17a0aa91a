"""Obstacles as three primitives: vertical cylinders (masts, pylons, trees), boxes turned about the
vertical (buildings) and capsules (the wires of power lines).

Two views of the same geometry: python-fcl objects for exact queries where exactness matters (the SITL's
truth, roadmap edges), and packed arrays with compiled distance formulas for particle batches, with a
uniform grid so a particle only meets the obstacles near it. tests/test_collision.py checks the two
agree. Coordinates are local metres: north, east, altitude (m MSL).
"""
from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np
from numba import njit

from scenarios.jit import FASTMATH

CYLINDER, BOX, CAPSULE = 0, 1, 2
# packed row: kind, then up to 8 parameters
#   cylinder: n, e, base, top, radius
#   box:      n, e, base, top, half_length (along yaw), half_width, cos(yaw), sin(yaw)
#   capsule:  n0, e0, h0, n1, e1, h1, radius
PARAMS = 9


@dataclass(frozen=True)
class Cylinder:
    name: str
    north: float
    east: float
    base: float
    top: float
    radius: float

    def aabb(self):
        r = self.radius
        return (self.north - r, self.north + r, self.east - r, self.east + r, self.base, self.top)

    def packed(self):
        return [CYLINDER, self.north, self.east, self.base, self.top, self.radius, 0, 0, 0]

    def fcl_object(self) -> fcl.CollisionObject:
        height = self.top - self.base
        tf = fcl.Transform(np.array([self.north, self.east, self.base + height / 2]))
        return fcl.CollisionObject(fcl.Cylinder(self.radius, height), tf)


@dataclass(frozen=True)
class Box:
    name: str
    north: float
    east: float
    base: float
    top: float
    length: float   # along the yaw direction
    width: float
    yaw_rad: float  # heading of the long side, from north clockwise

    def aabb(self):
        c, s = abs(np.cos(self.yaw_rad)), abs(np.sin(self.yaw_rad))
        hn = 0.5 * (self.length * c + self.width * s)
        he = 0.5 * (self.length * s + self.width * c)
        return (self.north - hn, self.north + hn, self.east - he, self.east + he, self.base, self.top)

    def packed(self):
        return [BOX, self.north, self.east, self.base, self.top, self.length / 2, self.width / 2,
                np.cos(self.yaw_rad), np.sin(self.yaw_rad)]

    def fcl_object(self) -> fcl.CollisionObject:
        height = self.top - self.base
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        # box x axis = the long side = (north, east) direction (c, s); frame axes are (n, e, up)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        tf = fcl.Transform(rot, np.array([self.north, self.east, self.base + height / 2]))
        return fcl.CollisionObject(fcl.Box(self.length, self.width, height), tf)


@dataclass(frozen=True)
class Capsule:
    name: str
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    radius: float

    def aabb(self):
        a, b, r = np.array(self.p0), np.array(self.p1), self.radius
        lo, hi = np.minimum(a, b) - r, np.maximum(a, b) + r
        return (lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])

    def packed(self):
        return [CAPSULE, *self.p0, *self.p1, self.radius, 0]

    def fcl_object(self) -> fcl.CollisionObject:
        a, b = np.array(self.p0, dtype=float), np.array(self.p1, dtype=float)
        axis = b - a
        length = float(np.linalg.norm(axis))
        z = axis / length
        # any orthonormal frame whose z is the wire
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        tf = fcl.Transform(np.column_stack([x, y, z]), (a + b) / 2)
        return fcl.CollisionObject(fcl.Capsule(self.radius, length), tf)


Obstacle = Cylinder | Box | Capsule


@dataclass
class ObstacleSet:
    """Packed obstacles plus a uniform grid over their footprints (CSR lists per cell)."""

    obstacles: tuple
    packed: np.ndarray        # [K, PARAMS]
    aabbs: np.ndarray         # [K, 6] n_lo n_hi e_lo e_hi h_lo h_hi
    grid_origin: np.ndarray   # (n0, e0)
    grid_cell: float
    grid_shape: tuple[int, int]
    cell_start: np.ndarray    # [cells + 1]
    cell_items: np.ndarray
    reach: float              # distances up to this far from an obstacle are exact; beyond, +inf

    @classmethod
    def build(cls, obstacles, cell: float = 250.0, reach: float = 100.0) -> "ObstacleSet":
        obstacles = tuple(obstacles)
        if not obstacles:
            return cls((), np.zeros((0, PARAMS)), np.zeros((0, 6)), np.zeros(2), cell, (1, 1),
                       np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int64), reach)
        packed = np.array([o.packed() for o in obstacles], dtype=float)
        aabbs = np.array([o.aabb() for o in obstacles], dtype=float)
        # Each obstacle is listed in every cell its box grown by `reach` touches, so a point sees every
        # obstacle within `reach` from its own cell alone.
        aabbs[:, [0, 2, 4]] -= reach
        aabbs[:, [1, 3, 5]] += reach
        n0, e0 = aabbs[:, 0].min() - cell, aabbs[:, 2].min() - cell
        rows = int(np.ceil((aabbs[:, 1].max() + cell - n0) / cell)) + 1
        cols = int(np.ceil((aabbs[:, 3].max() + cell - e0) / cell)) + 1
        lists: list[list[int]] = [[] for _ in range(rows * cols)]
        for k, bb in enumerate(aabbs):  # once at build time, over obstacles, not particles
            for i in range(int((bb[0] - n0) // cell), int((bb[1] - n0) // cell) + 1):
                for j in range(int((bb[2] - e0) // cell), int((bb[3] - e0) // cell) + 1):
                    lists[i * cols + j].append(k)
        start = np.zeros(rows * cols + 1, dtype=np.int64)
        start[1:] = np.cumsum([len(x) for x in lists])
        items = np.array([k for x in lists for k in x], dtype=np.int64)
        return cls(obstacles, packed, aabbs, np.array([n0, e0]), cell, (rows, cols), start, items, reach)

    def __len__(self) -> int:
        return len(self.obstacles)

    def distances(self, points: np.ndarray, margin: float) -> np.ndarray:
        """Clearance from each point [N, 3] to the nearest obstacle within `margin` (else +inf)."""
        if margin > self.reach:
            raise ValueError(f"margin {margin} m exceeds the obstacle grid's reach {self.reach} m")
        return obstacle_clearance(np.ascontiguousarray(points[:, :3], dtype=np.float64), self.packed,
                                  self.grid_origin, self.grid_cell, self.grid_shape[0], self.grid_shape[1],
                                  self.cell_start, self.cell_items, margin)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def primitive_distance(row, n, e, h):
    """Signed-ish distance from a point to one packed primitive (<= 0 inside)."""
    kind = int(row[0])
    if kind == CYLINDER:
        dr = np.hypot(n - row[1], e - row[2]) - row[5]
        dz = max(row[3] - h, h - row[4])
        if dr <= 0.0 and dz <= 0.0:
            return max(dr, dz)
        return np.hypot(max(dr, 0.0), max(dz, 0.0))
    if kind == BOX:
        dn, de = n - row[1], e - row[2]
        u = dn * row[7] + de * row[8]        # along the long side
        v = -dn * row[8] + de * row[7]       # across
        qu = abs(u) - row[5]
        qv = abs(v) - row[6]
        qz = max(row[3] - h, h - row[4])
        outside = np.sqrt(max(qu, 0.0) ** 2 + max(qv, 0.0) ** 2 + max(qz, 0.0) ** 2)
        return outside + min(max(qu, max(qv, qz)), 0.0)
    # capsule
    an, ae, ah = row[1], row[2], row[3]
    bn, be, bh = row[4] - an, row[5] - ae, row[6] - ah
    pn, pe, ph = n - an, e - ae, h - ah
    denom = bn * bn + be * be + bh * bh
    t = 0.0 if denom <= 0 else min(max((pn * bn + pe * be + ph * bh) / denom, 0.0), 1.0)
    return np.sqrt((pn - t * bn) ** 2 + (pe - t * be) ** 2 + (ph - t * bh) ** 2) - row[7]


@njit(cache=True, fastmath=FASTMATH)
def obstacle_clearance(points, packed, origin, cell, rows, cols, start, items, margin):
    out = np.full(points.shape[0], np.inf)
    if packed.shape[0] == 0:
        return out
    for k in range(points.shape[0]):
        n, e, h = points[k, 0], points[k, 1], points[k, 2]
        i = int((n - origin[0]) // cell)
        j = int((e - origin[1]) // cell)
        if i < 0 or j < 0 or i >= rows or j >= cols:
            continue
        c = i * cols + j
        best = np.inf
        for m in range(start[c], start[c + 1]):
            d = primitive_distance(packed[items[m]], n, e, h)
            if d < best:
                best = d
        if best < margin:
            out[k] = best
    return out
