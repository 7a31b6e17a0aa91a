"""The terrain mesh for fcl in square tiles, each tile's BVH built the first time a query falls in it.

One BVH over the whole embedded mesh (434,000 triangles) takes 1.5-2 s to build, paid by every process
that checks the truth exactly (the SITL, `sm2p plan`, each campaign worker) before its first step,
although a flight touches a few dozen square kilometres of it. A tile holds every triangle whose
bounding box comes within `margin_m` of the tile's square, so a sphere of radius <= margin_m centred in
the tile touches exactly the triangles of the full mesh it would touch: a triangle that touches the
sphere has a point within the radius of the centre. `collide` is therefore the full mesh's answer
(tests/test_terrain_bvh.py checks it against one BVH over the whole mesh).
"""
from __future__ import annotations

import math

import fcl
import numpy as np


class TiledTerrainBVH:
    """fcl collision objects of a triangle mesh in (north, east, up) metres, tile by tile."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, margin_m: float, tile_m: float = 1000.0) -> None:
        if not (margin_m > 0 and tile_m > 0):
            raise ValueError("TiledTerrainBVH: margin_m and tile_m must be positive")
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        self.margin_m = float(margin_m)
        self.tile_m = float(tile_m)
        self.origin = self.vertices[:, :2].min(axis=0) if len(self.vertices) else np.zeros(2)
        corners = self.vertices[self.faces, :2]                       # [F, 3, 2]
        lo = np.floor((corners.min(axis=1) - self.margin_m - self.origin) / self.tile_m).astype(np.int64)
        hi = np.floor((corners.max(axis=1) + self.margin_m - self.origin) / self.tile_m).astype(np.int64)
        self._lo, self._hi = lo, hi                                   # tile index range of each face
        self._tiles: dict[tuple[int, int], fcl.CollisionObject | None] = {}

    def tile_of(self, north: float, east: float) -> tuple[int, int]:
        return (math.floor((north - self.origin[0]) / self.tile_m), math.floor((east - self.origin[1]) / self.tile_m))

    @property
    def tiles_built(self) -> int:
        return len(self._tiles)

    def tile(self, key: tuple[int, int]) -> fcl.CollisionObject | None:
        """The tile's collision object (None: no triangle comes near it)."""
        if key not in self._tiles:
            self._tiles[key] = self._build(key)
        return self._tiles[key]

    def _build(self, key: tuple[int, int]) -> fcl.CollisionObject | None:
        i, j = key
        inside = ((self._lo[:, 0] <= i) & (i <= self._hi[:, 0]) & (self._lo[:, 1] <= j) & (j <= self._hi[:, 1]))
        faces = self.faces[inside]
        if faces.shape[0] == 0:
            return None
        used, local = np.unique(faces, return_inverse=True)
        model = fcl.BVHModel()
        model.beginModel(len(used), faces.shape[0])
        model.addSubModel(self.vertices[used], local.reshape(faces.shape).astype(np.int32))
        model.endModel()
        return fcl.CollisionObject(model, fcl.Transform())

    def collide(self, ball: fcl.CollisionObject, centre, radius_m: float) -> bool:
        """Does `ball` (a sphere of `radius_m` <= margin_m at `centre`) touch the mesh?"""
        if radius_m > self.margin_m:
            raise ValueError(f"TiledTerrainBVH: a sphere of {radius_m} m needs tiles with a margin of at least that")
        obj = self.tile(self.tile_of(float(centre[0]), float(centre[1])))
        return obj is not None and fcl.collide(ball, obj, fcl.CollisionRequest(), fcl.CollisionResult())

    def distance(self, ball: fcl.CollisionObject, centre, radius_m: float) -> float | None:
        """fcl's distance from `ball` (radius `radius_m`) to the mesh when the nearest triangle is surely
        in the centre's tile; None when it may lie beyond (or the ball touches the mesh)."""
        obj = self.tile(self.tile_of(float(centre[0]), float(centre[1])))
        if obj is None:
            return None
        d = fcl.distance(ball, obj, fcl.DistanceRequest(), fcl.DistanceResult())
        # d is measured from the sphere's surface: the tile's nearest point is d + radius from the centre,
        # and the full mesh's nearest point, no farther, lies within the margin, so in this tile.
        return d if 0.0 <= d and d + radius_m <= self.margin_m else None
