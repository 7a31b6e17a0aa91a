"""The advices given without a plan, flagged STALE: after a planning fault, the mission-guided steering
controller of the last good guide on the belief mean (HOLD without one, never LAND); beyond the
mission map, where there is no terrain to plan over, a turn toward the hospital."""
from __future__ import annotations

import math
from typing import NamedTuple

from companion.advice import FLAG_STALE, Advice
from scenarios.helicopter import Action

# Within this of the hospital's bearing the aircraft beyond the map holds its heading.
ON_COURSE_RAD = math.radians(10.0)


class FallbackPlan(NamedTuple):
    action: Action = Action.HOLD
    mission_kind: str = "none"
    target: tuple | None = None


def last_plan_steering(agent, belief, last_good: Advice | None) -> tuple[FallbackPlan, Exception | None]:
    """The fault's plan: the steering controller of the agent's planner on the belief mean, with the
    last good advice's mission; the agent's planner is reset (the next step plans from scratch). An
    exception on the way is returned, not raised (the fault path must advise): the action is HOLD."""
    plan = FallbackPlan()
    error = None
    try:
        if agent is not None and agent.planner is not None:
            mean = belief.mean()
            action = Action(int(agent.planner.problem.controller_actions(mean[None, :])[0]))
            plan = FallbackPlan(action)
            if last_good is not None:
                plan = FallbackPlan(action, last_good.mission_kind, last_good.target)
        if agent is not None:
            agent.reset_planner()
    except Exception as exc:  # noqa: BLE001 - the fault path must advise; the caller counts it
        error = exc
        plan = plan._replace(action=Action.HOLD)
    if plan.action == Action.LAND:
        plan = plan._replace(action=Action.HOLD)
    return plan, error


def fallback_advice(obs, plan: FallbackPlan, belief) -> Advice:
    """The fault's advice, with the belief it was taken from when there is one."""
    if belief is None:
        return Advice(obs.step, obs.time_boot_ms, int(plan.action), plan.mission_kind, target=plan.target,
                      flags=FLAG_STALE)
    return Advice(obs.step, obs.time_boot_ms, int(plan.action), plan.mission_kind, target=plan.target,
                  flags=FLAG_STALE, mean=belief.mean(), std=belief.std(), particles=int(belief.particles.shape[0]))


def turn_toward(obs, north: float, east: float) -> Action:
    """The turn that brings the aircraft's heading onto the bearing of (north, east); HOLD on course."""
    bearing = math.atan2(east - obs.vector[1], north - obs.vector[0])
    error = (bearing - obs.vector[3] + math.pi) % (2.0 * math.pi) - math.pi
    if abs(error) < ON_COURSE_RAD:
        return Action.HOLD
    return Action.TURN_RIGHT if error > 0 else Action.TURN_LEFT


def return_to_map_advice(obs, action: Action, hospital, goal_conditions: bool) -> Advice:
    """Beyond the map: toward the hospital (delivering when someone is on board)."""
    return Advice(obs.step, obs.time_boot_ms, int(action), "deliver" if goal_conditions else "move",
                  target=(hospital.north, hospital.east, hospital.elevation), target_label=hospital.name,
                  flags=FLAG_STALE)
