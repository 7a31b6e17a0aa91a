"""Collision of the helicopter (a sphere) with terrain, obstacles and active no-fly zones.

`check_batch` is the compiled path for particle batches (beliefs, rollouts, roadmap sampling): terrain
by the distance to the local tangent plane of the raster surface, obstacles and zones by their
distance formulas. `check_exact` is the SITL's truth: fcl against the terrain mesh (sea surface
included) and the obstacles, shapely for zones. tests/test_collision.py checks the two agree away from
a thin band around the surface of contact.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import fcl
import numpy as np
from numba import njit

from scenarios.jit import FASTMATH
from scenarios.no_fly import ZoneSet
from scenarios.obstacles import ObstacleSet
from scenarios.terrain import Terrain, raster_cell
from scenarios.terrain_bvh import TiledTerrainBVH


class Hit(IntEnum):
    FREE = 0
    TERRAIN = 1
    OBSTACLE = 2
    NO_FLY_ZONE = 3


@njit(cache=True, fastmath=FASTMATH, inline="always")
def terrain_clearance_one(z, n0, e0, cell, n, e, h):
    """Distance from (n, e, h) to the tangent plane of the surface below it (sea surface at 0)."""
    inv = 1.0 / cell
    i, j, di, dj = raster_cell(z, n0, e0, inv, n, e)
    z00, z01, z10, z11 = z[i, j], z[i, j + 1], z[i + 1, j], z[i + 1, j + 1]
    ground = (z00 * (1 - dj) + z01 * dj) * (1 - di) + (z10 * (1 - dj) + z11 * dj) * di
    if ground <= 0.0:  # over the sea: a flat surface at 0
        return h
    gn = ((z10 - z00) * (1 - dj) + (z11 - z01) * dj) * inv
    ge = ((z01 - z00) * (1 - di) + (z11 - z10) * di) * inv
    return (h - ground) / np.sqrt(1.0 + gn * gn + ge * ge)


@njit(cache=True, fastmath=FASTMATH)
def terrain_clearance_kernel(z, n0, e0, cell, points):
    """terrain_clearance_one of each point [N, >=3]."""
    out = np.empty(points.shape[0])
    for k in range(points.shape[0]):
        out[k] = terrain_clearance_one(z, n0, e0, cell, points[k, 0], points[k, 1], points[k, 2])
    return out


@dataclass
class CollisionWorld:
    terrain: Terrain
    obstacles: ObstacleSet
    zones: ZoneSet
    radius_m: float = 10.0
    _terrain_tiles: TiledTerrainBVH | None = field(default=None, repr=False)
    _terrain_fcl: fcl.CollisionObject | None = field(default=None, repr=False)   # whole mesh: far distances only
    _obstacle_fcl: list | None = field(default=None, repr=False)

    # -- batches -------------------------------------------------------------------------------
    def terrain_clearance(self, points: np.ndarray) -> np.ndarray:
        r = self.terrain.raster
        return terrain_clearance_kernel(r.z, r.n0, r.e0, r.cell, np.ascontiguousarray(points[:, :3], dtype=np.float64))

    def check_batch(self, states: np.ndarray, zones: bool = True) -> np.ndarray:
        """Hit code per state [N] (int8): what the sphere at each state touches first in this order:
        terrain, obstacle, no-fly zone."""
        pts = np.ascontiguousarray(states[:, :3], dtype=np.float64)
        out = np.zeros(pts.shape[0], dtype=np.int8)
        if zones and any(self.zones.active):
            out[self.zones.clearance(pts, margin=self.radius_m) < self.radius_m] = Hit.NO_FLY_ZONE
        if len(self.obstacles):
            out[self.obstacles.distances(pts, self.radius_m) < self.radius_m] = Hit.OBSTACLE
        out[self.terrain_clearance(pts) < self.radius_m] = Hit.TERRAIN
        return out

    # -- exact, one state ----------------------------------------------------------------------
    @property
    def exact_ready(self) -> bool:
        """Are the exact check's fcl models set up (terrain tiles are then built as flights reach them)?"""
        return self._terrain_tiles is not None and self._obstacle_fcl is not None

    # The tiles keep triangles this far beyond their square: a sphere up to this radius centred in a
    # tile sees exactly the triangles it would see in the whole mesh.
    TILE_MARGIN_M = 50.0

    def prepare_exact(self) -> None:
        """Set up the exact check's fcl models now (the terrain's per-face tile ranges, the obstacles);
        each terrain tile's BVH is built by the first query that falls in it, a few ms."""
        self._fcl_tiles()
        self._fcl_obstacles()

    def _mesh_neh(self) -> tuple[np.ndarray, np.ndarray]:
        vertices, faces = self.terrain.mesh_arrays()
        v = np.column_stack([vertices[:, 1], vertices[:, 0], np.maximum(vertices[:, 2], 0.0)])
        return v.astype(np.float64), np.asarray(faces, dtype=np.int32)

    def _fcl_tiles(self) -> TiledTerrainBVH:
        if self._terrain_tiles is None or self._terrain_tiles.margin_m < self.radius_m:   # radius_m may grow
            v, f = self._mesh_neh()
            self._terrain_tiles = TiledTerrainBVH(v, f, margin_m=max(self.TILE_MARGIN_M, self.radius_m))
        return self._terrain_tiles

    def _fcl_terrain(self) -> fcl.CollisionObject:
        """One BVH over the whole mesh (about 2 s to build): only for a distance beyond a tile's margin."""
        if self._terrain_fcl is None:
            v, f = self._mesh_neh()
            model = fcl.BVHModel()
            model.beginModel(len(v), len(f))
            model.addSubModel(v, f)
            model.endModel()
            self._terrain_fcl = fcl.CollisionObject(model, fcl.Transform())
        return self._terrain_fcl

    def _fcl_obstacles(self) -> list:
        if self._obstacle_fcl is None:
            self._obstacle_fcl = [(o.name, o.fcl_object()) for o in self.obstacles.obstacles]
        return self._obstacle_fcl

    def sphere(self, point) -> fcl.CollisionObject:
        return fcl.CollisionObject(fcl.Sphere(self.radius_m), fcl.Transform(np.asarray(point[:3], dtype=float)))

    def check_exact(self, state: np.ndarray) -> tuple[Hit, str | None]:
        """What one state touches, exactly: (Hit, name of the obstacle or zone, or 'terrain'/'sea')."""
        n, e, h = float(state[0]), float(state[1]), float(state[2])
        ball = self.sphere((n, e, h))
        # The mesh is a surface, not a solid: a sphere wholly below it touches nothing in fcl's eyes
        # but has crashed all the same.
        below = h <= float(self.terrain.surface(n, e))
        if below or h < self.radius_m or self._fcl_tiles().collide(ball, (n, e, h), self.radius_m):
            return Hit.TERRAIN, ("sea" if self.terrain.elevation(n, e) <= 0 else "terrain")
        for name, obj in self._fcl_obstacles():
            if fcl.collide(ball, obj, fcl.CollisionRequest(), fcl.CollisionResult()):
                return Hit.OBSTACLE, name
        d, name = self.zones.exact_clearance(n, e, h)
        if d < self.radius_m:
            return Hit.NO_FLY_ZONE, name
        return Hit.FREE, None

    def obstacle_distance_exact(self, point) -> float:
        ball = self.sphere(point)
        best = np.inf
        for _, obj in self._fcl_obstacles():
            res = fcl.DistanceResult()
            d = fcl.distance(ball, obj, fcl.DistanceRequest(), res)
            best = min(best, d + self.radius_m)
        return best

    def terrain_distance_exact(self, point) -> float:
        ball = self.sphere(point)
        d = self._fcl_tiles().distance(ball, point, self.radius_m)
        if d is None:
            d = fcl.distance(ball, self._fcl_terrain(), fcl.DistanceRequest(), fcl.DistanceResult())
        return d + self.radius_m
