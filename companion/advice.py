"""The advice as MAVLink: one SM2P_ADVICE per decision epoch and the same in words (STATUSTEXT).

Field meanings and units are those of companion/mavlink/sm2p.xml. Unknown values follow common.xml:
INT32_MAX for degE7, NaN for floats, UINT16_MAX for ids.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from scenarios.helicopter import ALT, FUEL, SPEED, YAW, Action

INT32_MAX = 2**31 - 1
UINT16_MAX = 0xFFFF
ACTION_NONE = 255
MISSION_NONE, MISSION_MOVE, MISSION_PICK_UP, MISSION_GIVE_UP = 0, 1, 2, 3
FLAG_LANDING_MODEL, FLAG_STALE, FLAG_REPLANNING, FLAG_GOAL_CONDITIONS, FLAG_ABOVE_CEILING = 1, 2, 4, 8, 16
WORDS = {Action.ACCELERATE: "ACCELERATE", Action.DECELERATE: "DECELERATE", Action.CLIMB: "CLIMB",
         Action.DESCEND: "DESCEND", Action.TURN_LEFT: "TURN LEFT", Action.TURN_RIGHT: "TURN RIGHT",
         Action.HOLD: "HOLD", Action.LAND: "LAND"}


@dataclass(frozen=True)
class Advice:
    """Everything one SM2P_ADVICE says, in the companion's own units (local metres, radians)."""

    step: int
    time_boot_ms: int
    action: int                        # scenarios.helicopter.Action, or ACTION_NONE
    mission_kind: str                  # "move" | "deliver" | "pickup" | "none"
    target_id: int = UINT16_MAX        # victim mission seq for a pick-up
    target: tuple | None = None        # (north, east, alt MSL)
    target_label: str = ""
    expected_value: float = math.nan
    region: int = -1
    episodes: int = 0
    tree_depth: int = 0
    planning_ms: float = 0.0
    replans: int = 0
    flags: int = 0
    ess: float = math.nan
    # The belief the advice was computed from (taken before the action starts: the propagation
    # thread then moves the particles on to the next step).
    mean: np.ndarray | None = None
    std: np.ndarray | None = None
    particles: int = 0
    policy_version: int = 0            # the mission policy version the step used (0: none)
    fuel_need: float = math.nan        # kg the mission planner expects the rest of the mission to burn


def mission_enum(kind: str) -> int:
    return {"move": MISSION_MOVE, "deliver": MISSION_MOVE, "pickup": MISSION_PICK_UP,
            "give_up": MISSION_GIVE_UP}.get(kind, MISSION_NONE)


def encode_advice(mav, frame, advice: Advice):
    """The SM2P_ADVICE message of `advice`."""
    def deg_e7(x: float) -> int:
        return int(round(x * 1e7)) if math.isfinite(x) else INT32_MAX

    if advice.target is not None:
        lat, lon = frame.to_geodetic(advice.target[0], advice.target[1])
        t_lat, t_lon, t_alt = deg_e7(float(lat)), deg_e7(float(lon)), float(advice.target[2])
    else:
        t_lat = t_lon = INT32_MAX
        t_alt = math.nan
    mean, std = advice.mean, advice.std
    if mean is not None:
        lat, lon = frame.to_geodetic(mean[0], mean[1])
        summary = (deg_e7(float(lat)), deg_e7(float(lon)), float(mean[ALT]), float(mean[YAW]), float(mean[SPEED]),
                   float(mean[FUEL]), float(np.hypot(std[0], std[1])), float(std[ALT]))
    else:
        summary = (INT32_MAX, INT32_MAX) + (math.nan,) * 6
    particles = advice.particles
    return mav.sm2p_advice_encode(
        advice.time_boot_ms & 0xFFFFFFFF, advice.step, advice.action, mission_enum(advice.mission_kind),
        advice.target_id, t_lat, t_lon, t_alt, float(advice.expected_value), *summary, float(advice.ess), particles,
        advice.region if 0 <= advice.region < UINT16_MAX else UINT16_MAX, min(advice.episodes, 0xFFFFFFFF),
        min(advice.tree_depth, UINT16_MAX), float(advice.planning_ms), min(advice.replans, UINT16_MAX), advice.flags,
        min(max(int(advice.policy_version), 0), UINT16_MAX), float(advice.fuel_need))


def advice_text(advice: Advice, position: tuple | None) -> str:
    """The advice in at most 50 characters, e.g. 'k12 CLIMB | pick-up Victim #1 4.2km'."""
    word = WORDS.get(advice.action, "NO ADVICE") if advice.action != ACTION_NONE else "NO ADVICE"
    what = {"move": "to", "deliver": "deliver", "pickup": "pick-up"}.get(advice.mission_kind, "")
    text = f"k{advice.step} {word}"
    if what:
        text += f" | {what} {advice.target_label}".rstrip()
        if advice.target is not None and position is not None:
            d = math.hypot(advice.target[0] - position[0], advice.target[1] - position[1])
            text += f" {d / 1000:.1f}km"
    if advice.flags & FLAG_STALE:
        text += " (stale)"
    return text[:50]
