"""Voronoi regions of the roadmap's vertices, and the edges a no-fly zone cuts.

A region is the set of 3-D positions whose nearest vertex (Euclidean, in north/east/altitude
metres) is that vertex -- the paper's Voronoi decomposition of the operating space. Lookups use a
KD-tree, so a belief of 10^4 particles is located in a few milliseconds. The mission region of a
belief is either the region of its (weighted) mean state, as in the paper, or the region holding
the most particle mass, which the paper suggests is more consistent near region borders.

An edge is cut by a zone when the straight segment comes within `margin_m` of the zone's prism
(its outline between floor and ceiling), tested for all edges at once by a compiled kernel; the
margin is normally the helicopter's collision radius, matching `CollisionWorld`'s zone test.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from scenarios.no_fly import NoFlyZone, ZoneSet


class VoronoiRegions:
    def __init__(self, positions: np.ndarray):
        self.positions = np.asarray(positions, dtype=np.float64)
        if self.positions.ndim != 2 or self.positions.shape[1] != 3 or len(self.positions) == 0:
            raise ValueError(f"VoronoiRegions needs vertex positions [V, 3], got {self.positions.shape}")
        self._tree = cKDTree(self.positions)

    @property
    def n_regions(self) -> int:
        return int(self.positions.shape[0])

    def region_of(self, point) -> int:
        """The vertex whose region holds one position (north, east, altitude; more columns ignored)."""
        p = np.asarray(point, dtype=np.float64).reshape(-1)[:3]
        return int(self._tree.query(p)[1])

    def regions_of(self, points: np.ndarray) -> np.ndarray:
        """Region of each of many positions or states [N, >=3] -> int64[N].

        A belief is a cloud tens of metres wide among vertices hundreds of metres apart, so only the
        few vertices of `candidates_for` are compared (ties: the lowest index), in one compiled pass
        (the numpy and KD-tree calls it replaced took 0.3 ms a step for 2,000 particles); a spread
        cloud goes to the KD-tree as a whole."""
        pts = _positions(points)
        candidates = self.candidates_for(pts)
        if candidates is None:
            return self._tree.query(pts)[1].astype(np.int64)
        out = np.empty(len(pts), dtype=np.int64)
        _nearest_candidates(pts, self.positions, candidates, out)
        return out

    def candidates_for(self, points: np.ndarray, most: int = 16) -> np.ndarray | None:
        """The vertices a cloud's particles can be nearest to, sorted; None for a small or spread cloud
        (more than `most`) or one with a non-finite coordinate. With c the cloud's centre, r its
        radius and d the distance from c to its nearest vertex, a particle's nearest vertex lies
        within d + 2r of c (triangle inequality)."""
        pts = _positions(points)
        if len(pts) < 32:
            return None
        found = np.empty(most, dtype=np.int64)
        count = _close_vertices(pts, self.positions, found)
        return None if count < 1 else found[:count].copy()

    def region_mass(self, points: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """Total (normalised) weight of the particles in each region -> float[V]."""
        regions = self.regions_of(points)
        w = np.ones(len(regions)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape[0] != regions.shape[0]:
            raise ValueError(f"region_mass: {regions.shape[0]} particles but {w.shape[0]} weights")
        mass = np.bincount(regions, weights=w, minlength=self.n_regions)
        total = mass.sum()
        return mass / total if total > 0 else mass

    def max_mass_region(self, points: np.ndarray, weights: np.ndarray | None = None) -> int:
        """The region holding the most particle weight (ties: the lowest vertex index)."""
        return int(np.argmax(self.region_mass(points, weights)))

    def mean_state_region(self, points: np.ndarray, weights: np.ndarray | None = None) -> int:
        """The region of the belief's weighted mean position (the paper's choice)."""
        pts = np.asarray(points, dtype=np.float64)[:, :3]
        w = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
        return self.region_of(np.average(pts, axis=0, weights=w))


def _positions(points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    return np.ascontiguousarray(pts.reshape(-1, pts.shape[-1])[:, :3])


@njit(cache=True)
def _close_vertices(pts, positions, found) -> int:
    """The vertices within d + 2r of the cloud's centre (see candidates_for), ascending, written to
    `found`; their count, or -1 when there are more than found's length or a coordinate is not finite."""
    n = pts.shape[0]
    c0 = c1 = c2 = 0.0
    for i in range(n):
        c0 += pts[i, 0]
        c1 += pts[i, 1]
        c2 += pts[i, 2]
    if not (np.isfinite(c0) and np.isfinite(c1) and np.isfinite(c2)):
        return -1
    c0, c1, c2 = c0 / n, c1 / n, c2 / n
    r2 = 0.0
    for i in range(n):
        r2 = max(r2, (pts[i, 0] - c0) ** 2 + (pts[i, 1] - c1) ** 2 + (pts[i, 2] - c2) ** 2)
    d2 = (positions[:, 0] - c0) ** 2 + (positions[:, 1] - c1) ** 2 + (positions[:, 2] - c2) ** 2
    reach = np.sqrt(d2.min()) + 2.0 * np.sqrt(r2) + 1e-6
    count = 0
    for v in range(positions.shape[0]):
        if np.sqrt(d2[v]) <= reach:
            if count == found.shape[0]:
                return -1
            found[count] = v
            count += 1
    return count


@njit(cache=True)
def _nearest_candidates(pts, positions, candidates, out) -> None:
    """out[i] = the candidate vertex nearest to pts[i] (the first of equals: candidates ascend)."""
    for i in range(pts.shape[0]):
        best, best_d2 = candidates[0], -1.0
        for v in candidates:
            d2 = (pts[i, 0] - positions[v, 0]) ** 2 + (pts[i, 1] - positions[v, 1]) ** 2 \
                + (pts[i, 2] - positions[v, 2]) ** 2
            if best_d2 < 0.0 or d2 < best_d2:
                best, best_d2 = v, d2
        out[i] = best


# ---------------------------------------------------------------------- zones vs edges
@njit(cache=True, inline="always")
def _segment_segment_distance_2d(px, py, qx, qy, ux, uy, vx, vy):
    """Distance between the 2-D segments PQ and UV (0 when they cross)."""
    d1x, d1y, d2x, d2y = qx - px, qy - py, vx - ux, vy - uy
    denom = d1x * d2y - d1y * d2x
    if denom != 0.0:
        s = ((ux - px) * d2y - (uy - py) * d2x) / denom
        t = ((ux - px) * d1y - (uy - py) * d1x) / denom
        if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
            return 0.0
    best = np.inf
    # each end point against the other segment
    for (ax, ay, bx, by, cx, cy) in ((px, py, ux, uy, d2x, d2y), (qx, qy, ux, uy, d2x, d2y),
                                     (ux, uy, px, py, d1x, d1y), (vx, vy, px, py, d1x, d1y)):
        length = cx * cx + cy * cy
        t = 0.0 if length <= 0.0 else min(max(((ax - bx) * cx + (ay - by) * cy) / length, 0.0), 1.0)
        best = min(best, np.hypot(ax - bx - t * cx, ay - by - t * cy))
    return best


@njit(cache=True, inline="always")
def _inside_polygon(n, e, verts, lo, hi):
    inside = False
    for i in range(lo, hi):
        j = i + 1 if i + 1 < hi else lo
        an, ae, bn, be = verts[i, 0], verts[i, 1], verts[j, 0], verts[j, 1]
        if (ae > e) != (be > e):
            if n < an + (e - ae) * (bn - an) / (be - ae):
                inside = not inside
    return inside


@njit(cache=True)
def segments_hit_prisms(a, b, circles, verts, offsets, limits, margin):
    """bool[K]: segment a[k] -> b[k] comes within `margin` of some prism. The part of the segment
    inside the altitude slab [floor - margin, ceiling + margin] is tested in plan view against the
    outline grown by `margin` (a slightly conservative stand-in for the 3-D distance)."""
    k_count = a.shape[0]
    out = np.zeros(k_count, dtype=np.bool_)
    n_circles = circles.shape[0]
    n_polys = offsets.shape[0] - 1
    for k in range(k_count):
        for z in range(n_circles + n_polys):
            floor = circles[z, 3] if z < n_circles else limits[z - n_circles, 0]
            ceil = circles[z, 4] if z < n_circles else limits[z - n_circles, 1]
            h0, h1 = a[k, 2], b[k, 2]
            lo_h, hi_h = floor - margin, ceil + margin
            # parameter interval of the segment inside the slab
            if h1 == h0:
                if h0 < lo_h or h0 > hi_h:
                    continue
                t0, t1 = 0.0, 1.0
            else:
                ta, tb = (lo_h - h0) / (h1 - h0), (hi_h - h0) / (h1 - h0)
                t0, t1 = max(min(ta, tb), 0.0), min(max(ta, tb), 1.0)
                if t0 > t1:
                    continue
            pn, pe = a[k, 0] + t0 * (b[k, 0] - a[k, 0]), a[k, 1] + t0 * (b[k, 1] - a[k, 1])
            qn, qe = a[k, 0] + t1 * (b[k, 0] - a[k, 0]), a[k, 1] + t1 * (b[k, 1] - a[k, 1])
            if z < n_circles:
                cn, ce, r = circles[z, 0], circles[z, 1], circles[z, 2]
                dn, de = qn - pn, qe - pe
                length = dn * dn + de * de
                t = 0.0 if length <= 0.0 else min(max(((cn - pn) * dn + (ce - pe) * de) / length, 0.0), 1.0)
                if np.hypot(cn - pn - t * dn, ce - pe - t * de) <= r + margin:
                    out[k] = True
                    break
            else:
                p = z - n_circles
                lo, hi = offsets[p], offsets[p + 1]
                if _inside_polygon(pn, pe, verts, lo, hi):
                    out[k] = True
                    break
                best = np.inf
                for i in range(lo, hi):
                    j = i + 1 if i + 1 < hi else lo
                    best = min(best, _segment_segment_distance_2d(pn, pe, qn, qe, verts[i, 0], verts[i, 1],
                                                                  verts[j, 0], verts[j, 1]))
                    if best <= margin:
                        break
                if best <= margin:
                    out[k] = True
                    break
    return out


def _zone_set(zones) -> ZoneSet:
    if isinstance(zones, ZoneSet):
        return zones
    if isinstance(zones, NoFlyZone):
        zones = [zones]
    result = ZoneSet()
    for z in zones:
        result.add(z)
    return result


def edges_crossing_zones(positions: np.ndarray, edges: np.ndarray, zones: NoFlyZone | ZoneSet | Iterable[NoFlyZone],
                         margin_m: float = 0.0) -> np.ndarray:
    """Indices of the edges [E, 2] whose segments come within margin_m of any (active) zone."""
    packed = _zone_set(zones).packed()
    circles, verts, offsets, limits = packed[0], packed[1], packed[2], packed[3]
    positions = np.asarray(positions, dtype=np.float64)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    a = np.ascontiguousarray(positions[edges[:, 0], :3])
    b = np.ascontiguousarray(positions[edges[:, 1], :3])
    hit = segments_hit_prisms(a, b, circles, verts, offsets, limits, float(margin_m))
    return np.flatnonzero(hit)


def edge_pairs_crossing_zones(roadmap, zones, margin_m: float = 0.0) -> np.ndarray:
    """The vertex pairs [k, 2] of a roadmap's edges a zone cuts (what the SSP's edge removal takes)."""
    return roadmap.edges[edges_crossing_zones(roadmap.positions, roadmap.edges, zones, margin_m)]
