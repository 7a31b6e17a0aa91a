"""The closed loop without MAVLink (`sm2p plan`): the trajectory planner suggests, the model simulates
the truth with noise, the scenario's events are played.

Per step t:
  1. events of step t: declared no-fly zones switch on, `block_current_leg` zones are placed across
     the current mission leg (scenario 2, t = 15), victims are announced (scenario 3, t = 20),
     cloud-ceiling reports change the ceiling. A zone is an ABT model change (`apply_change`: the
     affected episodes are repaired) and the guide re-plans around it; a new victim re-plans the guide.
  2. the mission action of the belief (its region) picks the POMDP: `pickup` -> landing, otherwise
     navigation (goal rewarded once the goal conditions hold). A new POMDP gets a new tree built from
     the filter's particles and one budget of planning before it acts.
  3. the action executes: the truth moves (eq. 2 with noise), collisions are checked exactly
     (`CollisionWorld.check_exact`, the SITL's truth), the sensor observes (eq. 3); meanwhile the
     planner propagates its belief and improves its tree (online.py).
  4. the observation is in: reweight/resample, root move, next action.

A run succeeds when the truth enters the goal area with the goal conditions met (SPEC section 8); it
fails on a collision (terrain, obstacle, active no-fly zone), a failed landing, an empty tank or the
scenario's step limit. The reported discounted reward is the sum of gamma^t r_t of the rewards the
POMDPs define (landing bonus included; `discounted_reward_no_landing` leaves it out, closer to the
paper's table, whose numbers suggest it was not counted).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from planners.abt import Budget
from planners.belief import BeliefConfig, SIRBelief
from planners.heli.config import HeliPOMDPConfig, SteeringParams
from planners.heli.guide import reflects_victims
from planners.heli.agent import MissionAgent, MissionStatus
from planners.heli.approach import ApproachClock
from planners.heli.online import OnlineConfig
from planners.heli.straight_line import StraightLineConfig
from scenarios.collision import Hit
from scenarios.errors import UserError
from scenarios.helicopter import CEILING, SPEED, Action
from scenarios.no_fly import NoFlyZone, ZoneSet
from scenarios.zone_placement import blocking_circle_centre


@dataclass(frozen=True)
class MissionOptions:
    budget_s: float | None = 1.0          # planning time per step (None: use budget_episodes)
    budget_episodes: int | None = None    # ... or a fixed number of episodes (reproducible)
    max_steps: int | None = None          # default: the scenario's
    pomdp: HeliPOMDPConfig = field(default_factory=HeliPOMDPConfig)
    steering: SteeringParams = field(default_factory=SteeringParams)
    guide: StraightLineConfig = field(default_factory=StraightLineConfig)
    belief: BeliefConfig = field(default_factory=lambda: BeliefConfig(num_particles=2000))
    online: OnlineConfig = field(default_factory=OnlineConfig)
    controller_only: bool = False         # baseline: fly the rollout controller on the belief mean
    # ... on the true state instead (with controller_only): perfect information, the bound of what
    # the controller can do; the mission planner still reads the belief.
    perfect_information: bool = False
    guide_kind: str = "roadmap"           # "roadmap" (the SSP over SPARS, the paper's) or "straight" (baseline)
    roadmap: object | None = None         # a planners.roadmap.Roadmap (None: the cache's graph of roadmap_seed)
    roadmap_seed: int = 0                 # the roadmap's seed when it comes from the cache (paper: seeds 0-9)
    roadmap_label: str | None = None      # where the roadmap came from (cache key or file), for the reports
    mission_solver: str = "sweep"         # the SSP solver: "sweep" (exact), "ssipp", "ssipp-hroc" (the paper's)
    # The mission planner replans in its own thread (the paper's layout) unless the runs must be
    # reproducible: with budget_episodes (or this flag) each event is replanned before the next step.
    synchronous_mission: bool = False
    # Trajectory -> mission feedback: a move whose route-following action's Q-hat says crash for this
    # many steps in a row is reported unflyable (its edge removed, the SSP replans); 0 switches it off.
    unflyable_steps: int = 3
    region_mode: str = "mass"             # the belief's mission region: "mass" or "mean" (paper)
    exact_collisions: bool = True         # truth by fcl/shapely (False: the compiled batch check)
    trace: bool = False                   # keep one record per step in MissionRun.trace

    def __post_init__(self) -> None:
        if self.perfect_information and not self.controller_only:
            raise ValueError("MissionOptions: perfect_information is a controller_only baseline (ABT plans on the belief)")

    def budget(self) -> Budget:
        if self.budget_episodes is not None:
            return Budget(episodes=self.budget_episodes)
        return Budget(seconds=self.budget_s)


@dataclass
class MissionResult:
    run: int
    seed: int
    success: bool
    outcome: str
    steps: int
    discounted_reward: float
    discounted_reward_no_landing: float
    picked_up: list[str]
    fuel_left_kg: float
    seconds: float
    planning_s_per_step: float
    episodes_per_step: float
    model_steps_per_s: float
    belief_update_ms: float
    root_move_ms: float
    events: list[str] = field(default_factory=list)
    guide: str = "roadmap"
    roadmap: str | None = None            # cache key or file of the roadmap (None: straight-line guide)
    roadmap_seed: int | None = None
    mission_solver: str | None = None
    region: str = "mass"
    policy_versions: int = 0              # mission policies published during the run (1: never replanned)
    victim_chosen: str | None = None      # the victim the mission policy headed for after the last announcement
    approach_steps: int | None = None     # steps from first within 500 m of the target touchdown point to touchdown

    def to_json(self) -> str:
        return json.dumps(asdict(self))


def reset_zones(world) -> None:
    """Fresh live zone set for a run: the declared zones active from step 0."""
    zs = ZoneSet()
    for spec in world.scenario.no_fly_zones:
        zs.add(world.declared_zones[spec.name], active=spec.active_from_step == 0)
    world.zones = zs
    world.collision.zones = zs


def place_blocking_zone(state: np.ndarray, radius: float, name: str, floor_m: float, ceiling_m: float,
                        dt_s: float) -> NoFlyZone:
    """A circle across the aircraft's track, by the rule mission control uses (scenarios.zone_placement)."""
    centre = blocking_circle_centre(float(state[0]), float(state[1]), float(state[3]), float(state[SPEED]), radius,
                                    dt_s)
    return NoFlyZone(name, floor_m, ceiling_m, centre=centre, radius=radius)


class MissionRun:
    """One mission of the closed loop (see the module docstring)."""

    def __init__(self, world, options: MissionOptions, seed: int, run: int = 0) -> None:
        self.world = world
        self.options = options
        self.seed = seed
        self.run = run
        ss = np.random.SeedSequence([seed, run])
        truth_ss, belief_ss, planner_ss, rollout_ss = ss.spawn(4)
        self.truth_rng = np.random.default_rng(truth_ss)
        self.belief_rng = np.random.default_rng(belief_ss)
        self.planner_rng = np.random.default_rng(planner_ss)
        reset_zones(world)
        s = world.scenario
        self.max_steps = options.max_steps or s.max_steps
        self.status = MissionStatus(capacity=1, known={i for i, v in enumerate(world.victims) if v.announced_step == 0})
        self.truth = world.start_state.copy()
        self.belief = SIRBelief.around(world.model, self.truth, options.belief, self.belief_rng)
        self.agent = MissionAgent(world, options, self.status, self.belief, self.planner_rng, rollout_ss)
        self.guide = self.agent.guide
        self.events: list[str] = []
        self.trace: list[dict] = []
        self.victim_chosen: int | None = None

    # ----- mission logic ------------------------------------------------------------------------
    def _events(self, t: int) -> tuple[list[NoFlyZone], bool]:
        """Play the scenario's events of step t; returns (new zones, mission changed)."""
        s, w = self.world.scenario, self.world
        zones: list[NoFlyZone] = []
        changed = False
        for spec in s.no_fly_zones:
            if spec.active_from_step == t and t > 0:
                w.zones.set_active(spec.name, True)
                zones.append(w.declared_zones[spec.name])
        for k, ev in enumerate(s.events):
            if ev.step != t:
                continue
            if ev.kind == "remove_mission_edge":
                changed |= self._remove_mission_edge(t)
                continue
            if ev.placement == "declared":
                w.zones.set_active(ev.zone, True)
                zones.append(w.declared_zones[ev.zone])
                continue
            zone = place_blocking_zone(self.truth, ev.radius_m, f"event-{k}-t{t}", ev.floor_m, ev.ceiling_m,
                                       w.model.vehicle.dt_s)
            w.zones.add(zone, active=True)
            zones.append(zone)
        for z in zones:
            c = z.centre if z.is_circle else np.mean(z.outline, axis=0)
            self.events.append(f"t={t}: no-fly zone {z.name} at ({c[0]:.0f}, {c[1]:.0f})")
        if zones:
            self.guide.on_zones(zones, self.belief.particles)
            changed = True
        for i, v in enumerate(w.victims):
            if v.announced_step == t and t > 0:
                self.status.known.add(i)
                self.guide.on_victim(i, self.belief.particles)
                changed = True
                self.events.append(f"t={t}: {v.name} announced")
        for report in s.weather.reports:
            if report.step == t:
                self.truth[CEILING] = report.ceiling_m
                self.belief.set_ceiling(report.ceiling_m)
                self.guide.on_ceiling(report.ceiling_m, self.belief.particles)
                changed = True
        return zones, changed

    def _remove_mission_edge(self, t: int) -> bool:
        """The paper's scenario 2: the edge from the belief's region to its move's target goes."""
        move = getattr(self.guide, "current_move", None)
        edge = move(self.belief.particles) if move is not None else None
        if edge is None:
            self.events.append(f"t={t}: remove_mission_edge: no current roadmap move (guide {self.options.guide_kind})")
            return False
        self.guide.remove_edges([edge], self.belief.particles)
        self.events.append(f"t={t}: mission edge {edge[0]}-{edge[1]} removed")
        return True

    # ----- the truth ----------------------------------------------------------------------------
    def _truth_step(self, action: Action, zone: int, t: int) -> tuple[np.ndarray, float, str]:
        """(next true state, reward, outcome) with the same reward rules as the POMDPs."""
        w, c, rw = self.world, self.options.pomdp, self.options.pomdp.rewards
        s = self.truth
        if action == Action.LAND:
            ground = float(w.terrain.surface(s[0], s[1]))
            over = zone >= 0 and bool(w.landing_zones.locator(zone).contains(s[0], s[1]))
            if over and s[2] - ground <= c.land_max_agl_m and s[SPEED] < c.land_max_speed_mps:
                return s.copy(), rw.land_success, "landed"
            # Why, for the campaign's record (the belief believed otherwise).
            self.events.append(f"t={t}: land failed: {s[2] - ground:.1f} m above the ground, {s[SPEED]:.1f} m/s, "
                               f"{'over' if over else 'not over'} the zone")
            return s.copy(), rw.land_failure, "land_failed"
        nxt = w.model.step(s[None, :], int(action), self.truth_rng)[0]
        r = rw.step + (rw.above_ceiling if nxt[2] > nxt[CEILING] else 0.0)
        if self.options.exact_collisions:
            hit, _ = w.collision.check_exact(nxt)
        else:
            hit = Hit(int(w.collision.check_batch(nxt[None, :])[0]))
        if hit != Hit.FREE:
            return nxt, r + rw.collision, {Hit.TERRAIN: "terrain", Hit.OBSTACLE: "obstacle",
                                           Hit.NO_FLY_ZONE: "no_fly_zone"}[hit]
        if nxt[5] <= 0:
            return nxt, r + rw.fuel_out, "fuel"
        h = w.hospital
        if self.status.goal_conditions and np.linalg.norm(nxt[:3] - [h.north, h.east, h.elevation]) <= c.goal_radius_m:
            return nxt, r + rw.goal, "goal"
        return nxt, r, "none"

    # ----- the loop -----------------------------------------------------------------------------
    def fly(self) -> MissionResult:
        o = self.options
        t_start = time.perf_counter()
        gamma = o.pomdp.discount
        disc, disc_nl, weight = 0.0, 0.0, 1.0
        outcome, t = "steps", 0
        planning_s, episodes, model_steps, upd_ms, move_ms, updates = 0.0, 0, 0, 0.0, 0.0, 0
        mission_action = None
        agent = self.agent
        approach = ApproachClock(self.world)
        last_announcement = max([v.announced_step for v in self.world.victims], default=0)
        chosen = False
        try:
            for t in range(self.max_steps):
                zones, changed = self._events(t) if t > 0 else ([], False)
                decision = agent.decide(changed, zones, truth=self.truth if o.perfect_information else None)
                mission_action, planner, env_action = decision.mission_action, decision.planner, decision.action
                if planner is not None:      # planned at decision time (a fresh or re-planned tree)
                    episodes += planner.decision_episodes
                    planning_s += planner.decision_s
                if t >= last_announcement and not chosen and reflects_victims(self.guide, mission_action):
                    # the first step whose policy knows the last announced victim (a threaded replan
                    # reaches the step after the announcement at the earliest)
                    self.victim_chosen, chosen = mission_action.victim, True
                approach.observe(t, self.truth, mission_action)
                if o.trace:
                    q, counts = planner.abt.action_values()
                    if planner.problem.landing:
                        q = np.append(q, getattr(planner, "last_land_value", np.nan))
                    mean = self.belief.mean()
                    self.trace.append({"t": t, "mission": mission_action.kind, "action": env_action.name,
                                       "truth": np.round(self.truth[:5], 1).tolist(),
                                       "mean": np.round(mean[:5], 1).tolist(),
                                       "q": np.round(q, 0).tolist(), "n": counts.tolist(),
                                       "agl": round(float(self.truth[2] - self.world.terrain.surface(*self.truth[:2])), 1)})
                agent.begin(decision)
                nxt, r, outcome = self._truth_step(env_action, mission_action.zone_id, t)
                if o.trace:
                    self.trace[-1].update(reward=r, outcome=outcome)
                disc += weight * r
                disc_nl += weight * (0.0 if outcome == "landed" else r)
                weight *= gamma
                if outcome == "landed":
                    victim = mission_action.victim
                    approach.touchdown(t)
                    self.events.append(f"t={t}: landed, {self.world.victims[victim].name} on board")
                    self.truth = nxt
                    agent.landed(victim)
                    outcome = "none"
                    continue
                if outcome != "none":
                    agent.abandon_step()
                    t += 1
                    break
                self.truth = nxt
                obs = self.world.model.observe(nxt[None, :], self.truth_rng)[0]
                timing = agent.observe(obs)
                if timing is None:
                    continue
                planning_s += timing.improve_s
                episodes += timing.episodes
                model_steps += timing.model_steps
                upd_ms += timing.update_ms
                move_ms += timing.root_move_ms
                updates += 1
            else:
                t = self.max_steps
                outcome = "steps"
        finally:
            agent.close()
        steps = t if outcome != "steps" else self.max_steps
        picked = [self.world.victims[v].name for v in sorted(self.status.on_board)]
        return MissionResult(
            run=self.run, seed=self.seed, success=outcome == "goal", outcome=outcome, steps=int(steps),
            discounted_reward=float(disc), discounted_reward_no_landing=float(disc_nl), picked_up=picked,
            fuel_left_kg=float(self.truth[5]), seconds=time.perf_counter() - t_start,
            planning_s_per_step=planning_s / max(updates, 1), episodes_per_step=episodes / max(updates, 1),
            model_steps_per_s=model_steps / planning_s if planning_s > 0 else 0.0,
            belief_update_ms=upd_ms / max(updates, 1), root_move_ms=move_ms / max(updates, 1),
            events=list(self.events) + self._guide_events(), **self._report_fields(approach))

    def _guide_events(self) -> list[str]:
        reads = getattr(self.guide, "route_reads", None)
        out = [f"route read from the policy: {reads}"] if reads else []
        if self.agent.shield_overrides:
            out.append(f"advice changed by the no-fly-zone shield: {self.agent.shield_overrides}")
        if self.agent.risk_overrides:
            out.append(f"advice changed by the deviation-risk rule: {self.agent.risk_overrides}")
        return out

    def _report_fields(self, approach: ApproachClock) -> dict:
        o, g = self.options, self.guide
        roadmap = o.guide_kind == "roadmap"
        chosen = self.victim_chosen
        return {"guide": o.guide_kind, "roadmap": getattr(g, "roadmap_label", None) if roadmap else None,
                "roadmap_seed": (int(g.roadmap.config.seed) if roadmap else None),
                "mission_solver": o.mission_solver if roadmap else None, "region": o.region_mode,
                "policy_versions": int(getattr(g, "policy_version", 0)),
                "victim_chosen": self.world.victims[chosen].name if chosen is not None else None,
                "approach_steps": approach.steps}


def summarize(results: list[MissionResult]) -> dict:
    n = len(results)
    ok = [r for r in results if r.success]
    outcomes: dict[str, int] = {}
    for r in results:
        outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
    mean = (lambda xs: float(np.mean(xs)) if xs else None)
    return {
        "runs": n,
        "success_rate": len(ok) / n if n else None,
        "mean_steps": mean([r.steps for r in results]),
        "mean_steps_success": mean([r.steps for r in ok]),
        "mean_discounted_reward": mean([r.discounted_reward for r in results]),
        "mean_discounted_reward_no_landing": mean([r.discounted_reward_no_landing for r in results]),
        "outcomes": outcomes,
        "mean_episodes_per_step": mean([r.episodes_per_step for r in results]),
        "mean_model_steps_per_s": mean([r.model_steps_per_s for r in results]),
        "mean_belief_update_ms": mean([r.belief_update_ms for r in results]),
        "mean_root_move_ms": mean([r.root_move_ms for r in results]),
        "victims_chosen": _counts(r.victim_chosen for r in results),
        "approach_steps_median": _percentile([r.approach_steps for r in results], 50),
        "approach_steps_p90": _percentile([r.approach_steps for r in results], 90),
        "mean_policy_versions": mean([r.policy_versions for r in results]),
    }


def _counts(values) -> dict:
    out: dict = {}
    for v in values:
        key = str(v)
        out[key] = out.get(key, 0) + 1
    return out


def _percentile(values, q: float) -> float | None:
    xs = [v for v in values if v is not None]
    return float(np.percentile(xs, q)) if xs else None


def check_options(options: MissionOptions) -> None:
    if options.budget_episodes is None and (options.budget_s is None or options.budget_s <= 0):
        raise UserError("--budget: the planning time per step must be > 0 seconds")
