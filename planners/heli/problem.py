"""The navigation and landing POMDPs of SPEC section 4 over the shared helicopter model and world.

One class serves both: `HeliPOMDP(world, table, landing_zone_id=None)` is the navigation problem
(actions: the six of eq. 2), with a landing zone id it is the landing problem (the six plus `land`).
It implements `planners.pomdp.GenerativePOMDP` (batched, compiled `step`) and the optional hooks
ABT uses: `heuristic_value` (the fused, compiled mission-guided rollout), `rollout_policy`,
`is_state_affected` (model repair after a no-fly zone appears) and `observation_likelihood`.

Rewards (paper): +10,000 entering the goal area (only when `goal_active`: the mission's goal
conditions hold), -50,000 and terminal on collision with terrain, an obstacle or an active no-fly
zone, -10 per step, -10 per step ending above the cloud ceiling (state column CEILING). Land:
terminal, +10,000 over the TARGET zone with height above terrain <= 75 m and speed < 10 m/s, else
-50,000. An empty tank ends the episode like a crash (not in the paper; SPEC section 8 fails it).

Local map: a square (config.local_map_m) centred on the belief's mean, moved by `recentre` every
step. A state leaving it ends the episode with the guide's value-to-go of that state: the map bounds
what one planning step considers; the landing problem has no exit (see `_make_q`). The world's
terrain, obstacles and zones are global arrays read in place (inside the map they are the map), so
refreshing the map is moving the square and re-reading the live zone set (`refresh_zones`, also done automatically when `world.zones.version` changes).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planners.abt.observation_index import LINEAR_LOOKUP_MAX, tree_nodes
from planners.heli.config import HeliPOMDPConfig, SteeringParams
from planners.heli.descent import ActionStats, Grouping, Scratch, StepModel, descend_kernel
from planners.heli.deviation_shield import manoeuvre_risks
from planners.heli.guide import GuideTable
from planners.heli.kernels import (OUTCOME_NAMES, STEP_PARAMS_DTYPE, hit_codes, policy_kernel, rollout_kernel,
                                   shield_refusals, step_kernel)
from planners.pomdp.problem import StepResult
from scenarios.helicopter import ALT, NAVIGATION_ACTIONS, OBS_DIM, STATE_DIM, Action
from scenarios.no_fly import NoFlyZone, ZoneSet

EMPTY_LOCATOR = (0.0, 0.0, 1.0, 1, 1, np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int32),
                 np.zeros((0, 3, 2)))


@dataclass(frozen=True)
class ZoneChange:
    """A model change for ABT's repair: these no-fly zones appeared (apply_change(change))."""

    zones: tuple[NoFlyZone, ...]
    margin_m: float = 0.0   # states this close to a new zone count as affected too


def world_arrays(world) -> tuple:
    """The W tuple of kernels.py: terrain raster, obstacle grid, active no-fly zones (packed now)."""
    r = world.terrain.raster
    o = world.obstacles
    circ, verts, offs, lims, boxes = world.zones.packed()
    return (np.ascontiguousarray(r.z, dtype=np.float64), float(r.n0), float(r.e0), float(r.cell),
            np.ascontiguousarray(o.packed, dtype=np.float64), np.ascontiguousarray(o.grid_origin, dtype=np.float64),
            float(o.grid_cell), int(o.grid_shape[0]), int(o.grid_shape[1]),
            np.ascontiguousarray(o.cell_start, dtype=np.int64), np.ascontiguousarray(o.cell_items, dtype=np.int64),
            np.ascontiguousarray(circ, dtype=np.float64), np.ascontiguousarray(verts, dtype=np.float64),
            np.ascontiguousarray(offs, dtype=np.int64), np.ascontiguousarray(lims, dtype=np.float64),
            np.ascontiguousarray(boxes, dtype=np.float64))


def locator_arrays(world, zone_id: int | None) -> tuple:
    """The L tuple of kernels.py for one landing zone (EMPTY_LOCATOR for None)."""
    if zone_id is None or zone_id < 0:
        return EMPTY_LOCATOR
    a = world.landing_zones.locator(int(zone_id)).arrays
    return (float(a.x0), float(a.y0), float(a.cell), int(a.nx), int(a.ny),
            np.ascontiguousarray(a.cell_start, dtype=np.int64), np.ascontiguousarray(a.cell_triangles, dtype=np.int32),
            np.ascontiguousarray(a.tri_xy, dtype=np.float64))


def guide_arrays(table: GuideTable) -> tuple:
    return (table.sites, table.targets, table.landing, table.ctg_steps)


def _writable_record(record: np.void) -> np.void:
    """A copy of a structured record that takes writes (a view into a one-element array)."""
    holder = np.zeros(1, record.dtype)
    holder[0] = record
    return holder[0]


class HeliPOMDP:
    state_dim = STATE_DIM
    observation_dim = OBS_DIM
    observation_is_discrete = False
    observation_threshold = 1.0

    def __init__(self, world, table: GuideTable, *, landing_zone_id: int | None = None, goal_active: bool = False,
                 config: HeliPOMDPConfig | None = None, steering: SteeringParams | None = None,
                 local_centre: tuple[float, float] | None = None, rollout_seed: int | np.random.SeedSequence = 0,
                 rollout_depth: int | None = None) -> None:
        self.world = world
        self.config = config or HeliPOMDPConfig()
        self.steering = steering or SteeringParams()
        self.model = world.model
        self.landing = landing_zone_id is not None
        self.landing_zone_id = int(landing_zone_id) if self.landing else -1
        self.goal_active = bool(goal_active) and not self.landing
        ids = list(NAVIGATION_ACTIONS) + ([Action.LAND] if self.landing else [])
        self.action_ids = np.array([int(a) for a in ids], dtype=np.int64)
        self._index_of = {int(a): i for i, a in enumerate(ids)}
        # What ABT samples: the six manoeuvres. `land` is terminal, so its value at a belief is exact
        # from the particles (`land_value`) and the planner compares it with the manoeuvres' Q-hat;
        # sampled inside the tree, every expansion of it would return -50,000 (1 in 7 episodes) and
        # drown the differences between the manoeuvres (see README). `step` accepts index 6 = land.
        self.num_actions = len(NAVIGATION_ACTIONS)
        self.land_index = self._index_of[int(Action.LAND)] if self.landing else -1
        self.discount = self.config.discount
        self.observation_scale = self.model.noise.observation_sigmas() * self.config.observation_scale_sigmas
        default_depth = self.config.landing_rollout_depth if self.landing else self.config.rollout_depth
        self.rollout_depth = default_depth if rollout_depth is None else int(rollout_depth)
        self._rates = self.model.vehicle.rates()
        self._ctrl_sigma = self.model.noise.control_sigmas()
        self._obs_sigma = self.model.noise.observation_sigmas()
        self._P = self.steering.packed(self.model.vehicle, deviating=self.config.pilot_deviation_prob > 0.0)
        self._L = locator_arrays(world, self.landing_zone_id if self.landing else None)
        self._rollout_rng = np.random.default_rng(rollout_seed)
        self.rollout_steps = 0       # model steps simulated inside heuristic_value (ABT does not see them)
        self.rollout_calls = 0
        self.set_table(table)
        self._Q = self._make_q()
        start = world.start_state if local_centre is None else local_centre
        self.recentre(float(start[0]), float(start[1]))
        self.refresh_zones()

    def __setstate__(self, state: dict) -> None:
        # An unpickled np.void is a detached scalar: writes into it are silently lost, so a copy of the
        # problem sent to another process could not recentre its map or take a new table. Each record
        # is made a view of its own one-element array again, as _make_q and SteeringParams.packed make it.
        self.__dict__.update({k: _writable_record(v) if isinstance(v, np.void) else v for k, v in state.items()})

    # ----- configuration that changes while flying ------------------------------------------
    def _make_q(self) -> np.void:
        c, rw, v = self.config, self.config.rewards, self.model.vehicle
        q = np.zeros(1, STEP_PARAMS_DTYPE)[0]
        q["gamma"] = c.discount
        q["step"] = rw.step
        q["ceiling"] = rw.above_ceiling
        q["collision"] = rw.collision
        q["goal"] = rw.goal
        q["land_ok"] = rw.land_success
        q["land_fail"] = rw.land_failure
        q["fuel_out"] = rw.fuel_out
        h = self.world.hospital
        q["goal_n"], q["goal_e"], q["goal_h"] = h.north, h.east, h.elevation
        q["goal_r"] = c.goal_radius_m
        q["goal_on"] = 1.0 if self.goal_active else 0.0
        q["land_agl"] = c.land_max_agl_m
        q["land_speed"] = c.land_max_speed_mps
        # The landing problem starts within the pick-up radius of its touchdown point, inside the map:
        # leaving the map there only moves away from the objective, and an exit valued by the
        # (optimistic) cost-to-go would look better than a slow real landing. So it has no exit.
        q["map_half"] = np.inf if self.landing else 0.5 * c.local_map_m
        # For the same reason a landing rollout that has not landed when its depth runs out gets no
        # value-to-go: the guide's cost-to-go assumes a quick landing, which on a small zone takes
        # the controller tens of steps; the rollouts themselves must show the landing.
        q["tail"] = 0.0 if self.landing else 1.0
        q["final_reward"] = self.table.final_reward
        q["final_top"] = self.table.final_top_m
        q["capture"] = self.table.capture_m
        q["can_land"] = 1.0 if self.landing else 0.0
        q["metric_3d"] = 1.0 if self.table.metric_3d else 0.0
        q["radius"] = v.radius_m
        q["cruise"] = self.steering.cruise_speed_mps
        q["climb"] = v.climb_rate
        q["dt"] = v.dt_s
        q["vmax"] = v.v_max
        q["fuel_burn"] = v.fuel_per_step_kg
        q["turn_step"] = self.turn_step_rad
        q["pilot_dev"] = c.pilot_deviation_prob
        return q

    def set_table(self, table: GuideTable) -> None:
        """Use a new guide table (the mission policy changed): affects rollouts and value-to-go."""
        if self.landing and table.landing_zone_id not in (-1, self.landing_zone_id):
            raise ValueError(f"guide table targets landing zone {table.landing_zone_id}, problem lands on "
                             f"{self.landing_zone_id}")
        self.table = table
        self._G = guide_arrays(table)
        if hasattr(self, "_Q"):
            self._Q["final_reward"] = table.final_reward
            self._Q["final_top"] = table.final_top_m
            self._Q["capture"] = table.capture_m
            self._Q["metric_3d"] = 1.0 if table.metric_3d else 0.0

    def recentre(self, north: float, east: float) -> None:
        """Move the local map to be centred on (north, east) (every step: the belief's mean)."""
        self._Q["map_n"] = north
        self._Q["map_e"] = east

    @property
    def local_centre(self) -> tuple[float, float]:
        return float(self._Q["map_n"]), float(self._Q["map_e"])

    def refresh_zones(self) -> None:
        """Re-read the live no-fly zone set (after a zone appeared or was removed)."""
        self._W = world_arrays(self.world)
        self._zones_version = self.world.zones.version

    def _check_zones(self) -> None:
        if self.world.zones.version != self._zones_version:
            self.refresh_zones()

    # ----- the generative model --------------------------------------------------------------
    def action_index(self, action: int | Action) -> int:
        """ABT index of an Action (raises KeyError for an action this problem does not have)."""
        return self._index_of[int(action)]

    def action_of(self, index: int) -> Action:
        return Action(int(self.action_ids[int(index)]))

    def sample_initial_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """The start state with the sensor's position/heading noise (a belief after one fix)."""
        s = np.repeat(self.world.start_state[None, :], n, axis=0)
        s[:, :4] += rng.standard_normal((n, 4)) * self._obs_sigma
        return s

    def step(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> StepResult:
        nxt, obs, rew, term, _ = self.step_with_outcome(states, actions, rng)
        return StepResult(nxt, obs, rew, term)

    def step_with_outcome(self, states, actions, rng, pilot: bool = True):
        """step() plus the outcome code of each row (kernels.OUT_*). pilot=False: the actions as
        chosen, whatever the model's pilot deviation rate."""
        if self.world.zones.version != self._zones_version:
            self.refresh_zones()
        if states.dtype != np.float64 or not states.flags.c_contiguous:
            states = np.ascontiguousarray(states, dtype=np.float64)
        m = states.shape[0]
        acts = actions
        if not (isinstance(acts, np.ndarray) and acts.dtype == np.int64 and acts.shape == (m,)):
            acts = np.ascontiguousarray(np.broadcast_to(np.asarray(actions, dtype=np.int64), (m,)))
        nxt = np.empty_like(states)
        obs = np.empty((m, OBS_DIM))
        rew = np.empty(m)
        term = np.empty(m, dtype=np.bool_)
        outcome = np.empty(m, dtype=np.int64)
        q = self._Q
        if not pilot and q["pilot_dev"] > 0.0:
            q = q.copy()
            q["pilot_dev"] = 0.0
        step_kernel(states, acts, self.action_ids, self._rates, self._ctrl_sigma, self._obs_sigma, rng, q,
                    self._W, self._L, self._G, nxt, obs, rew, term, outcome)
        return nxt, obs, rew, term, outcome

    # ----- hooks -------------------------------------------------------------------------------
    def fused_descent(self, states, tree, index, config, first_action, rng):
        """ABT's tree descent of one batch in one compiled call (planners/heli/descent.py)."""
        self._check_zones()
        m, depth_cap = states.shape[0], config.max_depth
        index.reserve(tree, m * depth_cap)  # at most one new node per step
        st = np.empty((m, depth_cap + 1, STATE_DIM))
        nd = np.empty((m, depth_cap + 1), dtype=np.int64)
        ac = np.empty((m, depth_cap + 1), dtype=np.int64)
        rw = np.empty((m, depth_cap + 1))
        te = np.empty((m, depth_cap + 1), dtype=np.bool_)
        lengths = np.empty(m, dtype=np.int64)
        leaf = np.empty(m, dtype=np.bool_)
        stats = ActionStats(tree.q_sum, tree.q_count, tree.pending)
        grouping = Grouping(index.scale, index.threshold, index.offsets, LINEAR_LOOKUP_MAX, index.kernel_arrays())
        model = StepModel(self.action_ids, self._rates, self._ctrl_sigma, self._obs_sigma, self._Q, self._W,
                          self._L, self._G)
        size, slots, steps = descend_kernel(
            np.ascontiguousarray(states, dtype=np.float64), tree.root, first_action, depth_cap, config.exploration,
            stats, tree_nodes(tree), tree.size, grouping, model, rng, Scratch(st, nd, ac, rw, te, lengths, leaf))
        tree.size = int(size)
        index.note_slots_used(slots)
        return (st, nd, ac, rw, te, lengths, leaf), int(steps)

    def heuristic_value(self, states: np.ndarray) -> np.ndarray:
        """Leaf value: one mission-guided rollout per state (compiled, noisy model, own generator),
        `rollout_depth` steps then the guide's value-to-go."""
        values, _ = self.rollouts(states, self._rollout_rng)
        return values

    def rollouts(self, states: np.ndarray, rng: np.random.Generator, depth: int | None = None):
        """(values [N], outcome codes [N]) of rollouts from `states`; counts the steps simulated."""
        self._check_zones()
        states = np.ascontiguousarray(states, dtype=np.float64)
        values = np.empty(states.shape[0])
        outcome = np.empty(states.shape[0], dtype=np.int64)
        steps = rollout_kernel(states, self.rollout_depth if depth is None else int(depth), self._rates,
                               self._ctrl_sigma, rng, self._Q, self._W, self._L, self._G, self._P, values, outcome)
        self.rollout_steps += int(steps)
        self.rollout_calls += 1
        return values, outcome

    def controller_actions(self, states: np.ndarray) -> np.ndarray:
        """The steering controller's Action values for each state (deterministic)."""
        states = np.ascontiguousarray(states, dtype=np.float64)
        out = np.empty(states.shape[0], dtype=np.int64)
        policy_kernel(states, self._Q, self._W, self._L, self._G, self._P, out)
        return out

    def has_active_zones(self) -> bool:
        self._check_zones()
        circ, offs = self._W[11], self._W[13]
        return circ.shape[0] + offs.shape[0] - 1 > 0

    def manoeuvre_risks(self, states: np.ndarray, weights: np.ndarray, margin_m: float) -> np.ndarray:
        """deviation_shield.manoeuvre_risks [6, by Action value] under this model's pilot, a hit being
        a terrain clearance below the collision sphere + `margin_m`."""
        z, n0, e0, cell = self._W[:4]
        v = self.model.vehicle
        return manoeuvre_risks(states, weights, self._rates, v.dt_s, v.v_max, self.config.pilot_deviation_prob,
                               (z, n0, e0, cell), v.radius_m + margin_m)

    def shield_refused(self, states: np.ndarray, index: int) -> np.ndarray:
        """Per state, whether the no-fly-zone shield of the rollouts (steering.zone_shield) refuses
        the action of ABT index `index` there (land and decelerate: never)."""
        self._check_zones()
        states = np.ascontiguousarray(states, dtype=np.float64)
        out = np.zeros(states.shape[0], dtype=np.bool_)
        shield_refusals(states, int(self.action_ids[index]), self._W, self._P, out)
        return out

    def rollout_policy(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """ABT indices of the controller's actions (the generic rollout path and the first guess)."""
        return np.array([self._index_of[int(a)] for a in self.controller_actions(states)], dtype=np.int64)

    def is_state_affected(self, states: np.ndarray, change: ZoneChange) -> np.ndarray:
        """States that touch one of the new zones (within the collision radius plus the margin)."""
        zs = ZoneSet()
        for zone in change.zones:
            zs.add(zone, active=True)
        reach = self.model.vehicle.radius_m + change.margin_m
        return zs.clearance(np.ascontiguousarray(states[:, :3], dtype=np.float64), margin=reach) < reach

    def observation_likelihood(self, next_states: np.ndarray, actions: np.ndarray, observation: np.ndarray) -> np.ndarray:
        ll = self.model.log_likelihood(np.asarray(observation, dtype=np.float64),
                                       np.ascontiguousarray(next_states, dtype=np.float64))
        return np.exp(ll - ll.max()) if ll.size else ll

    def land_value(self, states: np.ndarray, weights: np.ndarray | None = None) -> float:
        """The value of a land the pilot flies from the belief given by `states` (and weights): land is
        terminal, so this is the expected immediate reward, exactly -- of the belief raised by
        `land_decision_margin_m` (HeliPOMDPConfig), a conservative value of the real one. A land the
        pilot may not fly is OnlinePlanner.best_action's business (it knows the manoeuvres' values)."""
        if not self.landing:
            raise ValueError("land_value: this is the navigation problem")
        states = np.array(states, dtype=np.float64)
        states[:, ALT] += self.config.land_decision_margin_m
        _, _, rew, _, _ = self.step_with_outcome(states, np.full(states.shape[0], self.land_index),
                                                 np.random.default_rng(0), pilot=False)  # land draws no noise
        w = np.full(states.shape[0], 1.0 / states.shape[0]) if weights is None else weights / np.sum(weights)
        return float(w @ rew)

    # ----- helpers -----------------------------------------------------------------------------
    def collision_codes(self, states: np.ndarray) -> np.ndarray:
        self._check_zones()
        return hit_codes(np.ascontiguousarray(states, dtype=np.float64), self._W, self.model.vehicle.radius_m)

    @property
    def turn_step_rad(self) -> float:
        v = self.model.vehicle
        return float(np.radians(v.turn_rate_deg) * v.dt_s)

    def value_to_go(self, states: np.ndarray) -> np.ndarray:
        """The guide's value of each state: its steps to go at -10 each, then the objective's reward."""
        c = self.config
        steps = self.table.steps_to_go(states, self.steering.cruise_speed_mps, self.model.vehicle.climb_rate,
                                       self.model.vehicle.dt_s, self.turn_step_rad)
        g = c.discount ** steps
        return c.rewards.step * (1.0 - g) / (1.0 - c.discount) + g * self.table.final_reward

    @staticmethod
    def outcome_name(code: int) -> str:
        return OUTCOME_NAMES[int(code)]
