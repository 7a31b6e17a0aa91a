"""A roadmap route as a corridor the rollouts can fly: the route pulled taut.

SPARS keeps a route within t = 2 of the shortest (plus its visibility terms), so a policy's route can
double back, and its vertices sit at random altitudes of the free space. The aircraft flies at the
terrain clearance below the ceiling, so what matters of a route is its horizontal line and the
highest ground it crosses. `pull_taut` skips waypoints (greedy string pulling, from each kept point
to the farthest later one it can reach) where the straight segment

- needs no more altitude (terrain + cruise clearance) than the skipped part of the route needs, or
  stays below the ceiling -- so a shortcut never trades a pass for the ridge above the clouds, and
- keeps `zone_margin_m` from every active no-fly zone.
"""
from __future__ import annotations

import numpy as np


def segment_need(world, a: np.ndarray, b: np.ndarray, clearance_m: float, sample_m: float = 50.0) -> float:
    """The altitude (m MSL) flying from a to b horizontally needs: the highest surface on the way
    plus the clearance."""
    length = float(np.hypot(b[0] - a[0], b[1] - a[1]))
    s = np.linspace(0.0, 1.0, max(int(np.ceil(length / sample_m)) + 1, 2))
    n = a[0] + s * (b[0] - a[0])
    e = a[1] + s * (b[1] - a[1])
    return float(np.max(world.terrain.surface(n, e))) + clearance_m


def pull_taut(world, points: np.ndarray, ceiling_m: float, steering, zones=(), zone_margin_m: float = 200.0,
              sample_m: float = 50.0) -> np.ndarray:
    """The polyline `points` [K, 3] with the waypoints a taut line does not need (first and last kept)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[0] <= 2:
        return pts.copy()
    clearance = steering.cruise_clearance_m
    need = np.array([segment_need(world, pts[k], pts[k + 1], clearance, sample_m) for k in range(pts.shape[0] - 1)])
    blocked = _zone_shape(zones, zone_margin_m)
    keep = [0]
    i = 0
    last = pts.shape[0] - 1
    while i < last:
        j = last
        while j > i + 1 and not _shortcut_ok(world, pts[i], pts[j], max(float(need[i:j].max()), ceiling_m),
                                             clearance, blocked, sample_m):
            j -= 1
        keep.append(j)
        i = j
    return pts[keep].copy()


def _shortcut_ok(world, a, b, allowed_m: float, clearance_m: float, blocked, sample_m: float) -> bool:
    if segment_need(world, a, b, clearance_m, sample_m) > allowed_m:
        return False
    if blocked is None:
        return True
    from shapely.geometry import LineString

    return not LineString([a[:2], b[:2]]).intersects(blocked)


def _zone_shape(zones, margin_m: float):
    zones = list(zones)
    if not zones:
        return None
    import shapely

    return shapely.union_all([z.shape().buffer(margin_m) for z in zones])
