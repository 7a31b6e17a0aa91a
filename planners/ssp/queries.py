"""Reading a mission policy: the action for a state, and the route it implies."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.ssp.explicit import buffers, expand_state, greedy_actions
from planners.ssp.model import MissionSSP, MissionState
from planners.ssp.policy import Policy


@dataclass(frozen=True)
class MissionAction:
    """A mission action in the trajectory planner's terms.

    kind: "move" (fly to the Voronoi region of `target_vertex`), "pick-up" (land for `victim_id`
    at `target_vertex`), "give-up" (the dead-end action: no policy reaches the goal at acceptable
    cost), "done" (goal reached) or "unknown" (the policy has no action here: replan).
    """

    kind: str
    target_vertex: int | None = None
    victim_id: str | None = None
    expected_cost_s: float = math.nan
    action_id: int = -1


def describe_action(problem: MissionSSP, action_id: int, sid: int, expected_cost_s: float = math.nan) -> MissionAction:
    if action_id < 0:
        kind = "done" if problem.is_goal(sid) else "unknown"
        return MissionAction(kind=kind, expected_cost_s=0.0 if kind == "done" else expected_cost_s)
    if action_id < problem.n_moves:
        return MissionAction("move", int(problem.edge_target[action_id]), None, expected_cost_s, int(action_id))
    if action_id < problem.giveup_action:
        victim = problem.spec.victims[action_id - problem.n_moves]
        return MissionAction("pick-up", int(victim.vertex), victim.victim_id, expected_cost_s, int(action_id))
    return MissionAction("give-up", None, None, expected_cost_s, int(action_id))


def best_action(policy: Policy, state: MissionState | int) -> MissionAction:
    """The policy's action for a state (given in physical units or as a state id)."""
    problem = policy.problem
    sid = problem.encode(state)
    return describe_action(problem, int(policy.action[sid]), sid, float(policy.value[sid]))


def table_indices(problem: MissionSSP, state: MissionState | int) -> tuple[int, int, int]:
    """(fuel level, ceiling index, flags) of a state in `problem`'s terms: the key of
    `vertex_actions`. Compute it with the problem of the snapshot you tabulate (a new victim changes
    the flags' layout)."""
    level, ceiling, _, flags = problem.components(problem.encode(state))
    return int(level), int(ceiling), int(flags)


def vertex_actions(source, level: int, ceiling_index: int, flags: int) -> tuple[np.ndarray, np.ndarray]:
    """The policy tabulated over every vertex at one (fuel level, ceiling index, flags): what the
    rollouts' table needs. `source` is a `Policy`, or anything with a `.policy` (a `MissionPlanner`,
    a `worker.PolicySnapshot`).

    Returns (actions int64[V], values float64[V]) for the states
    `np.ravel_multi_index((level, ceiling_index, v, flags), problem.shape)`, v = 0..V-1; an action
    a < n_moves moves along edge a (to `problem.edge_target[a]`), n_moves <= a < giveup_action
    picks up victim a - n_moves, a == giveup_action gives up; -1 only at goal states (value 0).
    Where the policy has no action (SSiPP's trials never reached the state) the entry is the greedy
    action w.r.t. the policy's `table_values` (SSiPP's values: admissible lower bounds, the heuristic
    where unvisited) and its Q-value, so the table has no holes; if even that is undefined, give-up
    at the dead-end cost. Nothing is written into the policy.
    """
    policy = source if isinstance(source, Policy) else getattr(source, "policy", None)
    if policy is None:
        raise ValueError("vertex_actions: no policy yet (plan first)")
    problem = policy.problem
    n_levels, n_ceilings, n_vertices, n_flags = problem.shape
    level, ceiling_index, flags = int(level), int(ceiling_index), int(flags)
    if not (0 <= level < n_levels and 0 <= ceiling_index < n_ceilings and 0 <= flags < n_flags):
        raise ValueError(f"vertex_actions: (level, ceiling index, flags) = {(level, ceiling_index, flags)} is "
                         f"outside the problem's {(n_levels, n_ceilings, n_flags)}")
    first = (level * n_ceilings + ceiling_index) * n_vertices * n_flags + flags
    sids = np.arange(first, first + n_vertices * n_flags, n_flags, dtype=np.int64)
    actions = policy.action[sids].astype(np.int64)
    values = policy.value[sids].astype(np.float64)
    goal = problem.goal[:, flags]
    holes = np.flatnonzero((actions < 0) & ~goal)
    if holes.size:
        table = policy.value if policy.table_values is None else policy.table_values
        fill_a = np.empty(holes.size, np.int64)
        fill_v = np.empty(holes.size, np.float64)
        greedy_actions(problem.kernel_model(), sids[holes], table, problem.max_actions, fill_a, fill_v)
        undefined = fill_a < 0
        fill_a[undefined] = problem.giveup_action
        fill_v[undefined] = problem.spec.dead_end_cost_s
        actions[holes] = fill_a
        values[holes] = fill_v
    actions[goal] = -1
    values[goal] = 0.0
    return actions, values


@dataclass(frozen=True)
class PolicyPath:
    """The route the policy implies when every action has its most likely outcome."""

    vertices: tuple[int, ...]   # vertex after each step, starting with the state's own vertex
    actions: tuple[MissionAction, ...]
    states: tuple[int, ...]     # state ids along the way, starting with the state itself
    end: str                    # "goal", "give-up", "unknown" (no action known) or "max-steps"


def policy_path(policy: Policy, state: MissionState | int, max_steps: int | None = None) -> PolicyPath:
    """Follow the policy from `state` taking the most likely outcome of each action (a move succeeds,
    the ceiling stays, a pick-up succeeds, with the default probabilities). Every action burns fuel,
    so the walk ends after at most one step per fuel level."""
    problem = policy.problem
    sid = problem.encode(state)
    steps = problem.n_levels if max_steps is None else int(max_steps)
    act, cost, ostart, osid, oprob = buffers(problem.max_actions)
    model = problem.kernel_model()
    vertices = [int(problem.components(sid)[2])]
    states = [sid]
    actions: list[MissionAction] = []
    end = "max-steps"
    for _ in range(steps):
        if problem.is_goal(sid):
            end = "goal"
            break
        a = int(policy.action[sid])
        described = describe_action(problem, a, sid, float(policy.value[sid]))
        if described.kind == "unknown":
            end = "unknown"
            break
        actions.append(described)
        if described.kind == "give-up":
            end = "give-up"
            break
        n = expand_state(model, sid, act, cost, ostart, osid, oprob)
        i = int(np.nonzero(act[:n] == a)[0][0])
        lo, hi = ostart[i], ostart[i + 1]
        sid = int(osid[lo + int(np.argmax(oprob[lo:hi]))])
        states.append(sid)
        vertices.append(int(problem.components(sid)[2]))
    else:
        if problem.is_goal(sid):
            end = "goal"
    return PolicyPath(tuple(vertices), tuple(actions), tuple(states), end)
