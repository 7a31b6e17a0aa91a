"""`sm2p` subcommands of the planners layer (see companion/cli.py for the dispatcher contract)."""
from __future__ import annotations

import argparse
import json

from scenarios.cli_types import non_negative_int, positive_float, positive_int, probability


def run_bench_abt(args) -> int:
    from planners.benchmarks.abt_bench import AbtBenchOptions, run_abt_bench
    from planners.heli.bench import HELI_SECTIONS  # heli_steps_per_s, belief_update_ms

    options = AbtBenchOptions(runs=args.runs, seconds_per_step=args.seconds_per_step,
                              max_steps=args.max_steps, seed=args.seed)
    print(json.dumps(run_abt_bench(options, extra_sections=HELI_SECTIONS)))
    return 0


def run_bench_pomdp(args) -> int:
    from pathlib import Path

    from planners.benchmarks.pomdp_bench import PomdpBenchOptions, run_pomdp_bench

    options = PomdpBenchOptions(problems=tuple(dict.fromkeys(args.problem)), runs=args.runs,
                                seconds_per_step=args.seconds_per_step, max_steps=args.max_steps,
                                seed=args.seed, workers=args.workers, planners=tuple(dict.fromkeys(args.planners)),
                                out=Path(args.out) if args.out else None, pomcp_runs=args.pomcp_runs,
                                first_run=args.first_run, starts=args.start_states)
    for line in run_pomdp_bench(options):
        print(json.dumps(line), flush=True)
    return 0


def _register_bench_pomdp(bench) -> None:
    from planners.benchmarks.bench_runs import STARTS
    from planners.benchmarks.suite import PROBLEMS

    p = bench.add_parser("pomdp", help="ABT (and pomdp-py POMCP) on RockSample(7,8), RockSample(11,11), Tag")
    p.add_argument("--problem", action="append", choices=sorted(PROBLEMS), required=True,
                   help="problem to run (repeat the flag for several); one JSON line each")
    p.add_argument("--runs", type=positive_int, default=50, help="episodes per planner (default 50)")
    p.add_argument("--seconds-per-step", type=positive_float, default=1.0,
                   help="planning time per real step, every planner (default 1.0)")
    p.add_argument("--max-steps", type=positive_int, default=90,
                   help="cap on real steps per episode (default 90)")
    p.add_argument("--seed", type=int, default=0, help="seed of the true start states (default 0)")
    p.add_argument("--pomcp-runs", type=positive_int, default=None,
                   help="POMCP's episodes when fewer than --runs (its RockSample episodes often run to "
                        "--max-steps, so they are the long ones; default: --runs)")
    p.add_argument("--first-run", type=non_negative_int, default=0,
                   help="run only runs k >= this (default 0): splits one bench over several starts")
    p.add_argument("--start-states", choices=STARTS, default="stratified",
                   help="stratified (default): run k starts from the k-th state of a seeded permutation of the "
                        "initial distribution's equally likely states, so as many runs as states visit each "
                        "once; sampled: each run draws its own (the bench lines before 2026-12-24)")
    p.add_argument("--workers", type=positive_int, default=2, help="worker processes (default 2)")
    p.add_argument("--planners", type=_planner_list, default=("abt", "pomcp"),
                   help="comma-separated planners among abt,pomcp (default abt,pomcp)")
    p.add_argument("--out", default=None,
                   help="folder for runs.jsonl: runs are appended as they finish and skipped on a restart")
    p.set_defaults(func=run_bench_pomdp)


def run_bench_landing_bound(args) -> int:
    from planners.heli.landing_bound import LandingBoundConfig, landing_bound
    from scenarios.errors import UserError
    from scenarios.world import load_world

    world = load_world(args.scenario, terrain=args.terrain)
    victims = world.scenario.victims
    if not 1 <= args.victim <= len(victims):
        raise UserError(f"--victim must be 1..{len(victims)} for scenario {args.scenario}, got {args.victim}")
    v = victims[args.victim - 1]
    zone = world.landing_zones.zone_for(*world.site_to_local(v.lat, v.lon))
    config = LandingBoundConfig(draws=args.draws, seed=args.seed)
    for record in landing_bound(world.model, zone, args.p_star or (0.97, 0.985, 0.99), config):
        print(json.dumps({"bench": "landing-bound", "scenario": args.scenario, "victim": v.name, "zone": int(zone.id),
                          "zone_inscribed_radius_m": round(float(zone.inscribed_radius_m), 2), **record}), flush=True)
    return 0


def _register_bench_landing_bound(bench) -> None:
    p = bench.add_parser("landing-bound", help="what a victim's landing zone allows under the model's noise: an "
                                                "idealised landing (planners/heli/landing_bound.py)")
    p.add_argument("--scenario", required=True, metavar="N", help="1, 2, 3 or a path to a scenario .toml file")
    p.add_argument("--victim", type=positive_int, default=1, metavar="K",
                   help="the scenario's K-th victim (default 1)")
    p.add_argument("--p-star", type=probability, action="append", metavar="P",
                   help="land when P(over the zone) >= P (repeat; default 0.97, 0.985, 0.99): one JSON line each")
    p.add_argument("--draws", type=positive_int, default=4000, help="stops simulated per heading (default 4000)")
    p.add_argument("--seed", type=int, default=1, help="seed of the draws (default 1)")
    p.add_argument("--terrain", metavar="FILE", help="terrain file (default: the scenario's)")
    p.set_defaults(func=run_bench_landing_bound)


def _planner_list(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in ("abt", "pomcp")]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"expected planners among abt,pomcp, got {text!r}")
    return names


def register(subparsers, bench) -> None:
    from planners.map_command import register_map

    register_map(subparsers)  # `sm2p map`
    from planners.roadmap.cli import register as register_roadmap

    register_roadmap(subparsers, bench)  # `sm2p roadmap build|check` and `sm2p bench mission`
    from planners.heli.cli import register as register_plan

    register_plan(subparsers, positive_int, positive_float)  # `sm2p plan`
    p = bench.add_parser("abt", help="ABT vs pomdp-py POMCP on RockSample(7,8): model steps/s and returns")
    p.add_argument("--runs", type=positive_int, default=2,
                   help="RockSample episodes per planner (default 2)")
    p.add_argument("--seconds-per-step", type=positive_float, default=1.0,
                   help="planning time per real step for both planners (default 1.0)")
    p.add_argument("--max-steps", type=positive_int, default=50,
                   help="cap on real steps per episode (default 50)")
    p.add_argument("--seed", type=int, default=0, help="seed of the true states and planners (default 0)")
    p.set_defaults(func=run_bench_abt)
    _register_bench_pomdp(bench)
    _register_bench_landing_bound(bench)
