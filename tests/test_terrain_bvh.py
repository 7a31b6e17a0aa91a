"""The tiled terrain BVH of the exact check answers as one BVH over the whole mesh would."""
import fcl
import numpy as np
import pytest

from scenarios.collision import CollisionWorld, Hit
from scenarios.default_terrain import default_terrain
from scenarios.geodesy import CAP_CORSE, LocalFrame
from scenarios.no_fly import ZoneSet
from scenarios.obstacles import ObstacleSet
from scenarios.terrain_bvh import TiledTerrainBVH

RADIUS = 10.0


@pytest.fixture(scope="module")
def mesh_neh():
    world = CollisionWorld(default_terrain(LocalFrame.for_bounds(CAP_CORSE), CAP_CORSE), ObstacleSet.build([]), ZoneSet(),
                           radius_m=RADIUS)
    return world, *world._mesh_neh()


@pytest.fixture(scope="module")
def whole(mesh_neh):
    """The reference: one fcl BVH over every triangle (what the exact check built before the tiles)."""
    _, v, f = mesh_neh
    model = fcl.BVHModel()
    model.beginModel(len(v), len(f))
    model.addSubModel(v, f)
    model.endModel()
    return fcl.CollisionObject(model, fcl.Transform())


def _ball(p):
    return fcl.CollisionObject(fcl.Sphere(RADIUS), fcl.Transform(np.asarray(p, dtype=float)))


def _near_surface_points(world, rng, n, tile_m, origin):
    """Points within a few metres of the surface, half of them within 15 m of a tile boundary."""
    north = rng.uniform(-9000, 9000, n)
    east = rng.uniform(-9000, 9000, n)
    snap = rng.random(n) < 0.5
    for arr, o in ((north, origin[0]), (east, origin[1])):
        edge = o + np.round((arr - o) / tile_m) * tile_m
        arr[snap] = edge[snap] + rng.uniform(-15, 15, snap.sum())
    ground = world.terrain.surface(north, east)
    return np.column_stack([north, east, np.maximum(ground, 0.0) + rng.uniform(-2, 14, n)])


@pytest.mark.slow          # the whole-mesh reference BVH and the embedded terrain: ~15 s with the tests below
@pytest.mark.parametrize("tile_m", [1000.0, 230.0])
def test_tiles_collide_exactly_as_the_whole_mesh(mesh_neh, whole, tile_m):
    world, v, f = mesh_neh
    tiles = TiledTerrainBVH(v, f, margin_m=RADIUS + 0.5, tile_m=tile_m)
    pts = _near_surface_points(world, np.random.default_rng(5), 400, tile_m, tiles.origin)
    ref = np.array([fcl.collide(_ball(p), whole, fcl.CollisionRequest(), fcl.CollisionResult()) for p in pts])
    got = np.array([tiles.collide(_ball(p), p, RADIUS) for p in pts])
    assert 60 < ref.sum() < 340          # both answers occur, so the comparison means something
    assert np.array_equal(got, ref)
    queried = {tiles.tile_of(p[0], p[1]) for p in pts}
    assert tiles.tiles_built == len(queried) < len(pts)   # one build per tile a query fell in, no more


@pytest.mark.slow
def test_tile_distance_is_the_whole_mesh_distance_or_declined(mesh_neh, whole):
    world, v, f = mesh_neh
    tiles = TiledTerrainBVH(v, f, margin_m=50.0, tile_m=500.0)
    rng = np.random.default_rng(8)
    pts = _near_surface_points(world, rng, 300, 500.0, tiles.origin)
    pts[:, 2] += rng.uniform(0, 80, len(pts))           # some beyond the margin: declined
    answered = 0
    for p in pts:
        d = tiles.distance(_ball(p), p, RADIUS)
        ref = fcl.distance(_ball(p), whole, fcl.DistanceRequest(), fcl.DistanceResult())
        if d is not None:
            answered += 1
            assert d == pytest.approx(ref, abs=1e-6)
        else:
            # declined only where the tile cannot know: touching, or the nearest point beyond the margin
            assert ref < 1e-9 or ref + RADIUS > 50.0 - 1e-6
    assert 50 < answered < len(pts)


@pytest.mark.slow
def test_exact_check_uses_tiles_and_stays_truthful(mesh_neh, whole):
    world, v, f = mesh_neh
    fresh = CollisionWorld(world.terrain, ObstacleSet.build([]), ZoneSet(), radius_m=RADIUS)
    fresh.prepare_exact()
    assert fresh.exact_ready and fresh._terrain_fcl is None      # no whole-mesh BVH was built
    pts = _near_surface_points(world, np.random.default_rng(11), 300, 1000.0, fresh._fcl_tiles().origin)
    for p in pts:
        touches = fcl.collide(_ball(p), whole, fcl.CollisionRequest(), fcl.CollisionResult())
        below = p[2] <= float(world.terrain.surface(p[0], p[1])) or p[2] < RADIUS
        assert (fresh.check_exact(p)[0] == Hit.TERRAIN) == (touches or below)


def test_a_triangle_larger_than_a_tile_is_in_every_tile_it_spans():
    v = np.array([[0.0, 0.0, 0.0], [5000.0, 0.0, 0.0], [0.0, 5000.0, 0.0]])
    tiles = TiledTerrainBVH(v, np.array([[0, 1, 2]]), margin_m=20.0, tile_m=1000.0)
    assert tiles.collide(_ball((2400.0, 2400.0, 5.0)), (2400.0, 2400.0, 5.0), RADIUS)
    assert not tiles.collide(_ball((2400.0, 2400.0, 15.0)), (2400.0, 2400.0, 15.0), RADIUS)
    assert not tiles.collide(_ball((4000.0, 4000.0, 5.0)), (4000.0, 4000.0, 5.0), RADIUS)   # beyond the hypotenuse
    with pytest.raises(ValueError, match="margin"):
        tiles.collide(_ball((0.0, 0.0, 0.0)), (0.0, 0.0, 0.0), 25.0)
