"""`sm2p plan`: fly R missions of a scenario against the model (the closed loop of mission.py).

Prints one JSON line on stdout (the summary) and a short table on stderr; every finished run is
appended to the --out JSON-lines file at once (flushed), so an interrupted campaign keeps its runs.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from planners.heli.guide_args import add_guide_args, guide_options
from scenarios.cli_types import output_file
from scenarios.errors import UserError

SHIPPED = ("1", "2", "3")


def register(subparsers, positive_int, positive_float) -> None:
    p = subparsers.add_parser(
        "plan", help="fly missions of a scenario against the model with the trajectory planner",
        description="Closed loop without MAVLink: the trajectory planner (ABT on the navigation/landing "
                    "POMDPs, SIR belief, parallel propagation) suggests each action, the model simulates the "
                    "truth with noise, the scenario's events are played. Prints success rate, steps and "
                    "discounted reward.")
    p.add_argument("--scenario", required=True, metavar="N", help="1, 2, 3 or a path to a scenario .toml file")
    p.add_argument("--runs", type=positive_int, default=10, metavar="R", help="missions to fly (default 10)")
    p.add_argument("--budget", type=positive_float, default=1.0, metavar="S",
                   help="planning seconds per step (default 1.0); the action 'executes' for this long")
    p.add_argument("--episodes", type=positive_int, metavar="E",
                   help="plan a fixed number of episodes per step instead of --budget seconds (reproducible)")
    p.add_argument("--seed", type=int, default=0, metavar="K", help="seed of the runs (default 0)")
    p.add_argument("--terrain", metavar="FILE",
                   help="terrain file (.obj lon/lat/metre TIN or .hgt tile); default: $SM2P_TERRAIN, then the "
                        "scenario's terrain.source, then the embedded terrain")
    p.add_argument("--out", metavar="FILE.jsonl",
                   help="per-run results, one JSON line each (default: plan-<scenario>-seed<K>.jsonl here)")
    p.add_argument("--max-steps", type=positive_int, metavar="N", help="step limit (default: the scenario's)")
    add_guide_args(p)
    p.add_argument("--particles", type=positive_int, default=2000, metavar="N",
                   help="SIR belief particles (default 2000)")
    p.add_argument("--jobs", type=positive_int, default=1, metavar="J",
                   help="fly the runs in J worker processes at once (default 1); with --budget each run still "
                        "plans for S seconds a step, so use at most one job per core")
    p.add_argument("--controller-only", action="store_true",
                   help="baseline: fly the rollout controller on the belief mean, no ABT")
    p.add_argument("--perfect-information", action="store_true",
                   help="with --controller-only: the controller flies on the true state (the bound of what it "
                        "can do with perfect information; the mission planner still reads the belief)")
    p.set_defaults(func=run_plan)


def _check(args) -> Path:
    if args.scenario not in SHIPPED and not Path(args.scenario).is_file():
        raise UserError(f"--scenario {args.scenario}: unknown scenario (use 1, 2, 3 or a path to a .toml file)")
    for flag, value in (("--terrain", args.terrain), ("--roadmap", args.roadmap)):
        if value is not None and not Path(value).is_file():
            raise UserError(f"{flag} {value}: file not found")
    if args.perfect_information and not args.controller_only:
        raise UserError("--perfect-information: only with --controller-only (ABT plans on the belief)")
    name = Path(args.scenario).stem if args.scenario not in SHIPPED else f"scenario{args.scenario}"
    out = Path(args.out) if args.out else Path(f"plan-{name}-seed{args.seed}.jsonl")
    return output_file("--out", out)


def run_plan(args: argparse.Namespace) -> int:
    from planners.belief import BeliefConfig
    from planners.heli.mission import MissionOptions, MissionRun, summarize
    from scenarios.world import load_world

    out = _check(args)
    world = load_world(args.scenario, terrain=args.terrain)
    guide = guide_options(args, world)
    roadmap_s = guide.pop("roadmap_s", 0.0)
    options = MissionOptions(budget_s=None if args.episodes else args.budget, budget_episodes=args.episodes,
                             max_steps=args.max_steps, controller_only=args.controller_only,
                             perfect_information=args.perfect_information,
                             belief=BeliefConfig(num_particles=args.particles), **guide)
    results = []
    t0 = time.perf_counter()
    print(f"sm2p plan: scenario {args.scenario}, {args.runs} runs, "
          f"{f'{args.episodes} episodes' if args.episodes else f'{args.budget:g} s'} per step"
          f"{f', {args.jobs} jobs' if args.jobs > 1 else ''} -> {out}", file=sys.stderr)
    print(f"{'run':>4} {'outcome':>12} {'steps':>6} {'disc.reward':>12} {'episodes/step':>14} {'seconds':>8} "
          f"{'victim':>10} {'approach':>8}", file=sys.stderr)
    interrupted = False
    with out.open("a", encoding="utf-8") as fh:
        def record(result) -> None:
            results.append(result)
            fh.write(json.dumps({"scenario": args.scenario, **json.loads(result.to_json())}) + "\n")
            fh.flush()
            print(f"{result.run:>4} {result.outcome:>12} {result.steps:>6} {result.discounted_reward:>12.1f} "
                  f"{result.episodes_per_step:>14.0f} {result.seconds:>8.1f} {result.victim_chosen or '-':>10} "
                  f"{'-' if result.approach_steps is None else result.approach_steps:>8}", file=sys.stderr, flush=True)

        try:
            if args.jobs == 1:
                for k in range(args.runs):
                    record(MissionRun(world, options, seed=args.seed, run=k).fly())
            else:
                _fly_in_workers(args, options, record)
        except KeyboardInterrupt:
            interrupted = True
    results.sort(key=lambda r: r.run)
    summary = summarize(results)
    line = {"command": "plan", "scenario": args.scenario, "guide": args.guide, "region": args.region,
            "roadmap": options.roadmap_label, "roadmap_seed": guide.get("roadmap_seed"),
            "mission_solver": guide.get("mission_solver"), "roadmap_s": roadmap_s,
            "budget_s": None if args.episodes else args.budget, "episodes_per_step_budget": args.episodes,
            "seed": args.seed, "jobs": args.jobs, "controller_only": args.controller_only,
            "perfect_information": args.perfect_information, **summary, "seconds": round(time.perf_counter() - t0, 1), "results_file": str(out),
            "interrupted": interrupted}
    if results:
        print(f"success {summary['success_rate']:.1%} of {summary['runs']} | mean steps {summary['mean_steps']:.1f} | "
              f"mean discounted reward {summary['mean_discounted_reward']:.1f} | outcomes {summary['outcomes']}",
              file=sys.stderr)
    print(json.dumps(line))
    if interrupted:
        raise KeyboardInterrupt
    return 0


# ----- worker processes ---------------------------------------------------------------------------
# Each worker loads the world once (terrain and landing zones come from the cache) and flies whole
# runs; a run's generators depend only on (seed, run), so which worker flies it does not matter.
_WORKER: dict = {}


def _worker_init(scenario: str, terrain: str | None, options) -> None:
    import signal

    from scenarios.world import load_world

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    _WORKER["world"] = load_world(scenario, terrain=terrain)
    _WORKER["options"] = options


def _worker_fly(seed_run: tuple[int, int]):
    from planners.heli.mission import MissionRun

    seed, run = seed_run
    return MissionRun(_WORKER["world"], _WORKER["options"], seed=seed, run=run).fly()


def _fly_in_workers(args, options, record) -> None:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # fresh interpreters: no inherited threads or numba state
    pool = ctx.Pool(args.jobs, initializer=_worker_init, initargs=(args.scenario, args.terrain, options))
    finished = False
    try:
        for result in pool.imap_unordered(_worker_fly, [(args.seed, k) for k in range(args.runs)]):
            record(result)
        finished = True
    finally:
        if finished:
            pool.close()
        else:  # interrupted: the finished runs are on disk already; stop the runs in flight
            pool.terminate()
        pool.join()
