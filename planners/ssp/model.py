"""The mission SSP of SPEC section 6 over an abstract roadmap.

The roadmap is handed over as a `MissionGraph` (vertex positions and an undirected edge list); the
mission as a `MissionSpec`. `MissionSSP` compiles both into flat arrays that every solver shares.

State encoding (one integer per state, row-major over the axes fuel, ceiling, vertex, flags):

    sid = ((fuel_level * n_ceilings + ceiling_index) * n_vertices + vertex) * n_flags + flags

`flags` is a bitmask: bit 0 = at-capacity, bit 1 + i = attempted for victim i (victims in spec
order). With no victim the flag axis has a single value (0) and the goal is just the hospital.
Flags sit on the fastest axis because the solvers' inner loops run over flag combinations.

Action encoding: ids [0, n_moves) are moves along the directed edge with that id (directed edges
sorted by source vertex, `edge_source`/`edge_target`), then one pick-up per victim
(`pickup_action(i)`), then the give-up action (`giveup_action`). -1 means "no action" (goal).

Fuel is discretised conservatively: the initial fuel is rounded DOWN to a level and every action's
consumption is rounded UP to whole levels, at least one. The planner therefore never believes it
has more fuel than it has, and the state graph is acyclic in fuel (every action drops >= 1 level),
which the exact sweep exploits. An action is applicable only if none of its outcomes would take the
fuel below level 0, so an empty tank leaves only the give-up action.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from planners.graph import UndirectedGraph
from scenarios.errors import UserError

CAPACITY_BIT = 1


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class MissionGraph(UndirectedGraph):
    """A roadmap as the SSP sees it: positions [V,3] (north, east, altitude in metres, altitude above
    mean sea level), undirected edges [E,2] of vertex indices, and their lengths [E] in metres."""

    positions: np.ndarray
    edges: np.ndarray
    lengths: np.ndarray

    def __post_init__(self) -> None:
        positions = np.array(self.positions, dtype=np.float64, copy=True)
        edges = np.array(self.edges, dtype=np.int64, copy=True).reshape(-1, 2)
        lengths = np.array(self.lengths, dtype=np.float64, copy=True).reshape(-1)
        if positions.ndim != 2 or positions.shape[1] != 3 or positions.shape[0] == 0:
            raise ValueError(f"MissionGraph.positions must have shape [V,3], got {positions.shape}")
        if lengths.shape[0] != edges.shape[0]:
            raise ValueError(f"MissionGraph: {edges.shape[0]} edges but {lengths.shape[0]} lengths")
        n = positions.shape[0]
        if edges.size and (edges.min() < 0 or edges.max() >= n):
            raise ValueError("MissionGraph.edges refers to a vertex outside [0, V)")
        if np.any(edges[:, 0] == edges[:, 1]):
            raise ValueError("MissionGraph.edges contains a self-loop")
        if np.any(~np.isfinite(lengths)) or np.any(lengths <= 0.0):
            raise ValueError("MissionGraph.lengths must be finite and > 0")
        keys = np.sort(edges, axis=1)
        if np.unique(keys, axis=0).shape[0] != keys.shape[0]:
            raise ValueError("MissionGraph.edges lists the same undirected edge twice")
        object.__setattr__(self, "positions", _readonly(positions))
        object.__setattr__(self, "edges", _readonly(edges))
        object.__setattr__(self, "lengths", _readonly(lengths))

    @property
    def altitudes(self) -> np.ndarray:
        return self.positions[:, 2]

    def edge_indices(self, pairs) -> np.ndarray:
        """Index of each undirected vertex pair in `edges` (either orientation), -1 if absent."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        n = self.n_vertices
        keys = np.minimum(self.edges[:, 0], self.edges[:, 1]) * n + np.maximum(self.edges[:, 0], self.edges[:, 1])
        query = np.minimum(pairs[:, 0], pairs[:, 1]) * n + np.maximum(pairs[:, 0], pairs[:, 1])
        if keys.size == 0:
            return np.full(query.shape[0], -1, dtype=np.int64)
        order = np.argsort(keys)
        pos = np.minimum(np.searchsorted(keys[order], query), keys.size - 1)
        return np.where(keys[order][pos] == query, order[pos], -1)

    def without_edges(self, pairs) -> "MissionGraph":
        """The same roadmap minus the listed undirected edges (pairs that are not edges are ignored)."""
        index = self.edge_indices(pairs)
        keep = np.ones(self.n_edges, dtype=bool)
        keep[index[index >= 0]] = False
        return MissionGraph(self.positions, self.edges[keep], self.lengths[keep])


@dataclass(frozen=True)
class Victim:
    """A victim known to the mission planner and the roadmap vertex closest to it."""

    victim_id: str
    vertex: int


@dataclass(frozen=True)
class MissionSpec:
    """Mission parameters (SPEC section 6). Defaults are the paper's values; the tank and the fuel
    discretisation are scenario values."""

    hospital_vertex: int
    victims: tuple[Victim, ...] = ()
    full_tank_kg: float = 200.0
    fuel_level_kg: float = 2.0
    initial_ceiling_m: int = 900
    ceiling_levels_m: tuple[int, ...] = (600, 700, 800, 900)
    ceiling_stay_probability: float = 0.98  # the rest is split evenly between one level up and down
    cruise_speed_kmh: float = 150.0
    burn_kg_per_min: float = 4.0
    move_success: float = 0.9
    pickup_cost_s: float = 288.0
    pickup_fuel_success_kg: float = 20.0
    pickup_fuel_failure_kg: float = 4.0
    pickup_capacity_success: float = 0.95
    cloud_penalty_s: float = 900.0
    dead_end_cost_s: float = 100_000.0
    # The paper lets pick-up_v apply whenever the aircraft is not at capacity at v's vertex, so a
    # failed attempt may be retried; set False to make a failure final (attempted victims excluded).
    retry_failed_pickup: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "victims", tuple(self.victims))
        object.__setattr__(self, "ceiling_levels_m", tuple(int(c) for c in self.ceiling_levels_m))
        positive = ("full_tank_kg", "fuel_level_kg", "cruise_speed_kmh", "burn_kg_per_min",
                    "pickup_fuel_success_kg", "pickup_fuel_failure_kg", "dead_end_cost_s")
        for key in positive:
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise UserError(f"mission spec: {key} must be a finite number > 0 (got {value!r})")
        for key in ("pickup_cost_s", "cloud_penalty_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise UserError(f"mission spec: {key} must be a finite number >= 0 (got {value!r})")
        for key in ("move_success", "pickup_capacity_success", "ceiling_stay_probability"):
            value = getattr(self, key)
            if not (0.0 < value <= 1.0):
                raise UserError(f"mission spec: {key} must be in (0, 1] (got {value!r})")
        levels = self.ceiling_levels_m
        if len(levels) == 0 or list(levels) != sorted(set(levels)):
            raise UserError(f"mission spec: ceiling_levels_m must be strictly increasing (got {levels!r})")
        if self.initial_ceiling_m not in levels:
            raise UserError(f"mission spec: initial_ceiling_m {self.initial_ceiling_m!r} is not one of "
                            f"ceiling_levels_m {levels!r}")
        if self.fuel_level_kg > self.full_tank_kg:
            raise UserError("mission spec: fuel_level_kg must not exceed full_tank_kg")
        ids = [v.victim_id for v in self.victims]
        if len(set(ids)) != len(ids):
            raise UserError(f"mission spec: victim ids must be unique (got {ids!r})")

    @property
    def victim_ids(self) -> tuple[str, ...]:
        return tuple(v.victim_id for v in self.victims)

    def with_victim(self, victim: Victim) -> "MissionSpec":
        return replace(self, victims=self.victims + (victim,))

    def ceiling_index(self, ceiling_m: float) -> int:
        """Grid index of a reported ceiling: the highest level not above it (a ceiling between two
        levels is treated as the lower one, the cautious reading), clipped to the grid."""
        levels = np.asarray(self.ceiling_levels_m)
        return int(np.clip(np.searchsorted(levels, ceiling_m, side="right") - 1, 0, len(levels) - 1))


@dataclass(frozen=True)
class MissionState:
    """A mission state in physical units (the SSP state before discretisation)."""

    vertex: int
    fuel_kg: float
    ceiling_m: float
    at_capacity: bool = False
    attempted: frozenset[str] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        object.__setattr__(self, "attempted", frozenset(self.attempted))


class MissionSSP:
    """The compiled SSP: flat arrays shared by the sweep, value iteration, SSiPP and heuristics."""

    def __init__(self, graph: MissionGraph, spec: MissionSpec):
        self.graph = graph
        self.spec = spec
        n_v = graph.n_vertices
        if not 0 <= spec.hospital_vertex < n_v:
            raise UserError(f"mission spec: hospital_vertex {spec.hospital_vertex} is not a roadmap vertex")
        for victim in spec.victims:
            if not 0 <= victim.vertex < n_v:
                raise UserError(f"mission spec: victim {victim.victim_id!r} vertex {victim.vertex} is not a "
                                f"roadmap vertex")
        self.n_victims = len(spec.victims)
        self.n_vertices = n_v
        self.n_levels = int(math.floor(spec.full_tank_kg / spec.fuel_level_kg + 1e-9)) + 1
        self.n_ceilings = len(spec.ceiling_levels_m)
        self.n_flags = 1 if self.n_victims == 0 else 2 ** (self.n_victims + 1)
        self.shape = (self.n_levels, self.n_ceilings, self.n_vertices, self.n_flags)
        self.n_states = int(np.prod(self.shape))
        self.ceilings_m = np.asarray(spec.ceiling_levels_m, dtype=np.float64)

        # Directed edges sorted by source so the moves out of v are a contiguous id range.
        both = np.concatenate([graph.edges, graph.edges[:, ::-1]], axis=0)
        lengths = np.concatenate([graph.lengths, graph.lengths])
        undirected = np.concatenate([np.arange(graph.n_edges), np.arange(graph.n_edges)])
        order = np.lexsort((both[:, 1], both[:, 0]))
        self.edge_source = _readonly(np.ascontiguousarray(both[order, 0]))
        self.edge_target = _readonly(np.ascontiguousarray(both[order, 1]))
        self.edge_undirected = _readonly(np.ascontiguousarray(undirected[order]))
        self.n_moves = int(self.edge_source.shape[0])
        speed_ms = spec.cruise_speed_kmh / 3.6
        self.edge_time_s = _readonly(lengths[order] / speed_ms)
        self.edge_fuel_kg = _readonly(self.edge_time_s / 60.0 * spec.burn_kg_per_min)
        self.edge_levels = _readonly(self.fuel_levels(self.edge_fuel_kg))
        self.out_start = _readonly(np.searchsorted(self.edge_source, np.arange(n_v + 1)).astype(np.int64))
        # The 900 s penalty applies when the vertex LEFT is above the current ceiling.
        above = graph.altitudes[self.edge_source][:, None] > self.ceilings_m[None, :]
        self.edge_cost_s = _readonly(self.edge_time_s[:, None] + spec.cloud_penalty_s * above)

        self.ceiling_next, self.ceiling_prob = _ceiling_kernel(self.n_ceilings, spec.ceiling_stay_probability)
        self.ceiling_matrix = np.zeros((self.n_ceilings, self.n_ceilings))
        for j in range(3):
            np.add.at(self.ceiling_matrix, (np.arange(self.n_ceilings), self.ceiling_next[:, j]),
                      self.ceiling_prob[:, j])
        _readonly(self.ceiling_matrix)

        self.victim_vertex = _readonly(np.array([v.vertex for v in spec.victims], dtype=np.int64))
        self.pickup_levels_success = int(self.fuel_levels(spec.pickup_fuel_success_kg))
        self.pickup_levels_failure = int(self.fuel_levels(spec.pickup_fuel_failure_kg))
        self.pickup_min_level = max(self.pickup_levels_success, self.pickup_levels_failure)

        flags = np.arange(self.n_flags)
        all_attempted = (flags >> 1) == (2 ** self.n_victims - 1)
        satisfied = ((flags & CAPACITY_BIT) == 1) | all_attempted if self.n_victims else np.ones(1, bool)
        goal = np.zeros((n_v, self.n_flags), dtype=bool)
        goal[spec.hospital_vertex, :] = satisfied
        self.goal = _readonly(goal)
        self.flags_satisfied = _readonly(satisfied)
        self.giveup_action = self.n_moves + self.n_victims
        self.n_actions = self.n_moves + self.n_victims + 1
        degrees = np.diff(self.out_start)
        self.max_actions = int(degrees.max(initial=0)) + self.n_victims + 1

    # ------------------------------------------------------------------ discretisation
    def fuel_levels(self, kg) -> np.ndarray:
        """Levels consumed by burning `kg`: rounded up, at least one (see module docstring)."""
        levels = np.ceil(np.asarray(kg, dtype=np.float64) / self.spec.fuel_level_kg - 1e-9)
        return np.maximum(levels, 1).astype(np.int64)

    def fuel_level_of(self, fuel_kg: float) -> int:
        """Level holding `fuel_kg`: rounded down, clipped to the tank."""
        level = math.floor(fuel_kg / self.spec.fuel_level_kg + 1e-9)
        return int(min(max(level, 0), self.n_levels - 1))

    def pickup_action(self, victim_index: int) -> int:
        return self.n_moves + victim_index

    # ------------------------------------------------------------------ states
    def encode(self, state: MissionState | int) -> int:
        if isinstance(state, (int, np.integer)):
            sid = int(state)
            if not 0 <= sid < self.n_states:
                raise ValueError(f"state id {sid} outside [0, {self.n_states})")
            return sid
        if not 0 <= state.vertex < self.n_vertices:
            raise ValueError(f"MissionState.vertex {state.vertex} is not a roadmap vertex")
        unknown = set(state.attempted) - set(self.spec.victim_ids)
        if unknown:
            raise ValueError(f"MissionState.attempted names unknown victims {sorted(unknown)}")
        flags = 0
        if self.n_victims:
            flags = CAPACITY_BIT if state.at_capacity else 0
            for i, victim_id in enumerate(self.spec.victim_ids):
                if victim_id in state.attempted:
                    flags |= 1 << (1 + i)
        level = self.fuel_level_of(state.fuel_kg)
        ceiling = self.spec.ceiling_index(state.ceiling_m)
        return int(np.ravel_multi_index((level, ceiling, state.vertex, flags), self.shape))

    def decode(self, sid: int) -> MissionState:
        level, ceiling, vertex, flags = (int(x) for x in np.unravel_index(int(sid), self.shape))
        attempted = frozenset(vid for i, vid in enumerate(self.spec.victim_ids) if flags >> (1 + i) & 1)
        return MissionState(vertex=vertex, fuel_kg=level * self.spec.fuel_level_kg,
                            ceiling_m=float(self.ceilings_m[ceiling]),
                            at_capacity=bool(self.n_victims and flags & CAPACITY_BIT), attempted=attempted)

    def components(self, sids) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(fuel level, ceiling index, vertex, flags) of each state id."""
        return np.unravel_index(np.asarray(sids, dtype=np.int64), self.shape)

    def start_state(self, vertex: int) -> MissionState:
        """The paper's initial state: full tank, the initial ceiling, nobody attempted, room for one."""
        return MissionState(vertex=vertex, fuel_kg=self.spec.full_tank_kg,
                            ceiling_m=float(self.spec.initial_ceiling_m))

    def is_goal(self, sid: int) -> bool:
        _, _, vertex, flags = self.components(sid)
        return bool(self.goal[vertex, flags])

    def kernel_model(self) -> tuple:
        """The arrays the numba kernels unpack (order fixed by `planners.ssp.kernels.unpack`)."""
        spec = self.spec
        return (
            self.n_levels, self.n_ceilings, self.n_vertices, self.n_flags,
            self.out_start, self.edge_source, self.edge_target, self.edge_levels,
            np.ascontiguousarray(self.edge_cost_s),
            self.ceiling_next, self.ceiling_prob,
            self.victim_vertex, self.pickup_levels_success, self.pickup_levels_failure,
            float(spec.pickup_cost_s), float(spec.move_success), float(spec.pickup_capacity_success),
            bool(spec.retry_failed_pickup), float(spec.dead_end_cost_s), self.goal,
        )


def _ceiling_kernel(n_ceilings: int, stay: float) -> tuple[np.ndarray, np.ndarray]:
    """Per ceiling index: three (target, probability) outcomes down/stay/up, clipped and merged."""
    nxt = np.zeros((n_ceilings, 3), dtype=np.int64)
    prob = np.zeros((n_ceilings, 3), dtype=np.float64)
    move = (1.0 - stay) / 2.0
    for c in range(n_ceilings):
        mass = {}
        for target, p in ((c - 1, move), (c, stay), (c + 1, move)):
            target = min(max(target, 0), n_ceilings - 1)
            mass[target] = mass.get(target, 0.0) + p
        for j, (target, p) in enumerate(sorted(mass.items())):
            nxt[c, j], prob[c, j] = target, p
        for j in range(len(mass), 3):
            nxt[c, j], prob[c, j] = c, 0.0
    return _readonly(nxt), _readonly(prob)
