"""`sm2p campaign` and `sm2p bench campaign` (registered from companion/commands.py; nothing heavy is
imported until a command runs)."""
from __future__ import annotations

import json
import sys
import tempfile
import time

from scenarios.cli_types import positive_float as _positive_float
from scenarios.cli_types import positive_int as _positive_int
from scenarios.errors import UserError
from scenarios.machine import load_1min, machine_info


def _add_run_args(p, scenarios_default: str, graphs_default: int, runs_default: int) -> None:
    p.add_argument("--scenarios", default=scenarios_default, metavar="LIST",
                   help=f"the paper's scenarios to fly, e.g. 1,2,3 (default {scenarios_default})")
    p.add_argument("--graphs", type=_positive_int, default=graphs_default, metavar="N",
                   help=f"roadmap seeds 0..N-1, the paper's graphs 1..N (default {graphs_default})")
    p.add_argument("--runs", type=_positive_int, default=runs_default, metavar="N",
                   help=f"runs per scenario, graph, budget and region rule (default {runs_default})")
    p.add_argument("--seed", type=int, default=0, metavar="K",
                   help="first run seed: runs fly seeds K..K+N-1 (default 0)")
    p.add_argument("--budget", type=_positive_float, default=None, metavar="S",
                   help="planning seconds per step (default 1)")
    p.add_argument("--budgets", default=None, metavar="LIST",
                   help="several planning budgets in seconds per step, e.g. 0.25,0.5,1 (the success-budget curve)")
    p.add_argument("--episodes", default=None, metavar="E[,E...]",
                   help="a fixed number of ABT episodes per step instead of seconds (reproducible bit for bit); "
                        "a list gives a curve")
    p.add_argument("--via", choices=("model", "mavlink"), default="model",
                   help="model: the closed loop of `sm2p plan`; mavlink: each run as `sm2p fly` (SITL and companion "
                        "as processes over loopback UDP)")
    p.add_argument("--terrain", metavar="FILE", help="terrain file (default: $SM2P_TERRAIN, else the scenario's)")
    p.add_argument("--region", default="mass", metavar="mass|mean[,..]",
                   help="the belief's mission region: most particle mass (default), the mean state (the paper's), "
                        "or both (mass,mean)")
    p.add_argument("--guide", choices=("roadmap", "straight"), default="roadmap",
                   help="mission guide: the SSP over the SPARS roadmap (default) or straight legs (baseline; "
                        "no graphs)")
    p.add_argument("--mission-solver", choices=("sweep", "ssipp", "ssipp-hroc"), default="sweep",
                   help="mission SSP solver (default sweep)")
    p.add_argument("--pilot-deviation", type=float, default=0.0, metavar="P",
                   help="--via mavlink: the SITL's pilot flies another action than advised with probability P")
    p.add_argument("--pilot-delay", type=float, default=0.0, metavar="P",
                   help="--via mavlink: the SITL's pilot flies the previous step's advice with probability P")
    p.add_argument("--deviation-model", type=float, default=None, metavar="P",
                   help="--via mavlink: the companion expects the pilot to fly another action than advised with "
                        "probability P (default 0.1, as sm2p fly)")
    p.add_argument("--particles", type=_positive_int, default=2000, metavar="N", help="belief particles (default 2000)")
    p.add_argument("--max-steps", type=_positive_int, default=None, metavar="N",
                   help="step limit (default: the scenario's)")
    p.add_argument("--workers", type=_positive_int, default=None, metavar="N",
                   help="local cluster of N single-threaded worker processes (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="submit to a running Dask scheduler, e.g. tcp://host:8786 (start its workers with "
                        "--nthreads 1)")


def register(subparsers, bench) -> None:
    p = subparsers.add_parser(
        "campaign", help="the paper's Tables 1-5 from many runs, on a local Dask cluster or a running one",
        description="Fly every (scenario, graph, run seed, budget, region rule) and write DIR/runs.jsonl (one line "
                    "per finished run; a restart with the same arguments redoes none of them), Tables 1-5 and the "
                    "failure analysis as Markdown and CSV, and pictures. Prints Table 1.",
        epilog="exit codes: 0 done; 1 some runs raised (left for the next start); 2 usage error; 130 interrupted")
    _add_run_args(p, "1,2,3", 10, 100)
    p.add_argument("--out", default="campaign", metavar="DIR", help="the campaign folder (default ./campaign)")
    p.add_argument("--mean-ci", choices=("t", "bootstrap"), default="t",
                   help="95 %% interval of a mean: Student's t (default) or a percentile bootstrap")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-tracks", action="store_true", help="no track pictures (they load each scenario's world)")
    p.set_defaults(func=run_campaign)

    b = bench.add_parser("campaign", help="runs per hour and the overhead of a run beyond its planning, one JSON line")
    _add_run_args(b, "1", 1, 4)
    b.set_defaults(func=run_bench, bench_default_episodes="50")


def _open(args):
    from companion.campaign.config import plan_from_args
    from companion.campaign.store import RunStore

    plan = plan_from_args(args)
    return plan, RunStore(plan.out_dir, plan.settings)


def report(plan, records, method: str, tracks: bool = True) -> dict:
    from companion.campaign import pictures, tables

    keys = {s.key for s in plan.specs()}
    mine = [r for r in records if r["key"] in keys]
    md = tables.write_all(mine, plan.out_dir, method)
    worlds = {}

    def world_for(s):
        from scenarios.world import load_world

        if s not in worlds:
            worlds[s] = load_world(s, terrain=plan.settings.terrain)
        return worlds[s]

    pictures.write_all(mine, plan.out_dir, world_for if tracks else None)
    return md


def run_campaign(args) -> int:
    from companion.campaign import runner

    plan, store = _open(args)
    try:
        total = len(plan.specs())
        todo = total - len([s for s in plan.specs() if s.key in store.done])
        where = plan.scheduler or f"a local cluster of {plan.workers or runner.default_workers()} workers"
        print(f"sm2p campaign: {total} runs ({total - todo} done already, {todo} to fly) via {plan.settings.via} "
              f"on {where} -> {plan.out_dir}", file=sys.stderr, flush=True)
        interrupted = False
        try:
            outcome = runner.run(plan, store, progress=not args.no_progress)
        except KeyboardInterrupt:
            interrupted, outcome = True, None
        md = report(plan, store.records, args.mean_ci, tracks=not args.no_tracks)
    finally:
        store.close()
    print(md["table1"], end="")
    print(f"sm2p campaign: tables, failure analysis and pictures in {plan.out_dir}", file=sys.stderr)
    if interrupted:
        print("sm2p campaign: interrupted; the finished runs are kept, start it again to go on", file=sys.stderr)
        return 130
    return 1 if outcome.errors else 0


def run_overheads(records, received: dict, ready_at: dict) -> list[tuple[float, float]]:
    """Per run, its wall time beyond its planning, in two parts: (the campaign's: the wait between its
    worker's previous task -- or that worker's preparation, `ready_at[worker]` -- and its start, its time
    on the worker around the closed loop (the world, roadmap and kernels taken from the process's cache,
    or loaded on a worker's first run), the way back to this process; the closed loop's: the run's own
    wall time beyond its planning -- belief updates, root moves, the mission SSP, the truth's exact
    collision checks)."""
    by_worker: dict = {}
    for r in records:
        by_worker.setdefault(r["worker"], []).append(r)
    out = []
    for worker, rs in by_worker.items():
        rs = sorted(rs, key=lambda r: r["started_at"])
        free = ready_at.get(worker, rs[0]["started_at"])
        for r in rs:
            gap = max(0.0, r["started_at"] - free)
            back = max(0.0, received.get(r["key"], r["finished_at"]) - r["finished_at"])
            around = max(0.0, r["finished_at"] - r["started_at"] - r["wall_time_s"])
            out.append((gap + around + back, max(0.0, r["wall_time_s"] - r["planning_s"])))
            free = r["finished_at"]
    return out


def run_bench(args) -> int:
    """1 scenario x 1 graph x 4 runs (default) at a small episode budget on the local cluster: runs per
    hour (from the graphs prepared to the last result) and a run's mean overhead beyond its planning
    time (run_overheads)."""
    from companion.campaign import runner
    from companion.campaign.config import plan_from_args
    from companion.campaign.store import RunStore

    if args.budget is None and args.budgets is None and args.episodes is None:
        args.episodes = args.bench_default_episodes
    load0 = load_1min()
    with tempfile.TemporaryDirectory(prefix="sm2p-bench-campaign-") as d:
        args.out = d
        plan = plan_from_args(args)
        with RunStore(plan.out_dir, plan.settings) as store:
            t0 = time.perf_counter()
            outcome = runner.run(plan, store, progress=False)
            records = list(store.records)
    if outcome.errors:
        raise UserError(f"bench campaign: run {outcome.errors[0][0]} raised {outcome.errors[0][1]}")
    runs = len(records)
    # Per worker, when its last preparation finished; a worker that prepared nothing (`--via mavlink`:
    # no preloads) was free from the first preparation on, when the runs could start.
    first_ready = min((p["finished_at"] for p in outcome.prepared), default=min(r["started_at"] for r in records))
    ready: dict = {r["worker"]: first_ready for r in records}
    for p in outcome.prepared:
        ready[p["worker"]] = max(ready.get(p["worker"], first_ready), p["finished_at"])
    elapsed = max(outcome.received.values()) - first_ready
    over = run_overheads(records, outcome.received, ready)
    planning = sum(r["planning_s"] for r in records)
    line = {"bench": "campaign", "via": plan.settings.via, "guide": plan.settings.guide,
            "budget": records[0]["budget"], "runs": runs, "workers": outcome.workers,
            "runs_per_hour": round(3600.0 * runs / elapsed, 1) if elapsed > 0 else None,
            "overhead_per_run_s": round(sum(a + b for a, b in over) / runs, 3),
            "campaign_overhead_per_run_s": round(sum(a for a, _ in over) / runs, 3),
            "campaign_overhead_max_s": round(max(a for a, _ in over), 3),
            "loop_overhead_per_run_s": round(sum(b for _, b in over) / runs, 3),
            "mean_run_wall_s": round(sum(r["wall_time_s"] for r in records) / runs, 2),
            "mean_planning_s": round(planning / runs, 2), "mean_steps": round(sum(r["steps"] for r in records) / runs, 1),
            "elapsed_s": round(elapsed, 1), "cluster_start_s": round(outcome.cluster_s, 1),
            "prepare_s": round(max((p["seconds"] for p in outcome.prepared), default=0.0), 1),
            "total_s": round(time.perf_counter() - t0, 1),
            "load_1min": [load0, load_1min()], "machine": machine_info()}
    print(json.dumps(line))
    return 0
