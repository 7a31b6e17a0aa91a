"""`sm2p bench sitl`: simulated flight throughput with all of the SITL's MAVLink traffic.

The SITL flies the scenario with the scripted rule-based pilot (no companion, no mission control), as
fast as it can (speedup inf), with its default telemetry streams (20.5 packets per step) sent over UDP
to a sink socket on loopback and every packet written to a tlog in a temporary directory; missions are
flown again with the next seed until `steps` steps are done. The rule-based pilot's own decisions are
inside the timing (a companion would spend its time in its own process). World loading and the
one-off cache builds are outside. Prints one JSON line: wall-clock steps_per_s, and steps per CPU
second of this process with the load average, since a shared machine slows the wall clock.
"""
from __future__ import annotations

import json
import socket
import tempfile
import time
from pathlib import Path

from scenarios.scenario import load_scenario
from scenarios.machine import load_1min, machine_info
from scenarios.world import load_world
from sim_bridge.run import RunOptions, prepare


def bench_sitl(scenario: str = "1", steps: int = 3000, terrain: str | None = None) -> dict:
    world = load_world(load_scenario(scenario), terrain=terrain)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    done = runs = packets = 0
    elapsed = cpu = 0.0
    outcomes: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="sm2p-bench-") as tmp:
        seed = 0
        while done < steps:
            opts = RunOptions(scenario=scenario, seed=seed, endpoints=(f"udpout:127.0.0.1:{port}",),
                              speedup=float("inf"), out_dir=Path(tmp), run_name=f"bench{seed}", pilot="scripted",
                              mission_control="none",
                              echo=False, progress_every_s=3600.0)
            run = prepare(opts, world=world)
            t, c = time.perf_counter(), time.process_time()
            outcome = run.sitl.run()
            elapsed += time.perf_counter() - t
            cpu += time.process_time() - c
            done += run.sitl.ac.step
            packets += run.sitl.router.stats["tx_packets"]
            outcomes[outcome.cause] = outcomes.get(outcome.cause, 0) + 1
            run.sitl.router.close()
            run.tlog.close()
            runs += 1
            seed += 1
    sink.close()
    return {"bench": "sitl", "steps_per_s": round(done / elapsed, 1), "steps_per_cpu_s": round(done / cpu, 1),
            "load_1min": load_1min(), "steps": done, "missions": runs,
            "mavlink_packets_per_step": round(packets / done, 2), "packets_per_s": round(packets / elapsed),
            "outcomes": outcomes, "scenario": world.scenario.name, "pilot": "scripted", "speedup": "inf",
            "mission_control": "none", "tlog": True,
            "machine": machine_info()}


def main_bench(args) -> int:
    print(json.dumps(bench_sitl(args.scenario, args.steps, args.terrain)), flush=True)
    return 0
