"""Settings of the helicopter POMDPs (SPEC section 4) and of the steering controller of their rollouts.

Every number is a frozen dataclass field so a run can print exactly what it used. The rewards are the
paper's; the rest is chosen here and explained next to each field.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from scenarios.helicopter import VehicleParams


@dataclass(frozen=True)
class HeliRewards:
    goal: float = 10_000.0          # entering the goal area (once the mission's goal conditions hold)
    collision: float = -50_000.0    # terrain, obstacle or active no-fly zone: terminal
    step: float = -10.0             # every step
    above_ceiling: float = -10.0    # every step that ends above the cloud ceiling
    land_success: float = 10_000.0  # land over the target zone, low and slow: terminal
    land_failure: float = -50_000.0  # land anywhere else: terminal
    # Not in the paper: an empty tank is a crash (SPEC section 8 counts it a failure).
    fuel_out: float = -50_000.0


@dataclass(frozen=True)
class HeliPOMDPConfig:
    discount: float = 0.98
    rewards: HeliRewards = HeliRewards()
    goal_radius_m: float = 1000.0   # sphere around the hospital point (its ground elevation)
    # Landing conditions of the land action (paper): height above terrain and forward speed.
    land_max_agl_m: float = 75.0
    land_max_speed_mps: float = 10.0
    # The decision to land (`HeliPOMDP.land_value`) judges the belief as if it were this much higher
    # than its particles say: the filter's altitude spread under-states its error when it hovers
    # (seen: a land at 75.6 m AGL on a belief that put every particle at or below 75 m). 10 m kept
    # ABT hovering over the zone for 35 steps: the altitude drifts 2.5 m a step at rest, and at
    # 62-67 m AGL the margin put a share of the particles over the limit.
    land_decision_margin_m: float = 5.0
    # Local map: a square of this side centred on the belief's mean, re-centred every step. A state
    # leaving it ends the episode with the guide's value-to-go of that state (`value_to_go`): the map
    # bounds what one planning step considers, the guide's cost-to-go stands in for the rest.
    local_map_m: float = 4000.0
    # Rollouts beyond the tree: at most this many steps, then the value-to-go of the last state.
    rollout_depth: int = 40
    # The landing problem's rollouts have no value-to-go at the end (see problem._make_q), so they
    # must be long enough to show the landing: the controller needs 30-60 steps from the start of a
    # pick-up on small zones; a rollout cut at 40 scores a good approach like a failed one.
    landing_rollout_depth: int = 80
    # Continuous observation grouping (ABT): observations are divided by `observation_scale_sigmas`
    # times the sensor sigmas and grouped within a radius of 1. Six sigmas (60 m, 12 deg): the
    # observations after one action (sensor noise plus the belief's spread) fall into one or two
    # groups, so the branch the real observation picks keeps most of the episodes planned while the
    # action executed, and the tree grows deeper than one level.
    observation_scale_sigmas: float = 6.0
    # Expected steps of the landing itself (brake, descend, land) added to the cost-to-go of a pick-up.
    landing_steps: float = 6.0
    # The pilot in the transition: with this probability a step flies another manoeuvre than the one
    # chosen (uniformly; never a land, and a land advised may be flown as any manoeuvre), as
    # sim_bridge/pilot.py's pilot does. The agent sets it from
    # the belief's deviation model (planners.belief.BeliefConfig.deviation_prob), so the tree and
    # the belief assume the same pilot; 0 (sm2p plan: no pilot) leaves the model's streams unchanged.
    pilot_deviation_prob: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.discount < 1.0:
            raise ValueError("discount must be in (0, 1)")
        if self.local_map_m <= 0 or self.goal_radius_m <= 0 or self.rollout_depth < 0 or self.landing_rollout_depth < 0:
            raise ValueError("local_map_m and goal_radius_m must be > 0, rollout_depth >= 0")
        if not 0.0 <= self.pilot_deviation_prob < 1.0:
            raise ValueError("pilot_deviation_prob must be in [0, 1)")

    def as_dict(self) -> dict:
        return asdict(self)


# The steering parameters as the numba kernels read them (steering.py: P.dt, P.vmax, ...): one
# float64 record, built by `SteeringParams.packed`.
STEERING_DTYPE = np.dtype([(name, np.float64) for name in (
    "dt", "vmax", "accel", "climb", "turn", "radius", "cruise_clear", "final_clear", "final_radius",
    "lookahead", "sample", "heading_tol", "alt_tol", "speed_tol", "land_agl", "land_speed", "safety_clear",
    "stop_turn", "cruise_speed", "final_floor", "final_floor_radius", "creep", "slow_hops", "zone_keep",
    "overshoot")])


@dataclass(frozen=True)
class SteeringParams:
    """The deterministic controller of the rollouts (steering.py). Distances in metres."""

    # Height above the surface kept en route: obstacles stand up to 80 m, the sphere is 10 m.
    cruise_clearance_m: float = 120.0
    # Height above the landing zone at the end of the approach (the land action needs <= 75 m).
    final_clearance_m: float = 40.0
    # Within this distance of a landing target the kept clearance shrinks linearly to the final one.
    final_radius_m: float = 800.0
    # Terrain ahead is read this far (half the local map: what the planner considers).
    lookahead_m: float = 2000.0
    sample_m: float = 100.0
    heading_tol_deg: float = 10.0    # half a turn step (20 deg): a smaller error is not corrected
    alt_tol_m: float = 15.0          # half a climb step (30 m)
    speed_tol_mps: float = 10.0      # half an acceleration step (20 m/s)
    # The land action is taken with margins below the paper's limits (75 m, 10 m/s): the belief's
    # altitude is uncertain by a few metres, and one more descent (30 m) still leaves the 25 m floor.
    land_agl_m: float = 55.0
    land_speed_mps: float = 8.0
    # Minimum height above the surface the safety rule defends (sphere + margin): 50 m vertically is
    # still 40 m from a 35-degree slope (the ridge's steepest), where the truth's distance is measured.
    safety_clearance_m: float = 50.0
    # ... except in the last metres of a landing approach, over the zone (flat by construction):
    # within min(final_floor_radius_m, 2 capture + 50 m) of the touchdown point.
    final_floor_m: float = 25.0
    final_floor_radius_m: float = 300.0
    # Landing approach: a heading error above this stops the aircraft to turn on the spot.
    stop_turn_deg: float = 30.0
    cruise_speed_mps: float = 60.0   # used for the cost-to-go estimate (steps) as well
    # Below this speed the aircraft counts as at rest for turning on the spot and for the final
    # creep: the control noise alone leaves it at 0-5 m/s after a turn (sigma 0.5 m/s^2 over 5 s),
    # and a step at 5 m/s drifts 25 m, a quarter of the shortest controlled move (one hop, 100 m).
    creep_speed_mps: float = 5.0
    # The landing approach flies its last steps at one hop a step (20 m/s): a heading correction
    # (a 20-degree step) then misses by at most d sin 10 deg with d a few hundred metres, not the
    # 100 m of a correction made where braking from 60 m/s must begin (600 m out).
    slow_approach_hops: int = 2
    # Active no-fly zones: the controller brakes while braking still stops this far (beyond the
    # collision sphere) from every zone on its heading, and at rest holds (decelerate: no speed noise)
    # rather than creep on the noise toward one within two creep steps.
    zone_keep_m: float = 50.0
    # > 0, with a pilot who may deviate (HeliPOMDPConfig.pilot_deviation_prob > 0): the landing
    # approach keeps the safety floor over the ground up to this far beyond the touchdown point on
    # its course until it is at rest over the zone, and then descends on the spot. A brake flown as
    # an accelerate at 20 m/s, seen a step late, carries the aircraft 300-600 m past the point before
    # it can stop; scenario 1's zone lies on a slope that rises 100-150 m within 400-600 m beyond it.
    # Off by default: 500 m was measured with the deviation-risk rule and not better (README).
    deviation_overshoot_m: float = 0.0

    def packed(self, vehicle: VehicleParams, deviating: bool = False) -> np.void:
        p = np.zeros(1, STEERING_DTYPE)[0]
        p["dt"] = vehicle.dt_s
        p["vmax"] = vehicle.v_max
        p["accel"] = vehicle.accel
        p["climb"] = vehicle.climb_rate
        p["turn"] = np.radians(vehicle.turn_rate_deg)
        p["radius"] = vehicle.radius_m
        p["cruise_clear"] = self.cruise_clearance_m
        p["final_clear"] = self.final_clearance_m
        p["final_radius"] = self.final_radius_m
        p["lookahead"] = self.lookahead_m
        p["sample"] = self.sample_m
        p["heading_tol"] = np.radians(self.heading_tol_deg)
        p["alt_tol"] = self.alt_tol_m
        p["speed_tol"] = self.speed_tol_mps
        p["land_agl"] = self.land_agl_m
        p["land_speed"] = self.land_speed_mps
        p["safety_clear"] = self.safety_clearance_m
        p["stop_turn"] = np.radians(self.stop_turn_deg)
        p["cruise_speed"] = min(self.cruise_speed_mps, vehicle.v_max)
        p["final_floor"] = self.final_floor_m
        p["final_floor_radius"] = self.final_floor_radius_m
        p["creep"] = self.creep_speed_mps
        p["slow_hops"] = self.slow_approach_hops
        p["zone_keep"] = self.zone_keep_m
        p["overshoot"] = self.deviation_overshoot_m if deviating else 0.0
        return p
