"""The truth decides every outcome of SPEC section 8 (terrain, sea, obstacle on the swept path, no-fly
zone, failed landing, fuel, step limit, the hospital goal with and without its conditions), the
landing/pick-up/take-off cycle, the schedule of a scenario file and the paper's discounted reward."""
from __future__ import annotations

import math
import textwrap
from importlib import resources

import numpy as np
import pytest

from scenarios.helicopter import ALT, CEILING, EAST, FUEL, NORTH, SPEED, YAW, Action
from scenarios.world import load_world
from sim_bridge.aircraft import Aircraft, TruthConfig, segment_sphere_entry
from companion.mavlink.plan_items import FenceShape
from test_sitl_support import world


def fresh(name="1", seed=0, **cfg) -> Aircraft:
    w = world(name)
    rng = np.random.default_rng(seed)
    return Aircraft(w, rng, np.random.default_rng(seed + 1), TruthConfig(**cfg))


def place(ac: Aircraft, north, east, alt, yaw_deg=0.0, speed=0.0, fuel=None):
    s = ac.state
    s[NORTH], s[EAST], s[ALT], s[YAW], s[SPEED] = north, east, alt, math.radians(yaw_deg), speed
    if fuel is not None:
        s[FUEL] = fuel


def sea_point(ac):
    """Over the sea 2 km east of the hospital (the Tyrrhenian off Bastia)."""
    h = ac.world.hospital
    n, e = h.north, h.east + 2000.0
    assert float(ac.world.terrain.elevation(n, e)) <= 0.0
    return n, e


def test_hitting_a_hill_is_a_terrain_failure_with_the_crash_reward():
    ac = fresh()
    v = ac.world.victims[0]
    place(ac, v.north, v.east, v.elevation + 4.0)
    out = ac.apply(Action.HOLD)
    assert (out.outcome, out.cause, out.detail) == ("failure", "terrain", "hit terrain")
    assert ac.ledger.components["crash"] == -50_000.0
    assert ac.ledger.discounted == pytest.approx(-10.0 - 50_000.0)


def test_descending_into_the_sea():
    ac = fresh()
    n, e = sea_point(ac)
    place(ac, n, e, 25.0)
    out = ac.apply(Action.DESCEND)
    assert (out.cause, out.detail) == ("terrain", "hit sea")


def test_an_obstacle_between_two_free_step_ends_is_found_on_the_swept_path():
    ac = fresh()
    w = ac.world
    mast = next(o for o in w.obstacles.obstacles if o.name == "Serra di Pigno mast A")
    ground = float(w.terrain.surface(mast.north, mast.east))
    start = (mast.north - 40.0, mast.east)
    place(ac, *start, ground + 40.0, yaw_deg=0.0, speed=20.0)
    # Preconditions: both step ends are free; only the path between them meets the mast.
    end = np.array([mast.north + 60.0, mast.east, ground + 40.0])
    assert w.collision.check_exact(ac.state)[0] == 0 and w.collision.check_exact(end)[0] == 0
    out = ac.apply(Action.HOLD)
    assert (out.cause, out.detail) == ("obstacle", "hit Serra di Pigno mast A")


def test_entering_an_uploaded_no_fly_zone():
    ac = fresh()
    n, e = sea_point(ac)
    lat, lon = ac.world.frame.to_geodetic(n + 250.0, e)
    ac.set_fence([FenceShape("circle", True, ((float(lat), float(lon)),), 100.0),
                  FenceShape("circle", False, ((float(lat), float(lon)),), 50_000.0)])  # inclusion: not a zone
    assert [z.name for z in ac.world.zones.active_zones()] == ["fence circle 1"]
    place(ac, n, e, 300.0, yaw_deg=0.0, speed=40.0)
    out = ac.apply(Action.HOLD)
    assert (out.cause, out.detail) == ("no_fly_zone", "entered fence circle 1")
    assert ac.ledger.components["crash"] == -50_000.0


@pytest.mark.parametrize("alt_agl,speed,where,why", [
    (100.0, 0.0, "zone", "above the terrain"),
    (40.0, 15.0, "zone", "m/s"),
    (40.0, 0.0, "sea", "outside every landing zone"),
])
def test_failed_landings(alt_agl, speed, where, why):
    ac = fresh()
    if where == "zone":
        n, e = ac.world.landing_zones.zone_for(ac.world.victims[0].north, ac.world.victims[0].east).touchdown_ne
    else:
        n, e = sea_point(ac)
    place(ac, n, e, float(ac.world.terrain.surface(n, e)) + alt_agl, speed=speed)
    out = ac.apply(Action.LAND)
    assert (out.outcome, out.cause) == ("failure", "landing_failed")
    assert why in out.detail
    assert ac.ledger.components["crash"] == -50_000.0


def test_landing_picks_up_the_victim_then_takes_off_on_climb():
    ac = fresh()
    lz = ac.world.landing_zones
    v = ac.world.victims[0]
    n, e = lz.zone_for(v.north, v.east).touchdown_ne
    ground = float(ac.world.terrain.surface(n, e))
    place(ac, n, e, ground + 40.0, speed=3.0)
    assert not ac.goal_conditions_met
    assert ac.apply(Action.LAND) is None
    assert ac.on_ground and ac.picked_up == ["Victim #1"] and ac.patients == 2 and ac.goal_conditions_met
    assert ac.state[ALT] == pytest.approx(ground) and ac.state[SPEED] == 0.0
    assert ac.ledger.landing_bonus_discounted == pytest.approx(10_000.0)
    fuel = ac.state[FUEL]
    assert ac.apply(Action.ACCELERATE) is None and ac.on_ground       # only a climb lifts off
    assert ac.state[FUEL] == pytest.approx(fuel - 1 / 3)
    assert ac.apply(Action.LAND) is None and ac.on_ground             # landing again: nothing happens
    assert ac.apply(Action.CLIMB) is None and not ac.on_ground
    assert ac.state[ALT] == pytest.approx(ground + 30.0, abs=10.0)
    kinds = [e["kind"] for e in ac.events]
    assert kinds.count("landed") == 1 and "takeoff" in kinds


def test_no_room_for_a_second_victim():
    ac = fresh("3")
    lz = ac.world.landing_zones
    for v in ac.world.victims:                     # announce both (Victim #3 is announced at step 20)
        ac.announced.add(v.name)
    for v in ac.world.victims:
        n, e = lz.zone_for(v.north, v.east).touchdown_ne
        ac.on_ground = False
        place(ac, n, e, float(ac.world.terrain.surface(n, e)) + 30.0)
        assert ac.apply(Action.LAND) is None
    assert ac.picked_up == ["Victim #2"] and ac.attempted == {"Victim #2", "Victim #3"}
    assert ac.events[-1]["reason"] == "no room on board"


def test_the_goal_counts_only_with_the_mission_conditions():
    ac = fresh()
    h = ac.world.hospital
    place(ac, h.north, h.east + 1100.0, h.elevation + 200.0, yaw_deg=-90.0, speed=60.0)
    assert ac.apply(Action.HOLD) is None           # inside the sphere, but no victim picked up yet
    ac2 = fresh()
    ac2.picked_up.append("Victim #1")
    place(ac2, h.north, h.east + 1100.0, h.elevation + 200.0, yaw_deg=-90.0, speed=60.0)
    out = ac2.apply(Action.HOLD)
    assert (out.outcome, out.cause) == ("success", "goal")
    assert ac2.ledger.components["goal"] == 10_000.0
    assert ac2.ledger.discounted == pytest.approx(-10.0 + 10_000.0)


def test_a_scenario_without_victims_succeeds_at_the_goal():
    """'All announced victims attempted' holds trivially when none was announced."""
    ac = fresh()
    ac.announced.clear()
    assert ac.goal_conditions_met


def test_fuel_and_step_limit():
    ac = fresh()
    n, e = sea_point(ac)
    place(ac, n, e, 500.0, fuel=0.2)
    out = ac.apply(Action.HOLD)
    assert (out.cause, out.detail) == ("fuel", "out of fuel")
    ac = fresh()
    ac.max_steps = 3
    place(ac, n, e, 500.0)
    assert ac.apply(Action.HOLD) is None and ac.apply(Action.HOLD) is None
    out = ac.apply(Action.HOLD)
    assert (out.cause, out.step) == ("step_limit", 3)
    with pytest.raises(RuntimeError):
        ac.apply(Action.HOLD)


def test_discounted_reward_with_the_ceiling_penalty():
    ac = fresh()
    n, e = sea_point(ac)
    place(ac, n, e, 900.0)
    assert ac.state[CEILING] == 800.0
    for _ in range(3):
        ac.apply(Action.HOLD)
    assert ac.ledger.components["above_ceiling"] == -30.0
    assert ac.ledger.discounted == pytest.approx(-20.0 * (1 + 0.98 + 0.98**2))


def test_segment_sphere_entry():
    c = np.zeros(3)
    assert segment_sphere_entry(np.array([-20.0, 0, 0]), np.array([20.0, 0, 0]), c, 10.0) == pytest.approx(0.25)
    assert segment_sphere_entry(np.array([-20.0, 11, 0]), np.array([20.0, 11, 0]), c, 10.0) is None
    assert segment_sphere_entry(np.array([1.0, 0, 0]), np.array([2.0, 0, 0]), c, 10.0) == 0.0
    assert segment_sphere_entry(np.array([-30.0, 0, 0]), np.array([-20.0, 0, 0]), c, 10.0) is None


def test_schedule_of_a_scenario_file(tmp_path):
    """Declared zones switch on at active_from_step, the ceiling follows weather.reports, victims are
    announced at announced_step; fences add to the declared zones."""
    base = (resources.files("scenarios") / "data" / "scenario1.toml").read_text()
    base = base.replace("[weather]\nceiling_m = 800.0",
                        "[weather]\nceiling_m = 800.0\nreports = [{step = 1, ceiling_m = 600.0}]")
    base += textwrap.dedent("""
        [[victims]]
        name = "late"
        lat = 42.7
        lon = 9.38
        announced_step = 3

        [[no_fly_zones]]
        name = "fire"
        kind = "polygon"
        points = [[42.640, 9.340], [42.650, 9.365], [42.635, 9.372]]
        active_from_step = 2
        """)
    path = tmp_path / "sched.toml"
    path.write_text(base)
    w = load_world(str(path))
    ac = Aircraft(w, np.random.default_rng(0), np.random.default_rng(1))
    n, e = sea_point(ac)
    place(ac, n, e, 500.0)
    seen = []
    for _ in range(4):
        seen.append(([z.name for z in w.zones.active_zones()], float(ac.state[CEILING]), sorted(ac.announced)))
        ac.apply(Action.HOLD)
    assert seen[0] == ([], 800.0, ["Victim #1"])
    assert seen[1] == ([], 600.0, ["Victim #1"])
    assert seen[2][0] == ["fire"]
    assert seen[3][2] == ["Victim #1", "late"]
    lat, lon = w.frame.to_geodetic(n, e + 5000.0)
    ac.set_fence([FenceShape("circle", True, ((float(lat), float(lon)),), 100.0)])
    assert [z.name for z in w.zones.active_zones()] == ["fire", "fence circle 1"]
    kinds = [x["kind"] for x in ac.events]
    assert kinds[:3] == ["ceiling_changed", "no_fly_zone_active", "victim_announced"]
