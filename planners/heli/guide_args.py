"""The mission-guide flags every planning command shares (plan, fly, companion, replay, campaigns).

    --guide roadmap|straight   the SSP over the SPARS roadmap (default, the paper's) or straight legs
    --roadmap FILE.npz         a roadmap file (`sm2p roadmap build`), refused when built for another world
    --roadmap-seed K           else the roadmap of seed K from the cache, built on demand (default 0)
    --mission-solver NAME      sweep (exact, default) | ssipp | ssipp-hroc (the paper's Labelled SSiPP + h-roc)
    --region mass|mean         the belief's mission region
"""
from __future__ import annotations

import sys
import time

from scenarios.errors import UserError

MISSION_SOLVERS = ("sweep", "ssipp", "ssipp-hroc")   # planners.ssp.replan.MISSION_SOLVERS (imported lazily)


def add_guide_args(p) -> None:
    p.add_argument("--guide", choices=("roadmap", "straight"), default="roadmap",
                   help="mission guide of the rollouts: the mission SSP's policy over the SPARS roadmap (default, "
                        "the paper's) or straight legs between the waypoints (baseline)")
    p.add_argument("--roadmap", metavar="FILE.npz", default=None,
                   help="roadmap file (`sm2p roadmap build` for the same scenario and terrain); default: the cached "
                        "roadmap of --roadmap-seed, built on first use")
    p.add_argument("--roadmap-seed", type=int, default=0, metavar="K",
                   help="seed of the roadmap taken from the cache or built (default 0; the paper's ten graphs are "
                        "seeds 0-9)")
    p.add_argument("--mission-solver", choices=MISSION_SOLVERS, default="sweep",
                   help="mission SSP solver: sweep (exact fuel sweep, default), ssipp (Labelled SSiPP, travel-time "
                        "heuristic) or ssipp-hroc (Labelled SSiPP with h-roc, the paper's)")
    p.add_argument("--region", choices=("mass", "mean"), default="mass",
                   help="mission region of the belief: most particle mass (default) or the mean state (paper)")


def guide_options(args, world, progress: bool | None = None) -> dict:
    """MissionOptions fields for the flags: the roadmap resolved (file, cache or a build, timed)."""
    if args.guide == "straight":
        if args.roadmap is not None:
            raise UserError("--roadmap: only with --guide roadmap")
        return {"guide_kind": "straight", "roadmap": None, "roadmap_label": None, "region_mode": args.region}
    from planners.roadmap.cache import roadmap_choice

    t0 = time.perf_counter()
    choice = roadmap_choice(world, roadmap_file=args.roadmap, seed=args.roadmap_seed, progress=progress)
    if choice.built_s > 0:
        print(f"sm2p: built the roadmap of seed {choice.seed} in {choice.built_s:.1f} s "
              f"({choice.roadmap.n_vertices} vertices, {choice.roadmap.n_edges} edges) -> {choice.label}",
              file=sys.stderr, flush=True)
    return {"guide_kind": "roadmap", "roadmap": choice.roadmap, "roadmap_label": choice.label,
            "roadmap_seed": int(choice.roadmap.config.seed), "mission_solver": args.mission_solver,
            "region_mode": args.region, "roadmap_s": round(time.perf_counter() - t0, 2)}
