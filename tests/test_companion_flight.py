"""The companion flying the SITL over MAVLink: in lockstep every step gets its advice, the pilot follows
it, scenario 2's no-fly zone reaches the companion as a fence; `sm2p fly` end to end as a process, its
files (outcome, both tlogs, summary) and its usage errors."""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import pytest
from pymavlink import mavutil

from companion import mavlink as dialect
from companion_support import FAST_PLANNING, running_companion
from test_sitl_support import running_sitl, world

# Every test here flies the SITL or runs `sm2p` processes: 13-100 s each, measured.
pytestmark = pytest.mark.slow


def test_lockstep_flight_every_step_advised(tmp_path):
    w = world("1")
    with running_companion(tmp_path / "c", w) as (session, port):
        with running_sitl(tmp_path / "s", endpoints=(f"udpout:127.0.0.1:{port}",), speedup=float("inf"),
                          lockstep=True, lockstep_timeout_s=90.0, max_steps=14) as (run, _):
            run_thread_wait(run, 240)
    sitl = run.sitl
    assert sitl.ac.outcome is not None and sitl.ac.outcome.cause == "step_limit"
    assert sitl.lockstep_timeouts == 0
    assert sitl.pilot.stats["with_advice"] == 14 and sitl.pilot.stats["without_advice"] == 0
    s = session.copilot.summary()
    assert s["advice_sent"] >= 14 and s["faults"] == 0 and s["gaps"] == 0
    assert s["victims"] == ["Victim #1 (item 0)"] and s["autopilot"] == [1, 1]
    assert s["interval_results"]["33"] == 0


def test_scenario_2_zone_arrives_as_a_fence_and_is_repaired(tmp_path):
    w = world("2")
    # Enough episodes to climb over the ridge ahead of scenario 2's start (24 a step hit it at step 6).
    planning = replace(FAST_PLANNING, budget_episodes=160)
    with running_companion(tmp_path / "c", w, planning=planning) as (session, port):
        with running_sitl(tmp_path / "s", scenario="2", endpoints=(f"udpout:127.0.0.1:{port}",),
                          speedup=float("inf"), lockstep=True, lockstep_timeout_s=90.0, max_steps=18) as (run, _):
            run_thread_wait(run, 240)
    s = session.copilot.summary()
    assert run.sitl.lockstep_timeouts == 0
    assert s["zones"], s            # the block_current_leg circle of step 15
    assert s["replans"] >= 1 and s["faults"] == 0
    # The zone reached the live tree as ABT's history correction (a repair report), not a rebuild.
    # (Measured: step 16, 9 episodes under the root just after its move, none through the zone; the
    # correction itself is tested in test_heli_online.py.)
    assert s["repairs"], s
    r = s["repairs"][0]
    assert r["step"] >= 15 and not r["rebuilt"] and r["episodes_total"] > 0, r
    assert 0 <= r["episodes_affected"] <= r["episodes_total"], r


def run_thread_wait(run, seconds: float) -> None:
    import time

    deadline = time.monotonic() + seconds
    while run.sitl.ac.outcome is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert run.sitl.ac.outcome is not None, "the flight did not end in time"


def _fly(tmp_path, *args, timeout=300):
    cmd = [sys.executable, "-m", "companion.cli", "fly", "--out-dir", str(tmp_path), "--run-name", "f", "--no-map",
           "--quiet", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_fly_end_to_end_writes_its_files(tmp_path):
    proc = _fly(tmp_path, "--episodes", "24", "--particles", "300", "--max-steps", "8")
    assert proc.returncode == 3, proc.stderr                       # the step limit: a failed mission
    line = json.loads(proc.stdout.strip().splitlines()[-1])
    assert line["command"] == "fly" and line["outcome"] == "failure" and line["cause"] == "step_limit"
    assert line["steps"] == 8 and line["companion"]["advice_sent"] >= 8
    outcome = json.loads((tmp_path / "f.json").read_text())
    assert outcome["pilot"]["with_advice"] == 8
    summary = json.loads((tmp_path / "f-companion.json").read_text())
    assert summary["advice_sent"] == line["companion"]["advice_sent"]
    # Both tlogs are pymavlink tlogs; the companion's advice is in both (sent by one, received by the other).
    for path in (tmp_path / "f.tlog", tmp_path / "f-companion.tlog"):
        log = dialect.connection(str(path))
        steps = []
        while True:
            m = log.recv_match()      # (type= filters by the ids of mavutil's global dialect: not ours)
            if m is None:
                break
            if m.get_type() != "SM2P_ADVICE":
                continue
            assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)
            steps.append(m.step)
        assert sorted(set(steps)) == list(range(8)), path
    plain = mavutil.mavlink_connection(str(tmp_path / "f-companion.tlog"))
    assert plain.recv_match(type="HEARTBEAT") is not None


def _advice_of(tlog) -> list:
    log = dialect.connection(str(tlog))
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            return out
        if m.get_type() == "SM2P_ADVICE":
            out.append((m.step, m.suggested_action, m.expected_value, m.mean_lat, m.mean_lon, m.episodes))


@pytest.mark.slow
def test_one_seed_decides_the_whole_flight(tmp_path):
    """`sm2p fly` without --seed is the scenario's seed for the SITL *and* the planner: the same flight
    as --seed 1 (scenario 1's), advice for advice; --seed 2 is another flight."""
    runs = {}
    for label, extra in (("default", []), ("seed1", ["--seed", "1"]), ("seed2", ["--seed", "2"])):
        out = tmp_path / label
        proc = _fly(out, "--episodes", "16", "--particles", "200", "--max-steps", "5", *extra)
        assert proc.returncode == 3, proc.stderr
        summary = json.loads((out / "f-companion.json").read_text())
        runs[label] = (summary["config"]["seed"], _advice_of(out / "f-companion.tlog"),
                       json.loads((out / "f.json").read_text()).get("steps"))
    assert runs["default"][0] == 1 and runs["seed1"][0] == 1 and runs["seed2"][0] == 2
    assert len(runs["default"][1]) == 5
    assert runs["default"][1] == runs["seed1"][1]
    assert runs["seed2"][1] != runs["seed1"][1]


def test_fly_and_companion_usage_errors_are_one_line(tmp_path):
    for args, flag in ((["--scenario", "9"], "9: scenario file not found"), (["--pilot-deviation", "2"], "--pilot-deviation"),
                       (["--budget", "0"], "--budget"), (["--terrain", str(tmp_path / "none.hgt")], "terrain file not found")):
        proc = _fly(tmp_path, *args, timeout=60)
        assert proc.returncode == 2, (args, proc.stderr)
        assert flag in proc.stderr and "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "companion", "--connect", "udp:nowhere",
                          "--out-dir", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--connect udp:nowhere" in bad.stderr and "Traceback" not in bad.stderr


def test_replaying_the_flights_tlog_gives_the_same_advice(tmp_path):
    proc = _fly(tmp_path, "--episodes", "24", "--particles", "300", "--max-steps", "10")
    assert proc.returncode == 3, proc.stderr
    for tlog in ("f-companion.tlog", "f.tlog"):
        out = tmp_path / f"{tlog}.jsonl"
        # The recorded run's seed: `fly` without --seed plans with the scenario's (1), as its SITL flies.
        rep = subprocess.run([sys.executable, "-m", "companion.cli", "replay", str(tmp_path / tlog), "--episodes",
                              "24", "--particles", "300", "--seed", "1", "--out", str(out)], capture_output=True,
                             text=True, timeout=300)
        assert rep.returncode == 0, rep.stderr
        line = json.loads(rep.stdout.strip().splitlines()[-1])
        assert line["advice"] == 10 and line["recorded_advice"] == 10
        assert line["agreement"] == 1.0, out.read_text()
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "replay", str(tmp_path / "f.json")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_real_time_every_step_advised_inside_its_window(tmp_path):
    """Not lockstep: the SITL paces 1 s a step and the pilot acts at the end of each window; the
    companion plans 0.2 s a step and ends the executing action's planning when the observation comes."""
    proc = _fly(tmp_path, "--realtime", "5", "--budget", "0.2", "--particles", "500", "--max-steps", "12")
    assert proc.returncode == 3, proc.stderr
    outcome = json.loads((tmp_path / "f.json").read_text())
    assert outcome["cause"] == "step_limit"
    pilot = outcome["pilot"]
    # The first step may start before the mission upload is done; every later one has its advice.
    assert pilot["with_advice"] >= 11, pilot
    assert pilot.get("delays", 0) == 0


def test_fly_signed_every_frame_and_advice_accepted(tmp_path):
    proc = _fly(tmp_path, "--signing", "--episodes", "24", "--particles", "300", "--max-steps", "6")
    assert proc.returncode == 3, proc.stderr
    line = json.loads(proc.stdout.strip().splitlines()[-1])
    assert line["signed"] and line["steps"] == 6
    assert line["sitl_mavlink"]["rx_signature_refused"] == 0
    outcome = json.loads((tmp_path / "f.json").read_text())
    assert outcome["pilot"]["with_advice"] == 6 and outcome["advice"]["rejected"] == 0
    # Every frame either side sent carries a signature (incompat flag 1, 13 trailing bytes).
    for path, source in ((tmp_path / "f.tlog", (1, 1)), (tmp_path / "f-companion.tlog", (1, 191))):
        log = dialect.connection(str(path))
        seen = 0
        while True:
            m = log.recv_match()
            if m is None:
                break
            if (m.get_srcSystem(), m.get_srcComponent()) == source and m.get_type() != "BAD_DATA":
                assert m.get_msgbuf()[2] & 1, (path, m.get_type())
                seen += 1
        assert seen > 20


def test_the_companion_flies_through_mavproxy(tmp_path):
    """MAVProxy as the router between the SITL (with its mission control) and the companion: the
    uploads, the telemetry requests and the advice all pass through it."""
    from test_sitl_tools import free_udp_port, stop_process, tool

    mavproxy = tool("mavproxy.py")
    w = world("1")
    master = free_udp_port()
    with running_companion(tmp_path / "c", w) as (session, port):
        proc = subprocess.Popen([sys.executable, str(mavproxy), f"--master=udpin:127.0.0.1:{master}",
                                 f"--out=udpout:127.0.0.1:{port}", "--daemon", "--non-interactive",
                                 "--default-modules=link", f"--state-basedir={tmp_path}", "--logfile",
                                 str(tmp_path / "mavproxy.tlog")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                cwd=tmp_path)
        try:
            with running_sitl(tmp_path / "s", endpoints=(f"udpout:127.0.0.1:{master}",), speedup=float("inf"),
                              lockstep=True, lockstep_timeout_s=90.0, max_steps=8) as (run, _):
                run_thread_wait(run, 240)
        finally:
            stop_process(proc)
    s = session.copilot.summary()
    assert s["victims"] == ["Victim #1 (item 0)"] and s["interval_results"]["33"] == 0
    # Step 0 may have been emitted before MAVProxy was up; every later step had the companion's advice.
    assert run.sitl.pilot.stats["with_advice"] >= 7, (run.sitl.pilot.stats, s)


def test_bench_companion_prints_one_json_line():
    """12 steps at 1 s a step, a flood of 10,000 messages/s from the 4th second for 3 s: the flood ran
    at its rate and covered steps, whose latency is kept apart from the others'."""
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "bench", "companion", "--steps", "12", "--speedup",
                           "5", "--budget", "0.2", "--flood-at", "4", "--flood-seconds", "3"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    row = json.loads(lines[0])
    assert row["bench"] == "companion" and row["steps"] == 12 and row["advised_steps"] >= 11
    assert row["warm_up_s"] > 0  # the one-step lockstep flight before the timed one
    assert 0 < row["advice_latency_ms_median"] <= row["advice_latency_ms_p99"] <= row["advice_latency_ms_max"]
    assert row["flood_frames_sent"] >= 0.9 * 10_000 * 3 and 2 <= row["flood_steps"] <= 4
    # The worst flood step's lateness: its latency less its decision planning, less the quiet steps' median
    # lateness (the definition is checked by hand in test_fault_bench; here the line's parts agree).
    assert row["flood_worst_step_latency_ms"] <= row["flood_advice_latency_ms_max"]
    assert row["flood_advice_late_ms"] == pytest.approx(row["flood_worst_step_latency_ms"]
                                                        - row["flood_worst_step_decision_ms"]
                                                        - row["lateness_ms_median"], abs=0.21)


def test_the_companion_with_the_mission_ssp_over_a_roadmap(tmp_path):
    """--roadmap: the rollouts follow the SSP's policy over the roadmap (a hand-made one here)."""
    from test_heli_guides import hand_made_roadmap

    w = world("1")
    planning = replace(FAST_PLANNING, guide_kind="roadmap", roadmap=hand_made_roadmap(w), budget_episodes=64)
    with running_companion(tmp_path / "c", w, planning=planning) as (session, port):
        with running_sitl(tmp_path / "s", endpoints=(f"udpout:127.0.0.1:{port}",), speedup=float("inf"),
                          lockstep=True, lockstep_timeout_s=90.0, max_steps=10) as (run, _):
            run_thread_wait(run, 240)
        guide = session.copilot.agent.guide
    s = session.copilot.summary()
    assert type(guide).__name__ == "RoadmapGuide"
    assert run.sitl.pilot.stats["with_advice"] == 10 and s["faults"] == 0, s


def test_fly_interrupted_keeps_what_it_flew(tmp_path):
    import signal
    import time

    cmd = [sys.executable, "-m", "companion.cli", "fly", "--out-dir", str(tmp_path), "--run-name", "f", "--no-map",
           "--quiet", "--episodes", "24", "--particles", "300", "--realtime", "10"]
    # Real time x10 (0.5 s a step), not lockstep: a lockstep flight at 24 episodes a step can run to its end (a
    # failure) between two polls of the summary, and the signal then interrupts nothing (CI, 2026-12-17).
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # Cold caches (this test alone) build the roadmap and compile both processes' kernels first.
        deadline = time.monotonic() + 480
        summary = tmp_path / "f-companion.json"
        advised = 0
        while time.monotonic() < deadline and proc.poll() is None:   # flying: the companion has advised a few steps
            advised = json.loads(summary.read_text() or "{}").get("advice_sent", 0) if summary.exists() else 0
            if advised >= 4:
                break
            time.sleep(0.2)
        assert advised >= 4 and proc.poll() is None, f"not flying when the signal was due: {advised} advices"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    outcome = json.loads((tmp_path / "f.json").read_text())
    assert outcome["outcome"] == "interrupted" and outcome["steps"] >= 3
    assert json.loads(summary.read_text())["advice_sent"] >= 3
    assert (tmp_path / "f.tlog").stat().st_size > 0 and (tmp_path / "f-companion.tlog").stat().st_size > 0
    assert json.loads(out.strip().splitlines()[-1])["outcome"] == "interrupted"
