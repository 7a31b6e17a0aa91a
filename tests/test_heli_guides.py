"""Mission guides of the rollouts: straight legs (with detours) and the SSP policy over a roadmap."""
from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import LineString

from planners.heli.mission import MissionStatus
from planners.heli.roadmap_guide import RoadmapGuide
from planners.heli.straight_line import StraightLineConfig, StraightLineGuide, detour_leg, pickup_leg
from planners.roadmap.config import RoadmapConfig
from planners.roadmap.dense import DenseGraph
from planners.roadmap.roadmap import Roadmap
from scenarios.no_fly import NoFlyZone
from scenarios.world import load_world


@pytest.fixture(scope="module")
def world():
    return load_world("1")


def test_straight_line_tables(world):
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    assert [leg.kind for leg in guide.legs] == ["pickup", "deliver"]
    nav = guide.table(guide.mission_action(world.start_state[None, :]))
    assert nav.final_reward == 10_000.0 and nav.landing_zone_id == guide.leg.zone_id
    assert np.all(np.diff(nav.ctg_steps) <= 1e-9)         # cost-to-go falls along the leg
    touchdown = guide.leg.points[-1]
    near = np.hypot(nav.sites[:, 0] - touchdown[0], nav.sites[:, 1] - touchdown[1]) <= guide.config.pickup_radius_m
    assert np.array_equal(nav.landing, near) and np.allclose(nav.targets[near], touchdown)
    targets, landing = guide.target_for(world.start_state[None, :])
    assert not landing[0] and np.hypot(*(targets[0, :2] - world.start_state[:2])) == pytest.approx(
        guide.config.pursuit_m, abs=guide.config.sample_m)
    over = np.array([[*touchdown[:2], 400.0, 0, 0, 80, 800]])
    assert guide.mission_action(over).kind == "pickup"
    land = guide.table(guide.mission_action(over))
    assert land.landing.all() and np.allclose(land.targets, touchdown)
    guide.advance()
    deliver = guide.mission_action(over)
    assert deliver.kind == "deliver" and deliver.target[0] == pytest.approx(world.hospital.north)


def test_detour_keeps_clear_of_a_zone_on_the_leg():
    w = load_world("1")
    leg = pickup_leg(w, 0, w.start_state[:3], StraightLineGuide.plan(w, w.start_state, [0], 1).steering)
    a, b = leg.points[0, :2], leg.points[-1, :2]
    centre = 0.5 * (a + b)
    w.zones.add(NoFlyZone("blocker", centre=(float(centre[0]), float(centre[1])), radius=600.0))
    config = StraightLineConfig()
    detoured = detour_leg(w, leg, config)
    assert detoured.points.shape[0] > 2 and np.allclose(detoured.points[-1], leg.points[-1])
    line = LineString(detoured.points[:, :2])
    assert line.distance(w.zones.zones[0].shape()) >= config.zone_check_m - 1.0
    assert line.length < 1.5 * np.hypot(*(b - a))


def hand_made_roadmap(world) -> Roadmap:
    """A chain start -> pass -> victim -> ridge -> hospital, plus a useless branch."""
    s, v, h = world.start_state[:3], world.victims[0], world.hospital
    pts = np.array([
        [s[0], s[1], s[2]],
        [-3300.0, -3500.0, 400.0],
        [v.north, v.east, world.terrain.surface(v.north, v.east) + 150.0],
        [0.0, 2500.0, 1450.0],
        [h.north, h.east, h.elevation + 150.0],
        [-8000.0, -6000.0, 300.0],
    ])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [0, 5]])
    return Roadmap(pts, edges, np.zeros(6, dtype=np.int8), ("start", "hospital", v.name),
                   np.array([0, 4, 2]), DenseGraph(np.zeros((0, 3)), np.zeros((0, 2), dtype=np.int64)),
                   RoadmapConfig(), {})


def test_roadmap_guide_flies_the_policys_route_as_a_corridor(world):
    status = MissionStatus(capacity=1, known={0})
    guide = RoadmapGuide(world, hand_made_roadmap(world), status)
    start = np.repeat(world.start_state[None, :], 50, axis=0)
    act = guide.mission_action(start)
    # The SSP's route from the start region: 0 -> 1 -> 2 (the victim's vertex), then pick-up.
    assert act.kind == "move" and act.region == 0 and act.victim == 0
    assert act.detail["route"] == [0, 1, 2] and act.detail["target_vertex"] == 1 and act.detail["policy_version"] == 1
    table = guide.table(act)
    assert not table.metric_3d and table.final_reward == 10_000.0 and table.landing_zone_id == act.zone_id
    # A corridor, not the vertices' sampled altitudes: every site asks for the terrain ahead plus the
    # cruise clearance (vertex 1 sits at 400 m; the table never asks for it).
    ground = world.terrain.surface(table.sites[:, 0], table.sites[:, 1])
    clearance = guide.steering.cruise_clearance_m
    assert np.all(table.sites[:-1, 2] >= ground[:-1] + clearance - 1e-6)
    assert np.all(np.diff(table.ctg_steps) <= 1e-9)
    at_victim = np.repeat(np.array([[*guide.positions[2], 0.0, 0.0, 90.0, 800.0]]), 20, axis=0)
    pick = guide.mission_action(at_victim)
    assert pick.kind == "pickup" and pick.victim == 0 and pick.zone_id >= 0
    assert guide.table(pick).landing.all()
    status.on_board.add(0)
    status.attempted.add(0)
    deliver = guide.mission_action(at_victim)
    assert deliver.kind == "deliver" and deliver.detail["route"] == [2, 3, 4]
    ridge = guide.table(deliver)
    near_ridge_vertex = np.argmin(np.hypot(ridge.sites[:, 0] - guide.positions[3, 0], ridge.sites[:, 1] - guide.positions[3, 1]))
    assert ridge.sites[near_ridge_vertex, 2] < guide.positions[3, 2] - 500.0   # not the vertex's 1,450 m
    # A zone across the ridge vertex cuts both its edges: the SSP has no other way and gives up
    # toward the hospital, a new policy version, flown straight home.
    zone = NoFlyZone("cut", centre=(float(guide.positions[3, 0]), float(guide.positions[3, 1])), radius=300.0)
    guide.on_zones([zone], at_victim)
    assert guide.planner.graph.n_edges == 3 and guide.worker.latest().version == 2
    assert guide.policy_version == 1               # the step in flight keeps its policy
    home = guide.mission_action(at_victim)         # the next step reads the newest
    assert home.kind == "deliver" and home.detail["route_end"] == "give-up" and home.detail["policy_version"] == 2
    assert guide.leg_path(home, at_victim[0]).shape == (1, 2)
    guide.close()


def test_a_victim_is_matched_to_the_roadmap_site_by_position_not_by_name(world):
    """A companion names victims by upload order: its "Victim #2" may be another site's name."""
    from dataclasses import replace

    from planners.roadmap.mission import victim_vertex

    roadmap = hand_made_roadmap(world)
    v = world.victims[0]
    assert victim_vertex(roadmap, world, v) == 2
    assert victim_vertex(roadmap, world, replace(v, name="Victim #7")) == 2           # by position
    far = replace(v, north=v.north + 3000.0, east=v.east + 3000.0)                    # same name, elsewhere
    assert victim_vertex(roadmap, world, far) != 2


def test_cost_to_go_counts_the_descent_into_the_goal_area(world):
    """A state high over the hospital is not 'there': the value-to-go must include the descent to the
    goal sphere's entry height (measured: without it the planner arrived 400 m too high and circled
    for up to 200 steps)."""
    from planners.heli.straight_line import goal_entry_top
    from planners.heli.guide import GuideTable

    h = world.hospital
    guide = StraightLineGuide.plan(world, np.array([h.north - 3000.0, h.east, 400.0]), [], room=0)
    table = guide.table(guide.mission_action(np.array([[h.north - 3000.0, h.east, 400.0, 0, 60, 80, 800]])))
    top = goal_entry_top(world, guide.pomdp)
    assert table.final_top_m == pytest.approx(top) and top < h.elevation + guide.pomdp.goal_radius_m
    v = world.model.vehicle
    low = np.array([[h.north - 300.0, h.east, top - 100.0]])
    high = np.array([[h.north - 300.0, h.east, top + 600.0]])
    s_low = table.steps_to_go(low, guide.steering.cruise_speed_mps, v.climb_rate, v.dt_s)[0]
    s_high = table.steps_to_go(high, guide.steering.cruise_speed_mps, v.climb_rate, v.dt_s)[0]
    assert s_low < 3.0
    assert s_high == pytest.approx(600.0 / (v.climb_rate * v.dt_s))
    unlimited = GuideTable(table.sites, table.targets, table.landing, table.ctg_steps)
    assert unlimited.steps_to_go(high, guide.steering.cruise_speed_mps, v.climb_rate, v.dt_s)[0] < 3.0


def test_cost_to_go_counts_the_turn_back_toward_the_route(world):
    """A state flying away from its route needs to turn round first: the value-to-go counts the turn
    beyond the first 20-degree step (hand computation: heading straight away from the target is
    180 degrees, 9 steps of 20, 8 beyond the first), and nothing for a state flying toward it."""
    h = world.hospital
    start = np.array([h.north - 6000.0, h.east, 400.0])
    guide = StraightLineGuide.plan(world, start, [], room=0)
    table = guide.table(guide.mission_action(np.array([[*start, 0.0, 60.0, 80.0, 800.0]])))
    v = world.model.vehicle
    turn = np.radians(v.turn_rate_deg) * v.dt_s
    cruise = guide.steering.cruise_speed_mps
    toward = np.array([[h.north - 5000.0, h.east, 400.0, 0.0, 60.0, 80.0, 800.0]])   # heading north, on the leg
    away = toward.copy()
    away[0, 3] = np.pi
    s_toward = table.steps_to_go(toward, cruise, v.climb_rate, v.dt_s, turn)[0]
    s_away = table.steps_to_go(away, cruise, v.climb_rate, v.dt_s, turn)[0]
    s_blind = table.steps_to_go(away, cruise, v.climb_rate, v.dt_s)[0]   # no turn rate: the old estimate
    assert s_toward == pytest.approx(s_blind)
    assert s_away - s_toward == pytest.approx(8.0, abs=1e-6)


def scenario_3_chain(w3, edges) -> Roadmap:
    """Scenario 3's start, Victim #2, Victim #3 and the hospital as a hand-made roadmap (150 m above
    the ground), joined by `edges`."""
    s, h = w3.start_state[:3], w3.hospital
    v2, v3 = w3.victims
    pts = np.array([
        [s[0], s[1], s[2]],
        [v2.north, v2.east, w3.terrain.surface(v2.north, v2.east) + 150.0],
        [v3.north, v3.east, w3.terrain.surface(v3.north, v3.east) + 150.0],
        [h.north, h.east, h.elevation + 150.0],
    ])
    return Roadmap(pts, np.array(edges), np.zeros(4, dtype=np.int8), ("start", "hospital", v2.name, v3.name),
                   np.array([0, 3, 1, 2]), DenseGraph(np.zeros((0, 3)), np.zeros((0, 2), dtype=np.int64)),
                   RoadmapConfig(), {})


def test_the_victim_choice_is_read_from_a_policy_that_knows_the_announced_victim():
    """Scenario 3 on a hand-made chain start -> Victim #2 -> Victim #3 -> hospital, the mission planner in
    its own thread. Victim #3 is announced while the replan is held: the next mission action is still
    the old policy's (Victim #2, version 1) and does not reflect the announcement; once the replan is
    published the action reads version 2 and does. (Campaign records named the old policy's victim
    as the choice: on the real mesh "Victim #2" for runs that picked up Victim #3.)"""
    import threading

    from planners.heli.guide import reflects_victims

    w3 = load_world("3")
    roadmap = scenario_3_chain(w3, [[0, 1], [1, 2], [2, 3], [0, 2], [1, 3]])
    guide = RoadmapGuide(w3, roadmap, MissionStatus(capacity=1, known={0}), synchronous=False)
    entered, release = threading.Event(), threading.Event()
    planner = guide.worker.planner
    real_add = planner.add_victim

    def held_add(*args, **kwargs):
        entered.set()
        assert release.wait(60.0)
        return real_add(*args, **kwargs)

    planner.add_victim = held_add
    try:
        here = np.repeat(w3.start_state[None, :], 20, axis=0)
        before = guide.mission_action(here)
        assert before.victim == 0 and reflects_victims(guide, before)
        guide.status.known.add(1)
        guide.on_victim(1, here)
        assert entered.wait(60.0) and guide.victims_version == 2
        held = guide.mission_action(here)
        assert held.detail["policy_version"] == 1 and not reflects_victims(guide, held)
        held_table = guide.table(held)
        release.set()
        guide.worker.wait(2, 60.0)
        after = guide.mission_action(here)
        assert after.detail["policy_version"] == 2 and reflects_victims(guide, after)
        # Each action's table is its own route's: the held action (a pick-up in progress sticks to its
        # action) still gets version 1's route after version 2 replaced the current route.
        assert after.detail["route_serial"] > held.detail["route_serial"]
        assert guide.table(held) is held_table and guide.table(after) is not held_table
        assert guide.table(after) is guide.table(guide.mission_action(here))
    finally:
        release.set()
        guide.close()


def test_a_victim_announced_after_the_guide_was_built_is_chosen_by_its_index():
    """The companion's world starts with the victims uploaded so far and grows as mission control
    announces more (companion/mission_updates.py), under the names the upload gives them. A victim
    the guide had not seen when it was built, once the policy chooses it, is named by its index:
    it raised KeyError, so every step toward it was a planner fault advised from the fallback."""
    from dataclasses import replace

    w3 = load_world("3")
    v2, v3 = w3.victims
    roadmap = scenario_3_chain(w3, [[0, 1], [1, 2], [2, 3]])
    pts = roadmap.positions
    world = replace(w3, victims=(v2,))
    guide = RoadmapGuide(world, roadmap, MissionStatus(capacity=1, known={0}))
    try:
        # Victim #2 attempted (nothing found), then Victim #3 called in under the upload's name.
        guide.status.attempted.add(0)
        world.victims = (v2, replace(v3, name="Victim #3 (item 1)"))
        guide.status.known.add(1)
        at_v2 = np.repeat(np.array([[*pts[1], 0.0, 0.0, 800.0, 800.0]]), 20, axis=0)
        guide.on_victim(1, at_v2)
        action = guide.mission_action(at_v2)
        assert action.victim == 1 and action.detail["victim_chosen"] == 1
    finally:
        guide.close()


def test_the_route_objective_is_kept_only_for_the_same_policy_and_state(world):
    """The last objective is reused for the same policy snapshot and state id, and equals a fresh
    reading; another state, or a newer policy, is read again."""
    status = MissionStatus(capacity=1, known={0})
    guide = RoadmapGuide(world, hand_made_roadmap(world), status)
    start = np.repeat(world.start_state[None, :], 50, axis=0)
    at_victim = np.repeat(np.array([[*guide.positions[2], 0.0, 0.0, 90.0, 800.0]]), 20, axis=0)
    s_start, s_victim = guide.mission_state(start), guide.mission_state(at_victim)
    first = guide.objective(s_start)
    assert guide.objective(s_start) is first and first == guide._objective_of(s_start)
    assert first.to_objective == (0, 1, 2) and first.victim == 0
    at = guide.objective(s_victim)
    assert at is not first and at == guide._objective_of(s_victim) and at.to_objective == (2,)
    zone = NoFlyZone("cut", centre=(float(guide.positions[3, 0]), float(guide.positions[3, 1])), radius=300.0)
    guide.on_zones([zone], at_victim)
    guide._take_newest()
    newer = guide.objective(s_victim)               # the same state, a newer policy: read again
    assert newer is not at and newer.end == "give-up" and at.end == "goal"
    guide.close()


@pytest.mark.parametrize("metric_3d", [False, True])
def test_a_beliefs_region_on_a_leg_table_is_the_brute_force_count(metric_3d):
    """belief_region's "mass" rule (the site nearest to most particles, ties to the lowest index),
    pruned to the sites near the cloud, against counting every particle's nearest site by numpy."""
    from planners.heli.guide import belief_region

    rng = np.random.default_rng(21)
    sites = np.column_stack([np.arange(0.0, 6000.0, 40.0), 0.3 * np.arange(0.0, 6000.0, 40.0),
                             400.0 + 50.0 * np.sin(np.arange(150) / 9.0)])
    sites = np.concatenate([sites, [[3000.0, 900.0, 420.0]]])
    def brute(p):
        d2 = (sites[None, :, 0] - p[:, None, 0]) ** 2 + (sites[None, :, 1] - p[:, None, 1]) ** 2
        if metric_3d:
            d2 = d2 + (sites[None, :, 2] - p[:, None, 2]) ** 2
        return int(np.argmax(np.bincount(np.argmin(d2, axis=1), minlength=len(sites))))
    answers = set()
    for centre, spread in [((2000.0, 600.0, 400.0), 15.0), ((2020.0, 606.0, 400.0), 25.0),
                           ((3000.0, 900.0, 420.0), 30.0), ((3000.0, 0.0, 800.0), 2500.0)]:
        for _ in range(4):
            cloud = np.zeros((2000, 7))
            cloud[:, :3] = np.asarray(centre) + rng.normal(0.0, spread, size=(2000, 3))
            got = belief_region(sites, metric_3d, cloud, "mass")
            assert got == brute(cloud)
            answers.add(got)
    assert len(answers) >= 4
    tie = np.zeros((4, 7))
    tie[:, :3] = [[20.0, 6.0, 400.0], [20.0, 6.0, 400.0], [0.0, 0.0, 400.0], [0.0, 0.0, 400.0]]
    tie[2:, 2] = sites[0, 2]
    tie[:2, 2] = sites[1, 2] if metric_3d else 400.0
    tie[:2, :2] = sites[1, :2]
    assert belief_region(sites, metric_3d, tie, "mass") == 0          # two and two: the lower index
    nan = np.full((50, 7), np.nan)
    assert belief_region(sites, metric_3d, nan, "mass") == brute(nan) == 0
    assert belief_region(sites, metric_3d, np.zeros((0, 7)), "mass") == 0     # as numpy's argmax of no counts
