"""`sm2p roadmap build|check` and `sm2p bench mission` (registered by planners/commands.py).

Heavy imports (OMPL, numba kernels, the world) happen inside the handlers so `sm2p --help` stays fast.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from scenarios.cli_types import positive_float, positive_int
from scenarios.errors import UserError


def _terrain_flag(p) -> None:
    p.add_argument("--terrain", metavar="FILE",
                   help="terrain file (.obj lon/lat/metre TIN or .hgt SRTM tile); default: $SM2P_TERRAIN, then "
                        "the scenario's terrain.source, then the embedded terrain")


def register(subparsers, bench) -> None:
    roadmap = subparsers.add_parser("roadmap", help="build and check the mission planner's sparse roadmap (SPARS)")
    sub = roadmap.add_subparsers(dest="roadmap_command", metavar="ACTION", parser_class=type(roadmap))
    sub.required = True

    b = sub.add_parser("build", help="build a roadmap for a scenario and save it (.npz)")
    b.add_argument("--scenario", default="1", metavar="N", help="1, 2, 3 or a scenario .toml (default 1)")
    b.add_argument("--seed", type=int, default=0, help="seed of the samples: each seed gives another graph")
    b.add_argument("--seconds", type=positive_float, default=60.0, metavar="T",
                   help="time budget of the whole build (default 60)")
    _terrain_flag(b)
    b.add_argument("--out", required=True, metavar="FILE.npz", help="where to save the roadmap")
    b.add_argument("--engine", choices=("python", "ompl"), default="python",
                   help="spanner engine: the criteria implemented here (python), or ompl.geometric.SPARS when "
                        "the installed OMPL binds it")
    b.add_argument("--visibility", type=positive_float, metavar="M", help="visibility radius delta in metres")
    b.add_argument("--stretch", type=positive_float, metavar="T", help="stretch factor t (> 1)")
    b.add_argument("--dense-milestones", type=positive_int, metavar="N", help="PRM* milestones at most")
    b.add_argument("--max-failures", type=positive_int, metavar="M", help="stop after M consecutive useless samples")
    b.set_defaults(func=run_build)

    c = sub.add_parser("check", help="measure a saved roadmap's properties; one JSON line, exit 1 if any fails")
    c.add_argument("file", metavar="FILE", help="a roadmap .npz written by `sm2p roadmap build`")
    c.add_argument("--scenario", metavar="N", help="scenario to check against (default: the one it was built for)")
    _terrain_flag(c)
    c.add_argument("--seed", type=int, default=0, help="seed of the random query points (default 0)")
    c.set_defaults(func=run_check)

    m = bench.add_parser("mission", help="roadmap build + mission SSP solve/replan times on scenarios 1-3")
    m.add_argument("--terrain", metavar="FILE",
                   help="terrain file; default: the real Corsica mesh beside the repository when present, else "
                        "the embedded terrain")
    m.add_argument("--seconds", type=positive_float, default=60.0, metavar="T",
                   help="roadmap build budget (default 60)")
    m.add_argument("--seed", type=int, default=0, help="roadmap seed (default 0)")
    m.add_argument("--ssipp-budget", type=positive_float, default=60.0, metavar="S",
                   help="time budget of each Labelled SSiPP run (default 60)")
    m.set_defaults(func=run_bench_mission)


def _config(args):
    from planners.roadmap.config import RoadmapConfig

    overrides = {"seed": args.seed, "seconds": args.seconds, "engine": args.engine}
    for flag, key in (("visibility", "visibility_m"), ("stretch", "stretch"), ("dense_milestones", "dense_milestones"),
                      ("max_failures", "max_failures")):
        if getattr(args, flag) is not None:
            overrides[key] = getattr(args, flag)
    if "dense_milestones" in overrides:
        overrides["round_milestones"] = min(RoadmapConfig.round_milestones, overrides["dense_milestones"])
    return RoadmapConfig(**overrides)


def run_build(args) -> int:
    out = Path(args.out)
    if out.suffix != ".npz":
        raise UserError(f"--out {args.out}: a roadmap file must end in .npz")
    if not out.parent.exists():
        raise UserError(f"--out {args.out}: directory {out.parent} does not exist")
    config = _config(args)
    from planners.roadmap.roadmap import build_roadmap
    from scenarios.world import load_world

    world = load_world(args.scenario, terrain=args.terrain)
    terrain_arg = str(Path(args.terrain).resolve()) if args.terrain else None
    roadmap = build_roadmap(world, config, scenario_arg=args.scenario, terrain_arg=terrain_arg)
    roadmap.save(out)
    alt = roadmap.positions[:, 2]
    print(json.dumps({"out": str(out), "vertices": roadmap.n_vertices, "edges": roadmap.n_edges,
                      "vertices_below_600m": int((alt < 600).sum()), "vertices_above_900m": int((alt > 900).sum()),
                      **{k: roadmap.meta[k] for k in ("build_s", "dense_milestones", "stop", "terrain_source")}}))
    return 0


def run_check(args) -> int:
    from planners.roadmap.checks import check_roadmap
    from planners.roadmap.roadmap import Roadmap
    from planners.roadmap.space import FreeSpace
    from scenarios.world import load_world

    peek = Roadmap.load(args.file)  # the file's own record of what it was built for
    scenario = args.scenario or peek.meta.get("scenario_arg") or "1"
    terrain = args.terrain
    if terrain is None:
        recorded = peek.meta.get("terrain_arg")
        if recorded and Path(recorded).exists():
            terrain = recorded
    world = load_world(scenario, terrain=terrain)
    space = FreeSpace.for_world(world, peek.config.ceiling_m, peek.config.clearance_m, peek.config.motion_step_m)
    roadmap = Roadmap.load(args.file, expect=space.fingerprint())
    result = check_roadmap(roadmap, space, seed=args.seed)
    result["terrain_source"] = world.terrain.source
    print(json.dumps(result))
    return 0 if result["ok"] else 1


def run_bench_mission(args) -> int:
    from planners.roadmap.bench import MissionBenchOptions, run_mission_bench

    result = run_mission_bench(MissionBenchOptions(terrain=args.terrain, seconds=args.seconds, seed=args.seed,
                                                   ssipp_budget_s=args.ssipp_budget))
    print(json.dumps(result))
    sys.stdout.flush()
    return 0
