"""What the paper's loop reports and plays: approach steps, the SSiPP route, an event mission control
cannot play over MAVLink."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planners.heli.approach import ApproachClock
from planners.heli.guide import MissionAction
from planners.heli.mission import MissionStatus
from planners.heli.roadmap_guide import RoadmapGuide
from scenarios.scenario import EventSpec
from scenarios.world import load_world
from test_heli_guides import hand_made_roadmap


@pytest.fixture(scope="module")
def world():
    return load_world("1")


def test_approach_steps_count_from_500_m_of_the_touchdown_to_touchdown(world):
    zone = world.landing_zones.zone_for(world.victims[0].north, world.victims[0].east)
    tn, te = zone.touchdown_ne
    pickup = MissionAction("move", (tn, te, 0.0), 0, 0, int(zone.id))
    clock = ApproachClock(world)
    for t, d in enumerate([2000.0, 900.0, 501.0, 499.0, 300.0, 50.0, 0.0]):   # within 500 m from t = 3
        clock.observe(t, np.array([tn + d, te, 0.0]), pickup)
    clock.touchdown(9)
    assert clock.started == 3 and clock.steps == 6
    clock.observe(10, np.array([tn, te, 0.0]), pickup)
    clock.touchdown(20)
    assert clock.steps == 6                         # the first landing's
    never = ApproachClock(world)
    never.observe(0, np.array([tn, te, 0.0]), MissionAction("deliver", (0.0, 0.0, 0.0)))   # no pick-up pending
    never.touchdown(5)
    assert never.started is None and never.steps is None


@pytest.mark.parametrize("solver", ["ssipp", "ssipp-hroc"])
def test_the_papers_solver_routes_as_the_exact_sweep_does(world, solver):
    roadmap = hand_made_roadmap(world)
    start = np.repeat(world.start_state[None, :], 20, axis=0)
    routes = {}
    for name in ("sweep", solver):
        guide = RoadmapGuide(world, roadmap, MissionStatus(capacity=1, known={0}), solver=name)
        act = guide.mission_action(start)
        routes[name] = (act.kind, act.victim, act.detail["route"])
        guide.close()
    assert routes[solver] == routes["sweep"] == ("move", 0, [0, 1, 2])


def test_mission_control_records_an_edge_removal_it_cannot_play(world):
    from companion import mavlink as dialect
    from sim_bridge.mission_control import MissionControl

    scenario = dataclasses.replace(world.scenario, events=(EventSpec(step=2, kind="remove_mission_edge"),))
    w = dataclasses.replace(world, scenario=scenario)
    mav = dialect.mavlink().MAVLink(None, srcSystem=255, srcComponent=190)
    mc = MissionControl(w, mav, lambda *a, **k: None)
    mc._play_until(1)
    assert not [r for r in mc.log if r["event"] == "event_not_played"]
    mc._play_until(2)
    rec = [r for r in mc.log if r["event"] == "event_not_played"]
    assert len(rec) == 1 and rec[0]["kind"] == "remove_mission_edge" and rec[0]["at_step"] == 2


def test_the_cli_offers_exactly_the_solvers_the_mission_planner_has():
    """guide_args keeps its own copy so that `--help` does not import the compiled solvers."""
    from planners.heli.guide_args import MISSION_SOLVERS as offered
    from planners.ssp.replan import MISSION_SOLVERS

    assert offered == MISSION_SOLVERS
