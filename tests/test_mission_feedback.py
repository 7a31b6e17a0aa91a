"""The paper's loop end to end in the model: the SSP's route guides ABT, and ABT reports back.

An obstacle the roadmap was not built with (it exists in the world the trajectory planner and the
truth fly in, not in the mission planner's graph) stands across the pass the SSP's route takes: the
trajectory planner finds the move unflyable, the edge is removed and the SSP replans; and the
paper's own scenario-2 protocol removes the current move's edge at its step.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planners.belief import BeliefConfig
from planners.heli.mission import MissionOptions, MissionRun
from planners.roadmap.roadmap import build_roadmap
from scenarios.helicopter import make_state
from scenarios.obstacles import Box, ObstacleSet
from scenarios.scenario import EventSpec
from test_roadmap_support import SMALL_CONFIG, block_obstacle, ridge_world

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def roadmap():
    return build_roadmap(ridge_world(), SMALL_CONFIG)


def options(roadmap, **kw) -> MissionOptions:
    return MissionOptions(budget_s=None, budget_episodes=96, belief=BeliefConfig(num_particles=500),
                          guide_kind="roadmap", roadmap=roadmap, roadmap_label="test", **kw)


def crossing_edges(roadmap, route, north_lo, north_hi) -> list[tuple[int, int]]:
    """Edges of `route` that cross the ridge line (east 0) between north_lo and north_hi."""
    p = roadmap.positions
    out = []
    for u, v in zip(route[:-1], route[1:]):
        (n0, e0), (n1, e1) = p[u, :2], p[v, :2]
        if (e0 < 0) != (e1 < 0):
            n = n0 + (n1 - n0) * (0 - e0) / (e1 - e0)
            if north_lo <= n <= north_hi:
                out.append((u, v))
    return out


def test_an_obstacle_unknown_to_the_roadmap_makes_the_move_unflyable_and_the_ssp_replans(roadmap):
    free = ridge_world()
    wall = Box("wall across the pass", 0.0, 0.0, 0.0, 1400.0, 1600.0, 60.0, 0.0)   # 1,600 m N-S, 1,400 m high
    # West of the pass, heading for it at cruise, delivering (nobody to pick up): the hospital is
    # east of the ridge, and the wall 1.5 km ahead.
    start = make_state(-300.0, -1500.0, 300.0, np.pi / 2, 60.0, free.start_state[5], free.start_state[6])
    world = dataclasses.replace(free, obstacles=ObstacleSet.build([*block_obstacle().obstacles, wall]),
                                start_state=start, victims=())
    run = MissionRun(world, options(roadmap, max_steps=30), seed=0, run=0)
    first = run.guide.mission_action(run.belief.particles).detail["route"]
    assert crossing_edges(roadmap, first, -800.0, 800.0), "the SSP's first route goes through the pass"
    result = run.fly()
    reports = run.guide.unflyable_reports
    assert reports, result.events
    assert result.outcome != "obstacle"
    u, v = reports[0]
    assert roadmap.n_edges - run.guide.planner.graph.n_edges >= len(reports)
    graph_edges = {tuple(sorted(e)) for e in run.guide.planner.graph.edges.tolist()}
    assert tuple(sorted((u, v))) not in graph_edges
    assert result.policy_versions >= 1 + len(reports)
    route = run.guide.mission_action(run.belief.particles).detail["route"]
    assert tuple(sorted((u, v))) not in {tuple(sorted(e)) for e in zip(route, route[1:])}


def test_without_the_obstacle_nothing_is_reported(roadmap):
    free = ridge_world()
    start = make_state(-300.0, -1500.0, 300.0, np.pi / 2, 60.0, free.start_state[5], free.start_state[6])
    run = MissionRun(dataclasses.replace(free, start_state=start, victims=()), options(roadmap, max_steps=30),
                     seed=0, run=0)
    result = run.fly()
    assert run.guide.unflyable_reports == [] and result.policy_versions == 1
    assert result.outcome in ("goal", "steps")


def test_the_papers_scenario_2_event_removes_the_current_moves_edge(roadmap):
    world = ridge_world()
    scenario = dataclasses.replace(world.scenario, events=(EventSpec(step=3, kind="remove_mission_edge"),))
    world = dataclasses.replace(world, scenario=scenario)
    run = MissionRun(world, options(roadmap, max_steps=8), seed=0, run=0)
    result = run.fly()
    removed = [e for e in result.events if "mission edge" in e]
    assert len(removed) == 1 and removed[0].startswith("t=3: mission edge ")
    u, v = (int(x) for x in removed[0].split("mission edge ")[1].split(" ")[0].split("-"))
    assert run.guide.removed_edges == [(u, v)]
    assert run.guide.planner.graph.n_edges == roadmap.n_edges - 1
    assert result.policy_versions == 2
