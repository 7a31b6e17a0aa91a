"""A step's advice from what it was decided on: the action, the mission action (where to, whom for),
the belief before the action starts (the propagation thread then moves the particles on) and the
planner's figures (PlanFigures: its value, episodes, tree depth, time, flags)."""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from companion.advice import (FLAG_ABOVE_CEILING, FLAG_GOAL_CONDITIONS, FLAG_LANDING_MODEL, FLAG_REPLANNING,
                              UINT16_MAX, Advice)
from scenarios.helicopter import ALT, CEILING, Action


class PlanFigures(NamedTuple):
    """What the planner says of a decision (the defaults: no plan, as in a climb-out)."""
    value: float = math.nan
    episodes: int = 0
    depth: int = 0
    planning_ms: float = 0.0
    flags: int = 0


class Target(NamedTuple):
    """Where the mission action heads, as the advice names it."""
    id: int          # the victim's mission item seq for a pick-up, else the roadmap vertex (UINT16_MAX: none)
    label: str       # the victim's name (a pick-up or a move toward its zone), the hospital's (a delivery)


def mission_target(mission, world, victim_target_id) -> Target:
    """`victim_target_id(i)`: victim i's mission item seq."""
    victim = mission.victim if mission.kind == "pickup" else None
    # A move toward a victim's zone names the victim too (as the ground station shows it).
    heading_for = mission.victim if mission.kind in ("pickup", "move") else None
    label = (world.victims[heading_for].name if heading_for is not None else
             world.hospital.name if mission.kind == "deliver" else "")
    if victim is not None:
        return Target(victim_target_id(victim), label)
    return Target(int(mission.detail.get("target_vertex", UINT16_MAX)), label)


def fuel_need_kg(mission, mean, vehicle, guide, cruise_speed_mps: float) -> float:
    """kg the mission planner expects the rest of the mission to burn: the SSP's expected remaining
    time (its policy value, seconds) with the roadmap guide; the guide's steps to go of the current
    objective with the straight-line one; times the burn rate. NaN without a guide."""
    v = vehicle
    cost_s = mission.detail.get("expected_cost_s")
    if cost_s is not None and math.isfinite(float(cost_s)):
        return float(cost_s) / v.dt_s * v.fuel_per_step_kg
    if guide is None or mission.kind not in ("move", "deliver", "pickup"):
        return math.nan
    table = guide.table(mission)
    cruise = min(cruise_speed_mps, v.v_max)
    steps = float(table.steps_to_go(np.asarray(mean, dtype=np.float64)[None, :], cruise, v.climb_rate, v.dt_s)[0])
    return steps * v.fuel_per_step_kg


def build_advice(obs, action: Action, mission, belief, target: Target, figures: PlanFigures, replans: int,
                 fuel_need) -> Advice:
    """The step's advice with the belief it was decided on (call before the action starts);
    `fuel_need(mean)` gives the kg to go from the belief mean."""
    info = belief.last_update
    mean, std = belief.mean(), belief.std()
    flags = figures.flags
    if mean[ALT] > mean[CEILING]:
        flags |= FLAG_ABOVE_CEILING
    return Advice(obs.step, obs.time_boot_ms, int(action), mission.kind,
                  target_id=target.id, target=tuple(mission.target),
                  target_label=target.label, expected_value=figures.value, region=int(mission.region),
                  episodes=figures.episodes, tree_depth=figures.depth, planning_ms=figures.planning_ms,
                  replans=replans, flags=flags,
                  ess=float(info.ess_before) if info is not None else math.nan, mean=mean, std=std,
                  particles=int(belief.particles.shape[0]),
                  policy_version=int(mission.detail.get("policy_version", 0)),
                  fuel_need=fuel_need(mean))


# ----- the planner's figures ---------------------------------------------------------------------
def planned_value(decision, planner) -> float:
    """The decided action's value: the landing's own for a land, else the root's Q (NaN unvisited)."""
    q, counts = planner.abt.action_values()
    if decision.action == Action.LAND:
        return float(planner.last_land_value)
    return float(q[decision.action_index]) if counts[decision.action_index] > 0 else math.nan


def tree_depth(tree) -> int:
    """How deep the tree reaches below its root (0 for an empty tree)."""
    return int(tree.depth[:tree.size].max() - tree.depth[tree.root]) if tree.size else 0


def plan_flags(landing_model: bool, replanning: bool, goal_conditions: bool) -> int:
    flags = 0
    if landing_model:
        flags |= FLAG_LANDING_MODEL
    if replanning:
        flags |= FLAG_REPLANNING
    if goal_conditions:
        flags |= FLAG_GOAL_CONDITIONS
    return flags


def repair_rows(step: int, reports) -> list[dict]:
    """ABT's repair reports of the zone changes applied to the tree, as the summary lists them."""
    return [{"step": step, "episodes_total": r.episodes_total, "episodes_affected": r.episodes_affected,
             "rebuilt": r.rebuilt, "ms": round(1e3 * r.seconds, 1)} for r in reports]
