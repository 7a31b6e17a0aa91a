"""The co-pilot's collaborators on their own (companion/copilot.py composes them): parameters, the
uploads' diff, the flight phase, the stale advices and the warnings' pace, each against answers worked
out by hand. No planner, no link, no compiled kernel."""
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from companion.advice import FLAG_GOAL_CONDITIONS, FLAG_LANDING_MODEL, FLAG_STALE
from companion.advice_builder import plan_flags, tree_depth
from companion.advice_publisher import WarningPace
from companion.copilot_params import param_effect, param_values, settings_text, stall_for_budget
from companion.flight_phase import CLIMB_OUT_MAX_STEPS, Executing, FlightPhase, agl_quantile, on_ground_now
from companion.link import LinkConfig
from companion.mission_updates import MissionUpdates
from companion.stale_advice import fallback_advice, last_plan_steering, turn_toward
from planners.heli.mission import MissionOptions
from scenarios.helicopter import ALT, CEILING, EAST, NORTH, STATE_DIM, Action
from scenarios.no_fly import NoFlyZone, ZoneSet


# ----- parameters ------------------------------------------------------------------------------
def test_a_set_of_parameters_makes_its_options_and_says_what_it_needs():
    options = MissionOptions(guide_kind="straight")
    effect = param_effect(options, 1, {"SM2P_BUDGET": 2.0, "SM2P_PARTICLES": 300.0, "SM2P_REGION": 1.0,
                                       "SM2P_ADV_RATE": 5.0, "SM2P_VERBOSE": 4.0})
    o = effect.options
    assert (o.budget_s, o.budget_episodes, o.belief.num_particles, o.region_mode) == (2.0, None, 300, "mean")
    assert o.guide_kind == "straight" and options.region_mode == "mass"        # the old options unchanged
    assert (effect.advice_every, effect.verbosity, effect.rebuild, effect.reset, effect.budget_s) == (5, 4, True,
                                                                                                    True, 2.0)
    assert settings_text({"SM2P_BUDGET": 2.0, "SM2P_DEV_MODEL": 0.25}) == "BUDGET=2, DEV_MODEL=0.25"
    values = param_values(o, effect.advice_every, 4)
    assert values["SM2P_BUDGET"] == 2.0 and values["SM2P_EPISODES"] == 0.0 and values["SM2P_REGION"] == 1.0
    assert values["SM2P_GUIDE"] == 1.0 and values["SM2P_ADV_RATE"] == 5.0 and values["SM2P_VERBOSE"] == 4.0


def test_an_episode_budget_replaces_the_time_budget_and_a_zero_is_ignored():
    effect = param_effect(MissionOptions(), 3, {"SM2P_EPISODES": 400.0, "SM2P_BUDGET": 0.0})
    assert (effect.options.budget_s, effect.options.budget_episodes) == (1.0, 400)
    assert (effect.advice_every, effect.verbosity, effect.rebuild, effect.reset, effect.budget_s) == (3, None, False,
                                                                                                    False, None)
    # budget_episodes set: the time budget reads 0 in the table.
    assert param_values(effect.options, 3, 6)["SM2P_BUDGET"] == 0.0


def test_the_stall_limit_follows_a_long_budget_only():
    config = LinkConfig(endpoints=(), stall_s=20.0)
    assert stall_for_budget(config, 2.0).stall_s == 20.0          # 3 x 2 + 5 = 11 < 20
    assert stall_for_budget(config, 10.0).stall_s == 35.0         # 3 x 10 + 5


# ----- the uploads -------------------------------------------------------------------------------
def _site(name, lat, lon):
    return SimpleNamespace(name=name, lat=lat, lon=lon)


def _mission():
    world = SimpleNamespace(victims=(), zones=ZoneSet(), hospital=None, start_state=np.zeros(STATE_DIM))
    status = SimpleNamespace(known=set(), on_board=set(), attempted=set())
    return MissionUpdates(world, status, 1500.0), world, status


def _no_rebuild():
    raise AssertionError("no agent: nothing to rebuild")


def test_zones_are_matched_by_shape_named_once_and_deactivated_when_left_out():
    mission, world, _ = _mission()
    a = NoFlyZone("A", centre=(100.0, 200.0), radius=50.0)
    b = NoFlyZone("B", outline=((0.0, 0.0), (0.0, 10.0), (10.0, 0.0)))
    mission.receive([SimpleNamespace(kind="zones", zones=[a, b])])
    assert mission.apply(None, None, _no_rebuild).changed is False       # no agent yet: nothing to re-plan
    assert mission.zone_names() == ["A v1", "B v2"] and world.zones.active == [True, True]
    # The same circle 4 cm off is the same zone (0.1 m keys); B left out is switched off, not removed.
    again = replace(a, name="A again", centre=(100.04, 200.0))
    mission.receive([SimpleNamespace(kind="zones", zones=[again])])
    mission.apply(None, None, _no_rebuild)
    assert mission.zone_names() == ["A v1"] and world.zones.active == [True, False]
    assert [z.name for z in world.zones.zones] == ["A v1", "B v2"]


def test_a_growing_victim_list_keeps_indices_and_another_keeps_only_who_is_on_board():
    mission, world, status = _mission()
    v1, v2, v3 = _site("one", 42.1, 9.1), _site("two", 42.2, 9.2), _site("three", 42.3, 9.3)
    mission.receive([SimpleNamespace(kind="victims", victims=[v1, v2], victim_seqs=[4, 5])])
    assert mission.have_victims and not mission.have_hospital and mission.missing() == ["hospital"]
    applied = mission.apply(None, None, _no_rebuild)
    assert applied.new_victim_list and not applied.changed and status.known == {0, 1}
    status.on_board, status.attempted = {1}, {0, 1}
    mission.receive([SimpleNamespace(kind="victims", victims=[v1, v2, v3], victim_seqs=[4, 5, 6])])
    mission.apply(None, None, _no_rebuild)
    assert [v.name for v in world.victims] == ["one", "two", "three"] and status.known == {0, 1, 2}
    assert status.on_board == {1} and mission.victim_target_id(2) == 6
    # A new list [three, two]: "two" is still on board, now index 1; "one" is gone.
    mission.receive([SimpleNamespace(kind="victims", victims=[v3, v2], victim_seqs=[7, 8])])
    mission.apply(None, None, _no_rebuild)
    assert [v.name for v in world.victims] == ["three", "two"]
    assert (status.known, status.on_board, status.attempted) == ({0, 1}, {1}, {1})
    assert mission.victim_target_id(0) == 7


def test_a_new_hospital_or_victim_list_rebuilds_a_running_agent():
    mission, world, _ = _mission()
    world.victims = (_site("old", 41.0, 8.0),)
    built = []

    def rebuild():
        built.append(tuple(v.name for v in world.victims))
        return agent

    guide = SimpleNamespace(on_ceiling=lambda c, p: built.append(("ceiling", c)))
    agent = SimpleNamespace(guide=guide)
    mission.receive([SimpleNamespace(kind="hospital", hospital=_site("H", 42.0, 9.0)),
                     SimpleNamespace(kind="ceiling", ceiling_m=1500.0),          # unchanged: nothing
                     SimpleNamespace(kind="ceiling", ceiling_m=900.0),
                     SimpleNamespace(kind="victims", victims=[_site("one", 42.1, 9.1)], victim_seqs=[3])])
    applied = mission.apply(agent, None, rebuild)
    assert applied.changed and world.hospital.name == "H" and mission.ceiling == 900.0
    assert built == [("old",), ("ceiling", 900.0), ("one",)]       # in the uploads' order


# ----- the flight phase ------------------------------------------------------------------------
class _Flat:
    def __init__(self, elevation):
        self.elevation = elevation

    def surface(self, north, east):
        return np.full(np.shape(north), self.elevation, dtype=float)


def _belief(alts, weights, ceiling=2000.0):
    p = np.zeros((len(alts), STATE_DIM))
    p[:, ALT], p[:, CEILING], p[:, NORTH], p[:, EAST] = alts, ceiling, 10.0, 20.0
    w = np.asarray(weights, dtype=float)
    return SimpleNamespace(particles=p, weights=w, mean=lambda: (p * w[:, None]).sum(axis=0))


def test_down_is_the_autopilots_word_or_low_and_still():
    terrain = _Flat(100.0)
    obs = lambda alt, speed: SimpleNamespace(vector=np.array([0.0, 0.0, alt, 0.0]), ground_speed_mps=speed)
    assert on_ground_now(None, obs(114.0, 0.5), terrain) is True         # 14 m up, still
    assert on_ground_now(None, obs(116.0, 0.5), terrain) is False        # 16 m up
    assert on_ground_now(None, obs(110.0, 2.0), terrain) is False        # moving
    assert on_ground_now(False, obs(100.0, 0.0), terrain) is False       # the autopilot says airborne
    assert on_ground_now(True, obs(400.0, 9.0), terrain) is True


def test_the_agl_quantile_is_read_by_weight():
    belief = _belief([110.0, 140.0, 120.0, 130.0], [0.1, 0.4, 0.1, 0.4])   # AGL 10, 40, 20, 30
    assert agl_quantile(belief, _Flat(100.0), 0.05) == 10.0
    assert agl_quantile(belief, _Flat(100.0), 0.25) == 30.0     # cdf over 10, 20, 30, 40: .1 .2 .6 1
    assert agl_quantile(belief, _Flat(100.0), 1.0) == 40.0


def test_the_climb_out_goes_on_below_the_floor_and_stops_at_the_ceiling_or_the_fourth_advice():
    vehicle = SimpleNamespace(climb_rate=6.0, dt_s=5.0)        # 30 m a step
    low = _belief([130.0, 130.0], [0.5, 0.5])                  # 30 m above the terrain
    phase = FlightPhase()
    assert not phase.climbing_out(low, _Flat(100.0), vehicle, 50.0)       # not after a take-off
    phase.start_take_off()
    phase.climb_advised()
    assert phase.climbing_out(low, _Flat(100.0), vehicle, 50.0)
    assert not phase.climbing_out(low, _Flat(70.0), vehicle, 50.0)         # 60 m up: above the floor
    assert not phase.climbing_out(_belief([130.0, 130.0], [0.5, 0.5], ceiling=155.0), _Flat(100.0), vehicle, 50.0)
    for _ in range(CLIMB_OUT_MAX_STEPS - 1):
        phase.climb_advised()
    assert phase.climb_out_steps == CLIMB_OUT_MAX_STEPS and not phase.climbing_out(low, _Flat(100.0), vehicle, 50.0)


def test_a_touch_down_is_possible_on_the_ground_or_after_land_take_off_or_pick_up():
    phase = FlightPhase()
    decision = lambda kind: SimpleNamespace(mission_action=SimpleNamespace(kind=kind))
    assert not phase.landing_possible(None)
    assert phase.landing_possible(Executing(3, "land", decision("pickup")))
    assert phase.landing_possible(Executing(3, "takeoff", Action.CLIMB))
    assert phase.landing_possible(Executing(3, "tree", decision("pickup")))
    assert not phase.landing_possible(Executing(3, "tree", decision("move")))
    assert not phase.landing_possible(Executing(3, "hold", Action.HOLD))
    phase.note_landed_state(None)
    assert not phase.on_ground
    phase.note_landed_state(True)
    assert phase.landing_possible(None)


# ----- stale advices ---------------------------------------------------------------------------
def test_beyond_the_map_the_turn_is_toward_the_hospital():
    north_bound = SimpleNamespace(vector=np.array([0.0, 0.0, 500.0, 0.0]))      # heading north
    assert turn_toward(north_bound, 1000.0, 100.0) == Action.HOLD               # 5.7 degrees off
    assert turn_toward(north_bound, 1000.0, 200.0) == Action.TURN_RIGHT         # 11.3 degrees to the east
    assert turn_toward(north_bound, 0.0, -1000.0) == Action.TURN_LEFT
    south_bound = SimpleNamespace(vector=np.array([0.0, 0.0, 500.0, math.pi]))
    assert turn_toward(south_bound, -1000.0, 0.0) == Action.HOLD


def test_the_fallback_steers_on_the_mean_never_lands_and_holds_on_an_error():
    resets = []
    mean = np.arange(STATE_DIM, dtype=float)

    def agent(actions):
        problem = SimpleNamespace(controller_actions=actions)
        return SimpleNamespace(planner=SimpleNamespace(problem=problem), reset_planner=lambda: resets.append(1))

    belief = SimpleNamespace(mean=lambda: mean, std=lambda: mean, particles=np.zeros((7, STATE_DIM)))
    last = SimpleNamespace(mission_kind="pickup", target=(1.0, 2.0, 3.0))
    plan, error = last_plan_steering(agent(lambda m: np.array([int(Action.CLIMB)])), belief, last)
    assert (plan.action, plan.mission_kind, plan.target, error, resets) == (Action.CLIMB, "pickup", (1.0, 2.0, 3.0),
                                                                            None, [1])
    plan, _ = last_plan_steering(agent(lambda m: np.array([int(Action.LAND)])), belief, None)
    assert (plan.action, plan.mission_kind) == (Action.HOLD, "none")

    def broken(m):
        raise RuntimeError("kernel")

    plan, error = last_plan_steering(agent(broken), belief, last)
    assert plan.action == Action.HOLD and plan.mission_kind == "none" and isinstance(error, RuntimeError)
    assert len(resets) == 2                                   # the broken one never reached the reset
    obs = SimpleNamespace(step=4, time_boot_ms=20_000)
    advice = fallback_advice(obs, plan, belief)
    assert advice.flags == FLAG_STALE and advice.particles == 7 and advice.mean is mean
    assert fallback_advice(obs, plan, None).mean is None


# ----- the rest ------------------------------------------------------------------------------------
def test_warnings_are_paced_per_text():
    now = {"t": 100.0}
    pace = WarningPace(lambda: now["t"])
    assert pace.due("a") and pace.due("b")
    now["t"] = 109.9
    assert not pace.due("a")
    now["t"] = 110.0
    assert pace.due("a") and not pace.due("a")


@pytest.mark.parametrize("landing, replanning, goal, flags", [
    (True, False, True, FLAG_LANDING_MODEL | FLAG_GOAL_CONDITIONS), (False, False, False, 0), (True, True, True, 13)])
def test_plan_flags(landing, replanning, goal, flags):
    assert plan_flags(landing, replanning, goal) == flags


def test_tree_depth_counts_below_the_root():
    tree = SimpleNamespace(size=4, depth=np.array([2, 3, 5, 4, 99]), root=0)
    assert tree_depth(tree) == 3 and tree_depth(SimpleNamespace(size=0)) == 0


def test_a_victim_list_is_recorded_even_when_a_later_upload_of_the_batch_raises():
    """The uploads leave the queue before they are applied: a victim list met before an upload
    that raises (here a hospital with an agent whose rebuild fails) is announced all the same, so
    the summary's victim choice follows it (a review found the flag set only after the batch)."""
    mission, world, status = _mission()
    seen = []
    mission.receive([SimpleNamespace(kind="victims", victims=[_site("one", 42.1, 9.1)], victim_seqs=[3]),
                     SimpleNamespace(kind="hospital", hospital=_site("H", 42.0, 9.0))])

    def failing_rebuild():
        raise RuntimeError("rebuild failed")

    with pytest.raises(RuntimeError, match="rebuild failed"):
        agent = SimpleNamespace(guide=SimpleNamespace(on_victim=lambda i, particles: None))
        mission.apply(agent, None, failing_rebuild, on_victim_list=lambda: seen.append(len(world.victims)))
    assert seen == [0] and [v.name for v in world.victims] == ["one"] and mission.pending == []
