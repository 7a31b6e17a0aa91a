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
floor (the climb-out); on the ground the belief sits on the terrain (_ground_belief). A missed
observation (a lost packet, a late join) steps the belief through the gap with the last advice (the
pilot keeps it) and re-plans. The first advice waits
up to `mission_wait_s` for the mission (victims and hospital); without it the companion says so and
plans with what it has (the scenario's hospital; no victims).

Faults: an exception while planning a step is reported (STATUSTEXT WARNING, the heartbeat goes
CRITICAL for that time) and the step is advised from the last good plan -- the mission-guided
steering controller on the belief mean -- flagged STALE; the next step plans from scratch.
"""
from __future__ import annotations

import json
import math
import queue
import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from companion.advice import (FLAG_ABOVE_CEILING, FLAG_GOAL_CONDITIONS, FLAG_LANDING_MODEL,
                              FLAG_REPLANNING, FLAG_STALE, UINT16_MAX, Advice, advice_text, encode_advice)
from companion.link import CompanionLink
from companion.mavlink.enums import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, MAV_SEVERITY_NOTICE, MAV_SEVERITY_WARNING
from companion.params import GUIDES, REGIONS, SOLVERS
from companion.telemetry import Observation, StepObserver
from planners.belief import SIRBelief
from planners.heli.agent import MissionAgent, MissionStatus
from planners.heli.approach import ApproachClock
from planners.heli.guide import reflects_victims
from planners.heli.mission import MissionOptions
from planners.heli.online import PlannerThreadError, WorkerHung
from scenarios.helicopter import ALT, CEILING, EAST, FUEL, NORTH, SPEED, Action, make_state
from scenarios.no_fly import ZoneSet

# A take-off's climb-out advices at most (the take-off's own included): from the ground 30 m a step,
# the 50 m safety floor is two; a pilot who keeps deviating gets the planner back after the fourth.
CLIMB_OUT_MAX_STEPS = 4
# How long a step may wait for the autopilot's landed state where a touch-down or lift-off is possible
# (Copilot._awaiting_landed_state): the SITL sends it within a millisecond of the position, ArduPilot's
# EXTENDED_SYS_STATE stream runs at 2-10 Hz; a quarter of the 0.4-1 s budget.
LANDED_STATE_WAIT_S = 0.25


@dataclass(frozen=True)
class CopilotConfig:
    planning: MissionOptions = field(default_factory=MissionOptions)
    lockstep: bool = False        # the autopilot waits for each advice: plan the whole budget every step
    mission_wait_s: float = 10.0  # the first advice waits this long (wall) for victims and hospital
    seed: int = 0
    summary_path: Path | None = None   # rewritten after every step (nothing is lost on a kill)
    worker_faults: object = None       # companion.fault_injection.WorkerFaults: the test/bench hook (None in flight)


@dataclass
class CopilotStats:
    advice_sent: int = 0
    steps_observed: int = 0
    gaps: int = 0
    faults: int = 0
    replans: int = 0
    takeoffs: int = 0
    reboots: int = 0
    outside_map_steps: int = 0
    fallback_errors: int = 0       # exceptions inside the fault path itself (the advice fell back to HOLD)
    pickups: list = field(default_factory=list)
    repairs: list = field(default_factory=list)   # ABT's repair report of each zone change applied to a tree
    planning_ms: list = field(default_factory=list)
    # Per step: the planning done between the observation and the advice (a fresh tree's budget, a thin
    # root's top-up), which the advice waits for by design; `sm2p bench companion` subtracts it.
    decision_ms: dict = field(default_factory=dict)
    episodes: list = field(default_factory=list)
    update_ms: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    param_changes: list = field(default_factory=list)


def _zone_key(z) -> tuple:
    if z.is_circle:
        return ("c", round(z.centre[0], 1), round(z.centre[1], 1), round(float(z.radius), 1))
    return ("p",) + tuple((round(a, 1), round(b, 1)) for a, b in z.outline)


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
        self.belief_rng = np.random.default_rng(belief_ss)
        self.planner_rng = np.random.default_rng(planner_ss)
        self.status = MissionStatus(capacity=1)
        self.belief: SIRBelief | None = None
        self.agent: MissionAgent | None = None
        self.ceiling = float(world.scenario.weather.ceiling_m)
        self.have_victims = False
        self.have_hospital = False
        self.zone_keys: dict[tuple, str] = {}
        self.victim_seqs: dict[tuple, int] = {}     # (lat, lon) -> mission item seq
        self.pending_updates: list = []
        self.pending_obs: Observation | None = None
        self.pending_obs_wall = 0.0       # when it arrived (self.clock)
        self.first_obs_wall: float | None = None
        self.executing = None             # (step, kind, decision or action)
        self.on_ground = False
        self.fix_step: int | None = None       # the step whose observation the belief has taken
        self.climb_out_steps = 0               # climb-out advices since the take-off (0: not climbing out)
        self.last_good: Advice | None = None
        self.stats = CopilotStats()
        self.approach = ApproachClock(self.world)
        self.victim_chosen: str | None = None
        self._choice_pending = True      # record the policy's victim at the next decision
        self.last_timing = None
        self.replanning = False
        self._warned: dict[str, float] = {}
        self._fallback_ready = False
        self.advice_every = 1               # SM2P_ADV_RATE: the advice in words every N steps
        self._advice_said = None
        self._mission_said = None
        self._hook_said = False
        self._summary_written = -math.inf      # time.monotonic() of the last summary written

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
        self.pending_updates.extend(updates)
        for u in updates:
            if u.kind == "victims":
                self.have_victims = True
            elif u.kind == "hospital":
                self.have_hospital = True
        if self.pending_obs is None or not self._ready() or self._awaiting_landed_state():
            return False
        obs, self.pending_obs = self.pending_obs, None
        self._step(obs)
        return True

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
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
        elif kind == "EXTENDED_SYS_STATE":
            self.observer.on_extended_sys_state(msg)
        elif kind == "SYS_STATUS":
            self.observer.on_sys_status(msg)

    def _new_flight(self) -> None:
        """The autopilot booted again: forget the flight (belief, tree, who is on board), keep the
        uploaded mission until mission control sends a new one."""
        if self.agent is not None:
            self.agent.close()
        self.agent, self.belief, self.executing, self.pending_obs = None, None, None, None
        self.on_ground, self.first_obs_wall = False, None
        self.fix_step, self.climb_out_steps = None, 0
        self.status.on_board.clear()
        self.status.attempted.clear()
        self.status.known = set(range(len(self.world.victims)))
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
        ex = self.executing
        landing_possible = self.on_ground or (ex is not None and (
            ex[1] in ("land", "takeoff") or (ex[1] == "tree" and ex[2].mission_action.kind == "pickup")))
        return landing_possible and self.clock() - self.pending_obs_wall < LANDED_STATE_WAIT_S

    def _ready(self) -> bool:
        """The first advice needs the mission (or the wait for it to have expired)."""
        if self.agent is not None or (self.have_victims and self.have_hospital):
            return True
        waited = self.clock() - (self.first_obs_wall if self.first_obs_wall is not None else self.clock())
        if waited < self.config.mission_wait_s:
            return False
        missing = [n for n, ok in (("victims", self.have_victims), ("hospital", self.have_hospital)) if not ok]
        self._warn(f"no {' or '.join(missing)} uploaded: planning without")
        self.have_victims = self.have_hospital = True
        return True

    # ----- one step -----------------------------------------------------------------------------
    def _step(self, obs: Observation) -> None:
        k = obs.step
        if self.config.worker_faults is not None and not self._hook_said:
            self._hook_said = True      # once: a test hook is announced, never silent
            self._warn("test hook: worker faults " + ",".join(self.config.worker_faults.report()["faults"]))
        if obs.outside_map:
            self._publish(self._return_to_map(obs))
            self.write_summary()
            return
        try:
            if obs.relocated and self.belief is not None:
                # Far from where the filter has it, and the fixes since agree: it is there.
                self._warn("position jumped and stayed there: the belief restarts at it")
                self._back_on_map(obs)
            elif self.executing is not None and self.executing[1] == "outside":
                self._back_on_map(obs)
            self._finish_previous(obs)
            rebuilt = self._apply_params()
            zones, changed = self._apply_updates()
            changed |= rebuilt and self.agent is not None
            if self.belief is None:
                self._start_belief(obs)
            if self.agent is None:
                self.agent = MissionAgent(self.world, self.options, self.status, self.belief, self.planner_rng,
                                          self.rollout_ss)
                changed = False
            advice = self._decide(obs, zones, changed)
            self.link.health.report_fault(None)
        except Exception as exc:  # never silent: warn, advise from the last good plan, plan afresh next step
            self.stats.faults += 1
            self.link.health.report_fault(repr(exc))
            if isinstance(exc, PlannerThreadError):
                self._warn(f"planner fault at k{k}: {exc.thread} {type(exc.original).__name__}", MAV_SEVERITY_CRITICAL)
                self._recover_belief(exc, obs)
            else:
                self._warn(f"planner fault at k{k}: {type(exc).__name__}", MAV_SEVERITY_CRITICAL)
            self.stats.warnings.append(traceback.format_exc(limit=4))
            advice = self._fallback(obs)
        self._publish(advice)
        self.write_summary(force=self.link.health.fault is not None)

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
        bearing = math.atan2(h.east - obs.vector[1], h.north - obs.vector[0])
        error = (bearing - obs.vector[3] + math.pi) % (2.0 * math.pi) - math.pi
        action = Action.HOLD if abs(error) < math.radians(10.0) else (
            Action.TURN_RIGHT if error > 0 else Action.TURN_LEFT)
        self.executing = (obs.step, "outside", action)
        self.stats.outside_map_steps += 1
        return Advice(obs.step, obs.time_boot_ms, int(action), "deliver" if self.status.goal_conditions else "move",
                      target=(h.north, h.east, h.elevation), target_label=h.name, flags=FLAG_STALE)

    def _back_on_map(self, obs: Observation) -> None:
        """Back from beyond the map (or relocated): the belief restarts at this observation, the tree
        is rebuilt."""
        self.executing = None
        if self.belief is not None:
            self._reset_belief_at(obs, speed=obs.ground_speed_mps)
        if self.agent is not None:
            self.agent.reset_planner()

    def _finish_previous(self, obs: Observation) -> None:
        if self.executing is None:
            return
        step, kind, what = self.executing
        self.executing = None
        gap = obs.step - step
        if gap > 1:
            self.stats.gaps += 1     # observations were missed: the pilot kept the last advice over the gap
        if kind == "land":
            if self._on_ground_now(obs) and gap >= 1:
                self._touched_down(obs, what.mission_action.victim, step)
                return
            # The pilot did not land (or the landing did not take): the belief steps with a hover
            # (a landing is not propagated while it executes), over every step of a gap.
            for _ in range(max(gap, 1)):
                self.belief.propagate(int(Action.HOLD))
            self._take_fix(obs)
            self.agent.reset_planner()
            return
        if kind == "takeoff":
            if self._on_ground_now(obs):
                self.on_ground = True
                return       # the pilot did not lift off: _decide puts the belief on the ground again
            # The take-off's first step was propagated when it was advised; a gap's other steps climb on.
            for _ in range(gap - 1):
                self.belief.propagate(int(Action.CLIMB))
            self._take_fix(obs)
            self.agent.reset_planner()
            return
        if kind == "hold":       # an advice without a tree (no mission yet, or a fallback)
            for _ in range(max(gap, 1)):
                self.belief.propagate(int(what))
            self._take_fix(obs)
            if self.agent is not None:
                self.agent.reset_planner()
            return
        if what.mission_action.kind == "pickup" and self.observer.on_ground_at(obs.step):
            # Down although the advice was not land: the pilot flew an earlier land advice late.
            what.planner.finish_abandoned()
            self.agent.abandon_step()
            self._touched_down(obs, what.mission_action.victim, step)
            return
        if gap == 1:
            self.last_timing = self.agent.observe(obs.vector, stop_now=not self.config.lockstep)
            self.fix_step = obs.step
            return
        # Observations were missed: the pilot kept the last advice over the gap. The belief thread has
        # already propagated the step in flight (k + 1 steps in all if it were propagated k more).
        done = what.planner.finish_abandoned()
        self.agent.abandon_step()
        for _ in range(gap - done):
            self.belief.propagate(int(what.action))
        self._take_fix(obs)
        self.agent.reset_planner()

    def _start_belief(self, obs: Observation) -> None:
        s = self.world.scenario
        start = self.world.start_state
        full = float(s.fuel.full_kg)
        fuel = full if self.observer.state.fuel_pct is None else full * self.observer.state.fuel_pct / 100.0
        # At step 0 the scenario's start speed is the flight plan's; a late join, or a new flight after
        # the autopilot rebooted (in the air, as the fault matrix plays it), takes the ground speed.
        speed = float(start[SPEED]) if obs.step == 0 and self.stats.reboots == 0 else obs.ground_speed_mps
        state = make_state(*obs.vector, speed, fuel, self.ceiling)
        self.belief = SIRBelief.around(self.world.model, state, self.options.belief, self.belief_rng)
        self.fix_step = obs.step

    def _replace_belief_at(self, obs: Observation) -> None:
        """A new belief object around the observation (the old one may still be written by a hung worker)."""
        state = make_state(*obs.vector, obs.ground_speed_mps, float(self.belief.mean()[FUEL]), self.ceiling)
        self.belief = SIRBelief.around(self.world.model, state, self.options.belief, self.belief_rng)
        self.fix_step = obs.step
        if self.agent is not None:
            self.agent.belief = self.belief

    def _touched_down(self, obs: Observation, victim: int, step: int) -> None:
        self.agent.landed(victim)
        self.stats.pickups.append({"step": step, "victim": self.world.victims[victim].name})
        self.approach.touchdown(step)
        self.link.statustext(MAV_SEVERITY_NOTICE, f"Pick-up: {self.world.victims[victim].name} on board")
        self.on_ground = True
        self._ground_belief(obs)

    def _on_ground_now(self, obs: Observation) -> bool:
        """The autopilot's landed state for this step; without one (no EXTENDED_SYS_STATE), down within
        15 m of the ground and still."""
        landed = self.observer.on_ground_at(obs.step)
        if landed is None:
            ground = float(self.world.terrain.surface(obs.vector[0], obs.vector[1]))
            landed = obs.vector[2] - ground < 15.0 and obs.ground_speed_mps < 1.0
        return bool(landed)

    def _take_fix(self, obs: Observation) -> None:
        self.belief.update(obs.vector)
        self.fix_step = obs.step

    def _climb_out_advice(self, obs: Observation, on_ground: bool) -> Advice:
        mission = self.agent.guide.mission_action(self.belief.particles)
        advice = self._advice(obs, Action.CLIMB, mission, flags=FLAG_GOAL_CONDITIONS * self.status.goal_conditions)
        # No deviations from the ground: any other action leaves the aircraft there (the autopilot
        # then reports it on the ground and the belief is put there again); in the air the filter's
        # own deviation model applies.
        self.belief.propagate(int(Action.CLIMB), deviations=not on_ground)
        self.executing = (obs.step, "takeoff", Action.CLIMB)
        self.climb_out_steps += 1
        return advice

    def _climbing_out(self) -> bool:
        """Still below the safety floor after a take-off: climb on, at most CLIMB_OUT_MAX_STEPS advices and
        never through the cloud ceiling."""
        if not 0 < self.climb_out_steps < CLIMB_OUT_MAX_STEPS:
            return False
        mean = self.belief.mean()
        dh = self.world.model.vehicle.climb_rate * self.world.model.vehicle.dt_s
        if mean[ALT] + dh > mean[CEILING]:
            return False
        return self._belief_agl_quantile(0.05) < self.options.steering.safety_clearance_m

    def _belief_agl_quantile(self, q: float) -> float:
        """The q-quantile of the particles' height above the terrain, by weight."""
        p = self.belief.particles
        agl = p[:, ALT] - self.world.terrain.surface(p[:, NORTH], p[:, EAST])
        order = np.argsort(agl)
        cdf = np.cumsum(self.belief.weights[order])
        return float(agl[order][min(int(np.searchsorted(cdf, q)), agl.size - 1)])

    def _ground_belief(self, obs: Observation) -> None:
        """On the ground where it touched down (a vertical landing): each particle keeps its position
        and heading, its altitude is the terrain under it and its speed 0, and the fix reweights them.
        Re-centring the belief on the fix instead left its altitude a fix's error (sigma 10 m) off the
        ground, and the take-off carried that into the air: in pilot-deviation flights the belief sat
        10-16 m above a climbing aircraft and the planner held 30 m above the terrain, where one descend
        flown by mistake hit it."""
        self._pin_to_ground()
        if self.fix_step != obs.step:
            self._take_fix(obs)
            self._pin_to_ground()   # resampling jitters and an outlier reseeds around the fix

    def _pin_to_ground(self) -> None:
        p = self.belief.particles
        p[:, ALT] = self.world.terrain.surface(p[:, NORTH], p[:, EAST])
        p[:, SPEED] = 0.0

    def _reset_belief_at(self, obs: Observation, speed: float) -> None:
        mean = self.belief.mean()
        state = make_state(*obs.vector, speed, float(mean[FUEL]), self.ceiling)
        fresh = SIRBelief.around(self.world.model, state, self.options.belief, self.belief_rng)
        self.belief.particles[:] = fresh.particles
        self.belief.log_weights[:] = 0.0
        self.fix_step = obs.step

    # ----- mission updates ------------------------------------------------------------------------
    def _apply_updates(self) -> tuple[list, bool]:
        updates, self.pending_updates = self.pending_updates, []
        zones_added: list = []
        changed = False
        particles = self.belief.particles if self.belief is not None else self.world.start_state[None, :]
        for u in updates:
            if u.kind == "victims":
                self._choice_pending = True
                changed |= self._set_victims(u.victims, particles)
                self.victim_seqs = {(v.lat, v.lon): seq for v, seq in zip(u.victims, u.victim_seqs)}
            elif u.kind == "hospital":
                self.world.hospital = u.hospital
                if self.agent is not None:
                    self._rebuild_agent()
                    changed = True
            elif u.kind == "zones":
                added, removed = self._set_zones(u.zones)
                if self.agent is not None and (added or removed):
                    if removed:
                        self.agent.reset_planner()
                    self.agent.guide.on_zones(added, particles)
                    zones_added += added
                    changed = True
            elif u.kind == "ceiling" and u.ceiling_m != self.ceiling:
                self.ceiling = u.ceiling_m
                if self.belief is not None:
                    self.belief.set_ceiling(self.ceiling)
                if self.agent is not None:
                    self.agent.guide.on_ceiling(self.ceiling, particles)
                    changed = True
        if changed:
            self.stats.replans += 1
        self.replanning = changed
        return zones_added, changed

    def _set_victims(self, victims, particles) -> bool:
        old = [(v.lat, v.lon) for v in self.world.victims]
        new = [(v.lat, v.lon) for v in victims]
        if new[:len(old)] == old:
            # The list grew: earlier victims keep their index (and their status).
            self.world.victims = tuple(self.world.victims) + tuple(victims[len(old):])
            added = range(len(old), len(new))
            for i in added:
                self.status.known.add(i)
                if self.agent is not None:
                    self.agent.guide.on_victim(i, particles)
            return bool(added) and self.agent is not None
        # Another list: what was picked up stays on board; the rest is the new list.
        board = {old[i] for i in self.status.on_board}
        self.world.victims = tuple(victims)
        self.status.known = set(range(len(new)))
        self.status.on_board = {i for i, p in enumerate(new) if p in board}
        self.status.attempted = set(self.status.on_board)
        if self.agent is not None:
            self._rebuild_agent()
        return self.agent is not None

    def _set_zones(self, zones) -> tuple[list, list]:
        incoming = {_zone_key(z): z for z in zones}
        added, removed = [], []
        for key, z in incoming.items():
            if key not in self.zone_keys:
                name = f"{z.name} v{len(self.zone_keys) + 1}"
                zone = replace(z, name=name)
                self.world.zones.add(zone, active=True)
                self.zone_keys[key] = name
                added.append(zone)
        for key, name in list(self.zone_keys.items()):
            if key not in incoming:
                self.world.zones.set_active(name, False)
                del self.zone_keys[key]
                removed.append(name)
        return added, removed

    def _rebuild_agent(self) -> None:
        self.agent.close()
        self.agent = MissionAgent(self.world, self.options, self.status, self.belief, self.planner_rng,
                                  self.rollout_ss)

    # ----- deciding -------------------------------------------------------------------------------
    def _decide(self, obs: Observation, zones: list, changed: bool) -> Advice:
        # On the ground: after a pick-up, or whenever the autopilot says so (a take-off the pilot did
        # not fly); the autopilot's landed state, when it reports one, has the last word.
        reported = self.observer.on_ground_at(obs.step)
        if reported is not None:
            self.on_ground = reported
        if self.on_ground:
            # Sitting on the zone after a pick-up: the only way on is the vertical take-off, and the
            # belief is where the aircraft sits, at rest.
            self._ground_belief(obs)
            self.on_ground = False
            self.climb_out_steps = 0
            self.stats.takeoffs += 1
            return self._climb_out_advice(obs, on_ground=True)
        if self._climbing_out():
            # The take-off climbs vertically until the belief is above the controller's safety floor:
            # lower, one descend the pilot flies by mistake (30 m) puts the aircraft into the ground.
            return self._climb_out_advice(obs, on_ground=False)
        self.climb_out_steps = 0
        t0 = time.perf_counter()
        decision = self.agent.decide(changed, zones)
        planning_ms = 1e3 * (time.perf_counter() - t0)
        self._record_mission(obs, decision.mission_action)
        planner = decision.planner
        for r in planner.repair_reports:
            self.stats.repairs.append({"step": obs.step, "episodes_total": r.episodes_total,
                                       "episodes_affected": r.episodes_affected, "rebuilt": r.rebuilt,
                                       "ms": round(1e3 * r.seconds, 1)})
        planner.repair_reports.clear()
        q, counts = planner.abt.action_values()
        if decision.action == Action.LAND:
            value = float(planner.last_land_value)
        else:
            value = float(q[decision.action_index]) if counts[decision.action_index] > 0 else math.nan
        timing = self.last_timing
        # The executing step's episodes (its top-up included) and the decision's own (a fresh tree's plan).
        episodes = (timing.episodes if timing is not None else 0) + planner.decision_episodes
        decision_ms = round(1e3 * planner.decision_s, 1)    # read before begin() starts the next step's count
        if timing is not None:
            planning_ms += 1e3 * timing.improve_s
            self.stats.update_ms.append(round(timing.update_ms, 3))
        self.last_timing = None
        tree = planner.abt.tree
        depth = int(tree.depth[:tree.size].max() - tree.depth[tree.root]) if tree.size else 0
        flags = 0
        if planner.problem.landing:
            flags |= FLAG_LANDING_MODEL
        if self.replanning:
            flags |= FLAG_REPLANNING
        if self.status.goal_conditions:
            flags |= FLAG_GOAL_CONDITIONS
        advice = self._advice(obs, decision.action, decision.mission_action, value=value, episodes=episodes,
                              depth=max(depth, 0), planning_ms=planning_ms, flags=flags)
        if not self._fallback_ready:
            # The fallback's steering kernel compiles on first use (seconds on a cold numba cache):
            # compile it now, on a good step, not in the middle of a fault.
            planner.problem.controller_actions(advice.mean[None, :])
            self._fallback_ready = True
        if self.config.worker_faults is not None:
            self.config.worker_faults.arm(obs.step)
        self.agent.begin(decision)
        self.executing = (obs.step, "land" if decision.action == Action.LAND else "tree", decision)
        self.stats.planning_ms.append(round(planning_ms, 1))
        self.stats.decision_ms[obs.step] = decision_ms
        self.stats.episodes.append(int(episodes))
        self.last_good = advice
        return advice

    def _advice(self, obs: Observation, action: Action, mission, value: float = math.nan, episodes: int = 0,
                depth: int = 0, planning_ms: float = 0.0, flags: int = 0) -> Advice:
        """The step's advice with the belief it was decided on (call before the action starts)."""
        victim = mission.victim if mission.kind == "pickup" else None
        # A move toward a victim's zone names the victim too (as the ground station shows it).
        heading_for = mission.victim if mission.kind in ("pickup", "move") else None
        label = (self.world.victims[heading_for].name if heading_for is not None else
                 self.world.hospital.name if mission.kind == "deliver" else "")
        if victim is not None:
            v = self.world.victims[victim]
            target_id = self.victim_seqs.get((v.lat, v.lon), victim)
        else:
            target_id = int(mission.detail.get("target_vertex", UINT16_MAX))
        info = self.belief.last_update
        mean, std = self.belief.mean(), self.belief.std()
        if mean[ALT] > mean[CEILING]:
            flags |= FLAG_ABOVE_CEILING
        return Advice(obs.step, obs.time_boot_ms, int(action), mission.kind,
                      target_id=target_id, target=tuple(mission.target),
                      target_label=label, expected_value=value, region=int(mission.region), episodes=episodes,
                      tree_depth=depth, planning_ms=planning_ms, replans=self.stats.replans, flags=flags,
                      ess=float(info.ess_before) if info is not None else math.nan, mean=mean, std=std,
                      particles=int(self.belief.particles.shape[0]),
                      policy_version=int(mission.detail.get("policy_version", 0)),
                      fuel_need=self._fuel_need(mission, mean))

    def _fuel_need(self, mission, mean) -> float:
        """kg the mission planner expects the rest of the mission to burn: the SSP's expected remaining
        time (its policy value, seconds) with the roadmap guide; the guide's steps to go of the current
        objective with the straight-line one; times the burn rate."""
        v = self.world.model.vehicle
        cost_s = mission.detail.get("expected_cost_s")
        if cost_s is not None and math.isfinite(float(cost_s)):
            return float(cost_s) / v.dt_s * v.fuel_per_step_kg
        if self.agent is None or mission.kind not in ("move", "deliver", "pickup"):
            return math.nan
        table = self.agent.guide.table(mission)
        cruise = min(self.options.steering.cruise_speed_mps, v.v_max)
        steps = float(table.steps_to_go(np.asarray(mean, dtype=np.float64)[None, :], cruise, v.climb_rate, v.dt_s)[0])
        return steps * v.fuel_per_step_kg

    def _fallback(self, obs: Observation) -> Advice:
        """The steering controller of the last good guide on the belief mean, or HOLD without one."""
        action = Action.HOLD
        mission_kind, target = "none", None
        try:
            if self.agent is not None and self.agent.planner is not None:
                mean = self.belief.mean()
                action = Action(int(self.agent.planner.problem.controller_actions(mean[None, :])[0]))
                if self.last_good is not None:
                    mission_kind, target = self.last_good.mission_kind, self.last_good.target
            if self.agent is not None:
                self.agent.reset_planner()
        except Exception as exc:  # noqa: BLE001 - the fault path must advise; counted and kept
            self.stats.fallback_errors += 1
            self.stats.warnings.append(f"fallback failed: {exc!r}")
            action = Action.HOLD
        if action == Action.LAND:
            action = Action.HOLD
        self.executing = (obs.step, "hold", action) if self.belief is not None else None
        if self.belief is None:
            return Advice(obs.step, obs.time_boot_ms, int(action), mission_kind, target=target, flags=FLAG_STALE)
        return Advice(obs.step, obs.time_boot_ms, int(action), mission_kind, target=target, flags=FLAG_STALE,
                      mean=self.belief.mean(), std=self.belief.std(), particles=int(self.belief.particles.shape[0]))

    def _record_mission(self, obs: Observation, mission_action) -> None:
        """What every run reports: the victim the mission policy heads for after the last victim list
        came in (read from a policy that knows that list: the mission planner replans beside the loop),
        and the landing approach's length (from the reported positions)."""
        if self._choice_pending and mission_action.victim is not None and \
                reflects_victims(self.agent.guide, mission_action):
            self.victim_chosen = self.world.victims[mission_action.victim].name
            self._choice_pending = False
        self.approach.observe(obs.step, obs.vector, mission_action)

    def _publish(self, advice: Advice) -> None:
        link = self.link
        mav = link.router.mav
        link.post(encode_advice(mav, self.world.frame, advice))
        # What stock ground stations can plot: the advice's Q, the belief's spread and ESS, planning time.
        spread = float(np.hypot(advice.std[0], advice.std[1])) if advice.std is not None else math.nan
        for name, value in (("SM2P_Q", advice.expected_value), ("SM2P_SPRD", spread), ("SM2P_ESS", advice.ess),
                            ("SM2P_PLMS", advice.planning_ms)):
            link.post(mav.named_value_float_encode(advice.time_boot_ms & 0xFFFFFFFF, name.encode("ascii"),
                                                   float(value)))
        mission = (advice.mission_kind, advice.target_label)
        if mission != self._mission_said and advice.mission_kind != "none":
            words = {"move": "to", "deliver": "deliver to", "pickup": "pick-up", "give_up": "give up"}
            link.statustext(MAV_SEVERITY_NOTICE, f"SM2P: mission k{advice.step}: "
                                             f"{words.get(advice.mission_kind, advice.mission_kind)} "
                                             f"{advice.target_label}".rstrip())
            self._mission_said = mission
        said = (advice.action, advice.mission_kind, advice.target_label)
        if advice.step % self.advice_every == 0 or said != self._advice_said:
            mean = advice.mean
            link.statustext(MAV_SEVERITY_INFO, advice_text(advice, None if mean is None else (mean[0], mean[1])))
            self._advice_said = said
        self.stats.advice_sent += 1

    # ----- parameters (params.py): published once, applied at the next step -----------------------
    def param_values(self) -> dict:
        o = self.options
        return {"SM2P_BUDGET": float(o.budget_s or 0.0) if o.budget_episodes is None else 0.0,
                "SM2P_EPISODES": float(o.budget_episodes or 0), "SM2P_PARTICLES": float(o.belief.num_particles),
                "SM2P_REGION": float(REGIONS.index(o.region_mode)), "SM2P_DEV_MODEL": float(o.belief.deviation_prob),
                "SM2P_SOLVER": float(SOLVERS.index(o.mission_solver)), "SM2P_GUIDE": float(GUIDES.index(o.guide_kind)),
                "SM2P_ADV_RATE": float(self.advice_every), "SM2P_VERBOSE": float(getattr(self.link, "verbosity",
                                                                                          MAV_SEVERITY_INFO))}

    def check_param(self, name: str, value: float) -> str | None:
        """The companion's own rules for a parameter value (the range is params.py's)."""
        if name == "SM2P_GUIDE" and GUIDES[int(value)] == "roadmap" and self.options.roadmap is None:
            return "SM2P_GUIDE: no roadmap loaded (start with --guide roadmap)"
        return None

    def _apply_params(self) -> bool:
        """The parameters set since the last step; True when the tree must be rebuilt."""
        params = getattr(self.link, "params", None)
        changes = params.take() if params is not None else {}
        if not changes:
            return False
        o = self.options
        belief, rebuild, reset = o.belief, False, False
        kw = {}
        for name, v in changes.items():
            if name == "SM2P_BUDGET" and v > 0:
                kw.update(budget_s=float(v), budget_episodes=None)
            elif name == "SM2P_EPISODES" and v > 0:
                kw.update(budget_episodes=int(v))
            elif name == "SM2P_PARTICLES":
                belief = replace(belief, num_particles=int(v))
                reset = True
            elif name == "SM2P_DEV_MODEL":
                belief = replace(belief, deviation_prob=float(v))
            elif name == "SM2P_REGION":
                kw["region_mode"] = REGIONS[int(v)]
                rebuild = True
            elif name == "SM2P_SOLVER":
                kw["mission_solver"] = SOLVERS[int(v)]
                rebuild = True
            elif name == "SM2P_GUIDE":
                kw["guide_kind"] = GUIDES[int(v)]
                rebuild = True
            elif name == "SM2P_ADV_RATE":
                self.advice_every = int(v)
            elif name == "SM2P_VERBOSE":
                self.link.verbosity = int(v)
        self.options = replace(o, belief=belief, **kw)
        config = getattr(self.link, "config", None)
        if kw.get("budget_s") and config is not None:
            # The loop blocks a budget (twice on a fresh tree): the heartbeat's stall limit follows.
            self.link.config = replace(config, stall_s=max(config.stall_s, 3.0 * kw["budget_s"] + 5.0))
        if self.belief is not None:
            self.belief.config = replace(self.belief.config, deviation_prob=belief.deviation_prob,
                                         num_particles=belief.num_particles)
            if self.belief.particles.shape[0] != belief.num_particles:
                self._resample_belief(belief.num_particles)
        if self.agent is not None:
            self.agent.options = self.options
            if rebuild:
                self._rebuild_agent()
            elif reset:
                self.agent.reset_planner()
        settings = ", ".join(f"{k[5:]}={v:g}" for k, v in changes.items())
        self.link.statustext(MAV_SEVERITY_NOTICE, "SM2P: set " + settings)
        self.stats.param_changes.append({"changes": {k: float(v) for k, v in changes.items()}})
        return rebuild

    def _resample_belief(self, n: int) -> None:
        """The belief with n particles: drawn from the current ones by weight (then equally weighted)."""
        b = self.belief
        w = np.exp(b.log_weights - np.max(b.log_weights))
        w /= w.sum()
        idx = self.belief_rng.choice(b.particles.shape[0], size=n, p=w)
        b.particles = np.ascontiguousarray(b.particles[idx])
        b.log_weights = np.zeros(n)

    def _warn(self, text: str, severity: int = MAV_SEVERITY_WARNING) -> None:
        """A STATUSTEXT warning, the same text at most every 10 s (a bad stream repeats itself at 1 Hz);
        every occurrence still counts where it is counted. The copilot's clock: the log's in a replay, so
        a replay warns as the recorded run did."""
        now = self.clock()
        if now - self._warned.get(text, -math.inf) < 10.0:
            return
        self._warned[text] = now
        self.stats.warnings.append(text)
        self.link.statustext(severity, f"SM2P: {text}")

    # ----- the record -------------------------------------------------------------------------
    def summary(self) -> dict:
        s = self.stats
        mean = (lambda xs: round(float(np.mean(xs)), 3) if xs else None)
        o = self.options
        return {"config": {"seed": self.config.seed, "budget_s": o.budget_s, "episodes": o.budget_episodes,
                           "particles": o.belief.num_particles, "lockstep": self.config.lockstep,
                           "region": o.region_mode, "deviation_model": o.belief.deviation_prob,
                           "guide": o.guide_kind, "mission_solver": o.mission_solver, "advice_every": self.advice_every},
                "param_changes": s.param_changes,
                "advice_sent": s.advice_sent, "steps_observed": s.steps_observed, "gaps": s.gaps, "faults": s.faults,
                "replans": s.replans, "takeoffs": s.takeoffs, "reboots": s.reboots,
                "outside_map_steps": s.outside_map_steps, "fallback_errors": s.fallback_errors, "pickups": s.pickups,
                "repairs": s.repairs,
                "mean_planning_ms": mean(s.planning_ms), "mean_episodes_per_step": mean(s.episodes),
                "mean_belief_update_ms": mean(s.update_ms), "telemetry_rejected": dict(self.observer.state.rejected),
                "decision_ms": {str(k): v for k, v in s.decision_ms.items()},
                "interval_results": {str(k): v for k, v in self.link.interval_results.items()},
                "autopilot": list(self.link.autopilot) if self.link.autopilot else None,
                "victims": [v.name for v in self.world.victims], "zones": sorted(self.zone_keys.values()),
                **self._mission_report(),
                "link": self.link.statistics(), "warnings": s.warnings[-20:], "link_events": self.link.events[-50:],
                **({"fault_injection": self.config.worker_faults.report()} if self.config.worker_faults else {})}

    def _mission_report(self) -> dict:
        o = self.options
        guide = self.agent.guide if self.agent is not None else None
        roadmap = o.guide_kind == "roadmap"
        return {"guide": o.guide_kind, "roadmap": o.roadmap_label if roadmap else None,
                "roadmap_seed": int(o.roadmap.config.seed) if roadmap and o.roadmap is not None else None,
                "mission_solver": o.mission_solver if roadmap else None, "region": o.region_mode,
                "policy_versions": int(getattr(guide, "policy_version", 0)), "victim_chosen": self.victim_chosen,
                "approach_steps": self.approach.steps}

    # A lockstep flight steps every few ms and the summary grows with the steps (decision_ms): written
    # after every step it cost 3 ms a step. At most once a second then, always at the end and after a
    # fault; a real-time flight (a step every 5 s) still writes it every step.
    SUMMARY_EVERY_S = 1.0

    def write_summary(self, force: bool = False) -> None:
        path = self.config.summary_path
        if path is None:
            return
        now = time.monotonic()
        if not force and now - self._summary_written < self.SUMMARY_EVERY_S:
            return
        self._summary_written = now
        tmp = Path(str(path) + ".tmp")
        tmp.write_text(json.dumps(self.summary(), indent=1) + "\n")
        tmp.replace(path)
