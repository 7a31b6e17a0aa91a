"""Landing zones on the real Cap Corse mesh (skipped when ../shared/data is absent)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from scenarios.landing_zones import (
    LandingZoneConfig,
    edge_connected_sets,
    landable_triangles,
    landing_zone_benchmark,
    landing_zones,
    triangle_slopes_deg,
)

pytestmark = pytest.mark.real_terrain

R_MIN = math.sqrt(75.0)
VICTIMS = {"Victim #1": (42.667617, 9.392734), "Victim #2": (42.732068, 9.363066), "Victim #3": (42.688724, 9.384275)}


@pytest.fixture(scope="module")
def frame():
    from scenarios.geodesy import CAP_CORSE, LocalFrame

    return LocalFrame.for_bounds(CAP_CORSE)


@pytest.fixture(scope="module")
def mesh(real_terrain_path, frame):
    from scenarios.geodesy import CAP_CORSE
    from scenarios.terrain_sources import load_obj_terrain

    return load_obj_terrain(real_terrain_path, frame, CAP_CORSE).mesh()


@pytest.fixture(scope="module")
def zones(mesh, tmp_path_factory):
    return landing_zones(mesh, cache_dir=tmp_path_factory.mktemp("lz-real"))


def test_the_benchmark_builds_then_loads_the_same_zones(mesh, zones, tmp_path):
    """The benchmark's build (cache removed first) and cached load give the zones the fixture built; its
    times are the benchmark's to report (`sm2p bench world`), not a test's to judge."""
    result = landing_zone_benchmark(mesh, tmp_path)
    assert len(mesh.faces) == 93_484
    assert result["lz_count"] == len(zones) > 100
    assert len(list(tmp_path.iterdir())) == 1                      # the one cache file it wrote and read
    assert result["lz_build_s"] > 0 and result["lz_cached_s"] > 0


def test_every_zone_is_flat_maximal_and_wide_enough(mesh, zones):
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    slopes = triangle_slopes_deg(v, f)
    labels, _ = edge_connected_sets(f, landable_triangles(v, f, LandingZoneConfig()))
    seen = np.zeros(len(f), bool)
    for z in zones:
        assert np.all(slopes[z.triangles] <= 9.0)
        assert np.all(v[f[z.triangles], 2].max(axis=1) > 0.0)  # not sea
        assert z.inscribed_radius_m >= R_MIN
        # The zone is one whole edge-connected set: nothing landable sticks out of it.
        lab = np.unique(labels[z.triangles])
        assert len(lab) == 1 and np.array_equal(np.flatnonzero(labels == lab[0]), z.triangles)
        assert not seen[z.triangles].any()
        seen[z.triangles] = True
        assert z.outline.is_valid
        assert abs(z.outline.area - z.area_m2) < 1e-6 * z.area_m2
        # The touchdown circle lies inside the outline (up to GEOS's rounding).
        assert z.distance_to_edge(z.touchdown_north_m, z.touchdown_east_m) >= z.inscribed_radius_m - 1e-6
        assert z.contains(z.touchdown_north_m, z.touchdown_east_m)


def test_rejected_sets_have_no_wide_enough_circle(mesh, zones):
    # Independent check of the threshold with a different union (the general one) and a fine tolerance.
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    labels, count = edge_connected_sets(f, landable_triangles(v, f, LandingZoneConfig()))
    kept = {int(labels[z.triangles[0]]) for z in zones}
    tri = np.flatnonzero(labels >= 0)
    polygons = shapely.polygons(v[f[tri]][:, :, :2])
    order = np.argsort(labels[tri], kind="stable")
    start = np.searchsorted(labels[tri][order], np.arange(count + 1))
    rejected = [s for s in range(count) if s not in kept]
    assert rejected  # the real map has small flat patches
    outlines = [shapely.union_all(polygons[order[start[s]:start[s + 1]]]) for s in rejected]
    radii = shapely.length(shapely.maximum_inscribed_circle(np.array(outlines, dtype=object), tolerance=1e-3))
    assert np.all(radii < R_MIN)


def test_victims_target_zones(zones, frame):
    centres = np.array([z.centre_ne for z in zones])
    for name, (lat, lon) in VICTIMS.items():
        north, east = (float(c) for c in frame.to_local(lat, lon))
        target = zones.zone_for(north, east)
        brute = int(np.argmin(np.hypot(centres[:, 0] - north, centres[:, 1] - east)))
        assert target.id == brute, name
        info = zones.describe_target(north, east)
        # A target zone a helicopter crew would accept walking from: within 1 km of the victim.
        assert info["distance_to_centre_m"] < 1000.0, (name, info)
        assert info["distance_to_edge_m"] <= info["distance_to_centre_m"] + target.inscribed_radius_m


def test_map_wide_queries_agree_with_shapely(zones, frame):
    rng = np.random.default_rng(11)
    n0, e0 = (float(c) for c in frame.to_local(*VICTIMS["Victim #1"]))
    north = n0 + rng.normal(0.0, 1500.0, 20_000)
    east = e0 + rng.normal(0.0, 1500.0, 20_000)
    ids = zones.zone_ids_at(north, east)
    tree = shapely.STRtree([z.outline for z in zones])
    pts = shapely.points(east, north)
    point_idx, zone_idx = tree.query(pts, predicate="within")
    expected = np.full(len(north), -1)
    expected[point_idx] = zone_idx
    near_edge = np.zeros(len(north), bool)
    pi, zi = tree.query(pts, predicate="dwithin", distance=1e-6)
    boundary = shapely.boundary(np.array([zones[int(k)].outline for k in zi], dtype=object))
    near_edge[pi[shapely.dwithin(boundary, pts[pi], 1e-6)]] = True
    assert np.array_equal(ids[~near_edge], expected[~near_edge])
    assert (ids >= 0).sum() > 100
    target = zones.zone_for(n0, e0)
    assert np.array_equal(zones.locator(target.id).contains(north, east), ids == target.id)


def test_the_readme_figures_of_the_real_mesh(zones, frame):
    """The deterministic figures the README quotes (section "Landing zones"): 1,928 zones, the victims'
    target zone centres 30, 176 and 371 m away."""
    assert len(zones) == 1928
    distances = {}
    for name, (lat, lon) in VICTIMS.items():
        north, east = (float(c) for c in frame.to_local(lat, lon))
        distances[name] = zones.describe_target(north, east)["distance_to_centre_m"]
    # Measured 30.4, 175.5 and 370.5 m: the README's whole metres, to within a metre.
    assert distances == pytest.approx({"Victim #1": 30.0, "Victim #2": 176.0, "Victim #3": 371.0}, abs=1.0)
