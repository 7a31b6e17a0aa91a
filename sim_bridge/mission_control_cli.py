"""`sm2p mission-control`: mission control as a separate process over any pymavlink URL."""
from __future__ import annotations

import json
import signal
import sys
import threading
import time

from companion import mavlink as dialect
from scenarios.world import load_world
from sim_bridge.mission_control import MissionControl, MissionControlConfig

EXIT_OK = 0
EXIT_NO_AUTOPILOT = 4     # the autopilot never answered / went silent before the end
EXIT_INTERRUPTED = 130


def run_mission_control(args) -> int:
    world = load_world(args.scenario, terrain=args.terrain)
    cfg = MissionControlConfig(fence_to_autopilot=not args.no_fence_to_autopilot)
    from companion.mavlink.signing import check_incoming, key_from_args, protected_ids, sign_outgoing

    key = key_from_args(args)
    conn = dialect.connection(args.connect, source_system=cfg.system, source_component=cfg.component)
    if key is not None:
        sign_outgoing(conn.mav, key)
        check_incoming(conn.mav, key, protected_ids(dialect.mavlink()))
    log_fh = open(args.log, "a", encoding="utf-8") if args.log else None
    echo = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    control = MissionControl(world, conn.mav, conn.mav.send, cfg, echo=echo, export_dir=args.export_plans)
    stop = []
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, lambda n, f: stop.append(n)) for s in (signal.SIGINT, signal.SIGTERM)}
    written = 0
    last_heard = time.monotonic()
    code = EXIT_OK
    try:
        while not stop:
            msg = conn.recv_match(blocking=True, timeout=0.05)
            while msg is not None:
                if msg.get_type() != "BAD_DATA":
                    control.handle(msg)
                    if (msg.get_srcSystem(), msg.get_srcComponent()) == cfg.autopilot:
                        last_heard = time.monotonic()
                msg = conn.recv_match(blocking=False)
            control.poll()
            if log_fh is not None:
                for rec in control.log[written:]:
                    log_fh.write(json.dumps(rec, default=str) + "\n")
                log_fh.flush()
                written = len(control.log)
            if control.outcome_text is not None and not control.busy():
                control.record("run_ended", text=control.outcome_text)
                break
            if time.monotonic() - last_heard > args.idle_timeout:
                control.record("autopilot_silent", seconds=args.idle_timeout)
                code = EXIT_NO_AUTOPILOT
                break
        if stop:
            code = EXIT_INTERRUPTED
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if log_fh is not None:
            for rec in control.log[written:]:
                log_fh.write(json.dumps(rec, default=str) + "\n")
            log_fh.close()
        conn.close()
    return code
