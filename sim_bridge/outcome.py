"""The result of a SITL run as JSON, written atomically (temp file + rename).

While the run goes on the file is rewritten every few seconds with outcome "running", so even a killed
process leaves its progress; at the end (also after SIGINT/SIGTERM, as "interrupted") it holds the
final result, with the flown track (north, east metres of the truth at each step's start, the points
of the tlog's SIM_STATE). Exit codes of `sm2p sitl` are here too.
"""
from __future__ import annotations

import json
import platform
import time
from pathlib import Path

from scenarios.atomic import atomic_write

EXIT_SUCCESS = 0          # the mission succeeded
EXIT_USAGE = 2            # a bad flag, scenario file or endpoint (UserError)
EXIT_MISSION_FAILED = 3   # collision, failed landing, no-fly zone, fuel, step limit
EXIT_INTERRUPTED = 130    # SIGINT or SIGTERM: the partial result was written with outcome "interrupted"
SCHEMA = "sm2p.sitl.outcome/1"


def exit_code(outcome: str) -> int:
    return {"success": EXIT_SUCCESS, "failure": EXIT_MISSION_FAILED}.get(outcome, EXIT_INTERRUPTED)


def write_json_atomic(path: Path, data: dict) -> None:
    with atomic_write(path, "w", make_parents=True) as fh:
        json.dump(data, fh, indent=1, default=_jsonable)
        fh.write("\n")


def _jsonable(x):
    if hasattr(x, "item"):
        return x.item()
    if isinstance(x, (set, tuple)):
        return list(x)
    return str(x)


def outcome_record(sitl, *, running: bool = False, tlog: str | None = None, extra: dict | None = None) -> dict:
    ac = sitl.ac
    sc = ac.world.scenario
    o = ac.outcome
    picked = ac.picked_up[0] if ac.picked_up else None
    rec = {
        "schema": SCHEMA,
        "scenario": sc.name,
        "scenario_file": sc.label,
        "outcome": "running" if running or o is None else o.outcome,
        "cause": None if running or o is None else o.cause,
        "detail": None if running or o is None else o.detail,
        "steps": ac.step,
        "sim_time_s": ac.step * ac.world.model.vehicle.dt_s,
        "wall_time_s": round(time.monotonic() - sitl.wall_started, 3),
        "reward": ac.ledger.to_dict(),
        "victim_picked_up": picked,
        "victims_picked_up": list(ac.picked_up),
        "victims_attempted": sorted(ac.attempted),
        "victims_announced": sorted(ac.announced),
        "patients_on_board": ac.patients,
        "goal_conditions_met": ac.goal_conditions_met,
        "final_state": ac.state_dict(),
        "track": sitl.track,
        "events": ac.events,
        "pilot": dict(sitl.pilot.stats),
        "advice": {"messages": sitl.advice_messages, "rejected": sitl.advice_rejected,
                   "lockstep_timeouts": sitl.lockstep_timeouts},
        "mavlink": dict(sitl.router.stats),
        "config": {"speedup": sitl.cfg.speedup, "lockstep": sitl.cfg.lockstep,
                   "lockstep_timeout_s": sitl.cfg.lockstep_timeout_s},
        "tlog": tlog,
        "host": {"python": platform.python_version(), "machine": platform.machine()},
    }
    for p in sitl.participants:
        control = getattr(p, "control", None)
        if control is not None:
            rec["mission_control"] = control.log
    if extra:
        rec.update(extra)
    return rec
