"""A built roadmap: the sparse graph the mission planner uses, the dense graph it was built from, the
mission's sites as vertices, the parameters and a fingerprint of the world it is valid for.

Files are .npz (no pickles). Edge lengths are never stored: they are recomputed from the vertex
coordinates on load. Loading checks the fingerprint (terrain content hash, obstacles hash) against
the world the caller plans in, so a graph built for another terrain is refused with a UserError.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planners.graph import GeometricGraph
from planners.roadmap.config import RoadmapConfig
from planners.roadmap.dense import DenseGraph, PrmStar, add_dense_vertices
from planners.roadmap.space import FreeSpace
from planners.roadmap.spanner import GuardKind, build_spanner
from scenarios.cache import save_npz_atomic
from scenarios.errors import UserError

FORMAT = "sm2p-roadmap-1"


@dataclass(frozen=True)
class Roadmap(GeometricGraph):
    positions: np.ndarray            # [V, 3] north, east, altitude (m MSL)
    edges: np.ndarray                # [E, 2] undirected, i < j
    kinds: np.ndarray                # [V] GuardKind of each vertex
    site_names: tuple[str, ...]      # "start", "hospital", then the victims' names
    site_vertices: np.ndarray        # [S] vertex of each site
    dense: DenseGraph
    config: RoadmapConfig
    fingerprint: dict                # terrain_hash, obstacles_hash
    meta: dict = field(default_factory=dict)   # scenario, terrain source, build statistics

    def site_vertex(self, name: str) -> int:
        try:
            return int(self.site_vertices[self.site_names.index(name)])
        except ValueError:
            raise KeyError(name) from None

    @property
    def sites(self) -> dict[str, int]:
        return {n: int(v) for n, v in zip(self.site_names, self.site_vertices)}

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        if path.suffix != ".npz":
            raise UserError(f"--out {path}: a roadmap file must end in .npz")
        header = {"format": FORMAT, "config": self.config.as_dict(), "fingerprint": self.fingerprint,
                  "meta": self.meta, "site_names": list(self.site_names)}
        save_npz_atomic(path, header=np.array(json.dumps(header)), positions=self.positions, edges=self.edges,
                        kinds=self.kinds, site_vertices=self.site_vertices, dense_positions=self.dense.positions,
                        dense_edges=self.dense.edges)
        return path

    @classmethod
    def load(cls, path: str | Path, expect: dict | None = None) -> "Roadmap":
        """Read a roadmap file; `expect` (a `FreeSpace.fingerprint()`) must match the file's."""
        path = Path(path)
        if not path.exists():
            raise UserError(f"{path}: no such roadmap file")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            header = json.loads(str(arrays["header"]))
        except Exception as exc:  # not an npz, or not ours
            raise UserError(f"{path}: not a roadmap file ({exc.__class__.__name__})") from None
        if header.get("format") != FORMAT:
            raise UserError(f"{path}: not a roadmap file (format {header.get('format')!r}, expected {FORMAT!r})")
        fingerprint = header["fingerprint"]
        if expect is not None:
            for key in ("terrain_hash", "obstacles_hash"):
                if fingerprint.get(key) != expect.get(key):
                    what = "terrain" if key == "terrain_hash" else "obstacles"
                    raise UserError(f"{path}: built for other {what} ({key} {fingerprint.get(key)} in the file, "
                                    f"{expect.get(key)} here); rebuild it with `sm2p roadmap build`")
        positions = np.asarray(arrays["positions"], dtype=np.float64)
        edges = np.asarray(arrays["edges"], dtype=np.int64).reshape(-1, 2)
        if edges.size and (edges.min() < 0 or edges.max() >= len(positions)):
            raise UserError(f"{path}: an edge refers to a vertex that does not exist")
        dense = DenseGraph(np.asarray(arrays["dense_positions"], dtype=np.float64),
                           np.asarray(arrays["dense_edges"], dtype=np.int64).reshape(-1, 2))
        return cls(positions, edges, np.asarray(arrays["kinds"], dtype=np.int8), tuple(header["site_names"]),
                   np.asarray(arrays["site_vertices"], dtype=np.int64), dense,
                   RoadmapConfig.from_dict(header["config"]), fingerprint, header.get("meta", {}))


# ---------------------------------------------------------------------- sites
def site_points(world, space: FreeSpace, agl_m: float) -> tuple[list[str], np.ndarray]:
    """Where the mission's sites sit in the roadmap: the start position itself, and a point agl_m
    above the hospital and above each victim (raised in 25 m steps if an obstacle is there)."""
    names = ["start", "hospital"] + [v.name for v in world.victims]
    ground = [(world.hospital.north, world.hospital.east)] + [(v.north, v.east) for v in world.victims]
    points = [np.asarray(world.start_state[:3], dtype=float)]
    for n, e in ground:
        surface = float(world.terrain.surface(n, e))
        points.append(np.array([n, e, surface + agl_m]))
    points = np.array(points)
    for i, (name, p) in enumerate(zip(names, points)):
        for _ in range(40):
            if space.free(p[None, :])[0]:
                break
            p[2] += 25.0
        else:
            raise UserError(f"{world.scenario.label}: site {name!r} has no free position above it below the "
                            f"roadmap ceiling {space.ceiling_m} m")
        points[i] = p
    return names, points


def world_sites(worlds) -> tuple:
    """The union of several worlds' victims (by name), for a roadmap shared by scenarios 1-3."""
    seen = {}
    for w in worlds:
        for v in w.victims:
            seen.setdefault(v.name, v)
    return tuple(seen.values())


# ---------------------------------------------------------------------- build
def build_roadmap(world, config: RoadmapConfig = RoadmapConfig(), victims=None, scenario_arg: str | None = None,
                  terrain_arg: str | None = None) -> Roadmap:
    """Dense PRM* graph, then the spanner, for `world` (victims default to the world's).
    `scenario_arg` / `terrain_arg` (the CLI's --scenario / --terrain) are recorded so `sm2p roadmap
    check FILE` can rebuild the same world without flags."""
    t0 = time.perf_counter()
    deadline = t0 + config.seconds
    if victims is not None:
        from dataclasses import replace

        world = replace(world, victims=tuple(victims))
    space = FreeSpace.for_world(world, config.ceiling_m, config.clearance_m, config.motion_step_m)
    names, points = site_points(world, space, config.site_agl_m)
    if config.engine == "ompl":
        from planners.roadmap.ompl_spars import ompl_spars_available

        if not ompl_spars_available():
            raise UserError("--engine ompl: this OMPL build has no Python binding for ompl.geometric.SPARS; "
                            "use --engine python")
    rng = np.random.default_rng(config.seed)
    dense_deadline = t0 + 0.8 * config.seconds  # leave the spanner's finishing steps some time
    with PrmStar(space, config.seed) as prm:
        def grow_dense(target: int):
            prm.grow(target, dense_deadline)
            graph, site_dense = add_dense_vertices(prm.graph(), space, points)
            isolated = [n for n, d in zip(names, site_dense) if not np.any(graph.edges == d)]
            if isolated:
                raise UserError(f"{world.scenario.label}: site(s) {isolated} see no dense roadmap vertex; "
                                f"raise dense_milestones")
            return graph, site_dense

        if config.engine == "ompl":
            from planners.roadmap.ompl_spars import run_ompl_spars

            dense, _ = grow_dense(config.dense_milestones)
            positions, edges, kinds, site_vertices, stats = run_ompl_spars(space, config, points, deadline)
        else:
            positions, edges, kinds, site_vertices, dense, stats = build_spanner(
                grow_dense, points, space, visibility_m=config.visibility_m, dense_delta_m=config.dense_delta_m,
                stretch=config.stretch, max_failures=config.max_failures, rng=rng, deadline=deadline,
                round_milestones=config.round_milestones, max_milestones=config.dense_milestones,
                layer_ceilings_m=config.layer_ceilings_m)
        dense_stats = {"dense_s": round(prm.seconds, 3), "dense_milestones": prm.milestones,
                       "dense_edges": int(len(dense.edges))}
    roots = _components(len(positions), edges)
    if len({int(roots[v]) for v in site_vertices}) > 1:
        raise UserError(f"{world.scenario.label}: the roadmap does not connect all of {names}; "
                        f"raise --seconds or dense_milestones")
    build_s = time.perf_counter() - t0
    meta = {"scenario": world.scenario.label, "scenario_arg": scenario_arg, "terrain_source": world.terrain.source,
            "terrain_arg": terrain_arg,
            "build_s": round(build_s, 3), **dense_stats, **stats}
    return Roadmap(positions, edges, kinds, tuple(names), np.asarray(site_vertices, dtype=np.int64), dense, config,
                   space.fingerprint(), meta)


def _components(n: int, edges: np.ndarray) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(m, directed=False)[1]


__all__ = ["Roadmap", "build_roadmap", "site_points", "world_sites", "GuardKind"]
