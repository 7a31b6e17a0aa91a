"""Landing zones on small meshes whose answer is known by construction (x = east, y = north, z = up)."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import shapely
import trimesh

from scenarios.errors import UserError
from scenarios.landing_zones import (
    LandingZoneConfig,
    compute_landing_zones,
    edge_connected_sets,
    landable_triangles,
    landing_zones,
    terrain_key,
    triangle_slopes_deg,
)
from scenarios.lz_cache import cache_path

R_MIN = math.sqrt(75.0)


def grid(xs, ys, z=None, keep_cell=None):
    """Vertices and faces of a grid (two triangles per cell); z(x, y) heights; keep_cell(x, y) of a cell's
    lower-left corner decides whether its triangles exist."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    xx, yy = np.meshgrid(xs, ys)
    zz = np.zeros_like(xx) if z is None else z(xx, yy)
    vertices = np.column_stack([xx.ravel(), yy.ravel(), zz.ravel() + 0.0 * xx.ravel()])
    idx = np.arange(xx.size).reshape(xx.shape)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    d, e = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    keep = np.ones(a.shape, bool) if keep_cell is None else keep_cell(xx[:-1, :-1].ravel(), yy[:-1, :-1].ravel())
    faces = np.concatenate([np.column_stack([a, b, e])[keep], np.column_stack([a, e, d])[keep]])
    return vertices, faces


def square(x0, y0, side, z=10.0):
    """One square of two triangles."""
    v = np.array([[x0, y0, z], [x0 + side, y0, z], [x0 + side, y0 + side, z], [x0, y0 + side, z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def test_flat_square_is_one_zone_with_half_side_radius():
    v, f = grid(np.linspace(0, 40, 9), np.linspace(0, 40, 9), z=lambda x, y: np.full_like(x, 50.0))
    zones = compute_landing_zones(v, f)
    assert len(zones) == 1
    z = zones[0]
    assert z.inscribed_radius_m == pytest.approx(20.0, abs=0.05)
    assert z.area_m2 == pytest.approx(1600.0)
    assert (z.centre_north_m, z.centre_east_m) == pytest.approx((20.0, 20.0))
    assert z.touchdown_ne == pytest.approx((20.0, 20.0), abs=0.1)
    assert z.mean_elevation_m == pytest.approx(50.0)
    assert z.touchdown_elevation_m == pytest.approx(50.0)
    assert sorted(z.triangles.tolist()) == list(range(len(f)))
    assert z.outline.area == pytest.approx(1600.0)


def test_steep_ridge_cuts_the_square_into_two_zones():
    # A 20 m high ridge along x = 30 (5 m grid): every triangle touching it is ~76 deg steep.
    v, f = grid(np.arange(0, 61, 5), np.arange(0, 31, 5), z=lambda x, y: np.where(x == 30, 20.0, 0.0) + 1.0)
    zones = compute_landing_zones(v, f)
    assert len(zones) == 2
    west, east = sorted(zones, key=lambda z: z.centre_east_m)
    for z, cx in ((west, 12.5), (east, 47.5)):
        assert z.area_m2 == pytest.approx(25 * 30)
        assert z.inscribed_radius_m == pytest.approx(12.5, abs=0.05)
        assert z.centre_ne == pytest.approx((15.0, cx))
    # Without the ridge the same grid is a single zone: the test would notice a connectivity bug.
    flat_v = v.copy()
    flat_v[:, 2] = 1.0
    assert len(compute_landing_zones(flat_v, f)) == 1


def test_l_shape_inscribed_circle_touches_the_reentrant_corner():
    # L = [0,40]x[0,20] U [0,20]x[0,40]: the circle touching x=0, y=0 and the corner (20,20) has
    # radius c with sqrt(2)(20 - c) = c, i.e. c = 40 - 20 sqrt(2).
    v, f = grid(np.arange(0, 41, 5), np.arange(0, 41, 5), z=lambda x, y: np.full_like(x, 5.0),
                keep_cell=lambda x, y: (x < 20) | (y < 20))
    zones = compute_landing_zones(v, f)
    assert len(zones) == 1
    z = zones[0]
    expected = 40 - 20 * math.sqrt(2)
    assert z.inscribed_radius_m == pytest.approx(expected, abs=0.05)
    assert z.inscribed_radius_m <= expected + 1e-9  # GEOS's answer is a real clearance, never above it
    assert z.touchdown_ne == pytest.approx((expected, expected), abs=0.3)
    assert z.area_m2 == pytest.approx(1200.0)
    # The centroid of an L is its area-weighted centre: (800*(20,10) + 400*(10,30)) / 1200 in (x, y).
    assert (z.centre_east_m, z.centre_north_m) == pytest.approx((50 / 3, 50 / 3))


def test_ring_with_a_hole_keeps_the_hole_in_its_outline():
    v, f = grid(np.arange(0, 61, 5), np.arange(0, 61, 5), z=lambda x, y: np.full_like(x, 5.0),
                keep_cell=lambda x, y: ~((x >= 20) & (x < 40) & (y >= 20) & (y < 40)))
    (z,) = compute_landing_zones(v, f)
    assert len(z.outline.interiors) == 1
    assert z.area_m2 == pytest.approx(3600 - 400)
    assert z.inscribed_radius_m == pytest.approx(40 - 20 * math.sqrt(2), abs=0.05)
    assert not z.contains(30.0, 30.0) and z.contains(10.0, 10.0)
    assert z.distance_to_edge(30.0, 30.0) == pytest.approx(10.0)


def diamond(r, z=10.0):
    """A square of side 2r turned 45 degrees about (0, 0): inscribed radius r, bounding box 2r*sqrt(2)."""
    h = r * math.sqrt(2)
    v = np.array([[h, 0, z], [0, h, z], [-h, 0, z], [0, -h, z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def equilateral(r, z=10.0):
    """One equilateral triangle with incircle radius r centred on (0, 0)."""
    ang = np.radians([90.0, 210.0, 330.0])
    v = np.column_stack([2 * r * np.cos(ang), 2 * r * np.sin(ang), np.full(3, z)])
    return v, np.array([[0, 1, 2]])


@pytest.mark.parametrize("shape", [diamond, equilateral])
@pytest.mark.parametrize("eps, kept", [(-1e-3, False), (1e-3, True)])
def test_radius_threshold_is_decided_exactly(shape, eps, kept):
    # Inscribed radius just under / just over sqrt(75) m, finer than the 0.05 m default circle
    # tolerance, with bounding boxes wide enough to pass the cheap pre-filters: the circle decides.
    v, f = shape(R_MIN + eps)
    zones = compute_landing_zones(v, f)
    assert len(zones) == (1 if kept else 0)
    if kept:
        assert R_MIN <= zones[0].inscribed_radius_m <= R_MIN + eps + 1e-9
        assert zones[0].touchdown_ne == pytest.approx((0.0, 0.0), abs=2e-3)


def l_shape(arm):
    """L = [0,2w]x[0,w] U [0,w]x[0,2w] as grid triangles; inscribed radius (2 - sqrt 2) w."""
    ticks = np.linspace(0.0, 2 * arm, 5)
    return grid(ticks, ticks, z=lambda x, y: np.full_like(x, 7.0),
                keep_cell=lambda x, y: (x < arm - 1e-9) | (y < arm - 1e-9))


@pytest.mark.parametrize("eps, kept", [(-1e-3, False), (1e-3, True)])
def test_first_circle_below_threshold_is_refined_before_deciding(eps, kept):
    # An L whose inscribed radius is 1 mm off the threshold. GEOS's first answer at the default 0.05 m
    # tolerance is below the threshold even when the true radius is above it (checked here, so the
    # test really exercises the refinement): deciding on it would wrongly reject the zone.
    arm = (R_MIN + eps) / (2 - math.sqrt(2))
    v, f = l_shape(arm)
    outline = shapely.union_all(shapely.polygons(v[f][:, :, :2]))
    first = shapely.maximum_inscribed_circle(outline, tolerance=LandingZoneConfig().circle_tolerance_m)
    assert shapely.length(first) < R_MIN
    zones = compute_landing_zones(v, f)
    assert len(zones) == (1 if kept else 0)
    if kept:
        assert R_MIN <= zones[0].inscribed_radius_m <= R_MIN + eps + 1e-9


@pytest.mark.parametrize("eps", [-1e-3, 1e-3])
def test_axis_aligned_square_near_threshold_is_decided_by_the_prefilter(eps):
    v, f = square(0.0, 0.0, 2 * (R_MIN + eps))
    assert len(compute_landing_zones(v, f)) == (1 if eps > 0 else 0)


def test_tilted_zone_elevations_follow_the_plane():
    t = math.tan(math.radians(5.0))
    plane = lambda x, y: 200.0 + t * (x + 0.5 * y)  # noqa: E731 - a one-line height field
    v, f = grid(np.arange(0, 41, 5), np.arange(0, 41, 5), z=plane, keep_cell=lambda x, y: (x < 20) | (y < 20))
    (z,) = compute_landing_zones(v, f)
    # A linear height field averages to its value at the centroid.
    assert z.mean_elevation_m == pytest.approx(plane(z.centre_east_m, z.centre_north_m))
    assert z.touchdown_elevation_m == pytest.approx(plane(z.touchdown_east_m, z.touchdown_north_m))


def test_zone_ids_follow_the_mesh_face_order():
    v, f = grid(np.arange(0, 101, 5), np.arange(0, 31, 5),
                z=lambda x, y: np.where((x == 30) | (x == 65), 20.0, 0.0) + 1.0)
    zones = compute_landing_zones(v, f)
    assert len(zones) == 3
    assert [z.id for z in zones] == [0, 1, 2]
    firsts = [int(z.triangles.min()) for z in zones]
    assert firsts == sorted(firsts)


def test_thin_strip_with_ample_area_is_rejected():
    v, f = grid(np.arange(0, 201, 10), np.array([0.0, 8.0]), z=lambda x, y: np.full_like(x, 3.0))
    assert shapely.area(shapely.polygons(v[f][:, :, :2])).sum() > 75 * math.pi  # the area pre-filter passes
    assert len(compute_landing_zones(v, f)) == 0


@pytest.mark.parametrize("slope_deg, kept", [(9.0 - 0.01, True), (9.0 + 0.01, False)])
def test_slope_threshold(slope_deg, kept):
    t = math.tan(math.radians(slope_deg))
    v, f = grid(np.linspace(0, 40, 5), np.linspace(0, 40, 5), z=lambda x, y: 100.0 + t * x)
    np.testing.assert_allclose(triangle_slopes_deg(v, f), slope_deg, atol=1e-9)
    assert len(compute_landing_zones(v, f)) == (1 if kept else 0)


def test_custom_slope_threshold_is_honoured():
    t = math.tan(math.radians(12.0))
    v, f = grid(np.linspace(0, 40, 5), np.linspace(0, 40, 5), z=lambda x, y: 100.0 + t * y)
    assert len(compute_landing_zones(v, f)) == 0
    assert len(compute_landing_zones(v, f, config=LandingZoneConfig(max_slope_deg=15.0))) == 1


def test_triangles_touching_only_at_a_vertex_are_not_connected():
    v1, f1 = square(0.0, 0.0, 20.0)
    v2, f2 = square(20.0, 20.0, 20.0)  # its corner (20, 20) is v1's corner (20, 20)
    v = np.vstack([v1, v2[1:]])
    f2 = f2 + len(v1) - 1
    f2[f2 == len(v1) - 1] = 2  # reuse the shared corner's index: a real shared vertex
    f = np.vstack([f1, f2])
    labels, count = edge_connected_sets(f, np.ones(len(f), bool))
    assert count == 2 and labels[0] == labels[1] != labels[2] == labels[3]
    zones = compute_landing_zones(v, f)
    assert len(zones) == 2
    # Sharing an edge instead does connect them.
    v3, f3 = square(20.0, 0.0, 20.0)
    v = np.vstack([v1, v3[[1, 2]]])
    f = np.vstack([f1, np.array([[1, 4, 5], [1, 5, 2]])])
    assert len(compute_landing_zones(v, f)) == 1
    assert compute_landing_zones(v, f)[0].inscribed_radius_m == pytest.approx(10.0, abs=0.05)


def test_sea_is_not_landable_unless_asked():
    v, f = grid(np.linspace(0, 40, 5), np.linspace(0, 40, 5))  # z = 0: the sea
    assert not landable_triangles(v, f, LandingZoneConfig()).any()
    assert len(compute_landing_zones(v, f)) == 0
    assert len(compute_landing_zones(v, f, config=LandingZoneConfig(exclude_sea=False))) == 1


def test_degenerate_triangles_are_ignored():
    v, f = square(0.0, 0.0, 40.0)
    f = np.vstack([f, [[0, 0, 2]], [[1, 1, 1]]])
    assert np.isnan(triangle_slopes_deg(v, f)[2:]).all()
    (z,) = compute_landing_zones(v, f)
    assert sorted(z.triangles.tolist()) == [0, 1]


@pytest.mark.parametrize("moved_to", [(45.0, 20.0), (-5.0, 20.0)])
def test_folded_projection_falls_back_to_a_full_union(moved_to):
    # Moving a square's centre vertex outside it folds two triangles over the others; coverage_union
    # refuses such input, the general union must take over and count the overlap once.
    xy = np.array([[0, 0], [40, 0], [40, 40], [0, 40], moved_to], float)
    v = np.column_stack([xy, np.full(5, 3.0)])
    f = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    (z,) = compute_landing_zones(v, f)
    assert z.outline.is_valid
    assert z.area_m2 == pytest.approx(1700.0)  # the 40 x 40 square plus the 5 m deep tip: 1600 + 100
    assert z.inscribed_radius_m == pytest.approx(20.0, abs=0.05)


def test_bad_config_and_mesh_are_reported():
    with pytest.raises(UserError, match="max_slope_deg"):
        LandingZoneConfig(max_slope_deg=95.0)
    with pytest.raises(UserError, match="min_radius_m"):
        LandingZoneConfig(min_radius_m=0.0)
    with pytest.raises(ValueError, match="vertex"):
        compute_landing_zones(np.zeros((3, 3)), np.array([[0, 1, 3]]))


def two_zone_mesh():
    return grid(np.arange(0, 61, 5), np.arange(0, 31, 5), z=lambda x, y: np.where(x == 30, 20.0, 0.0) + 1.0)


def test_zone_for_picks_the_nearest_geometric_centre():
    zones = compute_landing_zones(*two_zone_mesh())
    west, east = sorted(zones, key=lambda z: z.centre_east_m)
    assert zones.zone_for(15.0, 29.0) is west  # 16.5 m from the west centre, 18.5 m from the east one
    assert zones.zone_for(15.0, 31.0) is east
    assert zones.zone_for(-500.0, 100.0) is east
    empty = compute_landing_zones(*grid(np.linspace(0, 4, 2), np.linspace(0, 4, 2), lambda x, y: x + 1.0))
    with pytest.raises(UserError, match="no landing zone"):
        empty.zone_for(0.0, 0.0)


def test_point_queries_agree_with_shapely():
    zones = compute_landing_zones(*two_zone_mesh())
    rng = np.random.default_rng(3)
    north = rng.uniform(-10, 40, 5000)
    east = rng.uniform(-10, 70, 5000)
    expected = np.full(north.shape, -1)
    for z in zones:
        expected[z.contains(north, east)] = z.id
    # Boundary points may legitimately differ (closed triangles vs shapely's open interior): skip them.
    near_edge = np.zeros(north.shape, bool)
    for z in zones:
        near_edge |= shapely.dwithin(z.outline.boundary, shapely.points(east, north), 1e-9)
    ids = zones.zone_ids_at(north, east)
    assert np.array_equal(ids[~near_edge], expected[~near_edge])
    assert np.array_equal(zones.over_landing_zone(north, east), ids >= 0)
    assert 0 < (ids == 0).sum() and 0 < (ids == 1).sum() and 0 < (ids == -1).sum()
    for z in zones:
        target = zones.locator(z.id).contains(north, east)
        assert np.array_equal(target, ids == z.id)
    # Shapes are kept, NaN positions are never over a zone, points on a shared edge are inside.
    assert zones.over_landing_zone(north.reshape(50, 100), east.reshape(50, 100)).shape == (50, 100)
    assert not zones.over_landing_zone(np.array([np.nan]), np.array([10.0]))[0]
    assert zones.over_landing_zone(np.array([10.0]), np.array([10.0]))[0]


# --- cache -----------------------------------------------------------------------------------------

def same_zones(a, b):
    assert len(a) == len(b)
    for za, zb in zip(a, b):
        assert np.array_equal(za.triangles, zb.triangles)
        assert shapely.equals_exact(za.outline, zb.outline, 0.0)
        assert (za.area_m2, za.inscribed_radius_m, za.centre_ne, za.touchdown_ne, za.mean_elevation_m) == \
               (zb.area_m2, zb.inscribed_radius_m, zb.centre_ne, zb.touchdown_ne, zb.mean_elevation_m)


def test_cache_hit_returns_the_same_zones_quickly(tmp_path, monkeypatch):
    v, f = two_zone_mesh()
    built = landing_zones(v, f, cache_dir=tmp_path)
    path = cache_path(tmp_path, terrain_key(v, f, LandingZoneConfig()))
    assert path.is_file()
    assert not list(path.parent.glob("*.tmp"))  # the temporary file was moved into place

    import scenarios.landing_zones as lz

    def no_rebuild(*args, **kwargs):
        raise AssertionError("a cache hit must not rebuild")

    monkeypatch.setattr(lz, "_compute_arrays", no_rebuild)
    cached = landing_zones(v, f, cache_dir=tmp_path)      # (no rebuild: the monkeypatch above would raise)
    same_zones(built, cached)
    assert np.array_equal(cached.zone_ids_at(np.array([15.0, 15.0]), np.array([10.0, 50.0])), [0, 1])


def test_cache_key_changes_with_terrain_and_parameters(tmp_path):
    v, f = two_zone_mesh()
    k = terrain_key(v, f, LandingZoneConfig())
    v2 = v.copy()
    v2[0, 2] += 1e-6
    assert terrain_key(v2, f, LandingZoneConfig()) != k
    assert terrain_key(v, f, LandingZoneConfig(max_slope_deg=8.0)) != k
    assert terrain_key(v, f[::-1], LandingZoneConfig()) != k
    assert len(landing_zones(v, f, cache_dir=tmp_path)) == 2
    assert len(landing_zones(v, f, config=LandingZoneConfig(max_slope_deg=80.0), cache_dir=tmp_path)) == 1


def test_env_var_chooses_the_default_cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("SM2P_CACHE_DIR", str(tmp_path))
    v, f = two_zone_mesh()
    landing_zones(v, f)
    assert cache_path(tmp_path, terrain_key(v, f, LandingZoneConfig())).is_file()


def corrupt_garbage(path):
    path.write_bytes(b"this is not a zip file")


def corrupt_truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def corrupt_flip_a_byte(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(data))


def corrupt_inconsistent(path):
    with np.load(path) as npz:
        arrays = dict(npz)
    arrays["tri_ids"] = arrays["tri_ids"] + 10_000  # out of range of the mesh
    with path.open("wb") as fh:
        np.savez(fh, **arrays)


def corrupt_wrong_key(path):
    with np.load(path) as npz:
        arrays = dict(npz)
    arrays["key"] = np.array("someone else's terrain")
    with path.open("wb") as fh:
        np.savez(fh, **arrays)


@pytest.mark.parametrize("corrupt", [corrupt_garbage, corrupt_truncate, corrupt_flip_a_byte,
                                     corrupt_inconsistent, corrupt_wrong_key])
def test_corrupted_cache_is_rebuilt(tmp_path, corrupt):
    v, f = two_zone_mesh()
    built = landing_zones(v, f, cache_dir=tmp_path)
    path = cache_path(tmp_path, terrain_key(v, f, LandingZoneConfig()))
    good = path.read_bytes()
    corrupt(path)
    assert path.read_bytes() != good
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rebuilt = landing_zones(v, f, cache_dir=tmp_path)
    same_zones(built, rebuilt)
    assert any("landing-zone cache" in str(w.message) for w in caught)
    # The file was rewritten: the next load is a clean hit.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        same_zones(built, landing_zones(v, f, cache_dir=tmp_path))


def test_unwritable_cache_only_warns(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache directory should be")
    v, f = two_zone_mesh()
    with pytest.warns(RuntimeWarning, match="cannot write"):
        zones = landing_zones(v, f, cache_dir=blocker)
    assert len(zones) == 2


def test_trimesh_input_matches_arrays(tmp_path):
    v, f = two_zone_mesh()
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    same_zones(landing_zones(mesh, use_cache=False), compute_landing_zones(v, f))
