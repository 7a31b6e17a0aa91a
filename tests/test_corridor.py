"""The roadmap route as a corridor: pulled taut where it can be, never over the ridge above the clouds."""
from __future__ import annotations

import numpy as np
import pytest

from planners.heli.config import SteeringParams
from planners.heli.corridor import pull_taut, segment_need
from scenarios.no_fly import NoFlyZone
from test_roadmap_support import ridge_world

STEER = SteeringParams()


@pytest.fixture(scope="module")
def world():
    return ridge_world()


def crest(north: float) -> float:
    """The synthetic ridge's crest (test_roadmap_support.ridge_terrain): 900 m, a 350 m pass at north 0."""
    return 900.0 - (900.0 - 350.0) * np.exp(-(north / 400.0) ** 2)


def test_segment_need_is_the_highest_ground_plus_the_clearance(world):
    a, b = np.array([-2000.0, -2000.0, 0.0]), np.array([-2000.0, 2000.0, 0.0])
    # Across the ridge at north -2,000: the crest there, at east 0 (a raster node), plus 120 m.
    assert segment_need(world, a, b, 120.0) == pytest.approx(crest(-2000.0) + 120.0, abs=1.0)
    flat = segment_need(world, np.array([-2500.0, -3800.0, 0]), np.array([-2500.0, -3000.0, 0]), 120.0)
    assert flat == pytest.approx(50.0 + 120.0, abs=0.5)


def test_a_route_that_doubles_back_on_flat_ground_is_pulled_straight(world):
    pts = np.array([[-2000.0, -3800.0, 150.0], [-2800.0, -3900.0, 50.0], [-1500.0, -3000.0, 50.0],
                    [-2000.0, -2600.0, 170.0]])
    out = pull_taut(world, pts, 800.0, STEER)
    assert np.array_equal(out, pts[[0, 3]])


def test_the_pass_is_kept_when_the_straight_line_crosses_the_ridge_above_the_ceiling(world):
    west, gap, east = [-2000.0, -2000.0, 150.0], [0.0, 0.0, 400.0], [-2000.0, 2000.0, 150.0]
    pts = np.array([west, gap, east])
    # The straight line needs crest(-2000) + 120 = 1,020 m; the route through the pass 350 + 120.
    assert np.array_equal(pull_taut(world, pts, 800.0, STEER), pts)
    assert np.array_equal(pull_taut(world, pts, 1050.0, STEER), pts[[0, 2]])  # above the ridge: straight


def test_a_shortcut_through_an_active_zone_is_not_taken(world):
    pts = np.array([[-2000.0, -3800.0, 150.0], [-2800.0, -3000.0, 50.0], [-2000.0, -2200.0, 170.0]])
    zone = NoFlyZone("z", centre=(-2000.0, -3000.0), radius=200.0)
    assert np.array_equal(pull_taut(world, pts, 800.0, STEER), pts[[0, 2]])
    assert np.array_equal(pull_taut(world, pts, 800.0, STEER, zones=[zone], zone_margin_m=100.0), pts)
