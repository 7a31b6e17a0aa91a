"""The crash risk of each manoeuvre under a deviating pilot (planners/heli/deviation_shield.py), the
advice's risk-adjusted choice (OnlinePlanner._risk_adjusted) and the landing approach's overshoot
floor (steering.desired_altitude with SteeringParams.deviation_overshoot_m)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planners.heli.config import HeliPOMDPConfig, SteeringParams
from planners.heli.deviation_shield import RECOVERIES, manoeuvre_risks
from planners.heli.online import OnlineConfig, OnlinePlanner
from planners.heli.problem import HeliPOMDP
from planners.heli.straight_line import StraightLineGuide
from scenarios.helicopter import Action, VehicleParams
from scenarios.world import load_world

V = VehicleParams()
RATES = V.rates()
LIMIT = 20.0          # the collision sphere (10 m) and a 10 m margin


def flat(height: float = 100.0, size: int = 50, cell: float = 200.0):
    """A level raster 10 km across, as the kernels take terrain: (z, n0, e0, cell)."""
    return np.full((size, size), height), -5000.0, -5000.0, cell


def state(n=0.0, e=0.0, h=200.0, yaw=0.0, v=0.0):
    return np.array([[n, e, h, yaw, v, 80.0, 3000.0]])


def test_hovering_35_m_over_level_ground_by_hand():
    """At rest 35 m above level ground (a hit below 20 m): only the height matters. A descend now
    hits (node 1); a climb (to 65 m) dies only by two more descends: the second step's best advice
    leaves 0.2/5 x 0.04 = 0.0016; staying at 35 m the next best advice (a climb) dies by the
    descend flown w.p. 0.04, or by a stay then that: node 0.2/5 x (4 x 0.04 + 1) = 0.0464. So
    risk(climb) = 0.8 x 0.0016 + 0.2/5 x (4 x 0.0464 + 1) = 0.048704."""
    z, n0, e0, cell = flat(100.0)
    r = manoeuvre_risks(state(h=135.0), np.ones(1), RATES, V.dt_s, V.v_max, 0.2, (z, n0, e0, cell), LIMIT)
    node = np.array([0.0464, 0.0464, 0.0016, 1.0, 0.0464, 0.0464])
    expect = 0.8 * node + 0.2 * (node.sum() - node) / 5
    assert r[int(Action.CLIMB)] == pytest.approx(0.048704, abs=1e-12)
    assert r == pytest.approx(expect, abs=1e-12)
    # High above it nothing can hit in three steps; without deviations only the advice flies.
    assert manoeuvre_risks(state(h=300.0), np.ones(1), RATES, V.dt_s, V.v_max, 0.2, (z, n0, e0, cell),
                           LIMIT).max() == 0.0
    none = manoeuvre_risks(state(h=135.0), np.ones(1), RATES, V.dt_s, V.v_max, 0.0, (z, n0, e0, cell), LIMIT)
    assert none.tolist() == [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]


def _ground(T, n, e):
    z, n0, e0, cell = T
    fi = min(max((n - n0) / cell, 0.0), z.shape[0] - 1.000001)
    fj = min(max((e - e0) / cell, 0.0), z.shape[1] - 1.000001)
    i, j = int(fi), int(fj)
    di, dj = fi - i, fj - j
    g = (z[i, j] * (1 - dj) + z[i, j + 1] * dj) * (1 - di) + (z[i + 1, j] * (1 - dj) + z[i + 1, j + 1] * dj) * di
    gn = ((z[i + 1, j] - z[i, j]) * (1 - dj) + (z[i + 1, j + 1] - z[i, j + 1]) * dj) / cell
    ge = ((z[i, j + 1] - z[i, j]) * (1 - di) + (z[i + 1, j + 1] - z[i + 1, j]) * di) / cell
    return g, gn, ge


def _brute_risks(s, p, T):
    """The module's definition, written out plainly in Python: an independent enumeration."""
    def step(x, a):
        n, e, h, yaw, v = x
        alpha, dh, dth = RATES[a]
        y = yaw + V.dt_s * dth + np.pi
        return (n + V.dt_s * v * np.cos(yaw), e + V.dt_s * v * np.sin(yaw), h + V.dt_s * dh,
                y - 2 * np.pi * np.floor(y / (2 * np.pi)) - np.pi, min(max(v + V.dt_s * alpha, 0.0), V.v_max))

    def hit(x):
        g, gn, ge = _ground(T, x[0], x[1])
        clear = x[2] if g <= 0 else (x[2] - g) / np.sqrt(1 + gn * gn + ge * ge)
        return clear < LIMIT

    def flown(a):
        return [(f, 1 - p if f == a else p / 5) for f in range(6)]

    def leaf(x):
        if hit(x):
            return 1.0
        for seq in RECOVERIES:
            y, ok = x, True
            for a in seq:
                y = step(y, int(a))
                if hit(y):
                    ok = False
                    break
            if ok:
                return 0.0
        return 1.0

    def best(x, below):
        if hit(x):
            return 1.0
        return min(sum(q * below(step(x, f)) for f, q in flown(b)) for b in range(6))

    def last(x):
        return best(x, leaf)

    def middle(x):
        return best(x, last)

    return np.array([sum(q * middle(step(s, f)) for f, q in flown(a)) for a in range(6)])


def test_the_kernel_is_the_definition_on_rough_ground():
    """Random smooth relief and states near it, against the plain enumeration above."""
    rng = np.random.default_rng(4)
    z = 150.0 + np.cumsum(np.cumsum(rng.normal(0, 4.0, (40, 40)), axis=0), axis=1) / 6.0
    T = (z, -4000.0, -4000.0, 200.0)
    for _ in range(6):
        n, e = rng.uniform(-2000, 2000, 2)
        g = _ground(T, n, e)[0]
        s = (n, e, g + rng.uniform(25, 120), rng.uniform(-np.pi, np.pi), float(rng.choice([0.0, 20.0, 40.0, 60.0])))
        got = manoeuvre_risks(state(*s), np.ones(1), RATES, V.dt_s, V.v_max, 0.2, T, LIMIT)
        assert got == pytest.approx(_brute_risks(s, 0.2, T), abs=1e-9)


def test_the_belief_average_is_weighted():
    z, n0, e0, cell = flat(100.0)
    rows = np.vstack([state(h=135.0), state(h=300.0)])
    low = manoeuvre_risks(rows[:1], np.ones(1), RATES, V.dt_s, V.v_max, 0.2, (z, n0, e0, cell), LIMIT)
    got = manoeuvre_risks(rows, np.array([3.0, 1.0]), RATES, V.dt_s, V.v_max, 0.2, (z, n0, e0, cell), LIMIT)
    assert got == pytest.approx(0.75 * low, abs=1e-12)


def test_the_rule_is_off_by_default():
    assert OnlineConfig().deviation_risk_cost is None and SteeringParams().deviation_overshoot_m == 0.0


def _planner_stub(risks, q, counts, p=0.2, cost=60_000.0):
    problem = SimpleNamespace(num_actions=6, action_ids=np.arange(6), config=SimpleNamespace(pilot_deviation_prob=p),
                              manoeuvre_risks=lambda states, weights, margin: np.asarray(risks, dtype=float))
    return SimpleNamespace(config=OnlineConfig(deviation_risk_cost=cost), problem=problem,
                           belief=SimpleNamespace(particles=np.zeros((10, 7)), weights=np.ones(10)),
                           abt=SimpleNamespace(action_values=lambda: (np.asarray(q, float), np.asarray(counts))),
                           risk_overrides=0, last_risks=None)


def test_the_advice_trades_value_for_risk_only_when_abt_is_not_the_safest():
    q = [500.0, 100.0, 400.0, 700.0, 300.0, 200.0]
    counts = [10, 10, 10, 10, 10, 0]                     # turn right untried
    risks = [0.01, 0.0, 0.005, 0.05, 0.0, 0.0]
    stub = _planner_stub(risks, q, counts)
    # descend (Q 700, risk 0.05: 700 - 3,000) gives way to the best Q - 60,000 risk among the tried:
    # accelerate -100, decelerate 100, climb 100, turn left 300 -> turn left (turn right, risk 0, untried).
    assert OnlinePlanner._risk_adjusted(stub, 3) == 4 and stub.risk_overrides == 1
    # ABT's choice already the least risky: kept, though another has a higher Q.
    assert OnlinePlanner._risk_adjusted(stub, 1) == 1 and stub.risk_overrides == 1
    # A pilot who never deviates, or the rule off, or a land (index 6): unchanged.
    assert OnlinePlanner._risk_adjusted(_planner_stub(risks, q, counts, p=0.0), 3) == 3
    assert OnlinePlanner._risk_adjusted(_planner_stub(risks, q, counts, cost=None), 3) == 3
    assert OnlinePlanner._risk_adjusted(_planner_stub(risks, q, counts), 6) == 6
    # Within the slack (0.02) of the least risky tried manoeuvre ABT's choice stands; beyond it, a
    # risk that costs more than the value difference gives way.
    assert OnlinePlanner._risk_adjusted(_planner_stub([0.0, 0.0, 0.0, 0.019, 0.0, 0.0], q, counts), 3) == 3
    assert OnlinePlanner._risk_adjusted(_planner_stub([0.0, 0.0, 0.0, 0.021, 0.0, 0.0], q, counts), 3) == 0
    big = [900.0, 100.0, 400.0, 3000.0, 300.0, 200.0]   # descend worth 2,100 more than accelerate
    assert OnlinePlanner._risk_adjusted(_planner_stub([0.0, 0.0, 0.0, 0.03, 0.0, 0.0], big, counts), 3) == 3


@pytest.fixture(scope="module")
def landing():
    w = load_world("1")
    guide = StraightLineGuide.plan(w, w.start_state, [0], room=1)
    tn, te, _ = guide.leg.points[-1]
    act = guide.mission_action(np.array([[tn, te, 500.0, 0.0, 0.0, 80.0, 800.0]]))

    def problem(p, overshoot=500.0):
        return HeliPOMDP(w, guide.table(act), landing_zone_id=guide.leg.zone_id,
                         config=HeliPOMDPConfig(pilot_deviation_prob=p),
                         steering=SteeringParams(deviation_overshoot_m=overshoot))
    return w, (tn, te), problem(0.0), problem(0.1), problem(0.1, 0.0)


def _fan_top(w, n, e, tn, te, start, end):
    """The highest surface on the five rays (course, +-15, +-30 degrees) from start to end metres."""
    course = np.arctan2(te - e, tn - n)
    xs = np.arange(start, end + 1e-6, 100.0)
    return max(float(w.terrain.surface(n + x * np.cos(course + k), e + x * np.sin(course + k)))
               for k in np.radians([-30, -15, 0, 15, 30]) for x in xs)


def test_the_landing_approach_clears_the_ground_beyond_the_zone_with_a_deviating_pilot(landing):
    """With deviation_overshoot_m = 500 (off by default). Scenario 1's zone lies on a slope that rises
    beyond it: 1.5 km out at 60 m/s the deviating pilot's approach climbs to 50 m over the highest
    ground up to 500 m past the touchdown point (on the course and 15 or 30 degrees either side), the
    plain approach does not; high enough, both fly alike; at rest over the zone the floor is lifted
    and both descend."""
    w, (tn, te), plain, deviating, default = landing
    n, e = -4042.0, -1257.0
    d = float(np.hypot(tn - n, te - e))
    first = 100.0 * np.floor((d + 100.0) / 100.0) + 100.0      # the first sample past the course's window
    floor = _fan_top(w, n, e, tn, te, first, d + 500.0) + 50.0
    yaw = float(np.arctan2(te - e, tn - n))

    def act(p, h, v=60.0, at=(n, e)):
        return Action(int(p.controller_actions(np.array([[at[0], at[1], h, yaw, v, 80.0, 3000.0]]))[0]))
    assert floor > float(w.terrain.surface(tn, te)) + 100.0         # the slope beyond is what matters
    assert act(deviating, floor - 25.0) == Action.CLIMB
    assert act(plain, floor - 25.0) != Action.CLIMB
    assert act(default, floor - 25.0) == act(plain, floor - 25.0)    # off by default (SteeringParams)
    assert act(deviating, floor + 40.0) == act(plain, floor + 40.0)
    ground = float(w.terrain.surface(tn, te))
    assert act(deviating, ground + 150.0, 0.0, (tn, te)) == act(plain, ground + 150.0, 0.0, (tn, te)) == Action.DESCEND
