"""CLI of the simulator layer: `sm2p sitl`, `sm2p mission-control`, `sm2p bench sitl`."""
from __future__ import annotations

import math
from pathlib import Path

from scenarios.errors import UserError
from companion.mavlink.signing import add_signing_argument, key_from_args

RATE_NAMES = ("HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "GPS_RAW_INT", "ATTITUDE", "GLOBAL_POSITION_INT",
              "EXTENDED_SYS_STATE", "HOME_POSITION")

EXIT_CODES_HELP = ("exit codes: 0 mission success; 3 mission failed (collision, failed landing, no-fly zone, fuel, "
                   "step limit); 2 usage error (flag, scenario file, endpoint); 130 SIGINT / 143 SIGTERM "
                   "(partial outcome written with outcome \"interrupted\")")


def _speedup(text: str) -> float:
    if text.lower() in ("inf", "max"):
        return math.inf
    try:
        v = float(text)
    except ValueError:
        raise UserError(f"--speedup {text}: not a number (or inf)") from None
    if not v > 0:
        raise UserError(f"--speedup {text}: must be > 0")
    return v


def _prob(flag: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UserError(f"{flag} {text}: not a number") from None
    if not 0.0 <= v <= 1.0:
        raise UserError(f"{flag} {text}: must be within 0..1")
    return v


def parse_rates(items: list[str]) -> dict[int, int]:
    """--rate NAME=HZ (simulated time; 0 disables) -> {msg id: interval us or -1}."""
    from sim_bridge.telemetry import STREAM_NAMES

    ids = {name: mid for mid, name in STREAM_NAMES.items()}
    out = {}
    for item in items or ():
        name, _, hz = item.partition("=")
        mid = ids.get(name.strip().upper())
        if mid is None:
            raise UserError(f"--rate {item}: unknown stream (one of {', '.join(RATE_NAMES)})")
        try:
            f = float(hz)
        except ValueError:
            raise UserError(f"--rate {item}: HZ must be a number") from None
        if f < 0 or not math.isfinite(f):
            raise UserError(f"--rate {item}: HZ must be >= 0")
        out[mid] = -1 if f == 0 else int(round(1e6 / f))
    return out


def cmd_sitl(args) -> int:
    from sim_bridge.pilot import PilotConfig
    from sim_bridge.run import DEFAULT_ENDPOINTS, RunOptions, execute, prepare

    opts = RunOptions(scenario=args.scenario, seed=args.seed, terrain=args.terrain,
                      endpoints=tuple(args.endpoint or DEFAULT_ENDPOINTS), speedup=_speedup(args.speedup),
                      lockstep=args.lockstep, lockstep_timeout_s=args.lockstep_timeout, out_dir=Path(args.out_dir),
                      run_name=args.run_name, tlog=not args.no_tlog, mission_control=args.mission_control,
                      pilot=args.pilot,
                      pilot_config=PilotConfig(_prob("--pilot-deviation", args.pilot_deviation),
                                               _prob("--pilot-delay", args.pilot_delay)),
                      rates_us=parse_rates(args.rate), max_steps=args.max_steps, echo=not args.quiet,
                      signing_key=key_from_args(args))
    return execute(prepare(opts))


def cmd_mission_control(args) -> int:
    from sim_bridge.mission_control_cli import run_mission_control

    return run_mission_control(args)


def cmd_bench_sitl(args) -> int:
    from sim_bridge.bench import main_bench

    return main_bench(args)


def register(subparsers, bench) -> None:
    p = subparsers.add_parser(
        "sitl", help="simulated helicopter (paper eq. 2) speaking MAVLink 2 as system 1, component 1",
        description="Fly a scenario's truth with the shared helicopter model and speak MAVLink like an autopilot. "
                    "Writes OUT_DIR/RUN.json (outcome) and OUT_DIR/RUN.tlog.", epilog=EXIT_CODES_HELP)
    p.add_argument("--scenario", default="1", help="1, 2, 3 or a path to a scenario .toml (default 1)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: the scenario's seed)")
    p.add_argument("--terrain", default=None, help="terrain file (.obj TIN or .hgt); default: scenario / $SM2P_TERRAIN")
    p.add_argument("--speedup", default="1", help="simulated seconds per wall second (inf: as fast as possible)")
    p.add_argument("--lockstep", action="store_true",
                   help="each 5 s step waits for that step's SM2P_ADVICE (up to --lockstep-timeout)")
    p.add_argument("--lockstep-timeout", type=float, default=5.0, metavar="S",
                   help="wall seconds a lockstep step waits for advice before the pilot acts alone (default 5)")
    p.add_argument("--endpoint", action="append", metavar="URL",
                   help="udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT or a serial device; "
                        "repeatable (default udpout:127.0.0.1:14550)")
    p.add_argument("--mission-control", choices=("internal", "external", "none"), default="internal",
                   help="internal: run mission control inside this process (default); external: another process "
                        "(sm2p mission-control) plays the events; none: no ground station")
    p.add_argument("--pilot", choices=("advice", "scripted"), default="advice",
                   help="advice: follow SM2P_ADVICE (default); scripted: a built-in rule-based pilot, no companion")
    p.add_argument("--pilot-deviation", default="0", metavar="P", help="probability of another action than advised")
    p.add_argument("--pilot-delay", default="0", metavar="P", help="probability of applying the previous step's advice")
    p.add_argument("--rate", action="append", metavar="NAME=HZ",
                   help="default rate of a telemetry stream in simulated Hz (0 disables), e.g. GLOBAL_POSITION_INT=5")
    p.add_argument("--max-steps", type=int, default=None, help="override the scenario's step limit")
    p.add_argument("--out-dir", default="out", help="directory of the outcome JSON and the tlog (default out)")
    p.add_argument("--run-name", default=None, help="file name stem (default sitl-SCENARIO-seedS-TIME)")
    p.add_argument("--no-tlog", action="store_true", help="do not write a tlog")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    add_signing_argument(p)
    p.set_defaults(func=cmd_sitl, exit_without_teardown=True)

    m = subparsers.add_parser(
        "mission-control", help="the scenario's ground station (system 255, component 190) as its own process",
        description="Upload victims, hospital and fences to the companion with the mission protocol and play the "
                    "scenario's events; use with `sm2p sitl --mission-control external`.")
    m.add_argument("--scenario", default="1", help="1, 2, 3 or a path to a scenario .toml (default 1)")
    m.add_argument("--terrain", default=None, help="terrain file (for the ground elevations of the items)")
    m.add_argument("--connect", required=True, metavar="URL",
                   help="pymavlink URL of the SITL or a router, e.g. udpin:127.0.0.1:14551 or tcp:127.0.0.1:5760")
    m.add_argument("--log", default=None, metavar="FILE",
                   help="write every record (ACKs, uploads, events) as JSON lines")
    m.add_argument("--no-fence-to-autopilot", action="store_true", help="upload fences to the companion only")
    m.add_argument("--export-plans", default=None, metavar="DIR",
                   help="also write every plan version as a QGC WPL 110 file (MAVProxy wp/fence/rally load)")
    m.add_argument("--idle-timeout", type=float, default=30.0, metavar="S",
                   help="exit when the autopilot has been silent this long (default 30)")
    m.add_argument("--quiet", action="store_true", help="no record lines on stderr")
    add_signing_argument(m)
    m.set_defaults(func=cmd_mission_control)

    b = bench.add_parser("sitl", help="simulated steps per second of the SITL with its MAVLink traffic")
    b.add_argument("--scenario", default="1")
    b.add_argument("--steps", type=int, default=4000, help="simulated steps to time (default 4000)")
    b.add_argument("--terrain", default=None)
    b.set_defaults(func=cmd_bench_sitl)
