"""The planning side of one mission, apart from where the truth comes from.

`MissionAgent` owns the SIR belief, the mission guide, the mission status and the online ABT planner
of the current mission action's POMDP. The closed loop without MAVLink (mission.py) feeds it the
model's truth; the companion (companion/copilot.py) feeds it the aircraft's telemetry. Both drive
it the same way, once per 5 s decision epoch:

    decide(changed, zones)  the mission action of the belief (its region) picks the POMDP; a new POMDP
                            gets a new tree from the filter's particles and one budget of planning;
                            a mission change (zone, victim, ceiling) re-plans before acting.
    begin(decision)         the action starts executing: belief propagation and tree improvement
                            run in the planner's threads (online.py).
    observe(obs)            the observation is in: reweight/resample, root move, next best action.
    landed(victim)          a successful pick-up: the victim is on board, the guide flies the next leg.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from planners.heli.kernels import OUTCOME_NAMES
from planners.heli.online import OnlinePlanner, StepTiming
from planners.heli.problem import HeliPOMDP, ZoneChange
from planners.heli.straight_line import StraightLineMission
from scenarios.errors import UserError
from scenarios.helicopter import SPEED, Action


UNFLYABLE_PARTICLES = 64   # belief particles whose guided rollouts test the current move each step
UNFLYABLE_CRASH_FRACTION = 0.25   # a move is doomed when more of them than this end in a collision
AT_NEW_ROOT = -1             # Agent._next_index after an observation: decide() picks the new root's best action


@dataclass
class MissionStatus:
    capacity: int                          # patients the aircraft can still take
    known: set[int] = field(default_factory=set)       # announced victims (indices into world.victims)
    attempted: set[int] = field(default_factory=set)
    on_board: set[int] = field(default_factory=set)

    @property
    def goal_conditions(self) -> bool:
        """A victim picked up (at capacity) or every announced victim attempted (SPEC section 6)."""
        return len(self.on_board) >= self.capacity or self.known <= self.attempted

    def pending(self) -> list[int]:
        return sorted(self.known - self.attempted)


@dataclass(frozen=True)
class Decision:
    """What the agent suggests for one step."""

    mission_action: object        # planners.heli.guide.MissionAction
    action_index: int             # ABT's index in the current problem
    action: Action                # the pilot action
    planner: OnlinePlanner
    fresh: bool                   # a new tree was built for this step


def make_guide(world, options, status, particles: np.ndarray):
    """The mission guide the options name: the roadmap + SSP one (the paper's; the roadmap from the
    options, else the cached or built graph of `options.roadmap_seed`), or the straight-line baseline."""
    if options.guide_kind == "roadmap":
        from planners.heli.roadmap_guide import RoadmapGuide

        roadmap, label = options.roadmap, options.roadmap_label
        if roadmap is None:
            from planners.roadmap.cache import cached_roadmap

            choice = cached_roadmap(world, options.roadmap_seed)
            roadmap, label = choice.roadmap, choice.label
        return RoadmapGuide(world, roadmap, status, pomdp=options.pomdp, steering=options.steering,
                            region_mode=options.region_mode, solver=options.mission_solver,
                            legs=options.guide, label=label,
                            synchronous=options.budget_episodes is not None or options.synchronous_mission)
    if options.guide_kind != "straight":
        raise UserError(f"--guide {options.guide_kind}: unknown guide (straight or roadmap)")
    config = replace(options.guide, region_mode=options.region_mode)
    return StraightLineMission(world, status, config, options.pomdp, options.steering, particles)


class MissionAgent:
    def __init__(self, world, options, status: MissionStatus, belief, planner_rng: np.random.Generator,
                 rollout_ss: np.random.SeedSequence) -> None:
        self.world = world
        self.options = options
        self.status = status
        self.belief = belief
        self.planner_rng = planner_rng
        self.rollout_ss = rollout_ss
        self.guide = make_guide(world, options, status, belief.particles)
        self.planner: OnlinePlanner | None = None
        self._planner_key = None
        self.mission_action = None
        # The action decided at the current root; AT_NEW_ROOT after an observation moved the tree (the
        # decision tops up a thin root first); None when there is no tree to decide from.
        self._next_index: int | None = None
        self._doomed: list[bool] = []        # recent steps: did following the route's steering crash?
        self._shielded_before = 0            # advice the no-fly-zone shield changed, in planners closed
        self._risk_adjusted_before = 0       # advice the deviation-risk rule changed, in planners closed

    @property
    def shield_overrides(self) -> int:
        """Advice the no-fly-zone shield changed in this mission (OnlinePlanner._shielded)."""
        return self._shielded_before + (self.planner.shield_overrides if self.planner is not None else 0)

    @property
    def risk_overrides(self) -> int:
        """Advice the deviation-risk rule changed in this mission (OnlinePlanner._risk_adjusted)."""
        return self._risk_adjusted_before + (self.planner.risk_overrides if self.planner is not None else 0)

    def _drop_planner(self) -> None:
        if self.planner is not None:
            self._shielded_before += self.planner.shield_overrides
            self._risk_adjusted_before += self.planner.risk_overrides
            self.planner.close()
        self.planner = None

    # ----- the POMDP of a mission action -----------------------------------------------------
    def _planner_for(self, action) -> tuple[OnlinePlanner, bool]:
        """The planner of the mission action's POMDP: (planner, new?)."""
        table = self.guide.table(action)
        landing = action.kind == "pickup"
        key = (landing, action.zone_id if landing else -1, self.status.goal_conditions)
        if self.planner is not None and key == self._planner_key:
            if self.planner.problem.table is not table:
                self.planner.problem.set_table(table)
            return self.planner, False
        self._drop_planner()
        mean = self.belief.mean()
        problem = HeliPOMDP(self.world, table, landing_zone_id=action.zone_id if landing else None,
                            goal_active=self.status.goal_conditions and not landing,
                            config=replace(self.options.pomdp, pilot_deviation_prob=self.belief.config.deviation_prob),
                            steering=self.options.steering, local_centre=(mean[0], mean[1]),
                            rollout_seed=self.rollout_ss.spawn(1)[0])
        self.planner = OnlinePlanner(problem, self.belief, self.options.online, self.planner_rng)
        self._planner_key = key
        return self.planner, True

    def reset_planner(self) -> None:
        """Forget the tree (the world changed in a way repair does not cover, e.g. a zone removed)."""
        self._drop_planner()
        self._planner_key, self._next_index = None, None

    # ----- one step ----------------------------------------------------------------------------
    def decide(self, changed: bool = False, zones=(), truth: np.ndarray | None = None) -> Decision:
        """The mission action from the belief and the trajectory action: ABT's, or with
        controller_only the controller's at the belief mean (at `truth` when it is given)."""
        o = self.options
        advice = self.guide.mission_action(self.belief.particles)
        previous = self.mission_action
        # A pick-up in progress sticks until the landing (or an event, or the policy that answers
        # one: a mission planner in its own thread publishes it a step or more later): the
        # touch-down point may lie outside the victim's region, and leaving the region must not
        # abort the approach.
        same_policy = advice.detail.get("policy_version") == (previous.detail.get("policy_version")
                                                             if previous is not None else None)
        if (previous is not None and previous.kind == "pickup" and advice.kind != "pickup"
                and not changed and same_policy and previous.victim not in self.status.attempted):
            advice = previous
        self.mission_action = advice
        planner, fresh = self._planner_for(advice)
        if zones and not fresh:
            planner.apply_change(ZoneChange(tuple(zones)))
        if o.controller_only:
            mean = self.belief.mean() if truth is None else np.asarray(truth, dtype=np.float64)
            env_action = int(planner.problem.controller_actions(mean[None, :])[0])
            index = planner.problem.action_index(env_action)
        elif fresh or changed or self._next_index is None:
            index = planner.plan(o.budget())
        elif self._next_index == AT_NEW_ROOT:
            planner.top_up_thin_root()
            index = planner.best_action()
        else:
            index = self._next_index
        self._next_index = index
        if not o.controller_only:
            self._watch_flyability(advice, planner, int(index))
        return Decision(advice, int(index), Action(int(planner.problem.action_ids[index])), planner, fresh)

    def _watch_flyability(self, advice, planner: OnlinePlanner, index: int) -> None:
        """Trajectory -> mission feedback (the paper's loop): the move's roadmap edge is reported
        unflyable to the mission planner (which removes it and replans) when following the route
        leads to a crash: in `unflyable_steps` of the last 2 * unflyable_steps - 1 steps, more than a
        quarter of the mission-guided rollouts from the belief's particles (the trajectory planner's own model of
        flying the route) end in a collision. The tree may still avoid the crash (turn away,
        hover), but then the aircraft cannot get on along the edge either; a slow start or a weak
        tree is no evidence, so nothing is reported for it."""
        o = self.options
        report = getattr(self.guide, "report_unflyable", None)
        if report is None or advice.kind == "pickup" or o.unflyable_steps <= 0:
            self._doomed = []
            return
        states = self.belief.sample(UNFLYABLE_PARTICLES, self.planner_rng)
        _, outcome = planner.problem.rollouts(states, self.planner_rng)
        doomed = float(np.mean(outcome == OUTCOME_NAMES.index("collision"))) > UNFLYABLE_CRASH_FRACTION
        k = o.unflyable_steps
        self._doomed = (self._doomed + [doomed])[-(2 * k - 1):]
        if sum(self._doomed) < k:
            return
        self._doomed = []
        edge = self.guide.current_move(self.belief.particles)
        if edge is not None:
            report(edge[0], edge[1], self.belief.particles)

    def begin(self, decision: Decision) -> None:
        """The decision's action starts executing (nothing to plan below a landing)."""
        if not self.options.controller_only and decision.action != Action.LAND:
            decision.planner.begin(decision.action_index, self.options.budget())
        self._executing = decision

    def observe(self, observation: np.ndarray, stop_now: bool = False) -> StepTiming | None:
        """The observation of the executed action: update the belief and the tree; None for the
        controller baseline (no tree)."""
        d = self._executing
        if self.options.controller_only:
            self.belief.propagate(int(d.action))
            self.belief.update(observation)
            return None
        timing = d.planner.end(observation, stop_now=stop_now)
        self._next_index = AT_NEW_ROOT
        return timing

    def abandon_step(self) -> None:
        """The executing action ended without an observation (the run ended): stop the threads."""
        if self.planner is not None:
            self.planner.close()

    def landed(self, victim: int) -> None:
        self.status.on_board.add(victim)
        self.status.attempted.add(victim)
        self.belief.particles[:, SPEED] = 0.0  # after touch-down the speed is known
        self.guide.on_pickup(victim, self.belief.particles)
        self._next_index = None

    def close(self) -> None:
        if self.planner is not None:
            self.planner.close()
        close_guide = getattr(self.guide, "close", None)
        if close_guide is not None:
            close_guide()
