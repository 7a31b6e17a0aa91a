"""Assembling and running one SITL mission: world, truth, pilot, ports, tlog, mission control, outcome."""
from __future__ import annotations

import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion import mavlink as dialect
from scenarios.errors import UserError
from scenarios.scenario import load_scenario
from scenarios.world import load_world
from sim_bridge.aircraft import Aircraft, TruthConfig
from sim_bridge.mission_control import MissionControlConfig, PipeParticipant
from sim_bridge.outcome import EXIT_INTERRUPTED, exit_code, outcome_record, write_json_atomic
from sim_bridge.pilot import PilotConfig, PilotModel
from sim_bridge.scripted import ScriptedAdvisor
from sim_bridge.sitl import Sitl, SitlConfig
from companion.mavlink.links import PipePort, TcpServer, UdpInPort, open_endpoint, parse_endpoint
from companion.mavlink.router import Router
from companion.mavlink.tlog import TlogWriter

DEFAULT_ENDPOINTS = ("udpout:127.0.0.1:14550",)
SIGNAL_EXIT = {"SIGINT": EXIT_INTERRUPTED, "SIGTERM": 143}


@dataclass(frozen=True)
class RunOptions:
    scenario: str = "1"
    seed: int | None = None
    terrain: str | None = None
    endpoints: tuple[str, ...] = DEFAULT_ENDPOINTS
    speedup: float = 1.0
    lockstep: bool = False
    lockstep_timeout_s: float = 5.0
    out_dir: Path = Path("out")
    run_name: str | None = None
    tlog: bool = True
    mission_control: str = "internal"      # internal | external | none
    pilot: str = "advice"                  # advice | scripted
    pilot_config: PilotConfig = PilotConfig()
    rates_us: dict = field(default_factory=dict)
    max_steps: int | None = None
    signing_key: bytes | None = None       # MAVLink 2 signing of every link (companion/mavlink/signing.py)
    progress_every_s: float = 5.0
    echo: bool = True


@dataclass
class PreparedRun:
    sitl: Sitl
    options: RunOptions
    outcome_path: Path
    tlog_path: Path | None
    tlog: TlogWriter | None
    seed: int
    endpoints: list[str]


def _describe(endpoint) -> str:
    if isinstance(endpoint, (UdpInPort, TcpServer)):
        host, port = endpoint.bound_address[:2]
        kind = "udpin" if isinstance(endpoint, UdpInPort) else "tcpin"
        return f"{kind}:{host}:{port}"
    return endpoint.name


def prepare(opts: RunOptions, world=None) -> PreparedRun:
    """Build everything of a run without starting it (tests drive `sitl` themselves)."""
    if opts.speedup <= 0 or math.isnan(opts.speedup):
        raise UserError("--speedup: must be > 0 (inf for as fast as possible)")
    if opts.lockstep_timeout_s <= 0:
        raise UserError("--lockstep-timeout: must be > 0")
    if opts.mission_control not in ("internal", "external", "none"):
        raise UserError("--mission-control: must be internal, external or none")
    if opts.pilot not in ("advice", "scripted"):
        raise UserError("--pilot: must be advice or scripted")
    if opts.max_steps is not None and opts.max_steps <= 0:
        raise UserError("--max-steps: must be positive")
    for url in opts.endpoints:
        parse_endpoint(url)  # a mistyped URL fails before the world is built
    if world is None:
        world = load_world(load_scenario(opts.scenario), terrain=opts.terrain)
    seed = opts.seed if opts.seed is not None else world.scenario.seed
    ss_motion, ss_sensor, ss_pilot = np.random.SeedSequence(seed).spawn(3)
    aircraft = Aircraft(world, np.random.default_rng(ss_motion), np.random.default_rng(ss_sensor), TruthConfig())
    if opts.max_steps is not None:
        aircraft.max_steps = opts.max_steps
    pilot = PilotModel(opts.pilot_config, np.random.default_rng(ss_pilot))
    name = opts.run_name or f"sitl-{world.scenario.name}-seed{seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    out_dir = Path(opts.out_dir)
    tlog_path = out_dir / f"{name}.tlog" if opts.tlog else None
    tlog = TlogWriter(tlog_path) if tlog_path else None
    mod = dialect.mavlink()
    router = Router(mod, 1, 1, tlog, signing_key=opts.signing_key)
    opened = []
    try:
        for url in opts.endpoints:
            ep = open_endpoint(url)
            opened.append(ep)
            router.add(ep)
    except BaseException:
        for ep in opened:
            ep.close()
        if tlog:
            tlog.close()
        raise
    participants = []
    if opts.mission_control == "internal":
        sitl_end, mc_end = PipePort.pair("pipe:mission-control", "pipe:sitl")
        router.add(sitl_end)
        echo = (lambda line: print(line, file=sys.stderr, flush=True)) if opts.echo else None
        participants.append(PipeParticipant(world, mod, mc_end, MissionControlConfig(), echo=echo,
                                            signing_key=opts.signing_key))
    cfg = SitlConfig(speedup=opts.speedup, lockstep=opts.lockstep, lockstep_timeout_s=opts.lockstep_timeout_s,
                     wait_for_events=opts.mission_control != "none", rates_us=dict(opts.rates_us))
    advisor = ScriptedAdvisor(world) if opts.pilot == "scripted" else None
    sitl = Sitl(aircraft, pilot, router, cfg, participants=participants, advisor=advisor)
    # The first landing check and the first exact collision check build their caches: not mid-flight.
    world.collision.check_exact(world.start_state)
    if world.victims:
        world.landing_zones.over_landing_zone(np.zeros(1), np.zeros(1))
    return PreparedRun(sitl, opts, out_dir / f"{name}.json", tlog_path, tlog, seed,
                       [_describe(ep) for ep in opened])


def execute(run: PreparedRun) -> int:
    """Run to the end (or a signal), write the outcome, close everything; the exit code."""
    sitl = run.sitl
    extra = {"seed": run.seed, "endpoints": run.endpoints}
    tlog_str = str(run.tlog_path) if run.tlog_path else None
    next_write = [time.monotonic() + run.options.progress_every_s]

    def progress(s: Sitl) -> None:
        if time.monotonic() >= next_write[0]:
            write_json_atomic(run.outcome_path, outcome_record(s, running=True, tlog=tlog_str, extra=extra))
            next_write[0] = time.monotonic() + run.options.progress_every_s

    sitl.on_progress = progress
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda num, frame: sitl.stop(signal.Signals(num).name))
    try:
        if run.options.echo:
            print(f"sm2p sitl: {sitl.world.scenario.name} seed {run.seed}, MAVLink 2 system 1 component 1 on "
                  f"{', '.join(run.endpoints) or 'no endpoint'}; outcome -> {run.outcome_path}", file=sys.stderr,
                  flush=True)
        outcome = sitl.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        record = outcome_record(sitl, tlog=tlog_str, extra=extra)
        write_json_atomic(run.outcome_path, record)
        sitl.router.close()
        if run.tlog is not None:
            run.tlog.close()
    if run.options.echo:
        print(f"sm2p sitl: {outcome.outcome} ({outcome.cause}: {outcome.detail}) after {outcome.step} steps, "
              f"discounted reward {sitl.ac.ledger.discounted:.1f}", file=sys.stderr, flush=True)
    if outcome.outcome == "interrupted":
        return SIGNAL_EXIT.get(sitl.stop_reason, EXIT_INTERRUPTED)
    return exit_code(outcome.outcome)
