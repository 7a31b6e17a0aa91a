"""The aircraft's phase as the co-pilot sees it: on the ground (after a pick-up, or a take-off the pilot
did not fly), climbing out after a take-off, or in flight under the planner.

The aircraft on the ground is advised CLIMB (the take-off) until the autopilot says it is in the air,
and then until the belief is above the steering's safety floor (the climb-out): lower, one descend the
pilot flies by mistake (30 m) puts the aircraft into the ground.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from scenarios.helicopter import ALT, CEILING, EAST, NORTH

# A take-off's climb-out advices at most (the take-off's own included): from the ground 30 m a step,
# the 50 m safety floor is two; a pilot who keeps deviating gets the planner back after the fourth.
CLIMB_OUT_MAX_STEPS = 4
# How long a step may wait for the autopilot's landed state where a touch-down or lift-off is possible
# (Copilot._awaiting_landed_state): the SITL sends it within a millisecond of the position, ArduPilot's
# EXTENDED_SYS_STATE stream runs at 2-10 Hz; a quarter of the 0.4-1 s budget.
LANDED_STATE_WAIT_S = 0.25
# Without a landed state from the autopilot: down means this close to the terrain and this slow.
GROUND_HEIGHT_M = 15.0
GROUND_SPEED_MPS = 1.0


class Executing(NamedTuple):
    """The advice the pilot is flying until the next observation."""
    step: int
    kind: str      # "tree" | "land" | "takeoff" | "hold" (no tree) | "outside" (beyond the map)
    what: object   # the Decision ("tree", "land") or the Action ("takeoff", "hold", "outside")


def on_ground_now(landed: bool | None, obs, terrain) -> bool:
    """The autopilot's landed state for this step (`landed`, None when it reports none); without one,
    down within 15 m of the ground and still."""
    if landed is None:
        ground = float(terrain.surface(obs.vector[0], obs.vector[1]))
        landed = obs.vector[2] - ground < GROUND_HEIGHT_M and obs.ground_speed_mps < GROUND_SPEED_MPS
    return bool(landed)


def agl_quantile(belief, terrain, q: float) -> float:
    """The q-quantile of the particles' height above the terrain, by weight."""
    p = belief.particles
    agl = p[:, ALT] - terrain.surface(p[:, NORTH], p[:, EAST])
    order = np.argsort(agl)
    cdf = np.cumsum(belief.weights[order])
    return float(agl[order][min(int(np.searchsorted(cdf, q)), agl.size - 1)])


class FlightPhase:
    """Whether the aircraft sits on the ground and how many climb-out advices it has had."""

    def __init__(self) -> None:
        self.on_ground = False
        self.climb_out_steps = 0          # climb-out advices since the take-off (0: not climbing out)

    def reset(self) -> None:
        """A new flight (the autopilot rebooted): in the air until it says otherwise."""
        self.on_ground, self.climb_out_steps = False, 0

    def note_landed_state(self, reported: bool | None) -> None:
        """The autopilot's landed state, when it reports one, has the last word."""
        if reported is not None:
            self.on_ground = reported

    def set_down(self) -> None:
        """On the ground: touched down, or a take-off the pilot did not fly."""
        self.on_ground = True

    def start_take_off(self) -> None:
        self.on_ground = False
        self.climb_out_steps = 0

    def climb_advised(self) -> None:
        self.climb_out_steps += 1

    def end_climb_out(self) -> None:
        self.climb_out_steps = 0

    def landing_possible(self, executing: Executing | None) -> bool:
        """Whether this step can find the aircraft touched down or lifted off: on the ground, or after
        a land, a take-off or a pick-up advice."""
        ex = executing
        return self.on_ground or (ex is not None and (
            ex[1] in ("land", "takeoff") or (ex[1] == "tree" and ex[2].mission_action.kind == "pickup")))

    def climbing_out(self, belief, terrain, vehicle, safety_clearance_m: float) -> bool:
        """Still below the safety floor after a take-off: climb on, at most CLIMB_OUT_MAX_STEPS advices
        and never through the cloud ceiling."""
        if not 0 < self.climb_out_steps < CLIMB_OUT_MAX_STEPS:
            return False
        mean = belief.mean()
        dh = vehicle.climb_rate * vehicle.dt_s
        if mean[ALT] + dh > mean[CEILING]:
            return False
        return agl_quantile(belief, terrain, 0.05) < safety_clearance_m
