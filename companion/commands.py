"""`sm2p fly` (the main job) and `sm2p companion` (the co-pilot attached to a MAVLink stream).

`sm2p fly` flies one mission end to end over MAVLink: the SITL helicopter (with its mission control
and pilot model) runs as its own process, `sm2p sitl --lockstep --speedup inf`, talking UDP on the
loopback to the companion in this process. Lockstep: each 5 s step waits for the companion's advice,
so the result does not depend on how fast the machine is; the companion plans `--budget` seconds a
step. It prints one JSON line (the SITL's outcome with the companion's statistics) and exits like
`sm2p sitl` (0 success, 3 mission failed, 2 usage error, 130/143 interrupted).
"""
from __future__ import annotations

import json
import math
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

from scenarios.cli_types import output_dir, positive_float, positive_int, rate
from planners.heli.guide_args import add_guide_args, guide_options
from scenarios.errors import UserError
from companion.mavlink.signing import SIGNING_ENV, add_signing_argument, key_from_args, load_key

def _check_common(args) -> None:
    """The output directory; the scenario and terrain files are checked by their loaders."""
    output_dir("--out-dir", args.out_dir)


def _copilot_config(args, lockstep: bool, world=None, worker_faults=None):
    from companion.copilot import CopilotConfig
    from planners.belief import BeliefConfig
    from planners.heli.mission import MissionOptions

    guide = guide_options(args, world)
    guide.pop("roadmap_s", None)
    planning = MissionOptions(budget_s=None if args.episodes else args.budget, budget_episodes=args.episodes,
                              belief=BeliefConfig(num_particles=args.particles, deviation_prob=args.deviation_model),
                              **guide)
    # One seed decides a run: `fly` without --seed gives the SITL the scenario's seed, and the planner the same.
    seed = args.seed if args.seed is not None else (world.scenario.seed if world is not None else 0)
    return CopilotConfig(planning=planning, lockstep=lockstep, mission_wait_s=args.mission_wait, seed=seed,
                         worker_faults=worker_faults)


def _add_planning_args(p) -> None:
    p.add_argument("--budget", type=positive_float, default=1.0, metavar="S",
                   help="planning seconds per step (default 1.0)")
    p.add_argument("--episodes", type=positive_int, metavar="E",
                   help="plan a fixed number of ABT episodes per step instead of --budget seconds")
    p.add_argument("--particles", type=positive_int, default=2000, metavar="N", help="SIR particles (default 2000)")
    p.add_argument("--deviation-model", type=rate, default=0.1, metavar="P",
                   help="the belief expects the pilot to fly another action than advised with probability P "
                        "(default 0.1; 0: the advice is always flown)")
    add_guide_args(p)
    p.add_argument("--mission-wait", type=positive_float, default=10.0, metavar="S",
                   help="the first advice waits this long for the uploaded victims and hospital (default 10)")


# ----- sm2p companion ---------------------------------------------------------------------------
def run_companion(args) -> int:
    from companion.fault_injection import from_env
    from companion.session import CompanionSession, SessionOptions
    from scenarios.scenario import load_scenario
    from companion.mavlink.links import parse_endpoint

    _check_common(args)
    worker_faults = from_env()     # the test/bench hook, SM2P_INJECT_WORKER_FAULT (fault_injection.py)
    for url in args.connect or ():
        parse_endpoint(url, "--connect")   # a mistyped URL fails before the world is built
    scenario = load_scenario(args.scenario)
    name = args.name or f"companion-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    options = SessionOptions(endpoints=tuple(args.connect or ("udpin:0.0.0.0:14550",)), system=args.system,
                             out_dir=Path(args.out_dir), name=name, tlog=not args.no_tlog,
                             signing_key=key_from_args(args))

    def prepare(stage):
        """While the link heartbeats BOOT: the world, the mission guide (a roadmap may be built)."""
        from scenarios.world import load_world

        world = load_world(scenario, terrain=args.terrain)
        stage("the mission guide")
        return world, _copilot_config(args, args.lockstep, world, worker_faults)

    # The link first: on the link and heartbeating (BOOT) while the world loads and the kernels compile.
    session = CompanionSession(None, options, prepare=prepare, warm="isolated",
                               budget_s=None if args.episodes else args.budget)
    print(f"sm2p companion: {scenario.name}, component 191 on {', '.join(options.endpoints)}; "
          f"summary -> {session.summary_path}", file=sys.stderr, flush=True)
    summary = session.run()
    print(json.dumps({"command": "companion", "stopped_by": session.stop_reason, **_short(summary)}))
    return {"SIGINT": 130, "SIGTERM": 143}.get(session.stop_reason or "", 0)


MISSION_REPORT = ("guide", "roadmap", "roadmap_seed", "mission_solver", "region", "policy_versions", "victim_chosen",
                  "approach_steps")


def _short(summary: dict) -> dict:
    keep = ("advice_sent", "steps_observed", "gaps", "faults", "replans", "takeoffs", "reboots", "outside_map_steps",
            "pickups", "mean_planning_ms", "mean_episodes_per_step", "mean_belief_update_ms", "telemetry_rejected",
            "autopilot")
    return {k: summary.get(k) for k in keep}


# ----- sm2p fly ---------------------------------------------------------------------------------
def run_fly(args) -> int:
    from companion.fault_injection import from_env
    from companion.session import CompanionSession, SessionOptions
    from companion.sitl_child import SitlChild
    from scenarios.jit import kernels_warm
    from scenarios.world import load_world

    _check_common(args)
    worker_faults = from_env()     # the test/bench hook, SM2P_INJECT_WORKER_FAULT (fault_injection.py)
    for flag, p in (("--pilot-deviation", args.pilot_deviation), ("--pilot-delay", args.pilot_delay)):
        if not 0.0 <= p <= 1.0:
            raise UserError(f"{flag} {p:g}: a probability must be within [0, 1]")
    out_dir = Path(args.out_dir)
    world = load_world(args.scenario, terrain=args.terrain)
    seed = args.seed if args.seed is not None else world.scenario.seed
    name = args.run_name or f"fly-{world.scenario.name}-seed{seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    if not args.no_map:
        from scenarios.map_picture import write_map   # matplotlib: half a second of imports

        write_map(world, out_dir / f"{name}_map.png", dpi=110)
    realtime = args.realtime is not None
    if realtime and not args.episodes:
        # The advice must reach the pilot inside the step's wall window (5/K s): plan at most half of it.
        args.budget = min(args.budget, 0.5 * 5.0 / args.realtime)
    # --signing: a fresh key for this flight, handed to the SITL in its environment (not on its command
    # line, where any user of the machine could read it).
    key_text = secrets.token_hex(32) if args.signing else None
    copilot = _copilot_config(args, lockstep=not realtime, world=world, worker_faults=worker_faults)
    # The SITL's process is forked here, while this one is still single-threaded and already holds the
    # world and the imports (companion/sitl_child.py); it starts flying at `launch`, once the port exists.
    proc = SitlChild.prefork()
    session = None
    try:
        options = SessionOptions(endpoints=("udpin:127.0.0.1:0",), copilot=copilot,
                                 out_dir=out_dir, name=f"{name}-companion",
                                 signing_key=load_key(key_text) if key_text else None)
        # The link heartbeats BOOT from here; the SITL starts now and its lockstep waits while it hears BOOT,
        # so its start (world, landing zones) runs beside the planner's warm-up. On a cold numba cache
        # the kernels compile in a child process, so that this process keeps answering the SITL's mission
        # uploads and heartbeating while they compile (in-process, numba's compiler held the link thread
        # for seconds on busy cores); on a warm one they are only loaded, here.
        session = CompanionSession(world, options, warm=True if kernels_warm() else "isolated")
        port = session.link.bound_port
        argv = _sitl_argv(args, seed, port, out_dir, name, realtime)
        mode = f"real time x{args.realtime:g}" if realtime else "lockstep"
        print(f"sm2p fly: {world.scenario.name} seed {seed}, SITL ({mode}) <-> companion on udp 127.0.0.1:{port}, "
              f"{f'{args.episodes} episodes' if args.episodes else f'{args.budget:g} s'} per step -> "
              f"{out_dir}/{name}.*", file=sys.stderr, flush=True)
        # The SITL ignores the terminal's Ctrl-C (its own session): we stop it, so that the companion's
        # summary and the SITL's partial outcome are both written.
        proc.launch(argv, {SIGNING_ENV: key_text})
    except BaseException:
        proc.abandon()
        if session is not None:
            session.link.stop()
        raise
    try:
        summary = session.run(until=lambda: proc.poll() is not None)   # warms up first, signals handled
    finally:
        _stop_sitl(proc, session.stop_reason)
    code = proc.returncode
    line = _fly_line(world, seed, out_dir, name, code, summary, session, signed=bool(key_text))
    line["report"] = _fly_report(out_dir / f"{name}.tlog", out_dir, args, world)
    print(json.dumps(line))
    if session.stop_reason:
        return {"SIGINT": 130, "SIGTERM": 143}[session.stop_reason]
    return code if code in (0, 3, 130, 143) else 1


def _stop_sitl(proc, stop_reason: str | None) -> None:
    """The SITL ignores the terminal's Ctrl-C: stop it with the signal the companion got (SIGTERM when
    the companion ended on its own), so that it writes its partial outcome; kill it after 20 s."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT if stop_reason == "SIGINT" else signal.SIGTERM)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _fly_line(world, seed: int, out_dir: Path, name: str, code: int, summary: dict, session, signed: bool) -> dict:
    """`sm2p fly`'s JSON line: the SITL's outcome file (or why there is none), the mission report, the
    companion's summary and the files written."""
    outcome_path = out_dir / f"{name}.json"
    try:
        outcome = json.loads(outcome_path.read_text())
    except (OSError, ValueError):
        outcome = {"outcome": "unknown", "detail": f"the SITL wrote no outcome (exit {code})"}
    return {"command": "fly", "scenario": world.scenario.name, "seed": seed,
            **{k: outcome.get(k) for k in ("outcome", "cause", "detail", "steps")},
            "discounted_reward": (outcome.get("reward") or {}).get("discounted"),
            "landing_bonus_discounted": (outcome.get("reward") or {}).get("landing_bonus_discounted"),
            "picked_up": outcome.get("victims_picked_up"), "wall_time_s": outcome.get("wall_time_s"),
            **{k: summary.get(k) for k in MISSION_REPORT},
            "signed": signed, "sitl_mavlink": outcome.get("mavlink"),
            "companion": _short(summary), "outcome_file": str(outcome_path),
            "tlogs": [str(out_dir / f"{name}.tlog"), str(session.tlog_path)]}


def _sitl_argv(args, seed: int, port: int, out_dir: Path, name: str, realtime: bool) -> list[str]:
    """The `sm2p sitl` command line of `sm2p fly`'s SITL, speaking to the companion's port."""
    budget = args.budget if not args.episodes else 1.0
    timing = (["--speedup", f"{args.realtime:g}"] if realtime else
              ["--lockstep", "--speedup", "inf", "--lockstep-timeout", f"{max(60.0, 4 * budget + 10):g}"])
    argv = ["sitl", "--scenario", args.scenario, "--seed", str(seed), *timing,
            "--endpoint", f"udpout:127.0.0.1:{port}", "--out-dir", str(out_dir), "--run-name", name,
            "--pilot-deviation", str(args.pilot_deviation), "--pilot-delay", str(args.pilot_delay)]
    if args.terrain:
        argv += ["--terrain", args.terrain]
    if args.max_steps:
        argv += ["--max-steps", str(args.max_steps)]
    if args.quiet:
        argv.append("--quiet")
    return argv


def _fly_report(tlog: Path, out_dir: Path, args, world) -> str | None:
    """The flight pictures and RUN-report.html from the SITL's tlog (no pictures with --no-map)."""
    if args.no_report or not tlog.is_file():
        return None
    from companion.report import make_report

    report = make_report(tlog, out_dir, scenario=args.scenario, terrain=args.terrain, world=world,
                         pictures=not args.no_map)
    return str(report.files["html"])


def run_bench(args) -> int:
    from companion.bench import main_bench

    if not (math.isfinite(args.flood_rate) and args.flood_rate >= 0):
        raise UserError(f"--flood-rate {args.flood_rate:g}: messages per second, 0 or more")

    return main_bench(args)


def run_bench_faults(args) -> int:
    from companion.bench_faults import main_bench_faults

    return main_bench_faults(args)


# ----- sm2p replay ------------------------------------------------------------------------------
def run_replay(args) -> int:
    from companion.replay import replay
    from scenarios.world import load_world

    path = Path(args.tlog)
    if not path.is_file():
        raise UserError(f"{path}: tlog not found")
    out = Path(args.out) if args.out else None
    if out is not None and not out.parent.is_dir():
        raise UserError(f"--out {out}: directory {out.parent} does not exist")
    world = load_world(args.scenario, terrain=args.terrain)
    result = replay(path, world, _copilot_config(args, lockstep=True, world=world))
    if out is not None:
        with out.open("w", encoding="utf-8") as fh:
            for rec in result.steps:
                fh.write(json.dumps(rec) + "\n")
    print(json.dumps({"command": "replay", "tlog": str(path), "advice": len(result.steps),
                      "recorded_advice": result.recorded, "agreement": result.agreement,
                      **_short(result.summary)}))
    return 0


def register(subparsers, bench) -> None:
    _register_fly(subparsers)
    _register_companion(subparsers)
    _register_replay(subparsers)
    _register_benches(bench)
    # The evaluation campaigns (companion/campaign): `sm2p campaign` and `sm2p bench campaign`.
    from companion.campaign.cli import register as register_campaign

    register_campaign(subparsers, bench)


def _register_fly(subparsers) -> None:
    p = subparsers.add_parser(
        "fly", help="the main job: fly a scenario end to end, SITL helicopter <-> companion over MAVLink",
        description="Fly one mission over MAVLink: the SITL helicopter (mission control, pilot model) in lockstep "
                    "with the co-pilot companion, which plans each 5 s step and publishes SM2P_ADVICE. Writes the "
                    "outcome JSON, both tlogs, the companion's summary and the map picture to --out-dir.",
        epilog="exit codes: 0 mission success; 3 mission failed; 2 usage error; 130 SIGINT / 143 SIGTERM")
    p.add_argument("--scenario", default="1", help="1, 2, 3 or a path to a scenario .toml (default 1)")
    p.add_argument("--terrain", help="terrain file (.obj lon/lat/m TIN or .hgt SRTM tile); else $SM2P_TERRAIN, "
                                     "else the scenario's terrain.source")
    p.add_argument("--seed", type=int, default=None, help="truth noise seed (default: the scenario's)")
    p.add_argument("--out-dir", default="out", help="where results go (default ./out)")
    p.add_argument("--run-name", default=None, help="file name stem (default fly-SCENARIO-seedS-TIME)")
    p.add_argument("--pilot-deviation", type=float, default=0.0, metavar="P",
                   help="the simulated pilot applies another action with probability P")
    p.add_argument("--pilot-delay", type=float, default=0.0, metavar="P",
                   help="the simulated pilot applies the previous step's advice with probability P")
    p.add_argument("--max-steps", type=positive_int, default=None, help="override the scenario's step limit")
    p.add_argument("--realtime", type=positive_float, default=None, metavar="K",
                   help="instead of lockstep, the SITL runs K times faster than real time and the pilot acts at the "
                        "end of each step's 5/K s window with whatever advice has arrived (the budget is capped at "
                        "half the window)")
    p.add_argument("--signing", action="store_true",
                   help="MAVLink 2 signing on both sides with a fresh random key (unsigned mission, fence, command "
                        "and advice traffic refused)")
    p.add_argument("--no-map", action="store_true",
                   help="no pictures: neither the map nor the flight and timeline figures (the report page keeps "
                        "its tables)")
    p.add_argument("--no-report", action="store_true",
                   help="no report page either (campaigns: the tlogs, the outcome and the summary are kept, and "
                        "`sm2p report TLOG` makes the page later)")
    p.add_argument("--quiet", action="store_true", help="no SITL progress lines on stderr")
    _add_planning_args(p)
    p.set_defaults(func=run_fly, exit_without_teardown=True)


def _register_companion(subparsers) -> None:
    c = subparsers.add_parser(
        "companion", help="the co-pilot attached to a MAVLink stream (component 191 of the vehicle's system)",
        description="Attach to an aircraft's MAVLink stream: latch its system id, ask for telemetry, take victims "
                    "(mission), hospital (rally) and no-fly zones (fence) by the mission protocol, and publish "
                    "SM2P_ADVICE + STATUSTEXT every 5 s step. Runs until Ctrl-C; writes its tlog and summary.")
    c.add_argument("--connect", action="append", metavar="URL",
                   help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial device; "
                        "repeatable (default udpin:0.0.0.0:14550)")
    c.add_argument("--scenario", default="1", help="the mission map: 1, 2, 3 or a scenario .toml (default 1)")
    c.add_argument("--terrain", help="terrain file (default: $SM2P_TERRAIN, else the scenario's)")
    c.add_argument("--system", type=positive_int, default=None,
                   help="the vehicle's system id (default: latched from the first autopilot heartbeat)")
    c.add_argument("--lockstep", action="store_true",
                   help="the autopilot waits for each advice: plan the whole budget every step")
    c.add_argument("--seed", type=int, default=0, help="planner seed (default 0)")
    c.add_argument("--out-dir", default="out", help="where the tlog and summary go (default ./out)")
    c.add_argument("--name", default=None, help="file name stem (default companion-SCENARIO-TIME)")
    c.add_argument("--no-tlog", action="store_true", help="do not write a tlog")
    add_signing_argument(c)
    _add_planning_args(c)
    c.set_defaults(func=run_companion)


def _register_replay(subparsers) -> None:
    r = subparsers.add_parser(
        "replay", help="a recorded tlog through the companion again, its advice compared with the recorded one",
        description="Read a tlog (the SITL's or the companion's), latch the vehicle, take the recorded uploads and "
                    "telemetry, and decide every step again. With --episodes and the recorded run's --seed and "
                    "--particles the advice is the recorded advice step for step.")
    r.add_argument("tlog", help="the .tlog file")
    r.add_argument("--scenario", default="1", help="the mission map: 1, 2, 3 or a scenario .toml (default 1)")
    r.add_argument("--terrain", help="terrain file (default: $SM2P_TERRAIN, else the scenario's)")
    r.add_argument("--seed", type=int, default=0, help="planner seed of the recorded run (default 0)")
    r.add_argument("--out", metavar="FILE.jsonl", help="one JSON line per step's advice")
    _add_planning_args(r)
    r.set_defaults(func=run_replay)


def _register_benches(bench) -> None:
    b = bench.add_parser("companion", help="observation-to-advice latency of the companion flying in real time")
    b.add_argument("--scenario", default="1")
    b.add_argument("--speedup", type=positive_float, default=5.0,
                   help="the SITL's pace, simulated seconds per wall second (default 5: a 1 s step window)")
    b.add_argument("--budget", type=positive_float, default=0.4, help="planning seconds per step (default 0.4)")
    b.add_argument("--steps", type=positive_int, default=60, help="steps to fly (default 60)")
    b.add_argument("--terrain", help="terrain file (default: $SM2P_TERRAIN, else the scenario's)")
    b.add_argument("--flood-at", type=positive_int, default=20, metavar="K",
                   help="the flood starts at step K (default 20)")
    b.add_argument("--flood-rate", type=float, default=10_000.0, metavar="R",
                   help="flood messages per second (default 10000; 0: no flood)")
    b.add_argument("--flood-seconds", type=positive_float, default=10.0, metavar="S",
                   help="how long the flood lasts (default 10)")
    b.set_defaults(func=run_bench)

    f = bench.add_parser("faults", help="the fault matrix: the companion against a scripted foreign autopilot, "
                                        "each fault in turn (heartbeat gaps, missed advice, alive, logs intact)")
    f.add_argument("--scenario", default="1", help="the mission map: 1, 2, 3 or a scenario .toml (default 1)")
    f.add_argument("--speedup", type=positive_float, default=5.0,
                   help="the autopilot's clock, simulated seconds per wall second (default 5: a 1 s step window)")
    f.add_argument("--budget", type=positive_float, default=0.4, help="planning seconds per step (default 0.4)")
    f.add_argument("--guide", choices=("roadmap", "straight"), default="roadmap",
                   help="the companion's mission guide (default roadmap, the companion's own default)")
    f.add_argument("--seed", type=int, default=0, help="the companion's and the autopilot's seed (default 0)")
    f.add_argument("--recovery", type=positive_int, default=4, metavar="N",
                   help="quiet epochs after each fault, counted with it (default 4)")
    f.add_argument("--boot-timeout", type=positive_float, default=900.0, metavar="S",
                   help="seconds the companion may take to heartbeat ACTIVE (cold caches compile; default 900)")
    f.add_argument("--out-dir", default="out", help="where the companion's tlog and summary go (default ./out)")
    f.set_defaults(func=run_bench_faults)
