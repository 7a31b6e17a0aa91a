"""The landing approach table (planners.heli.approach_table) against a brute-force search of eq. 2."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from planners.heli.approach_table import (H_ACCEL, H_DECEL, H_LEFT, H_NEUTRAL, H_RIGHT, ApproachSpec, approach_table,
                                          best_action, solve, spec_for)
from scenarios.helicopter import VehicleParams

SPEC = ApproachSpec(dt_s=5.0, accel=4.0, v_max=60.0, turn_rate_deg=4.0, climb_rate=6.0, capture_m=15.0,
                    half_extent_m=700.0, cell_m=5.0, max_descents=2)


@pytest.fixture(scope="module")
def table():
    return solve(SPEC)


def brute_force_steps(f, r, v, m, depth):
    """Fewest steps to touchdown (land included) by trying every sequence of horizontal actions on
    the exact eq. 2 (no grid): the touchdown point (f ahead, r right), speed v, m descents to go."""
    dv, dt, turn = SPEC.accel * SPEC.dt_s, SPEC.dt_s, math.radians(SPEC.turn_rate_deg * SPEC.dt_s)
    if v == 0 and m == 0 and math.hypot(f, r) <= SPEC.capture_m:
        return 1
    for n in range(1, depth + 1):
        for seq in itertools.product(range(5), repeat=n):
            ff, rr, vv, mm = f, r, v, m
            for a in seq:
                ff -= dt * vv                       # the step moves at its old speed and heading
                if a == H_ACCEL:
                    vv = min(vv + dv, SPEC.v_max)
                elif a == H_DECEL:
                    vv = max(vv - dv, 0.0)
                elif a in (H_LEFT, H_RIGHT):
                    d = turn if a == H_RIGHT else -turn   # heading + d: the point ahead rotates by -d
                    ff, rr = ff * math.cos(d) + rr * math.sin(d), -ff * math.sin(d) + rr * math.cos(d)
                else:
                    mm = max(mm - 1, 0)
            if vv == 0 and mm == 0 and math.hypot(ff, rr) <= SPEC.capture_m:
                return n + 1
    return None


def value(table, f, r, v, m):
    n = table.values.shape[2]
    i = int(round((f + SPEC.half_extent_m) / SPEC.cell_m))
    j = int(round((r + SPEC.half_extent_m) / SPEC.cell_m))
    assert 0 <= i < n and 0 <= j < n
    return int(table.values[int(round(v / 20.0)), m, i, j])


@pytest.mark.parametrize("f, r, v, m, expected", [
    (0.0, 0.0, 0.0, 0, 1),        # there: land
    (0.0, 0.0, 0.0, 2, 3),        # there but high: two descents, land
    (600.0, 0.0, 60.0, 0, 4),     # brake 300 + 200 + 100 m, land
    (300.0, 0.0, 40.0, 1, 4),     # brake 200 + 100 m, one descent at rest, land
    (100.0, 0.0, 0.0, 0, 3),      # a hop: accelerate (no motion), decelerate (100 m), land
])
def test_table_matches_hand_counted_approaches(table, f, r, v, m, expected):
    assert value(table, f, r, v, m) == expected
    assert brute_force_steps(f, r, v, m, 4) == expected


def test_table_matches_brute_force_search(table):
    """Random states whose brute-force optimum is at most 6 steps: the grid's nearest-cell values
    may be off by one step where a path ends at the edge of the touchdown circle, no more."""
    rng = np.random.default_rng(3)
    checked, exact = 0, 0
    while checked < 25:
        v = float(rng.choice([0.0, 20.0, 40.0, 60.0]))
        f = float(rng.uniform(-50.0, 650.0))
        r = float(rng.uniform(-120.0, 120.0))
        m = int(rng.integers(0, 2))
        bf = brute_force_steps(f, r, v, m, 5)
        if bf is None:
            continue
        got = value(table, f, r, v, m)
        assert abs(got - bf) <= 1, (f, r, v, m, got, bf)
        checked += 1
        exact += got == bf
    assert exact >= 18


def test_best_action_follows_the_table_downhill(table):
    """From cruise speed 600 m short of the point: brake; a point behind at rest: an action that gets
    one step closer (not a hold, which never does)."""
    V, half, cell = table.values, SPEC.half_extent_m, SPEC.cell_m
    turn = math.radians(SPEC.turn_rate_deg * SPEC.dt_s)
    a, steps = best_action(V, half, cell, 5.0, 20.0, turn, 600.0, 0.0, 60.0, 0)
    assert a == H_DECEL and steps == 4
    a, steps = best_action(V, half, cell, 5.0, 20.0, turn, -200.0, 10.0, 0.0, 0)
    assert a != H_DECEL and a != H_NEUTRAL and steps == value(table, -200.0, 10.0, 0.0, 0)
    a, _ = best_action(V, half, cell, 5.0, 20.0, turn, 0.0, 0.0, 0.0, 2)
    assert a == H_NEUTRAL          # there but high: descend


def test_tables_are_cached_on_disk_by_spec(tmp_path, monkeypatch):
    from planners.heli import approach_table as mod

    monkeypatch.setenv("SM2P_CACHE_DIR", str(tmp_path))
    small = ApproachSpec(dt_s=5.0, accel=4.0, v_max=60.0, turn_rate_deg=4.0, climb_rate=6.0, capture_m=10.0,
                         half_extent_m=200.0, cell_m=10.0, max_descents=1)
    first = mod.approach_table.__wrapped__(small)
    files = list((tmp_path / "approach").glob("*.npz"))
    assert len(files) == 1
    files[0].write_bytes(b"garbage")                       # a corrupt entry is solved again
    again = mod.approach_table.__wrapped__(small)
    assert np.array_equal(first.values, again.values)
    other = mod.approach_table.__wrapped__(ApproachSpec(**{**small.__dict__, "capture_m": 5.0}))
    assert len(list((tmp_path / "approach").glob("*.npz"))) == 2
    assert not np.array_equal(other.values, first.values)


def test_spec_rounds_the_capture_to_five_metres():
    v = VehicleParams()
    assert spec_for(v, 14.6).capture_m == 10.0
    assert spec_for(v, 3.0).capture_m == 5.0
    assert spec_for(v, 40.0) == spec_for(v, 44.9)
    assert approach_table(spec_for(v, 14.6)) is approach_table(spec_for(v, 12.0))   # one solve a process
