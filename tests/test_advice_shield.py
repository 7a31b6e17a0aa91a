"""The no-fly-zone shield on the advice: ABT's argmax never flies the aircraft where braking could
no longer stop it clear of an active zone (OnlinePlanner._shielded, HeliPOMDP.shield_refused)."""
from __future__ import annotations

import numpy as np
import pytest

from planners.belief import BeliefConfig, SIRBelief
from planners.heli.online import OnlineConfig, OnlinePlanner
from planners.heli.problem import HeliPOMDP
from planners.heli.straight_line import StraightLineGuide
from scenarios.helicopter import Action, make_state
from scenarios.no_fly import NoFlyZone
from scenarios.world import load_world

N0, E0, R = 0.0, 0.0, 300.0   # the aircraft at (N0, E0) heading north; a 300 m circle ahead of it


@pytest.fixture(scope="module")
def world():
    return load_world("1")


def problem_with_zone(world, edge_ahead_m: float) -> HeliPOMDP:
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    problem = HeliPOMDP(world, guide.table(guide.mission_action(world.start_state[None, :])), rollout_seed=0)
    world.zones.add(NoFlyZone("shield test", floor_m=0.0, ceiling_m=5000.0,
                              centre=(N0 + edge_ahead_m + R, E0), radius=R))
    return problem


@pytest.fixture()
def clean_zones(world):
    assert not world.zones.zones          # scenario 1 has none of its own
    yield world
    world.zones.replace_all([])


def state():
    return make_state(N0, E0, 2000.0, 0.0, 60.0, 80.0, 800.0)


def test_shield_refusals_by_hand(clean_zones):
    """At 60 m/s a step flies 300 m at the old speed and braking from 60 m/s flies 300 + 200 + 100 m:
    keeping the speed (climb, descend, accelerate: clipped at 60) stops 900 m on, a turn stops at
    (300 + 600 cos 20, -600 sin 20) = (864, -205), 313 m from the centre of a circle whose edge is
    800 m ahead (13 m of clearance), decelerate stops 300 + 200 + 100 = 600 m on. The shield keeps
    10 m (the sphere) + 50 m: with the edge 800 m ahead all but decelerate are refused; 1,000 m
    ahead, keeping the speed stops 100 m short and is accepted."""
    world = clean_zones
    problem = problem_with_zone(world, 800.0)
    s = state()[None, :]
    refused = {Action(int(a)): bool(problem.shield_refused(s, i)[0]) for i, a in enumerate(problem.action_ids)}
    assert refused == {Action.ACCELERATE: True, Action.DECELERATE: False, Action.CLIMB: True,
                       Action.DESCEND: True, Action.TURN_LEFT: True, Action.TURN_RIGHT: True}
    world.zones.replace_all([])
    far = problem_with_zone(world, 1000.0)
    assert not far.shield_refused(s, far.action_index(Action.CLIMB))[0]
    assert not far.shield_refused(s, far.action_index(Action.ACCELERATE))[0]


def planner_for(world, problem, config=None) -> OnlinePlanner:
    belief = SIRBelief.around(world.model, state(), BeliefConfig(num_particles=1000), rng=np.random.default_rng(1))
    return OnlinePlanner(problem, belief, config or OnlineConfig(), rng=np.random.default_rng(2))


def fake_values(planner, ranking):
    """ABT's root values with the manoeuvres ranked as given (best first), each tried."""
    q = np.zeros(planner.problem.num_actions)
    for rank, action in enumerate(ranking):
        q[planner.problem.action_index(action)] = 1000.0 - 10.0 * rank
    counts = np.full(q.shape[0], 50)
    planner.abt.action_values = lambda: (q, counts)


def test_a_refused_argmax_is_replaced_by_the_best_accepted_manoeuvre(clean_zones):
    world = clean_zones
    problem = problem_with_zone(world, 800.0)
    planner = planner_for(world, problem)
    ranking = [Action.CLIMB, Action.TURN_LEFT, Action.ACCELERATE, Action.DECELERATE, Action.DESCEND,
               Action.TURN_RIGHT]
    fake_values(planner, ranking)
    climb = problem.action_index(Action.CLIMB)
    assert planner._shielded(climb) == problem.action_index(Action.DECELERATE)
    assert planner.shield_overrides == 1
    # Off, the argmax is advised as it is (what ABT alone did).
    off = planner_for(world, problem, OnlineConfig(advice_shield_max_refused=None))
    fake_values(off, ranking)
    assert off._shielded(climb) == climb and off.shield_overrides == 0


def test_an_accepted_argmax_and_a_world_without_zones_are_left_alone(clean_zones):
    world = clean_zones
    planner = planner_for(world, problem_with_zone(world, 1000.0))
    fake_values(planner, [Action.CLIMB, Action.DECELERATE])
    climb = planner.problem.action_index(Action.CLIMB)
    assert planner._shielded(climb) == climb and planner.shield_overrides == 0
    world.zones.replace_all([])
    assert not planner.problem.has_active_zones()
    near = planner_for(world, planner.problem)
    fake_values(near, [Action.CLIMB])
    assert near._shielded(climb) == climb


def test_the_shield_weighs_the_belief(clean_zones):
    """Particles spread along the track: the refused fraction is the weight of those for which
    climbing (keeping 60 m/s) ends inside the margin. Half the belief 200 m nearer the zone than the
    state above (edge 800 m ahead: refused) and half 200 m farther (1,000 m: accepted) -- 0.5 > 0.1:
    replaced; with the limit at 0.6 it stands."""
    world = clean_zones
    problem = problem_with_zone(world, 900.0)
    planner = planner_for(world, problem)
    p = planner.belief.particles
    p[:, :] = state()
    p[: p.shape[0] // 2, 0] = N0 + 100.0
    p[p.shape[0] // 2:, 0] = N0 - 100.0
    planner.belief.log_weights[:] = 0.0
    fake_values(planner, [Action.CLIMB, Action.DECELERATE])
    climb = problem.action_index(Action.CLIMB)
    refused = problem.shield_refused(p, climb)
    assert refused[: p.shape[0] // 2].all() and not refused[p.shape[0] // 2:].any()
    assert planner._shielded(climb) == problem.action_index(Action.DECELERATE)
    lax = planner_for(world, problem, OnlineConfig(advice_shield_max_refused=0.6))
    lax.belief.particles[:] = p
    lax.belief.log_weights[:] = 0.0
    fake_values(lax, [Action.CLIMB, Action.DECELERATE])
    assert lax._shielded(climb) == climb


def test_the_mission_counts_the_shields_changes_across_its_planners():
    """A mission replaces its planner at each new mission action: the count survives it (reported
    as the run's events 'advice changed by the no-fly-zone shield: N' and '... by the deviation-risk rule: N')."""
    from types import SimpleNamespace

    from planners.heli.agent import MissionAgent

    closed = []
    agent = MissionAgent.__new__(MissionAgent)      # only the counting part of an agent
    agent._shielded_before, agent._risk_adjusted_before = 0, 0
    agent.planner = SimpleNamespace(shield_overrides=2, risk_overrides=4, close=lambda: closed.append(1))
    agent._drop_planner()
    assert agent.planner is None and closed == [1] and agent.shield_overrides == 2 and agent.risk_overrides == 4
    agent.planner = SimpleNamespace(shield_overrides=3, risk_overrides=1, close=lambda: None)
    assert agent.shield_overrides == 5 and agent.risk_overrides == 5


def test_the_companions_summary_reports_both_rules_counts():
    """sm2p fly/companion's summary JSON: advice_overrides from the agent of the moment."""
    from types import SimpleNamespace

    from companion.copilot import Copilot

    live = SimpleNamespace(agent=SimpleNamespace(shield_overrides=2, risk_overrides=7))
    assert Copilot._advice_overrides(live) == {"no_fly_zone_shield": 2, "deviation_risk": 7}
    assert Copilot._advice_overrides(SimpleNamespace(agent=None)) == {}
