"""`sm2p bench companion`: how long the companion takes from an observation to its advice, in real time.

It flies `sm2p fly --realtime K` (the SITL paced K times faster than real time, the pilot acting at the
end of each step's 5/K s window) and reads the SITL's tlog, whose timestamps are the SITL's wall clock
at send and at receipt: the latency of step k is the arrival of SM2P_ADVICE for step k minus the
sending of step k's first GLOBAL_POSITION_INT, so it includes both UDP hops and the link thread. On
most steps that is the belief update, ABT's root move and the argmax; on steps that start a new tree
(the first, a pick-up, a mission change) it includes one planning budget.

The flood: from step `--flood-at` on, a process of its own (companion/flood.py) sends `--flood-rate`
messages a second (ATTITUDE claiming the vehicle's system id: they pass every filter of the link) to
the companion's port for `--flood-seconds`. `advice_latency_ms_p99` is over the steps outside the
flood; `flood_advice_late_ms` is the worst lateness of a step observed during the flood minus the
median lateness of the steps outside it (how much later than usual the pilot got the advice), where a
step's lateness is its latency less the planning its advice waits for by design (a fresh tree's budget,
a thin root's top-up: the companion's summary, `decision_ms`).
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from companion import mavlink as dialect
from scenarios.machine import load_1min, machine_info


_PORT_LINE = re.compile(r"companion on udp 127\.0\.0\.1:(\d+)")


def step_latencies(tlog: Path, sent_at: dict | None = None) -> dict[int, float]:
    """Per step: ms from the SITL sending the step's first GLOBAL_POSITION_INT to the advice arriving
    (`sent_at`, when given, gets each step's send time, wall seconds)."""
    log = dialect.connection(str(tlog))
    sent: dict[int, float] = {}
    latency: dict[int, float] = {}
    while True:
        m = log.recv_match()
        if m is None:
            break
        kind = m.get_type()
        t = float(getattr(m, "_timestamp", 0.0))
        if kind == "GLOBAL_POSITION_INT" and m.get_srcComponent() == 1:
            sent.setdefault(int(m.time_boot_ms) // 5000, t)
        elif kind == "SM2P_ADVICE" and int(m.step) in sent and int(m.step) not in latency:
            latency[int(m.step)] = 1e3 * (t - sent[int(m.step)])
    if sent_at is not None:
        sent_at.update(sent)
    return latency


def _fly_with_flood(cmd: list[str], args) -> tuple[int, str, str, dict]:
    """Run `sm2p fly`; once it names the companion's port, start the flood at step `flood_at` (the SITL
    starts right after that line). (exit code, stdout, stderr, the flood's own report)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err_lines: list[str] = []
    port: dict = {}
    seen = threading.Event()

    def read_stderr() -> None:
        for line in proc.stderr:
            err_lines.append(line)
            m = _PORT_LINE.search(line)
            if m and not seen.is_set():
                port["port"], port["t"] = int(m.group(1)), time.monotonic()
                seen.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    report: dict = {}
    while args.flood_rate > 0 and not seen.wait(0.5) and proc.poll() is None:
        continue                                    # the warm-up compiles before the line comes
    if args.flood_rate > 0 and seen.is_set():
        start = port["t"] + args.flood_at * 5.0 / args.speedup
        while time.monotonic() < start and proc.poll() is None:
            time.sleep(0.05)                        # a flight shorter than --flood-at ends before it
        if proc.poll() is None:
            flood = subprocess.run([sys.executable, "-m", "companion.flood", "--port", str(port["port"]), "--rate",
                                    f"{args.flood_rate:g}", "--seconds", f"{args.flood_seconds:g}", "--system", "1"],
                                   capture_output=True, text=True)
            if flood.returncode == 0 and flood.stdout.strip():
                report = json.loads(flood.stdout.strip().splitlines()[-1])
    out = proc.stdout.read()           # stderr is the reader thread's
    proc.wait()
    reader.join(5)
    return proc.returncode, out, "".join(err_lines), report


def _flood_figures(lat: dict, sent: dict, flood: dict, decision_ms: dict) -> tuple[dict, dict]:
    """(figures, the latencies of the steps outside the flood). A step's lateness is its latency less
    the planning its advice waits for by design (`decision_ms`: a fresh tree's budget, a thin root's
    top-up, from the companion's summary), so a flood that happens to cover a fresh tree's step is not
    counted late by that budget."""
    if not flood:
        return {"flood_rate_achieved": None, "flood_steps": 0, "flood_advice_late_ms": None}, lat
    inside = {k: v for k, v in lat.items() if flood["t_first"] <= sent.get(k, -1.0) <= flood["t_last"]}
    outside = {k: v for k, v in lat.items() if k not in inside}
    late = {k: v - float(decision_ms.get(str(k), 0.0)) for k, v in lat.items()}
    base = float(np.median([late[k] for k in outside])) if outside else float("nan")
    worst_step = max(inside, key=lambda k: late[k]) if inside else None
    worst = late[worst_step] if inside else float("nan")
    return {"flood_rate_achieved": flood.get("rate_achieved"), "flood_frames_sent": flood.get("frames_sent"),
            "flood_steps": len(inside), "flood_advice_latency_ms_max": round(max(inside.values()), 1) if inside else None,
            "flood_advice_late_ms": round(worst - base, 1), "flood_worst_step": worst_step,
            "flood_worst_step_latency_ms": round(lat[worst_step], 1) if inside else None,
            "flood_worst_step_decision_ms": float(decision_ms.get(str(worst_step), 0.0)) if inside else None,
            "lateness_ms_median": round(base, 1)}, outside


def _warm_up(args, out_dir: str) -> tuple[float, int, str]:
    """A one-step lockstep flight of the same scenario and terrain before the timed one, so that the
    kernels are compiled and the roadmap and landing zones cached: in a real-time flight the companion
    prepares them while the SITL already flies, and on a cold cache (any edit of a kernel's sources is
    one) that took the whole of a 40-step flight, which then measured no advice at all.
    (seconds, its exit code, its stderr)."""
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "companion.cli", "fly", "--scenario", args.scenario, "--max-steps", "1",
           "--episodes", "64", "--no-map", "--no-report", "--quiet", "--out-dir", out_dir, "--run-name", "warm-up",
           *_terrain_args(args)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    return time.perf_counter() - t0, proc.returncode, proc.stderr


def _terrain_args(args) -> list[str]:
    return ["--terrain", args.terrain] if args.terrain else []


def main_bench(args) -> int:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        warm_up_s, code, stderr = _warm_up(args, str(Path(tmp) / "warm-up"))
        if code not in (0, 3):        # 3: the mission failed, which a one-step flight always does
            print(stderr.rstrip(), file=sys.stderr)
            return 2 if code == 2 else 1   # 2: a user error (a bad --terrain), already one line
        cmd = [sys.executable, "-m", "companion.cli", "fly", "--scenario", args.scenario, "--realtime",
               f"{args.speedup:g}", "--budget", f"{args.budget:g}", "--max-steps", str(args.steps), "--no-map",
               "--quiet", "--out-dir", tmp, "--run-name", "bench", *_terrain_args(args)]
        code, stdout, stderr, flood = _fly_with_flood(cmd, args)
        if code not in (0, 3):
            print(stderr, file=sys.stderr)
            return 1
        line = json.loads(stdout.strip().splitlines()[-1])
        sent: dict = {}
        lat = step_latencies(Path(tmp) / "bench.tlog", sent)
        outcome = json.loads((Path(tmp) / "bench.json").read_text())
        decision_ms = json.loads((Path(tmp) / "bench-companion.json").read_text()).get("decision_ms", {})
    flood_figures, quiet = _flood_figures(lat, sent, flood, decision_ms)
    values = np.array(sorted(quiet.values())) if quiet else np.array([np.nan])
    window_ms = 5000.0 / args.speedup
    print(json.dumps({
        "bench": "companion", "machine": machine_info(), "load_1min": load_1min(),
        "scenario": args.scenario, "terrain": args.terrain or "the scenario's ($SM2P_TERRAIN if set)",
        "warm_up_s": round(warm_up_s, 1), "speedup": args.speedup, "step_window_ms": window_ms, "budget_s": args.budget,
        "steps": outcome.get("steps"), "advised_steps": outcome["pilot"]["with_advice"],
        "advice_latency_ms_median": round(float(np.median(values)), 1),
        "advice_latency_ms_p90": round(float(np.percentile(values, 90)), 1),
        "advice_latency_ms_p99": round(float(np.percentile(values, 99)), 1),
        "advice_latency_ms_max": round(float(values.max()), 1),
        "advice_latency_p99_beyond_budget_ms": round(float(np.percentile(values, 99)) - 1e3 * args.budget, 1),
        "late_advice": int(np.sum(np.array(list(lat.values())) > window_ms)) if lat else 0,
        **flood_figures,
        "mean_episodes_per_step": line["companion"]["mean_episodes_per_step"],
        "mean_belief_update_ms": line["companion"]["mean_belief_update_ms"],
        "bench_seconds": round(time.perf_counter() - t0, 1)}))
    return 0
