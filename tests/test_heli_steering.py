"""The rollout's steering controller and the compiled kernels it shares with the step."""
from __future__ import annotations

import numpy as np
import pytest

from planners.heli.kernels import OUT_LANDED, hit_codes
from planners.heli.problem import HeliPOMDP, world_arrays
from planners.heli.steering import surface_at
from planners.heli.straight_line import StraightLineGuide
from scenarios.helicopter import ALT, SPEED, Action, make_state
from scenarios.no_fly import NoFlyZone
from scenarios.world import load_world


@pytest.fixture(scope="module")
def world():
    w = load_world("1")
    w.zones.add(NoFlyZone("test circle", floor_m=0.0, ceiling_m=600.0, centre=(1000.0, -3000.0), radius=400.0))
    w.zones.add(NoFlyZone("test polygon", outline=((-5000.0, 3000.0), (-4500.0, 3600.0), (-5200.0, 3900.0))))
    return w


def test_collision_codes_match_check_batch(world):
    rng = np.random.default_rng(3)
    n0, n1, e0, e1 = world.terrain.extent
    pts = np.column_stack([rng.uniform(n0, n1, 20000), rng.uniform(e0, e1, 20000), rng.uniform(0, 900, 20000)])
    # and points near the obstacles, where all three kinds of hit occur
    near = np.array([[o.packed()[1], o.packed()[2], 0.0] for o in world.obstacles.obstacles])
    near = np.repeat(near, 200, axis=0) + rng.normal(0.0, 15.0, (near.shape[0] * 200, 3))
    near[:, 2] = world.terrain.surface(near[:, 0], near[:, 1]) + rng.uniform(0.0, 90.0, near.shape[0])
    pts = np.vstack([pts, near, [[1000.0, -3000.0, 300.0], [-4900.0, 3500.0, 500.0]]])
    states = np.zeros((pts.shape[0], 7))
    states[:, :3] = pts
    ours = hit_codes(states, world_arrays(world), world.model.vehicle.radius_m)
    theirs = world.collision.check_batch(states)
    assert np.array_equal(ours, theirs)
    assert set(np.unique(theirs)) == {0, 1, 2, 3}


def test_surface_matches_terrain(world):
    r = world.terrain.raster
    rng = np.random.default_rng(4)
    n0, n1, e0, e1 = world.terrain.extent
    for n, e in zip(rng.uniform(n0 - 500, n1 + 500, 200), rng.uniform(e0 - 500, e1 + 500, 200)):
        assert surface_at(r.z, r.n0, r.e0, r.cell, n, e) == pytest.approx(float(world.terrain.surface(n, e)), abs=1e-6)


def fly_deterministic(problem, state, steps):
    """Controller actions on the noise-free model; returns the states and actions."""
    s = state[None, :].copy()
    states, actions = [s[0].copy()], []
    for _ in range(steps):
        a = int(problem.controller_actions(s)[0])
        actions.append(a)
        if a == Action.LAND:
            break
        s = problem.model.step_deterministic(s, a)
        states.append(s[0].copy())
        if problem.collision_codes(s)[0] != 0:
            break
    return np.array(states), actions


def test_controller_reaches_the_victims_landing_zone_and_lands(world):
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    action = guide.mission_action(world.start_state[None, :])
    nav = HeliPOMDP(world, guide.table(action), config=None)
    states, actions = fly_deterministic(nav, world.start_state, 120)
    tn, te, _ = guide.leg.points[-1]
    d = np.hypot(states[:, 0] - tn, states[:, 1] - te)
    assert d.min() < guide.config.pickup_radius_m  # reached the pick-up region
    assert np.all(nav.collision_codes(states) == 0)
    # Then the landing problem's controller brings it down on the target zone.
    k = int(np.argmax(d < guide.config.pickup_radius_m))
    land_action = guide.mission_action(states[k][None, :])
    assert land_action.kind == "pickup"
    lp = HeliPOMDP(world, guide.table(land_action), landing_zone_id=guide.leg.zone_id)
    lstates, lactions = fly_deterministic(lp, states[k], 60)
    assert lactions[-1] == Action.LAND
    _, _, _, _, out = lp.step_with_outcome(lstates[-1][None, :], np.array([lp.land_index]), np.random.default_rng(0))
    assert out[0] == OUT_LANDED
    # Deterministic: the same state gives the same actions.
    assert fly_deterministic(lp, states[k], 60)[1] == lactions


def test_controller_climbs_before_terrain_and_cruises(world):
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    nav = HeliPOMDP(world, guide.table(guide.mission_action(world.start_state[None, :])))
    # A ridge ahead: from 150 m MSL heading toward rising ground the controller never gets below
    # its safety clearance and reaches cruise speed on the way.
    states, _ = fly_deterministic(nav, world.start_state, 40)
    agl = states[:, ALT] - world.terrain.surface(states[:, 0], states[:, 1])
    tn, te, _ = guide.leg.points[-1]
    en_route = np.hypot(states[:, 0] - tn, states[:, 1] - te) > nav.steering.final_floor_radius_m
    assert agl[en_route].min() > nav.steering.safety_clearance_m - 10.0
    assert agl.min() > nav.steering.final_floor_m  # the final approach keeps its own floor
    assert states[:, SPEED].max() == pytest.approx(world.model.vehicle.v_max)


def test_rollouts_are_reproducible_and_counted(world):
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    p = HeliPOMDP(world, guide.table(guide.mission_action(world.start_state[None, :])))
    s = np.repeat(world.start_state[None, :], 64, axis=0)
    v1, o1 = p.rollouts(s, np.random.default_rng(7))
    steps = p.rollout_steps
    v2, o2 = p.rollouts(s, np.random.default_rng(7))
    assert np.array_equal(v1, v2) and np.array_equal(o1, o2)
    assert p.rollout_steps == 2 * steps > 0
    v3, _ = p.rollouts(s, np.random.default_rng(8))
    assert not np.array_equal(v1, v3)


def test_at_rest_over_the_zone_but_far_from_its_centre_the_controller_descends(world):
    """Stopped over the landing zone outside the final-floor radius, 68 m up: the zone is flat, so
    the final floor (25 m) holds there and the controller descends (30 m) and lands; with the
    safety floor (50 m) it held at rest for ever (seen once the approach could stop off-centre)."""
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    tn, te, _ = guide.leg.points[-1]
    lp = HeliPOMDP(world, guide.table(guide.mission_action(np.array([[tn, te, 500.0, 0.0, 0.0, 80.0, 800.0]]))),
                   landing_zone_id=guide.leg.zone_id)
    loc = world.landing_zones.locator(guide.leg.zone_id)
    floor_radius = min(lp.steering.final_floor_radius_m, 2 * guide.leg.capture_m + 50.0)
    spot = None
    for r in np.arange(floor_radius + 5.0, floor_radius + 200.0, 5.0):
        for a in np.linspace(0, 2 * np.pi, 72, endpoint=False):
            n, e = tn + r * np.cos(a), te + r * np.sin(a)
            if loc.contains(n, e) and all(loc.contains(n + dn, e + de) for dn, de in ((40, 0), (-40, 0), (0, 40), (0, -40))):
                spot = (n, e)
                break
        if spot:
            break
    assert spot is not None, "the zone has no point beyond the final-floor radius"
    ground = float(world.terrain.surface(*spot))
    state = np.array([[spot[0], spot[1], ground + 68.0, 0.3, 0.0, 80.0, 800.0]])
    assert int(lp.controller_actions(state)[0]) == Action.DESCEND
    low = state.copy()
    low[0, 2] = ground + 38.0
    assert int(lp.controller_actions(low)[0]) == Action.LAND


def landing_problem(world):
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    tn, te, _ = guide.leg.points[-1]
    probe = np.array([[tn, te, 500.0, 0.0, 0.0, 80.0, 800.0]])
    lp = HeliPOMDP(world, guide.table(guide.mission_action(probe)), landing_zone_id=guide.leg.zone_id)
    return lp, guide, tn, te


def test_the_approach_flies_its_last_two_hops_at_20_mps_and_stops_at_the_touchdown_point(world):
    """Deterministic, facing the touchdown point 2 km out at 60 m/s: braking 60 -> 40 -> 20 flies
    300 + 200 m and is planned to end two hops (2 x 100 m) short, so the steps at 200 m and at 100 m
    from the point fly at 20 m/s, and the last (decelerate) stops on it (hand computation)."""
    lp, guide, tn, te = landing_problem(world)
    yaw = np.arctan2(0.0, 1.0)  # heading north, the start 2 km south of the point
    ground = float(world.terrain.surface(tn - 2000.0, te))
    s = make_state(tn - 2000.0, te, max(ground, float(world.terrain.surface(tn, te))) + 150.0, yaw, 60.0, 80.0, 800.0)
    states, actions = fly_deterministic(lp, s, 40)
    d = np.hypot(states[:, 0] - tn, states[:, 1] - te)
    v = states[:, SPEED]
    assert actions[-1] == Action.LAND
    slow = (d > 50.0) & (d < 250.0)
    assert slow.sum() >= 2 and np.allclose(v[slow], 20.0)
    stop = int(np.argmax(v < 0.5))
    assert d[stop] <= guide.leg.capture_m


def test_at_rest_closer_than_a_hop_the_controller_creeps_on_the_noise_and_lands(world):
    """Stopped 40 m short of the touchdown point and facing it: no controlled move is shorter than a
    hop (accelerate then decelerate: 100 m), so the controller takes altitude actions, whose speed
    noise (sigma 2.5 m/s a step, clipped at 0) creeps it forward, and decelerates when this step
    reaches the point. Flown on the noisy model from 20 seeds it lands in at most 12 steps in most of
    them; a decelerate there (the old 'hold') never moves at all."""
    lp, guide, tn, te = landing_problem(world)
    ground = float(world.terrain.surface(tn, te))
    s = make_state(tn - 40.0, te, ground + 70.0, 0.0, 0.0, 80.0, 800.0)
    first = int(lp.controller_actions(s[None, :])[0])
    assert first in (Action.CLIMB, Action.DESCEND)
    landed = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        x = s[None, :].copy()
        for k in range(12):
            a = int(lp.controller_actions(x)[0])
            if a == Action.LAND:
                _, _, _, _, out = lp.step_with_outcome(x, np.array([lp.land_index]), rng)
                landed.append((k, int(out[0]) == OUT_LANDED))
                break
            x = lp.model.step(x, a, rng)
    assert len(landed) >= 15 and all(ok for _, ok in landed)


def _shield(nav, world, action, n, e, h, yaw, v):
    from planners.heli.steering import zone_shield

    return Action(int(zone_shield(int(action), n, e, h, yaw, v, tuple(world.zones.packed()), nav._P)))


def test_the_no_fly_zone_shield_by_hand(world):
    """The fixture's circle: centre (1000, -3000), radius 400 (south edge at north 600), floor 0,
    ceiling 600; kept: 10 m sphere + 50 m. Eq. 2 flies a step at the old speed and heading, so the
    path judged is 300 m this step at 60 m/s, then 300 + 200 + 100 m of braking along the heading
    (and at the height) the action leaves. Each case worked out by hand."""
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    nav = HeliPOMDP(world, guide.table(guide.mission_action(world.start_state[None, :])))
    A, north, east = Action, 0.0, np.pi / 2
    # Heading north at 60 m/s at 300 m MSL: 700 m short the 900 m path ends inside: brake; 1,600 m
    # short it ends 700 m short: fly on.
    assert _shield(nav, world, A.ACCELERATE, -100.0, -3000.0, 300.0, north, 60.0) == A.DECELERATE
    assert _shield(nav, world, A.ACCELERATE, -1000.0, -3000.0, 300.0, north, 60.0) == A.ACCELERATE
    # Heading east at 60 m/s, 100 m south of the circle (north 500) and 400 m west of its centre:
    # straight on, the path passes 100 m from it (fly on); a left turn (toward the circle) brakes
    # along the new heading, 20 degrees left, and passes 35 m from it (brake), a right turn away.
    assert _shield(nav, world, A.CLIMB, 500.0, -3400.0, 300.0, east, 60.0) == A.CLIMB
    assert _shield(nav, world, A.TURN_LEFT, 500.0, -3400.0, 300.0, east, 60.0) == A.DECELERATE
    assert _shield(nav, world, A.TURN_RIGHT, 500.0, -3400.0, 300.0, east, 60.0) == A.TURN_RIGHT
    # Over the ceiling, heading north 700 m short at 680 m MSL: level or climbing passes 80 m above
    # (fly on); a descent (30 m) would pass 50 m above, within the 60 m kept (brake).
    assert _shield(nav, world, A.CLIMB, -100.0, -3000.0, 680.0, north, 60.0) == A.CLIMB
    assert _shield(nav, world, A.DESCEND, -100.0, -3000.0, 680.0, north, 60.0) == A.DECELERATE
    # At rest facing the edge: 30 m short, a turn's drift (at most 25 m at the 5 m/s creep speed, 20
    # degrees off) would end 6.5 m from it, inside the sphere (hold); 70 m short it ends 46 m away
    # (turn: no freezing in front of a zone); accelerating flies 100 m next step (hold, both).
    assert _shield(nav, world, A.TURN_LEFT, 570.0, -3000.0, 300.0, north, 0.0) == A.DECELERATE
    assert _shield(nav, world, A.TURN_LEFT, 530.0, -3000.0, 300.0, north, 0.0) == A.TURN_LEFT
    assert _shield(nav, world, A.ACCELERATE, 530.0, -3000.0, 300.0, north, 0.0) == A.DECELERATE
    # 40 m from the edge (inside the 60 m kept) but heading away at 20 m/s: it only gets farther: fly on.
    assert _shield(nav, world, A.ACCELERATE, 560.0, -3000.0, 300.0, np.pi, 20.0) == A.ACCELERATE


def test_the_controller_brakes_for_a_no_fly_zone_it_could_not_stop_short_of(world):
    """Through the controller: heading north at 60 m/s 700 m short of the circle it brakes, where
    without the zone it would not; 1,600 m short it does what it does without the zone."""
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    nav = HeliPOMDP(world, guide.table(guide.mission_action(world.start_state[None, :])))
    near = make_state(-100.0, -3000.0, 300.0, 0.0, 60.0, 80.0, 800.0)
    far = make_state(-1000.0, -3000.0, 300.0, 0.0, 60.0, 80.0, 800.0)
    with_zone = nav.controller_actions(np.array([near, far]))
    world.zones.set_active("test circle", False)
    try:
        nav.refresh_zones()
        without = nav.controller_actions(np.array([near, far]))
    finally:
        world.zones.set_active("test circle", True)
        nav.refresh_zones()
    assert with_zone[0] == Action.DECELERATE and without[0] != Action.DECELERATE
    assert with_zone[1] == without[1]


def test_flown_at_a_no_fly_zone_on_the_way_to_its_target_the_controller_stops_outside_it(world):
    """Deterministic, at 60 m/s, 1,200 m short of the circle (the zone placement's distance) on the
    straight line from the circle's far side to the guide's target, heading along it, no replanning:
    without the zone the controller flies that line through where the zone is; with it, it stops in
    front of the zone and stays there (the exact distance, NoFlyZone.clearance, never below the 60 m
    kept)."""
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    nav = HeliPOMDP(world, guide.table(guide.mission_action(world.start_state[None, :])))
    centre = np.array([1000.0, -3000.0])
    target = nav.table.targets[int(np.argmin(np.hypot(*(nav.table.sites[:, :2] - centre).T)))][:2]
    u = (target - centre) / np.linalg.norm(target - centre)
    start = centre - (400.0 + 1200.0) * u
    path = start + np.outer(np.linspace(0.0, 2800.0, 57), u)
    h = float(world.terrain.surface(path[:, 0], path[:, 1]).max()) + 100.0
    assert h < 550.0, "the test needs a path below the circle's 600 m ceiling"
    s = make_state(start[0], start[1], h, float(np.arctan2(u[1], u[0])), 60.0, 80.0, 800.0)
    circle = next(z for z in world.zones.zones if z.name == "test circle")
    states, _ = fly_deterministic(nav, s, 25)
    exact = [circle.clearance(*x[:3]) for x in states]
    assert min(exact) >= nav.model.vehicle.radius_m + nav.steering.zone_keep_m - 1e-6
    assert states[-1][SPEED] == 0.0
    world.zones.set_active("test circle", False)
    try:
        nav.refresh_zones()
        free, _ = fly_deterministic(nav, s, 25)
    finally:
        world.zones.set_active("test circle", True)
        nav.refresh_zones()
    assert min(circle.clearance(*x[:3]) for x in free) < 0.0
