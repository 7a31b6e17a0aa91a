"""The real mission guide: the SSP's policy over the SPARS roadmap (planners.ssp, planners.roadmap).

Regions are the roadmap's Voronoi regions (3-D nearest vertex). Per step the mission state is the
belief's region (max-mass or mean-state, `region_mode`), its mean fuel and ceiling, and the mission
status (at capacity, attempted victims); the SSP's action there picks the POMDP. The rollout table
is the policy tabulated over every vertex for that fuel, ceiling and status:

  move(v, v')  -> steer to v' (the next region's vertex)
  pick-up_i    -> steer to victim i's landing-zone touchdown point and land (landing sites)
  give-up/goal -> steer to the hospital
  ctg_steps[v] =  the policy's expected cost from v (seconds) / the step duration

Events use the SSP's incremental replanning (planners.ssp.replan.MissionPlanner): a no-fly zone
removes every roadmap edge it cuts (`edge_pairs_crossing_zones`), a reported victim is added, a
ceiling report replans from the reported ceiling.
"""
from __future__ import annotations

import numpy as np

from planners.heli.config import HeliPOMDPConfig, SteeringParams
from planners.heli.guide import GuideTable, MissionAction
from planners.heli.straight_line import goal_entry_top, pickup_leg
from scenarios.helicopter import CEILING, FUEL


class RoadmapGuide:
    def __init__(self, world, roadmap, status, *, pomdp: HeliPOMDPConfig | None = None,
                 steering: SteeringParams | None = None, region_mode: str = "mass", solver: str = "sweep",
                 budget_s: float = 10.0, deliver_agl_m: float = 300.0) -> None:
        from planners.roadmap.mission import mission_graph, mission_spec
        from planners.roadmap.regions import VoronoiRegions
        from planners.ssp.replan import MissionPlanner

        if region_mode not in ("mass", "mean"):
            raise ValueError(f"region mode must be 'mass' or 'mean', got {region_mode!r}")
        self.world, self.roadmap, self.status = world, roadmap, status
        self.pomdp = pomdp or HeliPOMDPConfig()
        self.steering = steering or SteeringParams()
        self.region_mode, self.budget_s = region_mode, budget_s
        self.regions = VoronoiRegions(roadmap.positions)
        self.positions = np.asarray(roadmap.positions, dtype=np.float64)
        h = world.hospital
        self.hospital_target = np.array([h.north, h.east, h.elevation + deliver_agl_m])
        victims = [world.victims[i] for i in sorted(status.known)]
        self.planner = MissionPlanner(mission_graph(roadmap), mission_spec(roadmap, world, victims=victims),
                                      solver=solver)
        self._legs = {i: pickup_leg(world, i, world.start_state[:3], self.steering) for i in range(len(world.victims))}
        self._index_of = {v.name: i for i, v in enumerate(world.victims)}
        self.planner.plan(self.mission_state(world.start_state[None, :]), budget_s)

    # ----- the mission state of a belief -------------------------------------------------------
    def region(self, particles: np.ndarray) -> int:
        if self.region_mode == "mean":
            return self.regions.mean_state_region(particles)
        return self.regions.max_mass_region(particles)

    def mission_state(self, particles: np.ndarray):
        from planners.ssp.model import MissionState

        st = self.status
        return MissionState(vertex=self.region(particles), fuel_kg=float(np.mean(particles[:, FUEL])),
                            ceiling_m=float(np.mean(particles[:, CEILING])),
                            at_capacity=len(st.on_board) >= st.capacity,
                            attempted=frozenset(self.world.victims[i].name for i in st.attempted))

    # ----- MissionGuide ------------------------------------------------------------------------
    def mission_action(self, particles: np.ndarray) -> MissionAction:
        state = self.mission_state(particles)
        advice = self.planner.advise(state, self.budget_s)
        detail = {"ssp": advice.kind, "expected_cost_s": advice.expected_cost_s,
                  "fuel_kg": state.fuel_kg, "ceiling_m": state.ceiling_m}
        if advice.kind == "pick-up":
            victim = self._index_of[advice.victim_id]
            leg = self._legs[victim]
            return MissionAction("pickup", tuple(leg.points[-1]), victim, state.vertex, leg.zone_id, detail)
        kind = "deliver" if self.status.goal_conditions else "move"
        if advice.kind == "move":
            return MissionAction(kind, tuple(self.positions[advice.target_vertex]), None, state.vertex, -1,
                                 {**detail, "target_vertex": advice.target_vertex})
        return MissionAction("deliver", tuple(self.hospital_target), None, state.vertex, -1, detail)

    def table(self, action: MissionAction) -> GuideTable:
        problem, policy = self.planner.problem, self.planner.policy
        from planners.ssp.model import MissionState

        fuel = float(action.detail.get("fuel_kg", self.world.start_state[FUEL]))
        ceiling = float(action.detail.get("ceiling_m", self.world.start_state[CEILING]))
        st = self.status
        probe = MissionState(0, fuel, ceiling, len(st.on_board) >= st.capacity,
                             frozenset(self.world.victims[i].name for i in st.attempted))
        level, cidx, _, flags = (int(x) for x in problem.components(problem.encode(probe)))
        v = np.arange(problem.n_vertices)
        sids = np.ravel_multi_index((np.full_like(v, level), np.full_like(v, cidx), v, np.full_like(v, flags)),
                                    problem.shape)
        acts = policy.action[sids]
        values = policy.value[sids]
        targets = np.repeat(self.hospital_target[None, :], v.shape[0], axis=0)
        landing = np.zeros(v.shape[0], dtype=bool)
        moves = (acts >= 0) & (acts < problem.n_moves)
        targets[moves] = self.positions[problem.edge_target[acts[moves]]]
        picks = (acts >= problem.n_moves) & (acts < problem.giveup_action)
        zone_id, capture = -1, 30.0
        for k in np.flatnonzero(picks):
            victim = self._index_of[problem.spec.victims[acts[k] - problem.n_moves].victim_id]
            leg = self._legs[victim]
            targets[k] = leg.points[-1]
            landing[k] = True
            if action.kind == "pickup" and victim == action.victim:
                zone_id, capture = leg.zone_id, leg.capture_m
        if action.kind == "pickup":
            leg = self._legs[action.victim]
            targets[:] = leg.points[-1]
            landing[:] = True
            zone_id, capture = leg.zone_id, leg.capture_m
        finite = np.isfinite(values)
        worst = float(values[finite].max()) if finite.any() else 0.0
        ctg = np.where(finite, values, worst) / self.world.model.vehicle.dt_s
        rewards = self.pomdp.rewards
        final = rewards.goal if action.kind == "deliver" else rewards.land_success
        # The SSP's values already climb and descend along the (3-D) roadmap; the goal sphere's entry
        # height still bounds a deliver leg flown above the vertices.
        top = goal_entry_top(self.world, self.pomdp) if action.kind == "deliver" else np.inf
        return GuideTable(self.positions, targets, landing, np.maximum(ctg, 0.0), metric_3d=True,
                          final_reward=final, landing_zone_id=zone_id, capture_m=capture, final_top_m=top)

    def target_for(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.table(self.mission_action(states)).target_for(states)

    def leg_path(self, action: MissionAction, position: np.ndarray) -> np.ndarray:
        """The current move: from the region's vertex to the target (scenario 2 blocks it)."""
        return np.array([self.positions[action.region, :2], np.asarray(action.target)[:2]])

    def on_zones(self, zones: list, particles: np.ndarray) -> None:
        from planners.roadmap.regions import edge_pairs_crossing_zones

        pairs = edge_pairs_crossing_zones(self.roadmap, zones, margin_m=self.world.model.vehicle.radius_m)
        self.planner.remove_edges(pairs, self.mission_state(particles), self.budget_s)

    def on_victim(self, victim: int, particles: np.ndarray) -> None:
        from planners.roadmap.mission import mission_victim

        self.planner.add_victim(mission_victim(self.roadmap, self.world, self.world.victims[victim]),
                                self.mission_state(particles), self.budget_s)

    def on_pickup(self, victim: int, particles: np.ndarray) -> None:
        self.planner.advise(self.mission_state(particles), self.budget_s)

    def on_ceiling(self, ceiling_m: float, particles: np.ndarray) -> None:
        self.planner.report_ceiling(ceiling_m, self.mission_state(particles), self.budget_s)


def load_roadmap(world, path, flag: str = "--roadmap"):
    """A saved roadmap (`sm2p roadmap build`), checked to be of this world's free space; UserError
    naming `flag` when the file is not one, or was built for another world."""
    from planners.roadmap.roadmap import Roadmap
    from planners.roadmap.space import FreeSpace
    from scenarios.errors import UserError

    try:
        peek = Roadmap.load(path)
        c = peek.config
        space = FreeSpace.for_world(world, c.ceiling_m, c.clearance_m, c.motion_step_m)
        return Roadmap.load(path, expect=space.fingerprint())
    except UserError as exc:
        raise UserError(f"{flag} {exc}") from None
