"""The final approach to a pick-up: which way to fly the last kilometre.

A landing approach brakes from cruise speed to a stop on the touchdown point; a pilot who flies
another manoeuvre than a braking step carries the aircraft past it by one to three hundred metres
(measured: most failures of flights with a pilot deviating a fifth of the time were an overshoot into
the slope that rises beyond the victim's zone). Helicopter approaches to confined sites are flown
toward an escape route for the same reason. So when the ground beyond the touchdown point on the
inbound course rises, the approach turns onto a final course whose overshoot lies over open ground:
a fix `length_m` back along that course becomes the leg's last waypoint before the touchdown point,
and the landing sites are the final segment's (straight_line.build_leg_table).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point


@dataclass(frozen=True)
class FinalApproachConfig:
    length_m: float = 1000.0      # fix to touchdown: braking from 60 m/s with two slow hops takes 800 m
    overshoot_m: float = 600.0    # how far past the point an overshoot is judged
    clear_rise_m: float = 30.0    # an overshoot's ground rising less than this (one climb) is open
    max_turn_deg: float = 90.0    # final courses within this of the inbound course
    step_deg: float = 15.0
    max_final_rise_m: float = 150.0  # the final segment's ground at most this above the touchdown point
    zone_margin_m: float = 200.0  # the final segment keeps this far from active no-fly zones


def overshoot_rise(world, tn: float, te: float, bearing: float, config: FinalApproachConfig) -> float:
    """How far the ground rises above the touchdown point's within `overshoot_m` past it along
    `bearing` (radians from north), sampled every 50 m."""
    x = np.arange(50.0, config.overshoot_m + 1.0, 50.0)
    ground = world.terrain.surface(tn + x * np.cos(bearing), te + x * np.sin(bearing))
    return float(np.max(ground) - world.terrain.surface(tn, te))


def final_approach_fix(world, touchdown: np.ndarray, inbound_from: np.ndarray,
                       config: FinalApproachConfig) -> np.ndarray | None:
    """The fix [north, east, ground] of the final course to `touchdown`, or None when the inbound
    course (from `inbound_from`) already overshoots onto open ground or no course is better.

    Courses within `max_turn_deg` of the inbound one are candidates when their fix lies on the
    terrain, the final segment's ground stays within `max_final_rise_m` of the touchdown point's and
    the segment keeps `zone_margin_m` from every active no-fly zone. The first with open ground
    beyond (rise < `clear_rise_m`) nearest the inbound course wins; failing that, the lowest rise if
    it is at least one climb below the inbound course's."""
    tn, te = float(touchdown[0]), float(touchdown[1])
    dn, de = tn - float(inbound_from[0]), te - float(inbound_from[1])
    if np.hypot(dn, de) < 1.0:
        return None
    inbound = float(np.arctan2(de, dn))
    here = overshoot_rise(world, tn, te, inbound, config)
    if here < config.clear_rise_m:
        return None
    n0, n1, e0, e1 = world.terrain.extent
    zones = world.zones.active_zones()
    blocked = shapely.union_all([z.shape().buffer(config.zone_margin_m) for z in zones]) if zones else None
    ground_t = float(world.terrain.surface(tn, te))
    turns = np.arange(config.step_deg, config.max_turn_deg + 1e-9, config.step_deg)
    candidates = []
    for turn in turns:
        for sign in (1.0, -1.0):
            bearing = inbound + sign * np.radians(turn)
            fn = tn - config.length_m * np.cos(bearing)
            fe = te - config.length_m * np.sin(bearing)
            if not (n0 <= fn <= n1 and e0 <= fe <= e1):
                continue
            x = np.linspace(0.0, config.length_m, 21)
            seg_ground = world.terrain.surface(fn + x * np.cos(bearing), fe + x * np.sin(bearing))
            if float(np.max(seg_ground)) > ground_t + config.max_final_rise_m:
                continue
            if blocked is not None and (LineString([(fn, fe), (tn, te)]).intersects(blocked)
                                        or blocked.contains(Point(fn, fe))):
                continue
            rise = overshoot_rise(world, tn, te, bearing, config)
            candidates.append((turn, rise, np.array([fn, fe, float(world.terrain.surface(fn, fe))])))
    open_ones = [c for c in candidates if c[1] < config.clear_rise_m]
    if open_ones:
        return min(open_ones, key=lambda c: (c[0], c[1]))[2]
    if candidates:
        best = min(candidates, key=lambda c: c[1])
        if best[1] <= here - config.clear_rise_m:
            return best[2]
    return None
