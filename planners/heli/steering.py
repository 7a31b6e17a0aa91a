"""The deterministic steering controller of the rollouts (compiled, one state at a time).

Given a state and a target point it returns one eq. 2 action. One action sets one rate, so the
controller is a priority list -- each rule fires only when its error exceeds half of what one step
corrects (a smaller error would be overshot):

1. land, when steering to a landing zone and the land conditions hold (over the zone, low, slow);
2. terrain safety along the current heading: climb when the ground ahead needs it; slow down when
   even climbing every step would not clear it at this speed (slower = more steps to climb);
3. speed: the landing approach brakes so that the sequence of braking steps ends closest to the
   touchdown point (speeds are quantised by 20 m/s per step, positions move at the old speed); a
   large heading error near the zone stops the aircraft to turn on the spot; en route: cruise speed;
4. heading toward the target (turn right/left);
5. altitude toward max(target altitude, highest surface ahead on the way + clearance), the
   clearance shrinking to the final one on the landing approach;
6. hold: accelerate at top speed / decelerate at rest (both clipped, so no change), otherwise
   alternate climb and descend around the desired altitude.

It assumes deterministic effects (the paper's rollout), but is applied to whatever state the noisy
model produces at every step, so it is a closed-loop policy.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from scenarios.jit import FASTMATH
from scenarios.lz_locator import row_at
from scenarios.no_fly import zone_clearance_one
from scenarios.terrain import bilinear_at

ACCELERATE, DECELERATE, CLIMB, DESCEND, TURN_LEFT, TURN_RIGHT, HOLD, LAND = range(8)
LANDING_FAR_M = 2000.0  # beyond this the landing approach cruises like navigation
OVERSHOOT_FAN_RAD = np.radians(15.0)  # the spacing of the rays of overshoot_ground

# The kernels' world arrives as tuples (as in kernels.py): T the terrain raster (z, n0, e0, cell); L the
# target landing zone's locator (scenarios.lz_locator arrays x0, y0, cell, nx, ny, start, tri, xy; empty
# arrays: no landing target); Z the active no-fly zones (circ, verts, offs, lims, boxes). P holds the
# steering parameters (a config.STEERING_DTYPE record).

# Where the aircraft stands against its target, computed once per state and read by every rule.
Situation = namedtuple("Situation", [
    "n", "e", "h", "yaw", "v",
    "ground", "agl",          # surface below and height above it
    "d", "herr", "turn",      # distance and heading error to the target, the turn that reduces it
    "slow", "moving",         # below creep speed (turns on the spot); not at rest
    "floor_clear",            # the least height above the surface: the safety floor, or the final one
    "alt_err", "step",        # height above the desired altitude; metres one step flies (one hop at rest)
])


@njit(cache=True, fastmath=FASTMATH, inline="always")
def surface_at(z, n0, e0, cell, n, e):
    """Terrain.surface at one point: the raster's bilinear elevation, the sea surface at 0."""
    return max(bilinear_at(z, n0, e0, cell, n, e), 0.0)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def ground_at(T, n, e):
    z, n0, e0, cell = T
    return surface_at(z, n0, e0, cell, n, e)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def over_zone(L, n, e):
    """Is (n, e) over the zone(s) of a landing-zone locator?"""
    lx0, ly0, lcell, lnx, lny, lstart, ltri, lxy = L
    if ltri.shape[0] == 0:
        return False
    return row_at(e, n, lx0, ly0, 1.0 / lcell, lnx, lny, lstart, ltri, lxy) >= 0


@njit(cache=True, fastmath=FASTMATH, inline="always")
def wrap(a):
    y = a + np.pi
    return y - 2.0 * np.pi * np.floor(y / (2.0 * np.pi)) - np.pi


@njit(cache=True, fastmath=FASTMATH, inline="always")
def brake_distance(v, dt, dv):
    """Distance flown by braking every step from speed v until stopped (each step moves at its old speed)."""
    d = 0.0
    while v > 1e-6:
        d += dt * v
        v -= dv
    return d


@njit(cache=True, fastmath=FASTMATH, inline="always")
def envelope(n, e, h, yaw, step, reach, sample, floor_clear, dh_step, T):
    """Terrain ahead along `yaw` up to `reach`, flown at `step` metres per step.

    Returns (worst, worst_wait, worst_flat, next_need): the largest deficit (surface + floor_clear
    above the altitude reached there) when climbing every step from now, the same when this step does
    not climb, the same without any climb, and the altitude needed at the next position."""
    ch = np.cos(yaw)
    sh = np.sin(yaw)
    worst = -np.inf
    worst_wait = -np.inf
    worst_flat = -np.inf
    next_need = ground_at(T, n + step * ch, e + step * sh) + floor_clear
    x = min(step, reach)
    while True:
        zx = ground_at(T, n + x * ch, e + x * sh) + floor_clear
        m = max(np.floor(x / step + 1e-9), 1.0)  # whole steps flown before reaching x
        worst = max(worst, zx - (h + m * dh_step))
        worst_wait = max(worst_wait, zx - (h + (m - 1.0) * dh_step))
        worst_flat = max(worst_flat, zx - h)
        if x >= reach:
            break
        x = min(x + sample, reach)
    return worst, worst_wait, worst_flat, next_need


@njit(cache=True, fastmath=FASTMATH, inline="always")
def path_clearance(n, e, h, yaw, start, reach, step, Z, margin):
    """The least clearance to the active no-fly zones of the straight path along `yaw` from
    `start` to `reach` metres out (sampled every `step` metres and at its end)."""
    circ, verts, offs, lims, boxes = Z
    c = np.cos(yaw)
    s = np.sin(yaw)
    best = np.inf
    x = start
    while True:
        x = min(x, reach)
        best = min(best, zone_clearance_one(n + x * c, e + x * s, h, circ, verts, offs, lims, boxes, margin))
        if x >= reach:
            return best
        x += step


@njit(cache=True, fastmath=FASTMATH)
def zone_shield(a, n, e, h, yaw, v, Z, P):
    """`a` (an Action value), or decelerate when `a` would fly the aircraft where it could no longer
    stop `SteeringParams.zone_keep_m` beyond its collision sphere from an active no-fly zone, and
    closer than it is now. The path judged is eq. 2's: this step at the old speed and heading, then
    braking from the speed `a` leaves, along the heading and at the height `a` leaves. At rest, an
    action other than accelerate moves nothing this step and leaves at most the creep speed that the
    noise may give (a few metres of drift next step): it is refused only when that drift would reach
    the sphere itself, so a turn on the spot onto a detour is never refused for the margin alone."""
    circ, verts, offs, lims, boxes = Z
    if a == LAND or a == DECELERATE or circ.shape[0] + offs.shape[0] - 1 <= 0:
        return a
    dt = P.dt
    dv = P.accel * dt
    radius = P.radius
    new_yaw = yaw
    if a == TURN_LEFT:
        new_yaw = yaw - P.turn * dt
    elif a == TURN_RIGHT:
        new_yaw = yaw + P.turn * dt
    new_h = h
    if a == CLIMB:
        new_h = h + P.climb * dt
    elif a == DESCEND:
        new_h = h - P.climb * dt
    if v < 0.5 and a != ACCELERATE:
        drift = dt * P.creep
        clear = path_clearance(n, e, new_h, new_yaw, 0.0, drift, 0.5 * radius, Z, drift + radius)
        return DECELERATE if clear < radius else a
    keep = radius + P.zone_keep
    after = min(v + dv, P.vmax) if a == ACCELERATE else v
    here = zone_clearance_one(n, e, h, circ, verts, offs, lims, boxes, keep)
    this_step = dt * v
    clear = path_clearance(n, e, new_h, yaw, 0.0, this_step, 0.5 * keep, Z, keep)
    c = np.cos(yaw)
    sn = np.sin(yaw)
    stop = path_clearance(n + this_step * c, e + this_step * sn, new_h, new_yaw, 0.0, brake_distance(after, dt, dv),
                          0.5 * keep, Z, keep)
    clear = min(clear, stop)
    return DECELERATE if clear < keep and clear < here else a


@njit(cache=True, fastmath=FASTMATH, inline="always")
def creep(s, along, alt_tol, capture, ch, sh, T, P):
    """Closer than one hop (the shortest controlled move) and facing the point, at noise-level
    speed: creep on the control noise. Every action but accelerate/decelerate leaves the speed to
    the noise (a few metres a step, forward only: the speed is clipped at 0), and the altitude
    actions keep the height in its band meanwhile; decelerate ends the creep (the step still flies
    at the old speed) once this step reaches the point."""
    dt = P.dt
    dh_step = P.climb * dt
    if s.v >= 0.5 and dt * s.v >= along - capture:
        return DECELERATE
    # The ground a creeping step (at most creep speed) may reach, with the floor above it.
    reach = dt * P.creep
    ahead = max(ground_at(T, s.n, s.e), ground_at(T, s.n + reach * ch, s.e + reach * sh)) + s.floor_clear
    if s.alt_err > -alt_tol and s.h - dh_step >= ahead:
        return DESCEND
    return CLIMB


@njit(cache=True, fastmath=FASTMATH, inline="always")
def steer_one(n, e, h, yaw, v, tn, te, th, landing, can_land, capture, T, L, Z, P):
    """One action (scenarios.helicopter.Action value) for one state: the controller's (steer_plan)
    through the no-fly-zone shield (zone_shield). The route goes round the zones; the shield keeps
    the aircraft out while it turns onto the detour or waits for it (the mission planner replans
    beside the loop)."""
    a = steer_plan(n, e, h, yaw, v, tn, te, th, landing, can_land, capture, T, L, P)
    return zone_shield(a, n, e, h, yaw, v, Z, P)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def steer_plan(n, e, h, yaw, v, tn, te, th, landing, can_land, capture, T, L, P):
    """The controller's action for one state, no-fly zones aside; see the module docstring."""
    dt = P.dt
    dv = P.accel * dt
    floor_clear = P.safety_clear
    ground = ground_at(T, n, e)
    agl = h - ground
    dn = tn - n
    de = te - e
    d = np.hypot(dn, de)

    # 1. land
    if landing and can_land and v < P.land_speed and agl <= P.land_agl and over_zone(L, n, e):
        return LAND

    hop = dt * dv
    slow = v < P.creep  # at rest for turning on the spot: the noise alone leaves 0-5 m/s
    herr = wrap(np.arctan2(de, dn) - yaw) if d > 1e-6 else 0.0
    turn = TURN_RIGHT if herr > 0 else TURN_LEFT
    if landing and d < min(P.final_floor_radius, 2.0 * capture + 50.0):
        floor_clear = P.final_floor  # the last metres of the approach: over the (flat) zone

    moving = v >= 0.5
    if agl < floor_clear:
        return CLIMB
    # A pilot who may fly another manoeuvre than advised can carry the aircraft past the touchdown
    # point (a brake flown as a hold or an accelerate, seen by the belief a step late): until it is
    # at rest over the zone, the approach also clears the ground beyond the point (config.SteeringParams).
    overshoot = P.overshoot if landing and not (slow and over_zone(L, n, e)) else 0.0
    alt_des = desired_altitude(n, e, ground, dn, de, d, th, landing, overshoot, T, P)
    s = Situation(n, e, h, yaw, v, ground, agl, d, herr, turn, slow, moving, floor_clear, h - alt_des,
                  dt * v if moving else hop)
    if landing and d < LANDING_FAR_M:
        return approach_action(s, capture, T, L, P)
    return en_route_action(s, T, P)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def desired_altitude(n, e, ground, dn, de, d, th, landing, overshoot, T, P):
    """The highest surface on the way to the target plus the clearance (shrinking to the final one
    on the landing approach), and at least the target's altitude; with `overshoot` > 0 also the
    surface up to that far beyond the target on the same course plus the safety floor."""
    sample = P.sample
    clear = P.cruise_clear
    if landing:
        span = P.final_radius - 100.0
        f = min(max((d - 100.0) / span, 0.0), 1.0) if span > 0 else 1.0
        clear = P.final_clear + (P.cruise_clear - P.final_clear) * f
    alt_des = max(th, ground + clear)
    if d > 1.0:
        # En route the target is a point on the way (the next vertex, a pursuit point): the terrain
        # beyond it is on the way too. A landing approach ends at its target.
        window = min(P.lookahead, d + 100.0) if landing else P.lookahead
        cb = dn / d
        sb = de / d
        x = sample
        while x <= window:
            alt_des = max(alt_des, ground_at(T, n + x * cb, e + x * sb) + clear)
            x += sample
        if overshoot > 0.0:
            alt_des = max(alt_des, overshoot_ground(n, e, cb, sb, x, d + overshoot, T, P) + P.safety_clear)
    return alt_des


@njit(cache=True, fastmath=FASTMATH, inline="always")
def overshoot_ground(n, e, cb, sb, start, end, T, P):
    """The highest surface from `start` to `end` metres along the course (cos, sin = cb, sb) and on
    rays 15 and 30 degrees either side of it: an overshoot flown with a turn or two by mistake, or
    from a track beside the course, fans out."""
    top = -np.inf
    for k in range(-2, 3):
        c = np.cos(k * OVERSHOOT_FAN_RAD)
        sn = np.sin(k * OVERSHOOT_FAN_RAD)
        rb = cb * c - sb * sn
        rs = sb * c + cb * sn
        x = start
        while x <= end:
            top = max(top, ground_at(T, n + x * rb, e + x * rs))
            x += P.sample
    return top


@njit(cache=True, fastmath=FASTMATH, inline="always")
def approach_action(s, capture, T, L, P):
    """3. the approach: plan the along-track motion, then check the terrain over that motion only
    (the aircraft stops at the touchdown point; what lies beyond it does not matter). "There":
    within the capture radius of the touchdown point, or at rest anywhere over the zone."""
    dt = P.dt
    ch = np.cos(s.yaw)
    sh = np.sin(s.yaw)
    over_here = s.slow and over_zone(L, s.n, s.e)
    if s.d <= capture or over_here:
        return touchdown_action(s, over_here, ch, sh, L, P)
    dv = P.accel * dt
    hop = dt * dv
    along = s.d * np.cos(s.herr)
    if s.slow and abs(s.herr) <= P.heading_tol and along < hop:
        return creep(s, along, P.alt_tol, capture, ch, sh, T, P)
    plan = approach_plan(s, along, P)
    return approach_checked(s, plan, T, P)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def touchdown_action(s, over_here, ch, sh, L, P):
    """There: stop over the zone, then settle to the touchdown altitude."""
    dt = P.dt
    alt_tol = P.alt_tol
    # Over the zone where this step ends (it flies at the old speed): no need to stop first.
    stays = over_zone(L, s.n + dt * s.v * ch, s.e + dt * s.v * sh)
    if s.moving and not (over_here and stays):
        return DECELERATE
    # At rest over the zone (flat by construction) the final floor holds wherever the
    # aircraft stopped: with the safety floor it would hover forever just above 55 m AGL.
    floor_here = P.final_floor if over_here else s.floor_clear
    if s.alt_err > alt_tol and s.agl - P.climb * dt >= floor_here:
        return DESCEND
    if s.alt_err < -alt_tol:
        return CLIMB
    return DECELERATE  # at rest: holds the state


@njit(cache=True, fastmath=FASTMATH, inline="always")
def approach_plan(s, along, P):
    """The along-track move of the approach: turn on the spot, brake, hold or accelerate."""
    dt = P.dt
    vmax = P.vmax
    dv = P.accel * dt
    hop = dt * dv
    v = s.v
    if abs(s.herr) > P.stop_turn:
        return s.turn if s.slow else DECELERATE
    # Faster than one hop a step (20 m/s, give or take the noise): brake so as to reach it
    # `slow_approach_hops` hops short of the point (config.SteeringParams: the last heading
    # corrections are made close in).
    fast = v > 1.5 * dv
    slack = P.slow_hops * hop if fast else 0.0
    b_now = brake_distance(v, dt, dv)
    e_brake = abs(along - slack - b_now)
    e_hold = abs(along - slack - dt * v - b_now)
    e_acc = abs(along - slack - dt * v - brake_distance(min(v + dv, vmax), dt, dv))
    if s.moving and e_brake <= e_hold and e_brake <= e_acc:
        # A heading correction is one step not braking: the slow steps' slack pays for it
        # as long as the stop would not pass the point.
        if fast and abs(s.herr) > P.heading_tol and along - dt * v - b_now >= -0.5 * hop:
            return HOLD
        return DECELERATE
    if e_acc < e_hold and e_acc < e_brake and v < vmax - 0.5:
        return ACCELERATE
    return HOLD


@njit(cache=True, fastmath=FASTMATH, inline="always")
def approach_checked(s, plan, T, P):
    """The approach's action for `plan`, checked against the terrain over the motion it plans."""
    dt = P.dt
    vmax = P.vmax
    dv = P.accel * dt
    dh_step = P.climb * dt
    sample = P.sample
    alt_tol = P.alt_tol
    v = s.v
    if plan == DECELERATE:
        fly = brake_distance(v, dt, dv)
    elif plan == ACCELERATE:
        fly = dt * v + brake_distance(min(v + dv, vmax), dt, dv)
    elif plan == HOLD:
        fly = dt * v + brake_distance(v, dt, dv)
    else:
        fly = 0.0  # turning on the spot
    worst, worst_wait, worst_flat, next_need = -np.inf, -np.inf, -np.inf, -np.inf
    if fly > 0.0:
        worst, worst_wait, worst_flat, next_need = envelope(s.n, s.e, s.h, s.yaw, s.step, fly + sample, sample,
                                                            s.floor_clear, dh_step, T)
    if plan == DECELERATE:
        if worst_flat > 0.0:
            # Braking steps do not climb and the braking path is not clear as is. Climbing first
            # flies one more step at this speed before braking: take whichever leaves the smaller
            # deficit (at low speed braking usually wins: its path is short).
            climb_first = envelope(s.n, s.e, s.h + dh_step, s.yaw, s.step, dt * v + fly + sample, sample,
                                   s.floor_clear, dh_step, T)[2]
            if climb_first < worst_flat:
                return CLIMB
        return DECELERATE
    if worst > 0.0:
        return DECELERATE if s.moving else CLIMB
    if worst_wait > 0.0:
        return CLIMB
    # Descend only when the planned path (flown without climbing, as braking does) stays clear.
    descend_ok = (worst_flat + dh_step <= 0.0) and (s.agl - dh_step >= s.floor_clear)
    if plan == TURN_LEFT or plan == TURN_RIGHT:
        return plan
    if abs(s.herr) > P.heading_tol:
        return s.turn
    if abs(s.alt_err) > alt_tol:
        if s.alt_err < 0:
            return CLIMB
        if descend_ok:
            return DESCEND
    if plan == ACCELERATE:
        return ACCELERATE
    if not s.moving:
        return DECELERATE
    if s.alt_err < 0 or not descend_ok:
        return CLIMB
    return DESCEND


@njit(cache=True, fastmath=FASTMATH, inline="always")
def en_route_action(s, T, P):
    """2. terrain safety along the current heading (at rest: as if about to move at one step's
    speed), then 3-6 en route: speed, heading, altitude, hold."""
    dt = P.dt
    vmax = P.vmax
    dv = P.accel * dt
    dh_step = P.climb * dt
    sample = P.sample
    alt_tol = P.alt_tol
    v = s.v
    worst, worst_wait, worst_flat, next_need = envelope(s.n, s.e, s.h, s.yaw, s.step, P.lookahead, sample,
                                                        s.floor_clear, dh_step, T)
    if s.moving:
        if worst > 0.0:
            # The very next position needs more than one climb: climb anyway (best effort);
            # otherwise a far point needs more time: slow down.
            if next_need > s.h:
                return CLIMB
            return DECELERATE
        if worst_wait > 0.0:
            return CLIMB
    elif worst_wait > 0.0:
        return CLIMB  # at rest: climb on the spot until moving off is safe
    descend_ok = (worst_wait + dh_step <= 0.0) and (s.agl - dh_step >= s.floor_clear)

    v_des = P.cruise_speed
    tol = P.speed_tol
    # A target inside the turning circle (radius v / turn rate) is circled forever at speed: slow down.
    # Close to it even at the lowest speed: stop and turn on the spot.
    if abs(s.herr) > np.pi / 3.0 and s.d < 2.0 * v / P.turn + 2.0 * sample:
        v_des = min(v_des, dv)
        if s.d < 2.0 * dv / P.turn + 2.0 * sample:
            v_des = 0.0
    if v > v_des + tol or (v_des == 0.0 and s.moving):
        return DECELERATE
    if abs(s.herr) > P.heading_tol:
        # A turn swings the path over other ground: climb first if the new heading needs it.
        new_yaw = s.yaw + (1.0 if s.herr > 0 else -1.0) * P.turn * dt
        if envelope(s.n, s.e, s.h, new_yaw, s.step, P.lookahead, sample, s.floor_clear, dh_step, T)[1] > 0.0:
            return CLIMB
        return s.turn
    if abs(s.alt_err) > alt_tol:
        if s.alt_err < 0:
            return CLIMB
        if descend_ok:
            return DESCEND
    if v < v_des - tol:
        return ACCELERATE
    if v >= vmax - 0.5:
        return ACCELERATE  # clipped at v_max: a hold
    if not s.moving:
        return DECELERATE  # clipped at 0: a hold
    if s.alt_err < 0 or not descend_ok:
        return CLIMB
    return DESCEND
