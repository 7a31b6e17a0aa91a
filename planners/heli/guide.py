"""What the rollouts steer toward: the mission policy made into a table the compiled kernels read.

The paper's rollout (Trajectory Planner Details): find the region of a state, ask the mission policy,
steer deterministically toward the next region's vertex -- or, for `pick-up`, toward the victim's
landing zone and land there. Within one planning step the mission status is fixed, so the policy
can be tabulated once per step over the regions:

    sites[i]     the point that defines region i (a roadmap vertex; a sample of a straight path)
    targets[i]   where a state of region i steers to (the next vertex / a point ahead on the path /
                 the landing zone's touchdown point)
    landing[i]   True when region i's mission action is the pick-up (steer to land)
    ctg_steps[i] expected steps from site i to the end of the objective (goal area or landing)

A state's region is its nearest site (Voronoi regions; 2-D or 3-D distance). Any guide -- the
straight-line one below, the roadmap + SSP one -- only has to produce such a table: the kernels
never call Python.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numba import njit

from scenarios.helicopter import ALT, EAST, NORTH


@dataclass(frozen=True)
class GuideTable:
    sites: np.ndarray          # float64 [S, 3] north, east, altitude (m MSL)
    targets: np.ndarray        # float64 [S, 3]
    landing: np.ndarray        # bool [S]
    ctg_steps: np.ndarray      # float64 [S]
    metric_3d: bool = False    # regions by 3-D distance (roadmap vertices) or horizontal (path samples)
    final_reward: float = 0.0  # reward collected at the end of the objective (goal or landing)
    landing_zone_id: int = -1  # the target landing zone of the landing sites (-1: none)
    capture_m: float = 30.0    # landing: horizontal distance to the touchdown point that counts as "there"
    # The highest altitude (m MSL) from which the objective can be completed: the goal sphere is
    # entered at most this high, a landing needs the aircraft this low over the zone. A state above
    # it needs the descent too, which can be flown on the way (inf: no limit).
    final_top_m: float = np.inf

    def __post_init__(self) -> None:
        s = np.ascontiguousarray(self.sites, dtype=np.float64).reshape(-1, 3)
        t = np.ascontiguousarray(self.targets, dtype=np.float64).reshape(-1, 3)
        land = np.ascontiguousarray(self.landing, dtype=np.bool_).reshape(-1)
        ctg = np.ascontiguousarray(self.ctg_steps, dtype=np.float64).reshape(-1)
        if s.shape[0] == 0 or not (s.shape[0] == t.shape[0] == land.shape[0] == ctg.shape[0]):
            raise ValueError("GuideTable: sites, targets, landing and ctg_steps need the same S >= 1 rows")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(t)) and np.all(ctg >= 0)):
            raise ValueError("GuideTable: sites/targets must be finite and ctg_steps >= 0")
        for name, value in (("sites", s), ("targets", t), ("landing", land), ("ctg_steps", ctg)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def size(self) -> int:
        return int(self.sites.shape[0])

    def regions(self, states: np.ndarray) -> np.ndarray:
        """Region (site index) of each state [N, >=3]."""
        pts = np.ascontiguousarray(states[:, :3], dtype=np.float64)
        out = np.empty(pts.shape[0], dtype=np.int64)
        regions_kernel(self.sites, self.metric_3d, pts, out)
        return out

    def target_for(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(target points [N, 3], is_landing bool [N]) of each state's region."""
        r = self.regions(states)
        return self.targets[r].copy(), self.landing[r].copy()

    def steps_to_go(self, states: np.ndarray, cruise_mps: float, climb_mps: float, dt_s: float,
                    turn_step_rad: float = 0.0) -> np.ndarray:
        """Expected steps from each state to the end of the objective (what the rollouts' value-to-go
        uses). With `turn_step_rad` > 0 and a heading column, the turn toward the region's target
        counts too."""
        pts = np.ascontiguousarray(states[:, :3], dtype=np.float64)
        has_yaw = turn_step_rad > 0.0 and states.shape[1] > 3
        yaw = np.ascontiguousarray(states[:, 3] if has_yaw else np.zeros(states.shape[0]), dtype=np.float64)
        out = np.empty(pts.shape[0])
        steps_to_go_kernel(self.sites, self.targets, self.ctg_steps, self.metric_3d, self.final_top_m, pts, yaw,
                           has_yaw, cruise_mps, climb_mps, dt_s, turn_step_rad, out)
        return out


@njit(cache=True, inline="always")
def nearest_site(sites, metric_3d, n, e, h):
    """(index, distance) of the site nearest to (n, e, h)."""
    best = np.inf
    best_i = 0
    for i in range(sites.shape[0]):
        dn = sites[i, 0] - n
        de = sites[i, 1] - e
        d2 = dn * dn + de * de
        if metric_3d:
            dh = sites[i, 2] - h
            d2 += dh * dh
        if d2 < best:
            best = d2
            best_i = i
    return best_i, np.sqrt(best)


@njit(cache=True)
def regions_kernel(sites, metric_3d, points, out):
    for k in range(points.shape[0]):
        out[k] = nearest_site(sites, metric_3d, points[k, 0], points[k, 1], points[k, 2])[0]


@njit(cache=True)
def mass_region_kernel(sites, metric_3d, points) -> int:
    """The site whose region holds most of `points` (ties: the lowest index), as counting
    regions_kernel's answers would give, but each point is compared only with the sites that can be
    nearest to a point of the cloud: within d + 2r of its centre (d: the centre's nearest site, r: the
    cloud's radius, in the table's metric). A leg's table has hundreds of sites; a belief's cloud
    reaches a few."""
    n = points.shape[0]
    if n == 0:
        return 0      # as argmax of an empty count
    c0 = c1 = c2 = 0.0
    for k in range(n):
        c0 += points[k, 0]
        c1 += points[k, 1]
        c2 += points[k, 2]
    c0, c1, c2 = c0 / n, c1 / n, c2 / n
    candidates = np.arange(sites.shape[0])
    if np.isfinite(c0) and np.isfinite(c1) and np.isfinite(c2):
        r2 = 0.0
        for k in range(n):
            d2 = (points[k, 0] - c0) ** 2 + (points[k, 1] - c1) ** 2
            if metric_3d:
                d2 += (points[k, 2] - c2) ** 2
            r2 = max(r2, d2)
        _, d = nearest_site(sites, metric_3d, c0, c1, c2)
        reach = d + 2.0 * np.sqrt(r2) + 1e-6
        close = np.zeros(sites.shape[0], dtype=np.bool_)
        for i in range(sites.shape[0]):
            d2 = (sites[i, 0] - c0) ** 2 + (sites[i, 1] - c1) ** 2
            if metric_3d:
                d2 += (sites[i, 2] - c2) ** 2
            close[i] = np.sqrt(d2) <= reach
        candidates = np.flatnonzero(close)
    counts = np.zeros(candidates.shape[0], dtype=np.int64)
    for k in range(n):
        best, best_j = np.inf, 0
        for j in range(candidates.shape[0]):
            i = candidates[j]
            d2 = (sites[i, 0] - points[k, 0]) ** 2 + (sites[i, 1] - points[k, 1]) ** 2
            if metric_3d:
                d2 += (sites[i, 2] - points[k, 2]) ** 2
            if d2 < best:
                best, best_j = d2, j
        counts[best_j] += 1
    return candidates[int(np.argmax(counts))]


@njit(cache=True, inline="always")
def turn_steps(n, e, yaw, tn, te, turn_step):
    """Steps of turning toward (tn, te) beyond the first (which is flown while moving on)."""
    dn = tn - n
    de = te - e
    if dn * dn + de * de < 1.0:
        return 0.0
    err = np.arctan2(de, dn) - yaw + np.pi
    err = abs(err - 2.0 * np.pi * np.floor(err / (2.0 * np.pi)) - np.pi)
    return max(err - turn_step, 0.0) / turn_step


@njit(cache=True, inline="always")
def steps_to_go_one(sites, targets, ctg_steps, metric_3d, top, n, e, h, yaw, has_yaw, cruise_mps, climb_mps, dt_s,
                    turn_step):
    """Steps from (n, e, h) to the end of the objective: to the region's site, then the site's own;
    at least the steps of the descent to `top` (flown on the way, so a maximum, not a sum). With the
    heading known, plus the turn toward the region's target: without it, a state flying away from
    its route is valued as if it could fly back at once, and a rollout that leaves the local map
    heading away looks as good as one that turns back (measured: an aircraft that overshot a corner
    of its delivery route flew on 22 km the wrong way, every step's best action "straight on")."""
    i, _ = nearest_site(sites, metric_3d, n, e, h)
    horizontal = np.hypot(sites[i, 0] - n, sites[i, 1] - e)
    climb = max(sites[i, 2] - h, 0.0)
    steps = ctg_steps[i] + max(horizontal / (cruise_mps * dt_s), climb / (climb_mps * dt_s))
    if has_yaw:
        steps += turn_steps(n, e, yaw, targets[i, 0], targets[i, 1], turn_step)
    return max(steps, (h - top) / (climb_mps * dt_s))


@njit(cache=True)
def steps_to_go_kernel(sites, targets, ctg_steps, metric_3d, top, points, yaw, has_yaw, cruise_mps, climb_mps, dt_s,
                       turn_step, out):
    for k in range(points.shape[0]):
        out[k] = steps_to_go_one(sites, targets, ctg_steps, metric_3d, top, points[k, 0], points[k, 1], points[k, 2],
                                 yaw[k], has_yaw, cruise_mps, climb_mps, dt_s, turn_step)


@njit(cache=True, inline="always")
def discounted_value(steps, gamma, step_reward, final_reward):
    """Value of `steps` steps at `step_reward` each followed by `final_reward` (steps may be fractional)."""
    g = gamma ** steps
    return step_reward * (1.0 - g) / (1.0 - gamma) + g * final_reward


@dataclass(frozen=True)
class MissionAction:
    """What the mission policy says for the current belief: `move` toward `target` (navigation POMDP),
    `pickup` of `victim` (landing POMDP), or `deliver` (navigation POMDP with the goal rewarded)."""

    kind: str                         # "move" | "pickup" | "deliver"
    target: tuple[float, float, float]
    victim: int | None = None         # index into world.victims
    region: int = -1
    zone_id: int = -1                 # pickup: the victim's target landing zone
    detail: dict = field(default_factory=dict)


class MissionGuide(Protocol):
    """The mission policy as the trajectory planner consumes it.

    `mission_action(particles)` is asked once per step for the belief (the paper: the region of the
    mean state; `region_mode="mass"`: the region holding the most particles). `table(action)` is the
    compiled view for the current mission status; `target_for(states)` is the same lookup for Python
    callers. `leg_path` is the rest of the current leg's waypoints (what the rollouts follow now).
    The `on_*` hooks are the events: the guide re-plans (straight lines: new legs; roadmap: the SSP's
    incremental replanning).
    """

    def mission_action(self, particles: np.ndarray) -> MissionAction: ...

    def table(self, action: MissionAction) -> GuideTable: ...

    def target_for(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def leg_path(self, action: MissionAction, position: np.ndarray) -> np.ndarray: ...

    def on_zones(self, zones: list, particles: np.ndarray) -> None: ...

    def on_victim(self, victim: int, particles: np.ndarray) -> None: ...

    def on_pickup(self, victim: int, particles: np.ndarray) -> None: ...

    def on_ceiling(self, ceiling_m: float, particles: np.ndarray) -> None: ...


def reflects_victims(guide, action: MissionAction) -> bool:
    """Was `action` read from a mission policy that knows every victim announced so far? A guide whose
    mission planner replans beside the loop (the roadmap guide's worker) answers an announcement with
    a later policy version; until the step reads it, its actions are the old policy's. Guides that
    replan at once (straight lines) have no versions: always."""
    needed = getattr(guide, "victims_version", 0)
    return action.detail.get("policy_version", needed) >= needed


def belief_region(table_sites: np.ndarray, metric_3d: bool, particles: np.ndarray, mode: str = "mass") -> int:
    """Region of a belief: of its mean state ("mean", the paper) or the one holding most particles ("mass")."""
    if mode == "mean":
        mean = particles[:, [NORTH, EAST, ALT]].mean(axis=0, keepdims=True)
        out = np.empty(1, dtype=np.int64)
        regions_kernel(table_sites, metric_3d, np.ascontiguousarray(mean), out)
        return int(out[0])
    if mode != "mass":
        raise ValueError(f"region mode must be 'mean' or 'mass', got {mode!r}")
    return int(mass_region_kernel(table_sites, metric_3d, np.ascontiguousarray(particles[:, :3])))
