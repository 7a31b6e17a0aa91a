"""Landing zones of a terrain triangle mesh (paper, "Constructing the Landing zones"; SPEC section 5).

A triangle is landable when its slope, arccos(|n.z| / |n|), is at most `max_slope_deg`. Landable
triangles are grouped into sets connected through shared edges of the original mesh (sharing only a
vertex does not connect), and a set is a landing zone when the largest circle inscribed in its
projected outline has radius >= `min_radius_m` (area >= 75 pi m^2 by default). The target zone for a
victim is the one whose geometric centre is closest to the victim.

Frame: the mesh is metric with x = east, y = north, z = up (metres), as `Terrain.mesh()` returns it;
every public method takes positions as (north, east) like the rest of the project.

Definitions chosen here (the paper is silent):
- geometric centre = centroid of the projected outline (the area-weighted centroid of its triangles).
  It can lie outside a non-convex zone, so each zone also offers a touchdown point: the centre of its
  largest inscribed circle, the point farthest from the zone's edges.
- mean elevation = area-weighted mean of the triangles' centroid heights (the exact mean height of the
  piecewise-planar surface over the zone).
- sea: triangles whose three corners are all at or below sea level are not landable (a helicopter does
  not land on water; the real mesh's sea is a flat sheet at 0 m that would otherwise be one huge
  "zone"). `exclude_sea=False` restores the paper's rule literally.
- degenerate triangles (zero area, repeated corner) have no normal and are never landable.
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from scenarios.errors import UserError
from scenarios.cache import cache_root as default_cache_dir
from scenarios.lz_cache import cache_path, read_zone_arrays, write_zone_arrays
from scenarios.lz_locator import ZoneLocator, build_locator
from scenarios.lz_outline import boundary_edges, set_outline

# Bump when the algorithm's output changes, so old cache files are not reused.
ALGORITHM_VERSION = 2
# The inscribed-circle search is refined until the keep/reject decision is certain or the tolerance
# falls below this: a circle within 1 um of the threshold is rejected (when unsure, do not land).
FINEST_CIRCLE_TOLERANCE_M = 1e-6


@dataclass(frozen=True)
class LandingZoneConfig:
    """Parameters of the construction (all part of the cache key)."""

    max_slope_deg: float = 9.0  # paper: s_max = 9 deg
    min_radius_m: float = math.sqrt(75.0)  # paper: inscribed circle area >= 75 pi m^2
    exclude_sea: bool = True
    sea_level_m: float = 0.0
    circle_tolerance_m: float = 0.05  # accuracy of the reported inscribed circle

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_slope_deg < 90.0:
            raise UserError(f"landing_zones.max_slope_deg must be in [0, 90), got {self.max_slope_deg}")
        if not self.min_radius_m > 0.0:
            raise UserError(f"landing_zones.min_radius_m must be > 0, got {self.min_radius_m}")
        if not self.circle_tolerance_m > 0.0:
            raise UserError(f"landing_zones.circle_tolerance_m must be > 0, got {self.circle_tolerance_m}")


@dataclass(frozen=True, eq=False)
class LandingZone:
    """One landing zone. Coordinates in metres of the mesh frame (x = east, y = north)."""

    id: int
    triangles: np.ndarray  # int64, sorted: indices into the mesh's faces
    outline: shapely.Polygon | shapely.MultiPolygon  # projected union of the triangles (x=east, y=north)
    area_m2: float  # projected area
    centre_north_m: float  # geometric centre = centroid of the outline
    centre_east_m: float
    touchdown_north_m: float  # centre of the largest inscribed circle
    touchdown_east_m: float
    inscribed_radius_m: float
    mean_elevation_m: float
    touchdown_elevation_m: float  # terrain height at the touchdown point

    @property
    def centre_ne(self) -> tuple[float, float]:
        return self.centre_north_m, self.centre_east_m

    @property
    def touchdown_ne(self) -> tuple[float, float]:
        return self.touchdown_north_m, self.touchdown_east_m

    def contains(self, north, east) -> np.ndarray:
        """Exact reference test with shapely (points on the outline count as outside)."""
        shapely.prepare(self.outline)
        return shapely.contains_xy(self.outline, np.asarray(east, float), np.asarray(north, float))

    def distance_to_centre(self, north: float, east: float) -> float:
        return float(math.hypot(north - self.centre_north_m, east - self.centre_east_m))

    def distance_to_edge(self, north: float, east: float) -> float:
        """Distance to the nearest edge of the outline (outer boundary or hole), inside or outside."""
        return float(shapely.distance(self.outline.boundary, shapely.Point(east, north)))


def triangle_slopes_deg(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Slope of every triangle, arccos(|n.z| / |n|) in degrees; NaN for degenerate triangles."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(n, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(n[:, 2]) / norm
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def landable_triangles(vertices: np.ndarray, faces: np.ndarray, config: LandingZoneConfig) -> np.ndarray:
    """Boolean mask of the triangles flat enough (and, by default, not sea) to land on."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(n, axis=1)
    # Compare cosines rather than arccos'd angles: no rounding in arccos near the threshold.
    flat = (norm > 0.0) & (np.abs(n[:, 2]) >= math.cos(math.radians(config.max_slope_deg)) * norm)
    if config.exclude_sea:
        flat &= v[f, 2].max(axis=1) > config.sea_level_m
    return flat


def edge_connected_sets(faces: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, int]:
    """Label the masked triangles by connected set, through shared edges only; -1 for unmasked ones."""
    f = np.asarray(faces, dtype=np.int64)
    idx = np.flatnonzero(mask)
    labels = np.full(len(f), -1, dtype=np.int64)
    if len(idx) == 0:
        return labels, 0
    sub = f[idx]
    edges = np.sort(np.stack([sub[:, [0, 1]], sub[:, [1, 2]], sub[:, [2, 0]]], axis=1).reshape(-1, 2), axis=1)
    key = edges[:, 0] * (int(f.max()) + 1) + edges[:, 1]
    owner = np.repeat(np.arange(len(idx)), 3)
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    # Equal keys are adjacent after sorting; chaining neighbours connects every triangle on the edge,
    # including the rare non-manifold edge shared by more than two.
    same = key[1:] == key[:-1]
    a, b = owner[:-1][same], owner[1:][same]
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(len(idx), len(idx)))
    count, sub_labels = connected_components(graph, directed=False)
    labels[idx] = sub_labels
    return labels, int(count)


def _decide_circle(outline, r_min: float, tolerance: float):
    """Largest inscribed circle (centre x, y, radius) and whether radius >= r_min, decided for sure.

    GEOS returns a centre whose clearance r is within `tolerance` below the true maximum, so the true
    radius lies in [r, r + tolerance]; refine only when r_min falls in that interval."""
    while True:
        line = shapely.maximum_inscribed_circle(outline, tolerance=tolerance)
        cx, cy = shapely.get_coordinates(line)[0]
        r = float(shapely.length(line))
        if r >= r_min:
            return cx, cy, r, True
        if r + tolerance < r_min or tolerance <= FINEST_CIRCLE_TOLERANCE_M:
            return cx, cy, r, False
        tolerance = max(tolerance / 10.0, FINEST_CIRCLE_TOLERANCE_M)


def _heights_at(points_xy: np.ndarray, zone_of_tri: np.ndarray, tri_xyz: np.ndarray) -> np.ndarray:
    """Barycentric height at one point per zone, using only that zone's triangles (vectorised)."""
    p = points_xy[zone_of_tri]
    a, b, c = tri_xyz[:, 0], tri_xyz[:, 1], tri_xyz[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        w1 = ((p[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1])) / det
        w2 = ((b[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1]) - (p[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    w0 = 1.0 - w1 - w2
    # Rank each triangle by how far outside it the point is (0 when inside) and take the best per zone.
    outside = np.maximum(0.0, -np.minimum(np.minimum(w0, w1), w2))
    outside = np.where(np.isfinite(outside), outside, np.inf)
    order = np.lexsort((outside, zone_of_tri))
    first = order[np.r_[True, zone_of_tri[order][1:] != zone_of_tri[order][:-1]]]
    w = np.stack([w0[first], w1[first], w2[first]], axis=1)
    w = np.clip(w, 0.0, None)
    w /= w.sum(axis=1, keepdims=True)
    return np.einsum("ij,ij->i", w, tri_xyz[first, :, 2])


class LandingZoneSet:
    """All landing zones of one terrain, with nearest-centre lookup and fast point-in-zone queries."""

    def __init__(self, zones: tuple[LandingZone, ...], config: LandingZoneConfig, key: str,
                 tri_xy: np.ndarray, tri_zone: np.ndarray):
        self.zones = zones
        self.config = config
        self.key = key
        self._tri_xy = tri_xy  # [T,3,2] projected corners of every zone triangle, zone by zone
        self._tri_zone = tri_zone  # [T] zone id of each row
        self._centres_ne = np.array([z.centre_ne for z in zones], dtype=np.float64).reshape(-1, 2)
        self._locators: dict[int | None, ZoneLocator] = {}  # memo: built on first use, immutable after

    def __len__(self) -> int:
        return len(self.zones)

    def __iter__(self):
        return iter(self.zones)

    def __getitem__(self, zone_id: int) -> LandingZone:
        return self.zones[zone_id]

    def zone_for(self, north: float, east: float) -> LandingZone:
        """The target zone for a victim: the zone whose geometric centre is closest (SPEC section 5)."""
        if not self.zones:
            raise UserError("no landing zone on this terrain: nothing to land on near the victim")
        d2 = (self._centres_ne[:, 0] - north) ** 2 + (self._centres_ne[:, 1] - east) ** 2
        return self.zones[int(np.argmin(d2))]

    def locator(self, zone_id: int | None = None) -> ZoneLocator:
        """Compiled point-in-zone locator for one zone (the landing target) or, with None, for all."""
        if zone_id not in self._locators:
            if zone_id is None:
                rows = slice(None)
            else:
                if not 0 <= zone_id < len(self.zones):
                    raise IndexError(f"no landing zone {zone_id}")
                rows = self._tri_zone == zone_id
            self._locators[zone_id] = ZoneLocator(build_locator(self._tri_xy[rows], self._tri_zone[rows]))
        return self._locators[zone_id]

    def zone_ids_at(self, north, east) -> np.ndarray:
        """Id of the zone under each point, -1 where none."""
        return self.locator(None).zone_ids(north, east)

    def over_landing_zone(self, north, east) -> np.ndarray:
        """True where the point is over any landing zone (vectorised over particles)."""
        return self.locator(None).contains(north, east)

    contains = over_landing_zone

    def describe_target(self, north: float, east: float) -> dict:
        """The target zone of a point and how far the point is from its centre and its edge."""
        z = self.zone_for(north, east)
        return {
            "zone_id": z.id,
            "distance_to_centre_m": z.distance_to_centre(north, east),
            "distance_to_edge_m": z.distance_to_edge(north, east),
            "inside": bool(z.contains(north, east)),
            "inscribed_radius_m": z.inscribed_radius_m,
            "area_m2": z.area_m2,
            "distance_to_touchdown_m": float(math.hypot(north - z.touchdown_north_m, east - z.touchdown_east_m)),
        }


def terrain_key(vertices: np.ndarray, faces: np.ndarray, config: LandingZoneConfig) -> str:
    """Hash of the mesh content, the parameters, the algorithm version and the GEOS version."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    h = hashlib.sha256()
    meta = {"algorithm": ALGORITHM_VERSION, "geos": shapely.geos_version_string, "config": asdict(config),
            "shapes": [v.shape, f.shape]}
    h.update(json.dumps(meta, sort_keys=True).encode())
    h.update(v.tobytes())
    h.update(f.tobytes())
    return h.hexdigest()[:24]


def _compute_arrays(v: np.ndarray, f: np.ndarray, config: LandingZoneConfig, key: str) -> dict[str, np.ndarray]:
    """The landing zones as the plain arrays of the cache file."""
    labels, count = edge_connected_sets(f, landable_triangles(v, f, config))
    tri = np.flatnonzero(labels >= 0)
    lab = labels[tri]
    corners = v[f[tri]]  # [n,3,3]
    d1 = corners[:, 1, :2] - corners[:, 0, :2]
    d2 = corners[:, 2, :2] - corners[:, 0, :2]
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    set_area = np.bincount(lab, area, minlength=count)
    r_min = config.min_radius_m
    # Cheap necessary conditions before any polygon work: the circle's area and its diameter must fit.
    lo = np.full((count, 2), np.inf)
    hi = np.full((count, 2), -np.inf)
    np.minimum.at(lo, lab, corners[:, :, :2].min(axis=1))
    np.maximum.at(hi, lab, corners[:, :, :2].max(axis=1))
    candidates = np.flatnonzero((set_area >= math.pi * r_min * r_min) & np.all(hi - lo >= 2.0 * r_min, axis=1))

    order = np.argsort(lab, kind="stable")  # triangles grouped by set, ascending triangle index within
    start = np.searchsorted(lab[order], np.arange(count + 1))
    boundary = boundary_edges(f[tri], lab, count)
    kept = []
    for s in candidates:  # a few shapely calls per candidate set (~2k on the real map), never per triangle
        rows = order[start[s]:start[s + 1]]
        edge_xy = v[boundary.edges[boundary.start[s]:boundary.start[s + 1]]][:, :, :2]
        outline = set_outline(corners[rows, :, :2], edge_xy, bool(boundary.non_manifold[s]), float(set_area[s]))
        cx, cy, r, keep = _decide_circle(outline, r_min, config.circle_tolerance_m)
        if keep:
            kept.append((int(tri[rows].min()), rows, outline, cx, cy, r))
    kept.sort(key=lambda item: item[0])  # zone ids follow the mesh's face order, whatever scipy labels

    k = len(kept)
    rows_all = np.concatenate([item[1] for item in kept]) if k else np.zeros(0, np.int64)
    sizes = np.array([len(item[1]) for item in kept], dtype=np.int64)
    zone_of_tri = np.repeat(np.arange(k), sizes)
    tri_start = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(sizes, out=tri_start[1:])
    outlines = np.array([item[2] for item in kept], dtype=object)
    wkb = [shapely.to_wkb(g) for g in outlines]
    wkb_start = np.zeros(k + 1, dtype=np.int64)
    np.cumsum([len(b) for b in wkb], out=wkb_start[1:])
    centroids = shapely.get_coordinates(shapely.centroid(outlines)) if k else np.zeros((0, 2))
    touchdown = np.array([(item[3], item[4]) for item in kept], dtype=np.float64).reshape(-1, 2)
    tri_area = np.bincount(zone_of_tri, area[rows_all], minlength=k)
    mean_z = np.bincount(zone_of_tri, area[rows_all] * corners[rows_all, :, 2].mean(axis=1), minlength=k)
    touchdown_z = _heights_at(touchdown, zone_of_tri, corners[rows_all]) if k else np.zeros(0)
    return {
        "key": np.array(key),
        "tri_start": tri_start,
        "tri_ids": tri[rows_all].astype(np.int64),
        "wkb_start": wkb_start,
        "wkb": np.frombuffer(b"".join(wkb), dtype=np.uint8),
        "area_m2": shapely.area(outlines) if k else np.zeros(0),  # the outline's: overlaps count once
        "centre_en": centroids,
        "touchdown_en": touchdown,
        "radius_m": np.array([item[5] for item in kept], dtype=np.float64),
        "mean_elevation_m": mean_z / tri_area,  # every kept triangle has a positive projected area
        "touchdown_elevation_m": touchdown_z,
    }


def _zone_set(arrays: dict[str, np.ndarray], v: np.ndarray, f: np.ndarray, config: LandingZoneConfig,
              key: str) -> LandingZoneSet:
    ts, ids, ws, wkb = arrays["tri_start"], arrays["tri_ids"], arrays["wkb_start"], arrays["wkb"].tobytes()
    k = len(ts) - 1
    outlines = shapely.from_wkb([wkb[ws[i]:ws[i + 1]] for i in range(k)]) if k else []
    zones = tuple(
        LandingZone(
            id=i,
            triangles=np.sort(ids[ts[i]:ts[i + 1]]),
            outline=outlines[i],
            area_m2=float(arrays["area_m2"][i]),
            centre_north_m=float(arrays["centre_en"][i, 1]),
            centre_east_m=float(arrays["centre_en"][i, 0]),
            touchdown_north_m=float(arrays["touchdown_en"][i, 1]),
            touchdown_east_m=float(arrays["touchdown_en"][i, 0]),
            inscribed_radius_m=float(arrays["radius_m"][i]),
            mean_elevation_m=float(arrays["mean_elevation_m"][i]),
            touchdown_elevation_m=float(arrays["touchdown_elevation_m"][i]),
        )
        for i in range(k)
    )
    tri_zone = np.repeat(np.arange(k, dtype=np.int32), np.diff(ts))
    tri_xy = np.ascontiguousarray(v[f[ids]][:, :, :2])
    return LandingZoneSet(zones, config, key, tri_xy, tri_zone)


def _mesh_arrays(mesh_or_vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    if faces is None:
        if not (hasattr(mesh_or_vertices, "vertices") and hasattr(mesh_or_vertices, "faces")):
            raise TypeError("pass a trimesh.Trimesh, or vertices [V,3] and faces [F,3]")
        mesh_or_vertices, faces = mesh_or_vertices.vertices, mesh_or_vertices.faces
    v = np.ascontiguousarray(mesh_or_vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"vertices must be [V,3] and faces [F,3], got {v.shape} and {f.shape}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("a face refers to a vertex that does not exist")
    return v, f


def compute_landing_zones(mesh_or_vertices, faces=None, config: LandingZoneConfig = LandingZoneConfig()
                          ) -> LandingZoneSet:
    """Build the landing zones from scratch (no cache). Mesh frame: x = east, y = north, z = up (m)."""
    v, f = _mesh_arrays(mesh_or_vertices, faces)
    key = terrain_key(v, f, config)
    return _zone_set(_compute_arrays(v, f, config, key), v, f, config, key)


def landing_zones(mesh_or_vertices, faces=None, *, config: LandingZoneConfig = LandingZoneConfig(),
                  cache_dir: str | Path | None = None, use_cache: bool = True) -> LandingZoneSet:
    """The landing zones of a terrain, from the on-disk cache when a valid entry exists.

    cache_dir: None means $SM2P_CACHE_DIR or ~/.cache/sm2p. A missing, corrupted or stale cache file is
    rebuilt and rewritten (with a warning for a corrupted one); an unwritable cache only warns."""
    v, f = _mesh_arrays(mesh_or_vertices, faces)
    key = terrain_key(v, f, config)
    if not use_cache:
        return _zone_set(_compute_arrays(v, f, config, key), v, f, config, key)
    path = cache_path(Path(cache_dir) if cache_dir is not None else default_cache_dir(), key)
    arrays = read_zone_arrays(path, key, len(f))
    if arrays is None:
        arrays = _compute_arrays(v, f, config, key)
        write_zone_arrays(path, arrays)
    return _zone_set(arrays, v, f, config, key)


def landing_zone_benchmark(mesh, cache_dir: str | Path, config: LandingZoneConfig = LandingZoneConfig(),
                           seed: int = 0) -> dict:
    """Build time from scratch (cache file removed first), cached load time, zone count, query cost."""
    v, f = _mesh_arrays(mesh, None)
    path = cache_path(Path(cache_dir), terrain_key(v, f, config))
    path.unlink(missing_ok=True)
    t0 = time.perf_counter()
    built = landing_zones(v, f, config=config, cache_dir=cache_dir)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    cached = landing_zones(v, f, config=config, cache_dir=cache_dir)
    cached_s = time.perf_counter() - t0
    if len(cached) != len(built):
        raise RuntimeError("cached landing zones differ from the freshly built ones")
    # Whether the second load could have come from the file: a timing ratio cannot say so on a loaded machine.
    cache_hit = read_zone_arrays(path, terrain_key(v, f, config), len(f)) is not None
    result = {"lz_build_s": round(build_s, 3), "lz_cached_s": round(cached_s, 3), "lz_count": len(built),
              "lz_cache_hit": cache_hit}
    if len(built):
        # Particle-sized batch scattered around the largest zone's touchdown point.
        big = max(built, key=lambda z: z.area_m2)
        rng = np.random.default_rng(seed)
        north = big.touchdown_north_m + rng.normal(0.0, 100.0, 1000)
        east = big.touchdown_east_m + rng.normal(0.0, 100.0, 1000)
        target = cached.locator(big.id)
        everywhere = cached.locator(None)
        target.contains(north, east)  # compile / load the numba cache outside the timing
        result["lz_target_contains_us_per_1000"] = round(_best_us(lambda: target.contains(north, east)), 1)
        result["lz_any_contains_us_per_1000"] = round(_best_us(lambda: everywhere.contains(north, east)), 1)
        result["lz_shapely_contains_us_per_1000"] = round(_best_us(lambda: big.contains(north, east)), 1)
    return result


def _best_us(fn, repeats: int = 50) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e6
