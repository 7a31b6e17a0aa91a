"""`sm2p bench faults`: the fault matrix of issue 11. `sm2p companion` (a process of its own, a signing key
set, the worker-fault hook armed for two of the faults) flies against the bench vehicle
(fault_flight.py: system 42, its own clock `--speedup` times the wall, no SM2P_PILOT_REPORT), and the
faults of fault_matrix.py are played in turn, each for its time and then `--recovery` epochs of quiet.
Prints one JSON line: per fault `heartbeat_max_gap_s`, `advice_missed_epochs`, `alive`, `log_intact` and
what the user saw (fault_measure.py says how each is counted); `targets_met` says whether every fault
met the targets (gap <= 1.5 s, no missed epoch outside the fault's own, alive, intact). Exit 0 when it
ran (targets met or not), 1 when the companion could not be flown at all.
"""
from __future__ import annotations

import json
import math
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

from companion.fault_flight import BenchVehicle
from companion.fault_injection import ENV as WORKER_FAULT_ENV
from companion.fault_matrix import matrix
from scenarios.machine import load_1min, machine_info
from companion.fault_measure import TlogFollower, epochs, max_gap, said, summary_ok
from scenarios.cli_types import output_dir
from scenarios.errors import UserError
from companion.mavlink.mission_protocol import MISSION, RALLY, PlanUploader
from companion.mavlink.plan_items import rally_items, victim_items, victim_number
from companion.mavlink.signing import SIGNING_ENV

ROOT = Path(__file__).resolve().parents[1]
MS_PER_STEP = 5000
BOOT_OFFSET_S = 600.0         # the autopilot was up 10 minutes before the companion heard it
BOOT_OFFSET_STEP = int(BOOT_OFFSET_S * 1000) // MS_PER_STEP
PREROLL_STEPS = 14            # mission upload, the first tree, a few quiet steps before the first fault
TARGET_GAP_S = 1.5
TICK_S = 0.005


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def fault_steps(fault, speedup: float) -> int:
    return math.ceil(fault.seconds * speedup * 1000.0 / MS_PER_STEP - 1e-9)


def schedule(faults, first: int, speedup: float, recovery_steps: int) -> list[tuple[int, object]]:
    """(start, fault) for each fault, back to back with `recovery_steps` quiet epochs after each; `start`
    counts the vehicle's steps since it came into range (its step number is BOOT_OFFSET_STEP + start
    until the reboot, which is played last)."""
    out, step = [], first
    for f in faults:
        out.append((step, f))
        step += fault_steps(f, speedup) + recovery_steps
    return out


class Bench:
    """What the faults act on: the vehicle, the companion's port, key, world and files."""

    def __init__(self, args, world, out_dir: Path) -> None:
        self.args, self.world, self.root = args, world, str(ROOT)
        self.port = _free_udp_port()
        self.key = secrets.token_bytes(32)
        self.name = "bench-faults"
        self.summary_path = out_dir / f"{self.name}.json"
        self.tlog = TlogFollower(out_dir / f"{self.name}.tlog")
        self.vehicle = BenchVehicle(self.port, world, speedup=args.speedup, seed=args.seed, signing_key=self.key,
                                    boot_offset_s=BOOT_OFFSET_S)
        self.window_s = MS_PER_STEP / 1000.0 / args.speedup
        self.proc: subprocess.Popen | None = None
        self.max_tick_gap_s = 0.0       # the bench loop's own longest pass: a stalled bench is said, not hidden
        self._last_tick = None
        self.stalls: list[str] = []     # where the bench loop was when it stalled over a second
        self.flying = True              # the watchdog's: after the flight, reading the tlog is no stall
        threading.Thread(target=self._watch, name="bench-watchdog", daemon=True).start()

    def _watch(self) -> None:
        """Names the bench's own stalls (the loop not ticking for over a second): its figures then
        measure the bench, and the JSON says so."""
        main = threading.main_thread().ident
        said = None
        while True:
            time.sleep(0.25)
            last = self._last_tick
            if not self.flying or last is None or time.monotonic() - last < 1.0 or said == last:
                continue
            said = last
            frame = sys._current_frames().get(main)
            where = traceback.extract_stack(frame)[-3:] if frame is not None else []
            self.stalls.append(" < ".join(f"{Path(f.filename).name}:{f.lineno} {f.name}" for f in reversed(where)))

    def summary(self) -> dict:
        return summary_ok(self.summary_path) or {}

    def start_companion(self, out_dir: Path, worker_faults: str) -> None:
        a = self.args
        cmd = [sys.executable, "-m", "companion.cli", "companion", "--connect", f"udpin:127.0.0.1:{self.port}",
               "--scenario", a.scenario, "--budget", f"{a.budget:g}", "--guide", a.guide, "--seed", str(a.seed),
               "--out-dir", str(out_dir), "--name", self.name]
        env = dict(os.environ, **{SIGNING_ENV: self.key.hex(), WORKER_FAULT_ENV: worker_faults})
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, start_new_session=True)

    def _tick(self, fault=None) -> None:
        now = time.monotonic()
        if self._last_tick is not None:
            self.max_tick_gap_s = max(self.max_tick_gap_s, now - self._last_tick)
        self._last_tick = now
        self.vehicle.tick()
        if fault is not None:
            fault.tick(self)
        time.sleep(TICK_S)

    def run_for(self, seconds: float, fault=None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._tick(fault)

    def run_until(self, flown: int, fault=None, timeout_s: float = 600.0) -> None:
        """Until the vehicle has flown `flown` steps since it came into range."""
        end = time.monotonic() + timeout_s
        while self.vehicle.steps_flown < flown and time.monotonic() < end:
            self._tick(fault)

    def alive(self, since: float) -> bool:
        return self.proc.poll() is None and any(t >= since for t, _ in self.vehicle.record.beats)


def _wait_active(bench: Bench, timeout_s: float) -> float:
    """Tick until the companion heartbeats ACTIVE; seconds it took (UserError-free: RuntimeError if never)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        bench.vehicle.tick()
        beats = bench.vehicle.record.beats
        if beats and beats[-1][1] == 4:
            return time.monotonic() - t0
        if bench.proc.poll() is not None:
            break
        time.sleep(0.02)
    raise RuntimeError("the companion never heartbeat ACTIVE")


def _upload_mission(bench: Bench) -> None:
    w, v = bench.world, bench.vehicle
    victims = [(x.lat, x.lon, x.elevation, victim_number(x.name, i)) for i, x in enumerate(w.victims)
               if x.announced_step == 0]
    h = w.hospital
    for mtype, items in ((MISSION, victim_items(victims)), (RALLY, rally_items([(h.lat, h.lon, h.elevation)]))):
        up = PlanUploader(v.ap.mav, v.ap.mav.send, v.ap.system, 191, mtype, items)
        v.uploads.append(up)
        up.start()
        end = time.monotonic() + 30.0
        while not up.finished and time.monotonic() < end:
            bench.run_for(0.02)
        v.uploads.remove(up)
        if up.result != 0:
            raise RuntimeError(f"the mission upload failed ({up.error or up.result})")


def _play(bench: Bench, start: int, fault, recovery_steps: int) -> dict:
    """The fault from step boundary `start` for its steps, then the recovery epochs; what was measured."""
    bench.run_until(start)
    t_a = time.time()
    bench.max_tick_gap_s = 0.0
    fault.start(bench)
    bench.run_until(start + fault_steps(fault, bench.args.speedup), fault)
    fault.stop(bench)
    t_stop = time.time()
    bench.run_until(start + fault_steps(fault, bench.args.speedup) + recovery_steps)
    t_b = time.time()
    summary = summary_ok(bench.summary_path)
    result = {"heartbeat_max_gap_s": round(max_gap(bench.vehicle.record.beats, t_a, t_b), 2), "window": (t_a, t_b)}
    counted = epochs(bench.vehicle.record, t_a, t_b, bench.window_s, t_stop)
    result["advice_missed_epochs"] = counted.pop("advice_missed_epochs")
    result["alive"] = bench.alive(t_b - 2.0)
    result["log_intact"] = summary is not None       # and the tlog's window, once the companion has stopped
    result.update(counted)
    result.update(said(bench.vehicle.record, t_a, t_b))
    result.update(fault.facts(bench))
    result["bench_max_tick_s"] = round(bench.max_tick_gap_s, 2)
    return result


def _targets_met(r: dict) -> bool:
    return r["heartbeat_max_gap_s"] <= TARGET_GAP_S and r["advice_missed_epochs"] == 0 and r["alive"] \
        and r["log_intact"]


def _stop_companion(bench: Bench) -> tuple[int | None, str]:
    if bench.proc.poll() is None:
        bench.proc.send_signal(signal.SIGTERM)
    try:
        _, err = bench.proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        bench.proc.kill()
        _, err = bench.proc.communicate()
    return bench.proc.returncode, err


def _interrupted(signum, frame) -> None:
    raise KeyboardInterrupt


def check_args(args) -> None:
    window = 5.0 / args.speedup
    if args.budget > 0.5 * window:
        raise UserError(f"--budget {args.budget:g}: more than half the step's {window:g} s window at --speedup "
                        f"{args.speedup:g} (the advice could not arrive in time)")


def main_bench_faults(args) -> int:
    from scenarios.world import load_world

    check_args(args)
    out_dir = output_dir("--out-dir", args.out_dir)
    world = load_world(args.scenario)
    t0, load0 = time.perf_counter(), load_1min()
    bench = Bench(args, world, out_dir)
    plan = schedule(matrix(), PREROLL_STEPS, args.speedup, args.recovery)
    hooks = ",".join(f.worker_fault(BOOT_OFFSET_STEP + start) for start, f in plan if f.worker_fault is not None)
    # SIGTERM as Ctrl-C: either way the companion (in a session of its own) is stopped, not orphaned.
    previous = signal.signal(signal.SIGTERM, _interrupted)
    bench.start_companion(out_dir, hooks)
    results: dict[str, dict] = {}
    boot_s = None
    try:
        boot_s = _wait_active(bench, args.boot_timeout)
        bench.vehicle.go()
        _upload_mission(bench)
        for start, fault in plan:
            print(f"sm2p bench faults: {fault.name} at step {BOOT_OFFSET_STEP + start}", file=sys.stderr, flush=True)
            results[fault.name] = _play(bench, start, fault, args.recovery)
            results[fault.name]["start_step"] = BOOT_OFFSET_STEP + start
    except RuntimeError as exc:
        code, err = _stop_companion(bench)
        print(f"sm2p bench faults: {exc} (companion exit {code}): {err.strip()[-2000:]}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # The companion runs in its own session (the terminal's Ctrl-C does not reach it): stopped here,
        # it writes its summary and closes its tlog in --out-dir.
        _stop_companion(bench)
        raise
    finally:
        bench.vehicle.close()
        signal.signal(signal.SIGTERM, previous)
    bench.flying = False
    code, err = _stop_companion(bench)
    bench.tlog.read_new()
    for r in results.values():
        t_a, t_b = r.pop("window")
        r["heartbeat_max_gap_sent_s"] = round(max_gap(bench.tlog.beats_sent, t_a, t_b), 2)
        r["log_intact"] = bool(r["log_intact"] and bench.tlog.intact_within(t_a, t_b))
    final = summary_ok(bench.summary_path) or {}
    advised = len(bench.vehicle.record.advice)
    log_final = bool(bench.tlog.bad == 0 and bench.tlog.tail_bytes() == 0 and final.get("advice_sent", 0) >= advised)
    print(json.dumps({
        "bench": "faults", "machine": machine_info(), "load_1min": [load0, load_1min()],
        "scenario": args.scenario, "guide": args.guide,
        "speedup": args.speedup, "step_window_s": bench.window_s, "budget_s": args.budget,
        "recovery_epochs": args.recovery, "companion_boot_s": round(boot_s, 1), "worker_fault_hook": hooks,
        "faults": results, "targets_met": all(_targets_met(r) for r in results.values()),
        "targets_missed": [n for n, r in results.items() if not _targets_met(r)],
        "companion_exit": code, "log_intact_at_exit": log_final, "tlog_records": bench.tlog.records,
        "advice_received": advised, "vehicle_floor_holds": bench.vehicle.floor_holds,
        "bench_stalls": bench.stalls[:5],
        "files": [str(bench.tlog.path), str(bench.summary_path)],
        "bench_seconds": round(time.perf_counter() - t0, 1)}))
    return 0
