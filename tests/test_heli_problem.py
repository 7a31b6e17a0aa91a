"""Rewards and terminal conditions of the navigation and landing POMDPs on hand-made states."""
from __future__ import annotations

import pickle

import numpy as np
import pytest

from planners.heli.kernels import (OUT_COLLISION, OUT_FUEL, OUT_GOAL, OUT_LAND_FAILED, OUT_LANDED, OUT_MAP_EXIT,
                                   OUT_NONE)
from planners.heli.problem import HeliPOMDP, ZoneChange
from planners.heli.straight_line import StraightLineGuide
from planners.pomdp.problem import check_step_result
from scenarios.helicopter import Action, make_state
from scenarios.no_fly import NoFlyZone
from scenarios.world import load_world

RNG = np.random.default_rng(0)


@pytest.fixture(scope="module")
def world():
    return load_world("1")


@pytest.fixture(scope="module")
def guide(world):
    return StraightLineGuide.plan(world, world.start_state, [0], room=1)


def nav(world, guide, goal_active, centre=None, **kw):
    table = guide.table(guide.mission_action(world.start_state[None, :]))
    return HeliPOMDP(world, table, goal_active=goal_active, local_centre=centre, **kw)


def landing(world, guide, centre):
    act = guide.mission_action(np.array([[*guide.leg.points[-1][:2], 300.0, 0, 0, 80, 800]]))
    assert act.kind == "pickup"
    return HeliPOMDP(world, guide.table(act), landing_zone_id=guide.leg.zone_id, local_centre=centre)


def step_one(problem, state, action):
    nxt, obs, rew, term, out = problem.step_with_outcome(state[None, :], np.array([problem.action_index(action)]),
                                                         np.random.default_rng(1))
    return nxt[0], float(rew[0]), bool(term[0]), int(out[0])


def test_interface_shapes(world, guide):
    p = nav(world, guide, goal_active=False)
    states = p.sample_initial_states(8, RNG)
    result = p.step(states, np.arange(8) % p.num_actions, RNG)
    check_step_result(p, states, result)
    assert p.num_actions == 6 and p.discount == 0.98


def test_goal_only_when_conditions_hold(world, guide):
    h = world.hospital
    s = make_state(h.north - 1200.0, h.east, h.elevation + 300.0, 0.0, 60.0, 80.0, 800.0)
    centre = (s[0], s[1])
    _, r, term, out = step_one(nav(world, guide, goal_active=True, centre=centre), s, Action.ACCELERATE)
    assert (out, term) == (OUT_GOAL, True) and r == pytest.approx(10_000.0 - 10.0)
    _, r, term, out = step_one(nav(world, guide, goal_active=False, centre=centre), s, Action.ACCELERATE)
    assert (out, term, r) == (OUT_NONE, False, -10.0)
    far = make_state(h.north - 3000.0, h.east, h.elevation + 300.0, 0.0, 60.0, 80.0, 800.0)
    _, r, term, out = step_one(nav(world, guide, goal_active=True, centre=(far[0], far[1])), far, Action.ACCELERATE)
    assert (out, term, r) == (OUT_NONE, False, -10.0)


def test_collision_with_terrain_and_obstacle_is_terminal(world, guide):
    n, e = -2000.0, 2000.0
    ground = float(world.terrain.surface(n, e))
    low = make_state(n, e, ground + 2.0, 0.0, 0.0, 80.0, 2000.0)
    _, r, term, out = step_one(nav(world, guide, False, centre=(n, e)), low, Action.DECELERATE)
    assert (out, term) == (OUT_COLLISION, True) and r == pytest.approx(-50_010.0)
    mast = next(o for o in world.obstacles.obstacles if o.name == "Serra di Pigno mast A")
    # Heading north at 20 m/s: the next position (100 m on) is the mast, half way up.
    s = make_state(mast.north - 100.0, mast.east, 0.5 * (mast.base + mast.top), 0.0, 20.0, 80.0, 2000.0)
    _, r, term, out = step_one(nav(world, guide, False, centre=(s[0], s[1])), s, Action.CLIMB)
    assert (out, term) == (OUT_COLLISION, True) and r < -50_000.0


def test_no_fly_zone_is_a_collision_and_a_model_change():
    w = load_world("1")
    g = StraightLineGuide.plan(w, w.start_state, [0], room=1)
    p = nav(w, g, False, centre=(0.0, 0.0))
    s = make_state(0.0, -400.0, 900.0, np.pi / 2, 60.0, 80.0, 2000.0)  # east at 60 m/s: next at (0, -100)
    assert step_one(p, s, Action.ACCELERATE)[3] == OUT_NONE
    zone = NoFlyZone("test zone", centre=(0.0, 0.0), radius=150.0)
    w.zones.add(zone, active=True)
    _, r, term, out = step_one(p, s, Action.ACCELERATE)  # the problem re-reads the live zone set
    assert (out, term) == (OUT_COLLISION, True)
    hit = p.is_state_affected(np.array([[0.0, -155.0, 900.0], [0.0, -500.0, 900.0]]), ZoneChange((zone,)))
    assert hit.tolist() == [True, False]


def test_ceiling_penalty(world, guide):
    n, e = -6000.0, -9000.0  # over the sea, nothing to hit
    for alt, expected in ((850.0, -20.0), (700.0, -10.0)):
        s = make_state(n, e, alt, 0.0, 0.0, 80.0, 800.0)
        _, r, term, out = step_one(nav(world, guide, False, centre=(n, e)), s, Action.DECELERATE)
        assert (out, term) == (OUT_NONE, False) and r == pytest.approx(expected)


def test_fuel_out_and_map_exit(world, guide):
    n, e = -6000.0, -9000.0
    s = make_state(n, e, 500.0, 0.0, 0.0, 0.2, 800.0)
    _, r, term, out = step_one(nav(world, guide, False, centre=(n, e)), s, Action.DECELERATE)
    assert (out, term) == (OUT_FUEL, True) and r < -50_000.0
    edge = make_state(n + 1900.0, e, 500.0, 0.0, 60.0, 80.0, 800.0)  # 300 m north: leaves the 4 km map
    p = nav(world, guide, False, centre=(n, e))
    nxt, r, term, out = step_one(p, edge, Action.ACCELERATE)
    assert (out, term) == (OUT_MAP_EXIT, True)
    assert r == pytest.approx(-10.0 + 0.98 * p.value_to_go(nxt[None, :])[0])
    assert step_one(nav(world, guide, False, centre=(n + 1900.0, e)), edge, Action.ACCELERATE)[3] == OUT_NONE


def test_a_pickled_problem_still_recentres_its_map(world, guide):
    """A copy sent to another process (pickled) moves its local map as the original does: an unpickled
    numpy record used to drop every write, so the copy kept its first map centre for ever."""
    n, e = -6000.0, -9000.0
    edge = make_state(n + 1900.0, e, 500.0, 0.0, 60.0, 80.0, 800.0)   # 300 m north: leaves a map centred at (n, e)
    copy = pickle.loads(pickle.dumps(nav(world, guide, False, centre=(n, e))))
    assert step_one(copy, edge, Action.ACCELERATE)[3] == OUT_MAP_EXIT
    copy.recentre(n + 1900.0, e)
    assert copy.local_centre == (n + 1900.0, e)
    assert step_one(copy, edge, Action.ACCELERATE)[3] == OUT_NONE


def test_land_success_and_failures(world, guide):
    tn, te, _ = guide.leg.points[-1]
    ground = float(world.terrain.surface(tn, te))
    p = landing(world, guide, centre=(tn, te))
    assert p.num_actions == 6 and p.action_ids[p.land_index] == Action.LAND
    cases = [((tn, te, ground + 40.0, 0.0), OUT_LANDED, 10_000.0),
             ((tn, te, ground + 100.0, 0.0), OUT_LAND_FAILED, -50_000.0),     # too high
             ((tn, te, ground + 40.0, 15.0), OUT_LAND_FAILED, -50_000.0)]     # too fast
    other = next(z for z in world.landing_zones if z.id != guide.leg.zone_id
                 and np.hypot(z.touchdown_north_m - tn, z.touchdown_east_m - te) > 500.0)
    og = float(world.terrain.surface(other.touchdown_north_m, other.touchdown_east_m))
    cases.append(((other.touchdown_north_m, other.touchdown_east_m, og + 40.0, 0.0), OUT_LAND_FAILED, -50_000.0))
    for (n, e, h, v), outcome, reward in cases:
        s = make_state(n, e, h, 0.3, v, 80.0, 800.0)
        nxt, r, term, out = step_one(p, s, Action.LAND)
        assert (out, term, r) == (outcome, True, reward)
        assert np.array_equal(nxt, s)  # a touch-down where the aircraft is: the state is held
    good = make_state(tn, te, ground + 40.0, 0.3, 0.0, 80.0, 800.0)
    assert p.land_value(np.repeat(good[None, :], 4, axis=0)) == pytest.approx(10_000.0)
    mixed = np.array([good, make_state(tn, te, ground + 100.0, 0.3, 0.0, 80.0, 800.0)])
    assert p.land_value(mixed) == pytest.approx(0.5 * 10_000.0 - 0.5 * 50_000.0)
    # The decision's margin (5 m): a belief at 72 m AGL lands in the truth (<= 75 m) but is judged
    # as 77 m up, a failure; at 68 m it is judged at 73 m, a success.
    margin = p.config.land_decision_margin_m
    assert margin == 5.0
    at = lambda agl: make_state(tn, te, ground + agl, 0.3, 0.0, 80.0, 800.0)
    assert step_one(p, at(72.0), Action.LAND)[3] == OUT_LANDED
    assert p.land_value(at(72.0)[None, :]) == pytest.approx(-50_000.0)
    assert p.land_value(at(68.0)[None, :]) == pytest.approx(10_000.0)
    with pytest.raises(KeyError):
        nav(world, guide, False).action_index(Action.LAND)


def test_landing_problem_has_no_map_exit(world, guide):
    tn, te, _ = guide.leg.points[-1]
    p = landing(world, guide, centre=(tn, te))
    s = make_state(tn + 1950.0, te, 800.0, 0.0, 60.0, 80.0, 2000.0)
    assert step_one(p, s, Action.ACCELERATE)[3] == OUT_NONE


def test_fused_descent_builds_the_same_tree_as_abts_generic_descent():
    """The compiled `fused_descent` hook must follow ABT's `_descend` rule exactly: same generator,
    same episodes, same tree, same statistics (including the first-action mode)."""
    from planners.abt import ABTConfig, ABTPlanner, Budget
    from planners.heli.bench import heli_setup

    problem, cruise = heli_setup(seed=3)  # a cruise belief 3 km into scenario 1's first leg
    particles = cruise.root_particles[:200]
    config = ABTConfig(exploration=300.0, max_depth=12, leaf_value="zero", episodes_per_batch=16,
                       observation_threshold=1.0)
    planners = []
    for fused in (True, False):
        planner = ABTPlanner(problem, config, rng=np.random.default_rng(5), root_particles=particles)
        planner._fused_descent = fused
        planner.improve(Budget(episodes=400))
        planner.improve(Budget(episodes=160), first_action=2)
        planners.append(planner)
    a, b = planners
    assert a.num_nodes == b.num_nodes > 400
    n = a.tree.size
    for name in ("parent", "parent_action", "depth", "q_count"):
        np.testing.assert_array_equal(getattr(a.tree, name)[:n], getattr(b.tree, name)[:n], err_msg=name)
    # Floating values to rounding (the kernel normalises in place, numpy divides a copy).
    for name in ("obs_rep", "q_sum"):
        np.testing.assert_allclose(getattr(a.tree, name)[:n], getattr(b.tree, name)[:n], rtol=1e-12, atol=1e-9,
                                   err_msg=name)
    np.testing.assert_allclose(a.store.state[: a.store.size], b.store.state[: b.store.size], rtol=1e-12)
    assert a.stats.model_steps_total == b.stats.model_steps_total
    # Lookups through the compiled index after the fused path agree with brute force.
    kids = a.index.children_of(a.tree.root, 2)
    assert kids.shape[0] > 0 and np.all(a.tree.parent[kids] == a.tree.root)
    assert set(kids.tolist()) == set(np.flatnonzero((a.tree.parent[:n] == a.tree.root)
                                                    & (a.tree.parent_action[:n] == 2)).tolist())


def test_max_backup_planner_stores_the_episodes_it_sampled():
    """MaxBackupABTPlanner writes each batch through the compiled scratch writer: the stored episodes
    are contiguous, start at the root, and their entries are the states and actions of the tree."""
    from planners.abt import Budget
    from planners.heli.bench import heli_setup

    _, planner = heli_setup(seed=2)
    planner.improve(Budget(episodes=320))
    store, tree = planner.store, planner.tree
    ids = store.live_episode_ids()
    assert ids.shape[0] == 320
    starts, lengths = store.ep_start[ids], store.ep_length[ids]
    assert np.all(starts[1:] == starts[:-1] + lengths[:-1])          # contiguous, in order
    assert np.all(store.node[starts] == tree.root)
    for s, n in zip(starts[:40].tolist(), lengths[:40].tolist()):
        nodes = store.node[s:s + n]
        assert np.all(tree.parent[nodes[1:]] == nodes[:-1])          # each entry a child of the one before
        assert np.all(tree.parent_action[nodes[1:]] == store.action[s:s + n - 1])
        assert store.action[s + n - 1] == -1
    q, counts = planner.action_values()
    assert counts.sum() == 320 and np.all(np.isfinite(q[counts > 0]))


def test_the_pilot_in_the_transition_flies_another_manoeuvre_at_its_rate(world, guide):
    """pilot_deviation_prob = 0.4: of 20,000 rows advised 'accelerate', about 40 % fly one of the five
    other manoeuvres, each about 8 % (recognised by what the step did: speed +-20 m/s, altitude
    +-30 m, heading +-20 deg); with 0 the step is bit for bit the model's own step (the same draws)."""
    from dataclasses import replace as dc_replace

    from planners.heli.config import HeliPOMDPConfig

    s = make_state(*world.start_state[:3], 0.0, 30.0, 80.0, 800.0)
    s[2] += 300.0  # clear of the terrain
    rows = np.repeat(s[None, :], 20_000, axis=0)
    advised = nav(world, guide, False).action_index(Action.ACCELERATE)
    p = nav(world, guide, False, config=dc_replace(HeliPOMDPConfig(), pilot_deviation_prob=0.4))
    nxt = p.step_with_outcome(rows, np.full(rows.shape[0], advised), np.random.default_rng(5))[0]
    dv, dh = nxt[:, 4] - 30.0, nxt[:, 2] - rows[:, 2]
    dy = np.degrees(np.angle(np.exp(1j * (nxt[:, 3] - rows[:, 3]))))
    # Each row's manoeuvre: the largest of the six effects in units of one step of it (the noise's
    # sigma is an eighth of a step, so the argmax is wrong only past 4 sigma on two axes at once).
    effect = np.column_stack([dv / 20, -dv / 20, dh / 30, -dh / 30, -dy / 20, dy / 20])
    which = np.argmax(effect, axis=1)
    order = (Action.ACCELERATE, Action.DECELERATE, Action.CLIMB, Action.DESCEND, Action.TURN_LEFT,
             Action.TURN_RIGHT)
    counts = {a: int((which == i).sum()) for i, a in enumerate(order)}
    flown = counts
    assert counts[Action.ACCELERATE] / rows.shape[0] == pytest.approx(0.6, abs=0.015)
    for a in order:
        if a != Action.ACCELERATE:
            assert counts[a] / rows.shape[0] == pytest.approx(0.08, abs=0.008)
    plain = nav(world, guide, False)
    mine = plain.step_with_outcome(rows[:50], np.full(50, advised), np.random.default_rng(6))[0]
    theirs = world.model.step(rows[:50], int(Action.ACCELERATE), np.random.default_rng(6))
    assert np.array_equal(mine, theirs)


def test_the_pilot_may_not_fly_a_land_and_the_land_value_knows_it(world, guide):
    """pilot_deviation_prob = 0.3, as sim_bridge/pilot.py's pilot: of 20,000 rows advised 'land' 40 m
    over the touchdown point at rest about 70 % land (+10,000, terminal) and the rest fly one of the six
    manoeuvres, each about 5 % (turn right included), for the step's reward; pilot=False lands every
    row. The land's value then mixes: 0.7 x 10,000 + 0.3 x the mean of the tree's six manoeuvre values
    (an untried one counts as the best's), by hand."""
    from dataclasses import replace as dc_replace
    from types import SimpleNamespace

    from planners.heli.config import HeliPOMDPConfig
    from planners.heli.online import OnlinePlanner

    tn, te, _ = guide.leg.points[-1]
    ground = float(world.terrain.surface(tn, te))
    act = guide.mission_action(np.array([[tn, te, 300.0, 0, 0, 80, 800]]))
    p = HeliPOMDP(world, guide.table(act), landing_zone_id=guide.leg.zone_id, local_centre=(tn, te),
                  config=dc_replace(HeliPOMDPConfig(), pilot_deviation_prob=0.3))
    rows = np.repeat(make_state(tn, te, ground + 40.0, 0.3, 0.0, 80.0, 800.0)[None, :], 20_000, axis=0)
    land = np.full(rows.shape[0], p.land_index)
    nxt, _, rew, term, out = p.step_with_outcome(rows, land, np.random.default_rng(3))
    landed = out == OUT_LANDED
    assert landed.mean() == pytest.approx(0.7, abs=0.015)
    assert np.all(rew[landed] == 10_000.0) and np.all(term[landed])
    flew = ~landed & (out == OUT_NONE)
    assert np.all(rew[flew] == -10.0)
    dv, dh = nxt[:, 4], nxt[:, 2] - rows[:, 2]
    dy = np.degrees(np.angle(np.exp(1j * (nxt[:, 3] - rows[:, 3]))))
    effect = np.column_stack([dv / 20, -dv / 20 + 0.5, dh / 30, -dh / 30, -dy / 20, dy / 20])
    which = np.argmax(effect, axis=1)[~landed]
    for i in range(6):                                   # each manoeuvre about 0.3 / 6 of all rows
        assert (which == i).sum() / rows.shape[0] == pytest.approx(0.05, abs=0.008), i
    assert np.all(p.step_with_outcome(rows, land, np.random.default_rng(3), pilot=False)[4] == OUT_LANDED)

    stub = SimpleNamespace(problem=p, belief=SimpleNamespace(particles=rows[:200], weights=np.ones(200)))
    q = np.array([100.0, 200.0, 300.0, -50_000.0, 500.0, 600.0])
    counts = np.array([5, 5, 5, 5, 5, 0])
    value = OnlinePlanner._refusable_land_value(stub, q, counts, 900.0)
    assert value == pytest.approx(0.7 * 10_000.0 + 0.3 * (100 + 200 + 300 - 50_000 + 500 + 900) / 6)

