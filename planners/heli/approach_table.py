"""The landing approach as a shortest-path table: the fewest eq. 2 steps to touchdown.

Eq. 2 quantises the last hundred metres of a landing: one action sets one rate, speed moves by
20 m/s a step, a turn is 20 degrees, and a step moves at the speed and heading it *started* with.
From rest the shortest hop is accelerate (no motion) then decelerate (100 m at 20 m/s), so a
touchdown circle of 15 m radius is reached only by arriving on it at the end of a braking sequence
chosen far enough out. Rules of thumb ("brake when the braking distance matches") miss it by a hop
and then spend steps turning on the spot and hopping back.

This module solves that sub-problem exactly on a grid, with the noise set to zero (the paper's
rollout assumption). The state is the touchdown point in the aircraft's frame (forward, right, in
metres), the speed level (0, dv, 2 dv, ... v_max) and the number of descents still needed before
the land action is allowed. The actions are the horizontal effects of eq. 2: accelerate,
decelerate, turn left, turn right, and "neutral" (climb or descend: the horizontal state holds; a
descent also counts one needed descent off). The goal is at rest, within the capture radius, with
no descent left: one more step lands. Value iteration gives V (steps to touchdown, land included);
the steering controller takes the action whose successor has the smallest V (planners.heli.steering).

The table depends only on the vehicle's rates and the capture radius, so one table serves every
zone and every particle: the kernels look it up, they do not search.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from scenarios.jit import FASTMATH

# Horizontal actions of the table (indices into its successor loop).
H_ACCEL, H_DECEL, H_LEFT, H_RIGHT, H_NEUTRAL = range(5)
UNREACHED = 127            # int8 value of a state whose V exceeds the table's horizon
AP_HALF, AP_CELL, AP_TURN = range(3)   # the kernels' float array beside the table
TABLE_VERSION = 1          # bump when the solver's rules change: the disk cache key holds it


@dataclass(frozen=True)
class ApproachSpec:
    """What the table depends on: the vehicle's rates and the touchdown circle."""

    dt_s: float
    accel: float              # m/s^2
    v_max: float              # m/s
    turn_rate_deg: float      # deg/s
    climb_rate: float         # m/s (one descent = climb_rate * dt_s metres)
    capture_m: float          # touchdown circle radius (metres)
    half_extent_m: float = 1000.0
    cell_m: float = 5.0
    max_descents: int = 4

    @property
    def speed_levels(self) -> int:
        return int(round(self.v_max / (self.accel * self.dt_s))) + 1


@dataclass(frozen=True)
class ApproachTable:
    spec: ApproachSpec
    values: np.ndarray        # int8 [speed level, descents, forward cell, right cell]: steps to touchdown

    def packed(self) -> np.ndarray:
        """AP: the floats the kernels read beside the table (AP_* indices)."""
        s = self.spec
        return np.array([s.half_extent_m, s.cell_m, math.radians(s.turn_rate_deg * s.dt_s)], dtype=np.float64)



@njit(cache=True, fastmath=FASTMATH, inline="always")
def successor(f, r, k, m, a, dt, dv, cos_t, sin_t, kmax):
    """(forward, right, speed level, descents) after horizontal action a (deterministic eq. 2); a
    turn right adds the turn step to the heading, so the point ahead moves to the left."""
    f1 = f - dt * k * dv       # the step moves at its old speed and heading
    r1 = r
    if a == H_ACCEL:
        k = min(k + 1, kmax)
    elif a == H_DECEL:
        k = max(k - 1, 0)
    elif a == H_LEFT:
        f1, r1 = f1 * cos_t - r1 * sin_t, f1 * sin_t + r1 * cos_t
    elif a == H_RIGHT:
        f1, r1 = f1 * cos_t + r1 * sin_t, -f1 * sin_t + r1 * cos_t
    else:
        m = max(m - 1, 0)
    return f1, r1, k, m


@njit(cache=True, fastmath=FASTMATH, inline="always")
def table_value(V, half, cell, f, r, k, m, dt, vmax):
    """V at a continuous state (nearest cell); outside the grid an optimistic straight-line estimate."""
    nf = V.shape[2]
    i = int(np.floor((f + half) / cell + 0.5))
    j = int(np.floor((r + half) / cell + 0.5))
    if i < 0 or j < 0 or i >= nf or j >= nf:
        return np.ceil(np.hypot(f, r) / (dt * vmax)) + (V.shape[0] - 1) + m + 1.0
    return float(V[k, m, i, j])


@njit(cache=True, nogil=True)
def _solve(V, half, cell, dt, dv, turn, capture, max_iter):
    kn, mn, nf, _ = V.shape
    kmax = kn - 1
    vmax = kmax * dv
    cap2 = capture * capture
    cos_t = np.cos(turn)
    sin_t = np.sin(turn)
    for i in range(nf):
        for j in range(nf):
            f = -half + i * cell
            r = -half + j * cell
            V[0, 0, i, j] = 1 if f * f + r * r <= cap2 else UNREACHED
    for it in range(max_iter):
        changed = 0
        for k in range(kn):
            for m in range(mn):
                for i in range(nf):
                    f = -half + i * cell
                    for j in range(nf):
                        if k == 0 and m == 0 and V[0, 0, i, j] == 1:
                            continue
                        r = -half + j * cell
                        best = UNREACHED - 1.0
                        for a in range(5):
                            f1, r1, k1, m1 = successor(f, r, k, m, a, dt, dv, cos_t, sin_t, kmax)
                            val = table_value(V, half, cell, f1, r1, k1, m1, dt, vmax)
                            if val < best:
                                best = val
                        nv = int(min(best + 1.0, UNREACHED))
                        if nv < V[k, m, i, j]:
                            V[k, m, i, j] = nv
                            changed += 1
        if changed == 0:
            return it + 1
    return max_iter


@njit(cache=True, fastmath=FASTMATH, inline="always")
def best_action(V, half, cell, dt, dv, turn, f, r, v, m):
    """The horizontal action (H_*) whose successor is closest to touchdown, and that value.
    Ties go to the neutral action first (a descent on the way costs nothing), then braking."""
    kn = V.shape[0]
    kmax = kn - 1
    k = min(max(int(np.floor(v / dv + 0.5)), 0), kmax)
    m = min(max(m, 0), V.shape[1] - 1)
    cos_t = np.cos(turn)
    sin_t = np.sin(turn)
    best = np.inf
    best_a = H_NEUTRAL
    for q in range(5):
        a = (H_NEUTRAL, H_DECEL, H_LEFT, H_RIGHT, H_ACCEL)[q]
        f1, r1, k1, m1 = successor(f, r, k, m, a, dt, dv, cos_t, sin_t, kmax)
        val = table_value(V, half, cell, f1, r1, k1, m1, dt, kmax * dv)
        if val < best:
            best = val
            best_a = a
    return best_a, best + 1.0


def solve(spec: ApproachSpec) -> ApproachTable:
    n = int(round(2 * spec.half_extent_m / spec.cell_m)) + 1
    V = np.full((spec.speed_levels, spec.max_descents + 1, n, n), UNREACHED, dtype=np.int8)
    dv = spec.accel * spec.dt_s
    _solve(V, spec.half_extent_m, spec.cell_m, spec.dt_s, dv, math.radians(spec.turn_rate_deg * spec.dt_s),
           spec.capture_m, 200)
    return ApproachTable(spec, V)


def _cache_path(spec: ApproachSpec):
    from scenarios.cache import cache_dir

    key = hashlib.sha256(json.dumps([TABLE_VERSION, asdict(spec)], sort_keys=True).encode()).hexdigest()[:24]
    return cache_dir() / "approach" / f"{key}.npz"


@lru_cache(maxsize=8)
def approach_table(spec: ApproachSpec) -> ApproachTable:
    """The table of a spec: from this process's memory, the disk cache ($SM2P_CACHE_DIR/approach,
    keyed by the spec and the table's version), or solved (a few seconds) and cached."""
    from scenarios.cache import load_npz, save_npz_atomic

    path = _cache_path(spec)
    data = load_npz(path)
    n = int(round(2 * spec.half_extent_m / spec.cell_m)) + 1
    shape = (spec.speed_levels, spec.max_descents + 1, n, n)
    if data is not None and "values" in data and data["values"].shape == shape and data["values"].dtype == np.int8:
        return ApproachTable(spec, data["values"])
    table = solve(spec)
    save_npz_atomic(path, values=table.values)
    return table


def spec_for(vehicle, capture_m: float) -> ApproachSpec:
    """The spec of a vehicle (scenarios.helicopter.VehicleParams) and a touchdown circle; the radius
    is rounded down to a multiple of 5 m so that a handful of tables serve every zone."""
    return ApproachSpec(dt_s=vehicle.dt_s, accel=vehicle.accel, v_max=vehicle.v_max,
                        turn_rate_deg=vehicle.turn_rate_deg, climb_rate=vehicle.climb_rate,
                        capture_m=float(max(5.0, 5.0 * math.floor(capture_m / 5.0))))


# No table (navigation, or no landing target): the kernels' empty arguments.
NO_TABLE = np.full((1, 1, 1, 1), UNREACHED, dtype=np.int8)
NO_TABLE_AP = np.array([1.0, 1.0, 1.0])
