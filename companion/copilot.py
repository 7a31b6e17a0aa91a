"""The co-pilot's decision loop: telemetry in, one advice out per 5 s decision epoch.

The loop runs in the main thread; MAVLink I/O is the link thread's (link.py); belief propagation
and ABT run in the planner's threads while an action executes (planners/heli/online.py). Per
observation o_k (the first GLOBAL_POSITION_INT of step k):

  1. finish step k-1: the executing action's planning ends (in lockstep after its whole budget,
     because the autopilot waits; in real time at once, because the observation *is* the end of the
     action), the belief is reweighted and resampled, the tree's root moves;
  2. apply what mission control uploaded since (victims, hospital, no-fly zones, ceiling): a new
     zone repairs the tree's episodes, any change re-plans the guide and then the tree;
  3. decide (planners/heli/agent.py) and publish SM2P_ADVICE + STATUSTEXT for step k;
  4. start the action: propagate the belief and improve the tree below it.

The aircraft on the ground after a pick-up is advised CLIMB (the take-off) until the autopilot's
EXTENDED_SYS_STATE says it is in the air, and then until the belief is above the steering's safety
floor (the climb-out); on the ground the belief sits on the terrain (BeliefLife.ground). A missed
observation (a lost packet, a late join) steps the belief through the gap with the last advice (the
pilot keeps it) and re-plans. The first advice waits
up to `mission_wait_s` for the mission (victims and hospital); without it the companion says so and
plans with what it has (the scenario's hospital; no victims).

Faults: an exception while planning a step is reported (STATUSTEXT WARNING, the heartbeat goes
CRITICAL for that time) and the step is advised from the last good plan -- the mission-guided
steering controller on the belief mean -- flagged STALE; the next step plans from scratch.
"""
from __future__ import annotations

import queue
import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from companion.advice import FLAG_GOAL_CONDITIONS, Advice
from companion.advice_builder import (PlanFigures, build_advice, fuel_need_kg, mission_target, plan_flags,
                                      planned_value, repair_rows, tree_depth)
from companion.advice_publisher import AdvicePublisher, WarningPace
from companion.belief_life import BeliefLife
from companion.copilot_params import (change_record, check_param, param_effect, param_values, settings_text,
                                      stall_for_budget)
from companion.copilot_summary import CopilotStats, MissionRecord, SummaryFile, SummaryInputs, run_summary
from companion.flight_phase import LANDED_STATE_WAIT_S, Executing, FlightPhase, on_ground_now
from companion.link import CompanionLink
from companion.mavlink.enums import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, MAV_SEVERITY_NOTICE, MAV_SEVERITY_WARNING
from companion.mission_updates import MissionUpdates
from companion.stale_advice import fallback_advice, last_plan_steering, return_to_map_advice, turn_toward
from companion.telemetry import Observation, StepObserver
from planners.belief import SIRBelief
from planners.heli.agent import MissionAgent, MissionStatus
from planners.heli.mission import MissionOptions
from planners.heli.online import PlannerThreadError, WorkerHung
from scenarios.helicopter import SPEED, Action
from scenarios.no_fly import ZoneSet


@dataclass(frozen=True)
class CopilotConfig:
    planning: MissionOptions = field(default_factory=MissionOptions)
    lockstep: bool = False        # the autopilot waits for each advice: plan the whole budget every step
    mission_wait_s: float = 10.0  # the first advice waits this long (wall) for victims and hospital
    seed: int = 0
    summary_path: Path | None = None   # rewritten after every step (nothing is lost on a kill)
    worker_faults: object = None       # companion.fault_injection.WorkerFaults: the test/bench hook (None in flight)


def with_roadmap(options, world):
    """The planning options with the roadmap resolved up front, from the scenario's world (the graph
    `sm2p plan` flies for the same scenario and seed): the companion's own world learns its victims
    only from uploads, and must not build a roadmap mid-flight."""
    if options.guide_kind != "roadmap" or options.roadmap is not None:
        return options
    from planners.roadmap.cache import cached_roadmap

    choice = cached_roadmap(world, options.roadmap_seed)
    return replace(options, roadmap=choice.roadmap, roadmap_label=choice.label)


class Copilot:
    """The decision loop: it owns the link's messages, the step, the agent and the executing advice,
    and hands the rest to one collaborator each -- the uploads (MissionUpdates), the belief's life
    (BeliefLife), the take-off and climb-out (FlightPhase), what is said on the link (AdvicePublisher,
    WarningPace) and the run's record (CopilotStats, MissionRecord, SummaryFile)."""

    def __init__(self, world, link: CompanionLink, config: CopilotConfig, clock=time.monotonic) -> None:
        # The companion's own view of the world: the map (terrain, obstacles, landing zones) from the
        # scenario file, the mission (victims, hospital, zones) only from what is uploaded.
        zones = ZoneSet()
        self.world = replace(world, victims=(), zones=zones)
        self.world.__dict__["landing_zones"] = world.landing_zones   # cached: do not rebuild
        self.link = link
        self.config = config
        self.clock = clock                # wall time live; the log's time in a replay
        self.options = with_roadmap(config.planning, world)
        if config.worker_faults is not None:
            self.options = replace(self.options, online=replace(self.options.online, worker_hook=config.worker_faults))
        vehicle = world.model.vehicle
        self.observer = StepObserver(world.frame, world.scenario.map.bounds(), max_step_m=vehicle.v_max * vehicle.dt_s)
        ss = np.random.SeedSequence([config.seed, 191])
        belief_ss, planner_ss, self.rollout_ss = ss.spawn(3)
        self.belief_life = BeliefLife(self.world, np.random.default_rng(belief_ss))
        self.planner_rng = np.random.default_rng(planner_ss)
        self.status = MissionStatus(capacity=1)
        self.agent: MissionAgent | None = None
        self.mission = MissionUpdates(self.world, self.status, float(world.scenario.weather.ceiling_m))
        self.pending_obs: Observation | None = None
        self.pending_obs_wall = 0.0       # when it arrived (self.clock)
        self.first_obs_wall: float | None = None
        self.executing: Executing | None = None
        self.phase = FlightPhase()
        self.last_good: Advice | None = None
        self.stats = CopilotStats()
        self.record = MissionRecord(self.world)
        self.last_timing = None
        self.replanning = False
        self.publisher = AdvicePublisher(link, self.world.frame)
        self._warning_pace = WarningPace(clock)
        self._fallback_ready = False
        self._hook_said = False
        self._summary_file = SummaryFile(config.summary_path)

    # ----- what tests and tools read, kept where it was -----------------------------------------
    @property
    def belief(self) -> SIRBelief | None:
        return self.belief_life.belief

    @property
    def have_victims(self) -> bool:
        return self.mission.have_victims

    @property
    def have_hospital(self) -> bool:
        return self.mission.have_hospital

    @property
    def climb_out_steps(self) -> int:
        return self.phase.climb_out_steps

    # ----- the loop -----------------------------------------------------------------------------
    def run(self, should_stop=lambda: False) -> None:
        try:
            while not should_stop():
                self.link.health.tick()
                self._drain(timeout=0.05)
                self.maybe_step()
        finally:
            self.close()

    def close(self) -> None:
        if self.agent is not None:
            self.agent.close()
        self.write_summary(force=True)

    def _drain(self, timeout: float) -> None:
        """Everything the link thread has queued (one instant's packets arrive together)."""
        try:
            msg = self.link.incoming.get(timeout=timeout)
        except queue.Empty:
            msg = None
        while msg is not None:
            self.feed(msg)
            try:
                msg = self.link.incoming.get_nowait()
            except queue.Empty:
                msg = None

    def feed(self, msg) -> None:
        """One telemetry message from the autopilot (a message that cannot be used is counted and named)."""
        try:
            self._on_message(msg)
        except (ValueError, TypeError, OverflowError, AttributeError) as exc:
            reason = f"{msg.get_type()} unusable ({type(exc).__name__})"
            self.observer.state.rejected[reason] = self.observer.state.rejected.get(reason, 0) + 1
            self._warn(reason)

    def maybe_step(self) -> bool:
        """Take the accepted uploads; decide when a new step's observation waits. True if it did."""
        updates, rejections = self.link.inbox.take()
        for why in rejections:
            self._warn(f"upload refused: {why}")
        self.mission.receive(updates)
        if self.pending_obs is None or not self._ready() or self._awaiting_landed_state():
            return False
        obs, self.pending_obs = self.pending_obs, None
        self._step(obs)
        return True

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
            self._on_position(msg)
        elif kind == "EXTENDED_SYS_STATE":
            self.observer.on_extended_sys_state(msg)
        elif kind == "SYS_STATUS":
            self.observer.on_sys_status(msg)

    def _on_position(self, msg) -> None:
        obs = self.observer.on_global_position(msg)
        if self.observer.rebooted:
            self.observer.rebooted = False
            self._new_flight()
        if obs is not None:
            # A newer step replaces one never acted on; _finish_previous steps the belief over it.
            self.pending_obs = obs
            self.pending_obs_wall = self.clock()
            self.stats.steps_observed += 1
            if self.first_obs_wall is None:
                self.first_obs_wall = self.clock()
        if self.observer.last_reason:
            self._warn(self.observer.last_reason)
            self.observer.last_reason = ""

    def _new_flight(self) -> None:
        """The autopilot booted again: forget the flight (belief, tree, who is on board), keep the
        uploaded mission until mission control sends a new one."""
        if self.agent is not None:
            self.agent.close()
        self.agent, self.executing, self.pending_obs = None, None, None
        self.belief_life.forget()
        self.first_obs_wall = None
        self.phase.reset()
        self.mission.forget_flight()
        self.stats.reboots += 1
        self._warn("autopilot rebooted: a new flight")

    def _awaiting_landed_state(self) -> bool:
        """Whether to hold the step a moment for the autopilot's landed state of this step.

        An autopilot that reports EXTENDED_SYS_STATE sends it after the step's GLOBAL_POSITION_INT (the
        SITL in the same burst), so a step handled on the position alone would not know yet whether the
        aircraft is down; the down-and-still rule cannot tell either when the reported velocity is noisy
        (0-10 m/s on the ground). In real time that left the companion advising land to an aircraft
        sitting on the zone, a step after the other. Only where a touch-down or a lift-off can happen:
        a land or take-off in flight, a pick-up, on the ground; at most LANDED_STATE_WAIT_S."""
        obs = self.pending_obs
        if not self.observer.reports_landed_state or self.observer.on_ground_at(obs.step) is not None:
            return False
        return self.phase.landing_possible(self.executing) and \
            self.clock() - self.pending_obs_wall < LANDED_STATE_WAIT_S

    def _ready(self) -> bool:
        """The first advice needs the mission (or the wait for it to have expired)."""
        if self.agent is not None or (self.mission.have_victims and self.mission.have_hospital):
            return True
        waited = self.clock() - (self.first_obs_wall if self.first_obs_wall is not None else self.clock())
        if waited < self.config.mission_wait_s:
            return False
        self._warn(f"no {' or '.join(self.mission.missing())} uploaded: planning without")
        self.mission.stop_waiting()
        return True

    # ----- one step -----------------------------------------------------------------------------
    def _step(self, obs: Observation) -> None:
        self._announce_test_hook()
        if obs.outside_map:
            self._publish(self._return_to_map(obs))
            self.write_summary()
            return
        try:
            self._restart_if_moved(obs)
            self._finish_previous(obs)
            zones, changed = self._take_changes(obs)
            advice = self._climb_advice(obs)
            if advice is None:
                advice = self._planned_advice(obs, zones, changed)
            self.link.health.report_fault(None)
        except Exception as exc:  # never silent: warn, advise from the last good plan, plan afresh next step
            advice = self._on_fault(exc, obs)
        self._publish(advice)
        self.write_summary(force=self.link.health.fault is not None)

    def _announce_test_hook(self) -> None:
        if self.config.worker_faults is not None and not self._hook_said:
            self._hook_said = True      # once: a test hook is announced, never silent
            self._warn("test hook: worker faults " + ",".join(self.config.worker_faults.report()["faults"]))

    def _restart_if_moved(self, obs: Observation) -> None:
        if obs.relocated and self.belief is not None:
            # Far from where the filter has it, and the fixes since agree: it is there.
            self._warn("position jumped and stayed there: the belief restarts at it")
            self._back_on_map(obs)
        elif self.executing is not None and self.executing[1] == "outside":
            self._back_on_map(obs)

    def _take_changes(self, obs: Observation) -> tuple[list, bool]:
        """The parameters and uploads since the last step, and the belief and agent they need:
        (the zones added, whether the mission changed under a running agent)."""
        rebuilt = self._apply_params()
        zones, changed = self._apply_updates()
        changed |= rebuilt and self.agent is not None
        if self.belief is None:
            self._start_belief(obs)
        if self.agent is None:
            self.agent = self._new_agent()
            changed = False
        return zones, changed

    def _on_fault(self, exc: Exception, obs: Observation) -> Advice:
        """Called while `exc` is handled (the traceback is the current exception's)."""
        k = obs.step
        self.stats.faults += 1
        self.link.health.report_fault(repr(exc))
        if isinstance(exc, PlannerThreadError):
            self._warn(f"planner fault at k{k}: {exc.thread} {type(exc.original).__name__}", MAV_SEVERITY_CRITICAL)
            self._recover_belief(exc, obs)
        else:
            self._warn(f"planner fault at k{k}: {type(exc).__name__}", MAV_SEVERITY_CRITICAL)
        # Six frames: an upload's fault is two calls deeper (copilot -> mission_updates) than a plan's.
        self.stats.warnings.append(traceback.format_exc(limit=6))
        return self._fallback(obs)

    def _recover_belief(self, exc: PlannerThreadError, obs: Observation) -> None:
        """A worker thread failed while the step executed: after the belief thread the particles may be
        half propagated (the filter restarts at the observation); after the policy thread the belief
        is sound and takes the observation (the tree is dropped by the fallback)."""
        if self.belief is None:
            return
        try:
            if exc.thread == "belief" and isinstance(exc.original, WorkerHung):
                # The hung thread still holds the old particles and will write them when it wakes:
                # a new filter object, which it cannot reach.
                self._replace_belief_at(obs)
            elif exc.thread == "belief":
                self._reset_belief_at(obs, speed=obs.ground_speed_mps)
            else:
                self._take_fix(obs)
        except Exception:  # noqa: BLE001 - counted: the fallback still advises from what there is
            self.stats.fallback_errors += 1

    def _return_to_map(self, obs: Observation) -> Advice:
        """Beyond the mission map there is no terrain to plan over: turn toward the hospital (flagged
        STALE) until the aircraft is back over the map, then plan afresh from that observation."""
        if self.executing is not None and self.executing[1] != "outside" and self.agent is not None:
            self.agent.abandon_step()
        h = self.world.hospital
        action = turn_toward(obs, h.north, h.east)
        self.executing = Executing(obs.step, "outside", action)
        self.stats.outside_map_steps += 1
        return return_to_map_advice(obs, action, h, self.status.goal_conditions)

    def _back_on_map(self, obs: Observation) -> None:
        """Back from beyond the map (or relocated): the belief restarts at this observation, the tree
        is rebuilt."""
        self.executing = None
        if self.belief is not None:
            self._reset_belief_at(obs, speed=obs.ground_speed_mps)
        if self.agent is not None:
            self.agent.reset_planner()

    # ----- the step that ends -------------------------------------------------------------------
    def _finish_previous(self, obs: Observation) -> None:
        """End the executing advice at this observation: the belief steps over the steps since (a gap
        when observations were missed: the pilot kept the last advice) and takes the fix."""
        if self.executing is None:
            return
        step, kind, what = self.executing
        self.executing = None
        gap = obs.step - step
        if gap > 1:
            self.stats.gaps += 1     # observations were missed: the pilot kept the last advice over the gap
        if kind == "land":
            self._finish_landing(obs, step, what, gap)
        elif kind == "takeoff":
            self._finish_take_off(obs, gap)
        elif kind == "hold":       # an advice without a tree (no mission yet, or a fallback)
            self._finish_hold(obs, what, gap)
        else:
            self._finish_tree_step(obs, step, what, gap)

    def _finish_landing(self, obs: Observation, step: int, decision, gap: int) -> None:
        if self._on_ground_now(obs) and gap >= 1:
            self._touched_down(obs, decision.mission_action.victim, step)
            return
        # The pilot did not land (or the landing did not take): the belief steps with a hover
        # (a landing is not propagated while it executes), over every step of a gap.
        for _ in range(max(gap, 1)):
            self.belief.propagate(int(Action.HOLD))
        self._take_fix(obs)
        self.agent.reset_planner()

    def _finish_take_off(self, obs: Observation, gap: int) -> None:
        if self._on_ground_now(obs):
            self.phase.set_down()
            return       # the pilot did not lift off: _climb_advice puts the belief on the ground again
        # The take-off's first step was propagated when it was advised; a gap's other steps climb on.
        for _ in range(gap - 1):
            self.belief.propagate(int(Action.CLIMB))
        self._take_fix(obs)
        self.agent.reset_planner()

    def _finish_hold(self, obs: Observation, action, gap: int) -> None:
        for _ in range(max(gap, 1)):
            self.belief.propagate(int(action))
        self._take_fix(obs)
        if self.agent is not None:
            self.agent.reset_planner()

    def _finish_tree_step(self, obs: Observation, step: int, decision, gap: int) -> None:
        if decision.mission_action.kind == "pickup" and self.observer.on_ground_at(obs.step):
            # Down although the advice was not land: the pilot flew an earlier land advice late.
            decision.planner.finish_abandoned()
            self.agent.abandon_step()
            self._touched_down(obs, decision.mission_action.victim, step)
            return
        if gap == 1:
            self.last_timing = self.agent.observe(obs.vector, stop_now=not self.config.lockstep)
            self.belief_life.note_fix(obs.step)
            return
        # Observations were missed: the pilot kept the last advice over the gap. The belief thread has
        # already propagated the step in flight (k + 1 steps in all if it were propagated k more).
        done = decision.planner.finish_abandoned()
        self.agent.abandon_step()
        for _ in range(gap - done):
            self.belief.propagate(int(decision.action))
        self._take_fix(obs)
        self.agent.reset_planner()

    def _touched_down(self, obs: Observation, victim: int, step: int) -> None:
        self.agent.landed(victim)
        self.stats.pickups.append({"step": step, "victim": self.world.victims[victim].name})
        self.record.touchdown(step)
        self.link.statustext(MAV_SEVERITY_NOTICE, f"Pick-up: {self.world.victims[victim].name} on board")
        self.phase.set_down()
        self.belief_life.ground(obs)

    def _on_ground_now(self, obs: Observation) -> bool:
        return on_ground_now(self.observer.on_ground_at(obs.step), obs, self.world.terrain)

    # ----- the belief (belief_life.py) ------------------------------------------------------------
    def _start_belief(self, obs: Observation) -> None:
        s = self.world.scenario
        full = float(s.fuel.full_kg)
        fuel = full if self.observer.state.fuel_pct is None else full * self.observer.state.fuel_pct / 100.0
        # At step 0 the scenario's start speed is the flight plan's; a late join, or a new flight after
        # the autopilot rebooted (in the air, as the fault matrix plays it), takes the ground speed.
        speed = float(self.world.start_state[SPEED]) if obs.step == 0 and self.stats.reboots == 0 \
            else obs.ground_speed_mps
        self.belief_life.start(obs, speed, fuel, self.mission.ceiling, self.options.belief)

    def _replace_belief_at(self, obs: Observation) -> None:
        belief = self.belief_life.replace_at(obs, self.mission.ceiling, self.options.belief)
        if self.agent is not None:
            self.agent.belief = belief

    def _reset_belief_at(self, obs: Observation, speed: float) -> None:
        self.belief_life.reset_at(obs, speed, self.mission.ceiling, self.options.belief)

    def _take_fix(self, obs: Observation) -> None:
        self.belief_life.take_fix(obs)

    # ----- mission updates (mission_updates.py) ---------------------------------------------------
    def _apply_updates(self) -> tuple[list, bool]:
        applied = self.mission.apply(self.agent, self.belief, self._rebuild_agent,
                                     on_victim_list=self.record.new_victim_list)
        if applied.changed:
            self.stats.replans += 1
        self.replanning = applied.changed
        return applied.zones_added, applied.changed

    def _new_agent(self) -> MissionAgent:
        return MissionAgent(self.world, self.options, self.status, self.belief, self.planner_rng, self.rollout_ss)

    def _rebuild_agent(self) -> MissionAgent:
        self.agent.close()
        self.agent = self._new_agent()
        return self.agent

    # ----- deciding -------------------------------------------------------------------------------
    def _climb_advice(self, obs: Observation) -> Advice | None:
        """The take-off or the climb-out's advice; None when the planner decides."""
        # On the ground: after a pick-up, or whenever the autopilot says so (a take-off the pilot did
        # not fly); the autopilot's landed state, when it reports one, has the last word.
        self.phase.note_landed_state(self.observer.on_ground_at(obs.step))
        if self.phase.on_ground:
            # Sitting on the zone after a pick-up: the only way on is the vertical take-off, and the
            # belief is where the aircraft sits, at rest.
            self.belief_life.ground(obs)
            self.phase.start_take_off()
            self.stats.takeoffs += 1
            return self._climb_out_advice(obs, on_ground=True)
        if self.phase.climbing_out(self.belief, self.world.terrain, self.world.model.vehicle,
                                   self.options.steering.safety_clearance_m):
            # The take-off climbs vertically until the belief is above the controller's safety floor:
            # lower, one descend the pilot flies by mistake (30 m) puts the aircraft into the ground.
            return self._climb_out_advice(obs, on_ground=False)
        self.phase.end_climb_out()
        return None

    def _climb_out_advice(self, obs: Observation, on_ground: bool) -> Advice:
        mission = self.agent.guide.mission_action(self.belief.particles)
        advice = self._advice(obs, Action.CLIMB, mission,
                              PlanFigures(flags=FLAG_GOAL_CONDITIONS * self.status.goal_conditions))
        # No deviations from the ground: any other action leaves the aircraft there (the autopilot
        # then reports it on the ground and the belief is put there again); in the air the filter's
        # own deviation model applies.
        self.belief.propagate(int(Action.CLIMB), deviations=not on_ground)
        self.executing = Executing(obs.step, "takeoff", Action.CLIMB)
        self.phase.climb_advised()
        return advice

    def _planned_advice(self, obs: Observation, zones: list, changed: bool) -> Advice:
        """The agent's decision, advised and started (the tree improves while the pilot flies it)."""
        t0 = time.perf_counter()
        decision = self.agent.decide(changed, zones)
        planning_ms = 1e3 * (time.perf_counter() - t0)
        self.record.observe(obs, decision.mission_action, self.agent.guide, self.world.victims)
        planner = decision.planner
        self.stats.repairs.extend(repair_rows(obs.step, planner.repair_reports))
        planner.repair_reports.clear()
        figures, decision_ms = self._plan_figures(decision, planning_ms)
        advice = self._advice(obs, decision.action, decision.mission_action, figures)
        if not self._fallback_ready:
            # The fallback's steering kernel compiles on first use (seconds on a cold numba cache):
            # compile it now, on a good step, not in the middle of a fault.
            planner.problem.controller_actions(advice.mean[None, :])
            self._fallback_ready = True
        if self.config.worker_faults is not None:
            self.config.worker_faults.arm(obs.step)
        self.agent.begin(decision)
        self.executing = Executing(obs.step, "land" if decision.action == Action.LAND else "tree", decision)
        self.stats.planning_ms.append(round(figures.planning_ms, 1))
        self.stats.decision_ms[obs.step] = decision_ms
        self.stats.episodes.append(int(figures.episodes))
        self.last_good = advice
        return advice

    def _plan_figures(self, decision, planning_ms: float) -> tuple[PlanFigures, float]:
        """The decision's figures, with the executing step's planning (its top-up included) added to
        the decision's own (a fresh tree's plan); and the decision's ms, read before begin() starts
        the next step's count."""
        planner = decision.planner
        value = planned_value(decision, planner)
        timing = self.last_timing
        episodes = (timing.episodes if timing is not None else 0) + planner.decision_episodes
        decision_ms = round(1e3 * planner.decision_s, 1)
        if timing is not None:
            planning_ms += 1e3 * timing.improve_s
            self.stats.update_ms.append(round(timing.update_ms, 3))
        self.last_timing = None
        depth = tree_depth(planner.abt.tree)
        flags = plan_flags(planner.problem.landing, self.replanning, self.status.goal_conditions)
        return PlanFigures(value, episodes, max(depth, 0), planning_ms, flags), decision_ms

    def _advice(self, obs: Observation, action: Action, mission, figures: PlanFigures) -> Advice:
        """The step's advice with the belief it was decided on (call before the action starts)."""
        target = mission_target(mission, self.world, self.mission.victim_target_id)
        guide = self.agent.guide if self.agent is not None else None
        vehicle, cruise = self.world.model.vehicle, self.options.steering.cruise_speed_mps
        return build_advice(obs, action, mission, self.belief, target, figures, self.stats.replans,
                            lambda mean: fuel_need_kg(mission, mean, vehicle, guide, cruise))

    def _fallback(self, obs: Observation) -> Advice:
        """The steering controller of the last good guide on the belief mean, or HOLD without one."""
        plan, error = last_plan_steering(self.agent, self.belief, self.last_good)
        if error is not None:
            self.stats.fallback_errors += 1
            self.stats.warnings.append(f"fallback failed: {error!r}")
        self.executing = Executing(obs.step, "hold", plan.action) if self.belief is not None else None
        return fallback_advice(obs, plan, self.belief)

    # ----- saying it ------------------------------------------------------------------------------
    def _publish(self, advice: Advice) -> None:
        self.publisher.publish(advice)
        self.stats.advice_sent += 1

    def _warn(self, text: str, severity: int = MAV_SEVERITY_WARNING) -> None:
        """A STATUSTEXT warning, the same text at most every 10 s (a bad stream repeats itself at 1 Hz);
        every occurrence still counts where it is counted. The copilot's clock: the log's in a replay, so
        a replay warns as the recorded run did."""
        if not self._warning_pace.due(text):
            return
        self.stats.warnings.append(text)
        self.link.statustext(severity, f"SM2P: {text}")

    # ----- parameters (params.py, copilot_params.py): published once, applied at the next step ------
    def param_values(self) -> dict:
        return param_values(self.options, self.publisher.advice_every,
                            getattr(self.link, "verbosity", MAV_SEVERITY_INFO))

    def check_param(self, name: str, value: float) -> str | None:
        """The companion's own rules for a parameter value (the range is params.py's)."""
        return check_param(name, value, self.options)

    def _apply_params(self) -> bool:
        """The parameters set since the last step; True when the tree must be rebuilt."""
        params = getattr(self.link, "params", None)
        changes = params.take() if params is not None else {}
        if not changes:
            return False
        effect = param_effect(self.options, self.publisher.advice_every, changes)
        self.publisher.advice_every = effect.advice_every
        if effect.verbosity is not None:
            self.link.verbosity = effect.verbosity
        self.options = effect.options
        config = getattr(self.link, "config", None)
        if effect.budget_s and config is not None:
            self.link.config = stall_for_budget(config, effect.budget_s)
        if self.belief is not None:
            self.belief_life.reconfigure(self.options.belief)
        if self.agent is not None:
            self.agent.options = self.options
            if effect.rebuild:
                self._rebuild_agent()
            elif effect.reset:
                self.agent.reset_planner()
        self.link.statustext(MAV_SEVERITY_NOTICE, "SM2P: set " + settings_text(changes))
        self.stats.param_changes.append(change_record(changes))
        return effect.rebuild

    # ----- the record (copilot_summary.py) ------------------------------------------------------
    def summary(self) -> dict:
        return run_summary(SummaryInputs(
            config=self.config, options=self.options, advice_every=self.publisher.advice_every, stats=self.stats,
            rejected=self.observer.state.rejected, link=self.link, victims=self.world.victims,
            zone_names=self.mission.zone_names(), guide=self.agent.guide if self.agent is not None else None,
            record=self.record, advice_overrides=self._advice_overrides()))

    def _advice_overrides(self) -> dict:
        if self.agent is None:
            return {}
        return {"no_fly_zone_shield": self.agent.shield_overrides, "deviation_risk": self.agent.risk_overrides}

    def write_summary(self, force: bool = False) -> None:
        if self._summary_file.due(force):
            self._summary_file.write(self.summary())
