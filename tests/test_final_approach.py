"""The pick-up's final course toward open ground (planners/heli/final_approach.py)."""
from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Point

from planners.heli.final_approach import FinalApproachConfig, final_approach_fix
from planners.heli.straight_line import StraightLineConfig, StraightLineGuide
from scenarios.no_fly import NoFlyZone
from scenarios.world import load_world

CONFIG = FinalApproachConfig()


@pytest.fixture(scope="module")
def world():
    return load_world("1")


def _touchdown(world):
    site = world.victims[0]
    zone = world.landing_zones.zone_for(site.north, site.east)
    return np.array([*zone.touchdown_ne, 0.0])


def _rise(world, t, bearing, reach=600.0):
    """The ground's rise past the point along `bearing`, sampled every 10 m (finer than the module)."""
    x = np.arange(10.0, reach + 1.0, 10.0)
    g = world.terrain.surface(t[0] + x * np.cos(bearing), t[1] + x * np.sin(bearing))
    return float(g.max() - world.terrain.surface(t[0], t[1]))


def test_from_the_west_the_final_course_turns_away_from_the_slope_beyond_victim_1s_zone(world):
    """Scenario 1: the victim's zone lies at the foot of a slope rising east (over 100 m within
    600 m on the inbound course from the start). The fix is 1 km back along a final course within
    90 degrees of the inbound one whose overshoot ground rises less than one climb (30 m)."""
    t = _touchdown(world)
    start = world.start_state[:3]
    inbound = np.arctan2(t[1] - start[1], t[0] - start[0])
    assert _rise(world, t, inbound) > 100.0
    fix = final_approach_fix(world, t, start, CONFIG)
    assert fix is not None
    assert np.hypot(fix[0] - t[0], fix[1] - t[1]) == pytest.approx(1000.0)
    course = np.arctan2(t[1] - fix[1], t[0] - fix[0])
    assert _rise(world, t, course) < 30.0
    turn = abs((course - inbound + np.pi) % (2 * np.pi) - np.pi)
    assert 0.0 < turn <= np.radians(90.0) + 1e-9
    assert fix[2] == pytest.approx(float(world.terrain.surface(fix[0], fix[1])))


def test_an_inbound_course_over_open_ground_keeps_the_straight_approach(world):
    """From the east (heading west, down the slope) the overshoot falls away: no fix."""
    t = _touchdown(world)
    east = t + np.array([0.0, 3000.0, 0.0])
    assert _rise(world, t, -np.pi / 2.0) < 30.0
    assert final_approach_fix(world, t, east, CONFIG) is None


def test_a_no_fly_zone_over_the_open_course_moves_the_final_elsewhere(world):
    t = _touchdown(world)
    start = world.start_state[:3]
    first = final_approach_fix(world, t, start, CONFIG)
    w = load_world("1")
    w.zones.add(NoFlyZone("over the fix", floor_m=0.0, ceiling_m=2000.0, centre=(first[0], first[1]), radius=150.0))
    other = final_approach_fix(w, t, start, CONFIG)
    assert other is None or np.hypot(other[0] - first[0], other[1] - first[1]) > 300.0
    if other is not None:
        for z in w.zones.active_zones():
            assert not z.shape().buffer(CONFIG.zone_margin_m).contains(Point(other[0], other[1]))


def test_the_leg_lands_only_on_its_final_segment(world):
    """With the final course asked for, the pick-up leg goes start -> fix -> touchdown point and only
    the sites of the fix-to-touchdown segment are landing sites (target: the touchdown point); the
    others pursue the leg toward the fix. Without it, every site within 1.5 km lands."""
    plain = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1,
                                   config=StraightLineConfig(final_approach=CONFIG))
    leg = guide.leg
    assert leg.points.shape[0] == plain.leg.points.shape[0] + 1 and leg.final_m == CONFIG.length_m
    fix, t = leg.points[-2], leg.points[-1]
    for mode in ("navigate", "land"):
        table = guide._table(leg, mode)
        d_fix_t = np.hypot(*(t[:2] - fix[:2]))
        # a site is on the final segment when its distance to the fix plus to the point is the segment's
        on_final = (np.hypot(table.sites[:, 0] - fix[0], table.sites[:, 1] - fix[1])
                    + np.hypot(table.sites[:, 0] - t[0], table.sites[:, 1] - t[1])) <= d_fix_t + 1.0
        assert np.array_equal(table.landing, on_final)
        assert np.allclose(table.targets[table.landing], t)
    near = np.hypot(plain._table(plain.leg, "navigate").sites[:, 0] - t[0],
                    plain._table(plain.leg, "navigate").sites[:, 1] - t[1]) <= plain.config.pickup_radius_m
    assert np.array_equal(plain._table(plain.leg, "navigate").landing, near)
    assert np.all(plain._table(plain.leg, "land").landing)
