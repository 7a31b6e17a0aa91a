"""SPARS's dense graph: an OMPL PRM* roadmap of the free space, read back as arrays.

OMPL provides the state space (RealVectorStateSpace(3) with the operating box as bounds), valid-state
sampling (its uniform valid-state sampler over our validity checker), the PRM* connection strategy
(k = e(1 + 1/d) log n nearest neighbours) and the roadmap itself. Validity comes from
`FreeSpace`: the state checker answers one position, the motion validator one segment with all its
sample points checked in one compiled call -- OMPL's default discrete validator would call back into
Python once per point, which is what makes a Python PRM* slow.

OMPL's random numbers come from its global seed generator (`ompl.util.RNG.setSeed`), reset before
each build so a seed gives the same sample sequence; PRM* is stopped by a milestone count (and a
wall-clock guard), so the graph does not depend on the machine's speed unless the guard fires.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from planners.graph import GeometricGraph
from planners.roadmap.space import FreeSpace


@dataclass(frozen=True)
class DenseGraph(GeometricGraph):
    """positions [N, 3] (north, east, altitude MSL), undirected edges [E, 2] (i < j)."""

    positions: np.ndarray
    edges: np.ndarray


def _ompl_setup(space: FreeSpace):
    """SpaceInformation over the box with our validity checker and batch motion validator."""
    from ompl import base as ob

    state_space = ob.RealVectorStateSpace(3)
    bounds = ob.RealVectorBounds(3)
    for d, (lo, hi) in enumerate(zip(space.low, space.high)):
        bounds.setLow(d, float(lo))
        bounds.setHigh(d, float(hi))
    state_space.setBounds(bounds)
    si = ob.SpaceInformation(state_space)

    def is_valid(state) -> bool:
        # OMPL needs a plain bool: a numpy.bool_ raises std::bad_cast inside the binding.
        return bool(space.free(np.array([[state[0], state[1], state[2]]]))[0])

    class BatchMotionValidator(ob.MotionValidator):
        """checkMotion(s1, s2): every point of the segment at <= motion_step_m, in one compiled call."""

        def checkMotion(self, s1, s2, *last_valid) -> bool:  # noqa: N802 - OMPL's name
            return space.segment_free((s1[0], s1[1], s1[2]), (s2[0], s2[1], s2[2]))

    si.setStateValidityChecker(is_valid)
    validator = BatchMotionValidator(si)
    si.setMotionValidator(validator)
    # Documented for OMPL's own tools; our validator applies motion_step_m itself.
    si.setStateValidityCheckingResolution(min(1.0, space.motion_step_m / state_space.getMaximumExtent()))
    si.setup()
    return si, state_space, validator, is_valid


class PrmStar:
    """An OMPL PRM* roadmap grown in rounds (SPARS grows its dense graph while it builds the spanner):
    `grow(milestones, deadline)` adds uniformly sampled milestones, `graph()` reads it back."""

    def __init__(self, space: FreeSpace, seed: int):
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        # OMPL seeds every new sampler from one global generator; re-seeding it before each build (OMPL
        # warns when it has been used before, hence the silenced log) makes the build repeatable.
        ou.setLogLevel(ou.LOG_NONE)
        ou.RNG.setSeed(int(seed) % (2 ** 31 - 1) + 1)
        ou.setLogLevel(ou.LOG_WARN)
        self._ob = ob
        self._si, self._state_space, self._validator, self._is_valid = _ompl_setup(space)
        self._planner = og.PRMstar(self._si)
        self._pdef = ob.ProblemDefinition(self._si)
        self._planner.setProblemDefinition(self._pdef)
        self._planner.setup()
        self.seconds = 0.0

    @property
    def milestones(self) -> int:
        return int(self._planner.milestoneCount())

    def grow(self, milestones: int, deadline: float) -> None:
        planner = self._planner

        def done() -> bool:
            return planner.milestoneCount() >= milestones or time.perf_counter() > deadline

        t0 = time.perf_counter()
        # growRoadmap only: PRM's constructRoadmap alternates growing and expanding on 0.2 s timers,
        # which would make the graph depend on the machine's speed. Uniform growth suits this open space.
        planner.growRoadmapPtc(self._ob.PlannerTerminationCondition(done))
        self.seconds += time.perf_counter() - t0

    def graph(self) -> DenseGraph:
        data = self._ob.PlannerData(self._si)
        self._planner.getPlannerData(data)
        graph = planner_data_graph(data)
        del data
        return graph

    def close(self) -> None:
        """Drop the OMPL objects in a fixed order (planner before the space information it uses)."""
        for name in ("_planner", "_pdef", "_validator", "_si", "_state_space", "_is_valid"):
            if hasattr(self, name):
                delattr(self, name)

    def __enter__(self) -> "PrmStar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def build_prm_star(space: FreeSpace, milestones: int, seconds: float, seed: int) -> DenseGraph:
    """A PRM* roadmap of `milestones` milestones (fewer if `seconds` run out first)."""
    with PrmStar(space, seed) as prm:
        prm.grow(milestones, time.perf_counter() + seconds)
        return prm.graph()


def index_by_position(old: np.ndarray, new: np.ndarray) -> np.ndarray:
    """For each row of `old`, the row of `new` with exactly the same coordinates (-1 if none): OMPL's
    PlannerData does not keep vertex order from one read to the next, the states themselves do."""
    lookup = {row.tobytes(): i for i, row in enumerate(np.ascontiguousarray(new, dtype=np.float64))}
    old = np.ascontiguousarray(old, dtype=np.float64)
    return np.array([lookup.get(row.tobytes(), -1) for row in old], dtype=np.int64)


def planner_data_graph(data) -> DenseGraph:
    """Vertices and undirected edges of an OMPL PlannerData (its edges are stored both ways)."""
    n = data.numVertices()
    positions = np.empty((n, 3))
    pairs = []
    for i in range(n):
        s = data.getVertex(i).getState()
        positions[i] = (s[0], s[1], s[2])
        for j in data.getEdges(i):
            if i < j:
                pairs.append((i, j))
    edges = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return DenseGraph(positions, edges)


def add_dense_vertices(graph: DenseGraph, space: FreeSpace, points: np.ndarray, k: int = 30) -> tuple[DenseGraph, np.ndarray]:
    """Add milestones (the mission's sites) to the dense graph, connected to their k nearest visible
    dense vertices as PRM* would; returns the graph and the new vertices' indices."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    base = graph.n_vertices
    tree = cKDTree(graph.positions)
    k = min(k, base)
    _, nbr = tree.query(points, k=k)
    nbr = np.asarray(nbr).reshape(len(points), k)
    new_edges = [graph.edges]
    for i, p in enumerate(points):
        ok = space.segments_free(np.repeat(p[None, :], k, axis=0), graph.positions[nbr[i]])
        new_edges.append(np.column_stack([nbr[i][ok], np.full(int(ok.sum()), base + i)]))
    positions = np.concatenate([graph.positions, points])
    return DenseGraph(positions, np.concatenate(new_edges).astype(np.int64)), np.arange(base, base + len(points))
