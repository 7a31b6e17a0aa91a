"""Voronoi regions, edges cut by no-fly zones, the SSP's view of the roadmap, the map layer."""
from __future__ import annotations

import numpy as np
import pytest

from planners.roadmap.regions import VoronoiRegions, edge_pairs_crossing_zones, edges_crossing_zones
from scenarios.no_fly import NoFlyZone, ZoneSet


def _brute_regions(vertices, points):
    d = np.linalg.norm(points[:, None, :3] - vertices[None, :, :], axis=2)
    return np.argmin(d, axis=1)


@pytest.fixture(scope="module")
def vertices():
    rng = np.random.default_rng(11)
    return rng.uniform([-5000, -5000, 0], [5000, 5000, 1500], size=(200, 3))


def test_single_and_batch_lookup_agree_with_brute_force(vertices):
    rng = np.random.default_rng(12)
    states = np.column_stack([rng.uniform([-6000, -6000, 0], [6000, 6000, 1600], size=(5000, 3)),
                              rng.normal(size=(5000, 4))])  # extra state columns are ignored
    regions = VoronoiRegions(vertices)
    expected = _brute_regions(vertices, states)
    assert np.array_equal(regions.regions_of(states), expected)
    for k in range(0, 5000, 250):
        assert regions.region_of(states[k]) == expected[k]


def test_belief_clouds_are_located_as_brute_force_does(vertices):
    """The candidate shortcut for a compact cloud: one candidate, a few (a border, a ring of vertices
    round the cloud), too many (a spread cloud: the KD-tree); each path taken, each exact."""
    rng = np.random.default_rng(14)
    hub = np.array([0.0, 0.0, 700.0])
    ring = hub + 120.0 * np.column_stack([np.cos(np.arange(6) * np.pi / 3), np.sin(np.arange(6) * np.pi / 3),
                                          np.zeros(6)])
    verts = np.concatenate([vertices, ring])
    regions = VoronoiRegions(verts)
    d = np.linalg.norm(verts[:, None] - verts[None], axis=2) + np.eye(len(verts)) * 1e9
    border = 0.5 * (verts[5] + verts[int(np.argmin(d[5]))])
    paths = set()
    for centre, spread in [(verts[3] + 1.0, 20.0), (border, 20.0), (hub, 15.0), (np.zeros(3), 4000.0)]:
        for _ in range(3):
            cloud = centre + rng.normal(0.0, spread, size=(2000, 3))
            candidates = regions.candidates_for(cloud)
            paths.add("tree" if candidates is None else min(len(candidates), 3))
            got = regions.regions_of(cloud)
            assert np.array_equal(got, _brute_regions(verts, cloud))
    assert paths == {1, 2, 3, "tree"}
    hub_cloud = hub + rng.normal(0.0, 15.0, size=(2000, 3))
    assert 3 <= len(np.unique(regions.regions_of(hub_cloud))) <= 6      # the ring's regions share the cloud


def test_max_mass_region_and_mean_state_region(vertices):
    rng = np.random.default_rng(13)
    regions = VoronoiRegions(vertices)
    # a belief split between two regions, the lighter one with more particles
    heavy, light = vertices[17], vertices[42]
    particles = np.concatenate([heavy + rng.normal(0, 5, size=(100, 3)), light + rng.normal(0, 5, size=(300, 3))])
    weights = np.concatenate([np.full(100, 2.0), np.full(300, 0.5)])
    brute = np.bincount(_brute_regions(vertices, particles), weights=weights, minlength=len(vertices))
    assert regions.max_mass_region(particles, weights) == int(np.argmax(brute)) == 17
    assert regions.max_mass_region(particles) == 42  # unweighted: the particle count decides
    mass = regions.region_mass(particles, weights)
    assert mass.sum() == pytest.approx(1.0) and mass[17] == pytest.approx(200 / 350)
    mean = np.average(particles, axis=0, weights=weights)
    assert regions.mean_state_region(particles, weights) == int(_brute_regions(vertices, mean[None, :])[0])
    with pytest.raises(ValueError):
        regions.region_mass(particles, weights[:10])


def test_edges_crossing_a_circle_and_a_polygon():
    positions = np.array([
        [0.0, -1000.0, 300.0], [0.0, 1000.0, 300.0],      # 0-1 straight through the circle
        [2000.0, -1000.0, 300.0], [2000.0, 1000.0, 300.0],  # 2-3 far north of it
        [0.0, -1000.0, 900.0], [0.0, 1000.0, 900.0],      # 4-5 above the circle's ceiling
        [-3000.0, -200.0, 100.0], [-3000.0, 200.0, 100.0],  # 6-7 inside the polygon, touching no side
        [-2000.0, -2000.0, 100.0], [-4500.0, 2000.0, 100.0],  # 8-9 across the polygon
        [0.0, -1000.0, 300.0], [0.0, 1000.0, 905.0],      # 10-11 crosses the zone, then climbs above it
    ])
    edges = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [8, 9], [10, 11]])
    circle = NoFlyZone("fire", floor_m=0.0, ceiling_m=800.0, centre=(0.0, 0.0), radius=500.0)
    square = NoFlyZone("square", floor_m=-100.0, ceiling_m=500.0,
                       outline=((-3600.0, -600.0), (-3600.0, 600.0), (-2400.0, 600.0), (-2400.0, -600.0)))
    assert edges_crossing_zones(positions, edges, circle).tolist() == [0, 5]
    assert edges_crossing_zones(positions, edges, square).tolist() == [3, 4]
    both = ZoneSet()
    both.add(circle)
    both.add(square)
    assert edges_crossing_zones(positions, edges, both).tolist() == [0, 3, 4, 5]
    both.set_active("fire", False)  # only the active zones of a ZoneSet count
    assert edges_crossing_zones(positions, edges, both).tolist() == [3, 4]
    # the margin: edge 2-3 passes 1,500 m north of the circle's rim
    assert 1 not in edges_crossing_zones(positions, edges, circle, margin_m=1400.0)
    assert 1 in edges_crossing_zones(positions, edges, circle, margin_m=1600.0)


def test_edge_cuts_agree_with_dense_sampling_of_the_zone_test():
    rng = np.random.default_rng(21)
    positions = rng.uniform([-4000, -4000, 0], [4000, 4000, 1500], size=(120, 3))
    edges = np.array([(i, j) for i in range(120) for j in range(i + 1, 120) if rng.random() < 0.05])
    zones = ZoneSet()
    zones.add(NoFlyZone("c", floor_m=200.0, ceiling_m=900.0, centre=(500.0, -300.0), radius=800.0))
    zones.add(NoFlyZone("p", floor_m=0.0, ceiling_m=600.0, outline=((-2500.0, 1000.0), (-1000.0, 2500.0),
                                                                    (-500.0, 800.0), (-1800.0, 300.0))))
    margin = 10.0
    cut = set(edges_crossing_zones(positions, edges, zones, margin_m=margin).tolist())
    for k, (i, j) in enumerate(edges):
        t = np.linspace(0.0, 1.0, 4000)[:, None]
        pts = positions[i] + t * (positions[j] - positions[i])
        spacing = np.linalg.norm(positions[j] - positions[i]) / 3999.0
        clearance = zones.clearance(pts).min()
        if clearance < margin:            # a point of the segment within the margin: must be cut
            assert k in cut, (k, clearance)
        if k in cut:                      # cut: within the margin, up to the corner of the slab x outline
            assert clearance <= margin * np.sqrt(2.0) + spacing, (k, clearance)
    assert len(cut) > 0


# ---------------------------------------------------------------------- the SSP's graph, the map layer
@pytest.fixture(scope="module")
def small():
    from planners.roadmap.roadmap import build_roadmap
    from test_roadmap_support import SMALL_CONFIG, ridge_world

    world = ridge_world()
    return world, build_roadmap(world, SMALL_CONFIG)


def test_mission_graph_and_spec_from_the_roadmap(small):
    from planners.roadmap.mission import mission_graph, mission_spec, mission_start, victim_vertex
    from planners.ssp.model import MissionSSP

    world, roadmap = small
    graph = mission_graph(roadmap)
    assert graph.n_vertices == roadmap.n_vertices and graph.n_edges == roadmap.n_edges
    assert np.allclose(graph.lengths, roadmap.lengths)
    spec = mission_spec(roadmap, world)
    assert spec.hospital_vertex == roadmap.site_vertex("hospital")
    assert [v.victim_id for v in spec.victims] == ["Victim A"]  # Victim B is announced at step 20
    assert spec.victims[0].vertex == roadmap.site_vertex("Victim A")
    assert spec.full_tank_kg == world.scenario.fuel.full_kg
    start = mission_start(roadmap, world, spec)
    assert start.vertex == roadmap.site_vertex("start")
    MissionSSP(graph, spec)  # accepted by the SSP
    # a victim the roadmap was not built for maps to the nearest vertex of the point above it
    from test_roadmap_support import site

    newcomer = site("Victim C", -1000.0, 2500.0, world.terrain)
    point = np.array([newcomer.north, newcomer.east, newcomer.elevation + roadmap.config.site_agl_m])
    expected = int(np.argmin(np.linalg.norm(roadmap.positions - point, axis=1)))
    assert victim_vertex(roadmap, world, newcomer) == expected


def test_roadmap_edges_cut_by_a_zone_are_graph_edges(small):
    world, roadmap = small
    zone = NoFlyZone("z", centre=(0.0, 0.0), radius=700.0)
    pairs = edge_pairs_crossing_zones(roadmap, zone, margin_m=10.0)
    assert len(pairs) > 0
    from planners.roadmap.mission import mission_graph

    graph = mission_graph(roadmap)
    assert np.all(graph.edge_indices(pairs) >= 0)
    assert graph.without_edges(pairs).n_edges == graph.n_edges - len(pairs)


def test_draw_roadmap_layers(small):
    from matplotlib.figure import Figure

    from planners.roadmap.plot import draw_roadmap, voronoi_ridges

    world, roadmap = small
    fig = Figure()
    ax = fig.add_subplot()
    path = [roadmap.site_vertex("start"), int(roadmap.edges[0, 0]), roadmap.site_vertex("hospital")]
    artists = draw_roadmap(ax, roadmap, world, path=path)
    assert {"roadmap-regions", "roadmap-edges", "roadmap-mission-path"} <= set(artists)
    alt = roadmap.positions[:, 2]
    for band, sel in (("low", alt < 600), ("high", alt > 900)):
        assert artists[f"roadmap-vertices-{band}"].get_offsets().shape[0] == int(sel.sum())
    line = artists["roadmap-mission-path"]
    assert np.allclose(line.get_xdata(), roadmap.positions[path, 1])  # x = east
    n0, n1, e0, e1 = world.terrain.extent
    ridges = voronoi_ridges(roadmap.positions[:, :2], world.terrain.extent)
    assert len(ridges) > roadmap.n_vertices  # a planar diagram has more ridges than cells
    assert np.all((ridges[..., 0] >= e0 - 1e-6) & (ridges[..., 0] <= e1 + 1e-6))
    assert np.all((ridges[..., 1] >= n0 - 1e-6) & (ridges[..., 1] <= n1 + 1e-6))


def test_policy_route_runs_from_start_to_hospital_through_the_victim(small):
    from planners.roadmap.mission import policy_route

    world, roadmap = small
    route = policy_route(roadmap, world)
    assert route[0] == roadmap.site_vertex("start") and route[-1] == roadmap.site_vertex("hospital")
    assert roadmap.site_vertex("Victim A") in route
    edges = {tuple(sorted(e)) for e in roadmap.edges.tolist()}
    assert all(tuple(sorted((a, b))) in edges for a, b in zip(route[:-1], route[1:]))


def test_mission_graph_flies_the_terrain_not_the_sampled_altitudes(small):
    """With the world, a vertex's altitude is the terrain under it plus the cruise clearance the
    trajectory planner keeps (the same number as the steering controller's), and an edge's length
    is measured between those altitudes; SPARS's own altitudes are random samples of free space."""
    from planners.heli.config import SteeringParams
    from planners.roadmap.mission import CRUISE_CLEARANCE_M, mission_graph

    world, roadmap = small
    assert CRUISE_CLEARANCE_M == SteeringParams().cruise_clearance_m
    graph = mission_graph(roadmap, world)
    for v in (0, roadmap.n_vertices // 2, roadmap.n_vertices - 1):
        n, e, _ = roadmap.positions[v]
        assert graph.positions[v, 2] == pytest.approx(float(world.terrain.surface(n, e)) + 120.0)
        assert graph.positions[v, :2] == pytest.approx(roadmap.positions[v, :2])
    u, v = roadmap.edges[0]
    a, b = graph.positions[u], graph.positions[v]
    assert graph.lengths[0] == pytest.approx(float(np.sqrt(np.sum((a - b) ** 2))))
    assert not np.allclose(graph.altitudes, roadmap.positions[:, 2])   # the sampled ones differ
    higher = mission_graph(roadmap, world, clearance_m=300.0)
    assert np.allclose(higher.altitudes - graph.altitudes, 180.0)
