"""`sm2p bench companion`: how long the companion takes from an observation to its advice, in real time.

It flies `sm2p fly --realtime K` (the SITL paced K times faster than real time, the pilot acting at the
end of each step's 5/K s window) and reads the SITL's tlog, whose timestamps are the SITL's wall clock
at send and at receipt: the latency of step k is the arrival of SM2P_ADVICE for step k minus the
sending of step k's first GLOBAL_POSITION_INT, so it includes both UDP hops and the link thread. On
most steps that is the belief update, ABT's root move and the argmax; on steps that start a new tree
(the first, a pick-up, a mission change) it includes one planning budget.
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import sm2p_dialect


def step_latencies(tlog: Path) -> dict[int, float]:
    """Per step: ms from the SITL sending the step's first GLOBAL_POSITION_INT to the advice arriving."""
    log = sm2p_dialect.connection(str(tlog))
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
    return latency


def main_bench(args) -> int:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "companion.cli", "fly", "--scenario", args.scenario, "--realtime",
               f"{args.speedup:g}", "--budget", f"{args.budget:g}", "--max-steps", str(args.steps), "--no-map",
               "--quiet", "--out-dir", tmp, "--run-name", "bench"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode not in (0, 3):
            print(proc.stderr, file=sys.stderr)
            return 1
        line = json.loads(proc.stdout.strip().splitlines()[-1])
        lat = step_latencies(Path(tmp) / "bench.tlog")
        outcome = json.loads((Path(tmp) / "bench.json").read_text())
    values = np.array(sorted(lat.values())) if lat else np.array([np.nan])
    window_ms = 5000.0 / args.speedup
    print(json.dumps({
        "bench": "companion", "platform": platform.platform(), "cpu_count": os.cpu_count(),
        "python": platform.python_version(), "load_1min": round(os.getloadavg()[0], 2),
        "scenario": args.scenario, "speedup": args.speedup, "step_window_ms": window_ms, "budget_s": args.budget,
        "steps": outcome.get("steps"), "advised_steps": outcome["pilot"]["with_advice"],
        "advice_latency_ms_median": round(float(np.median(values)), 1),
        "advice_latency_ms_p90": round(float(np.percentile(values, 90)), 1),
        "advice_latency_ms_max": round(float(values.max()), 1),
        "late_advice": int(np.sum(values > window_ms)),
        "mean_episodes_per_step": line["companion"]["mean_episodes_per_step"],
        "mean_belief_update_ms": line["companion"]["mean_belief_update_ms"],
        "bench_seconds": round(time.perf_counter() - t0, 1)}))
    return 0
