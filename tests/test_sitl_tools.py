"""Standard tools and the command line against the SITL: `sm2p sitl` exit codes and outcome files
(success, failure, SIGINT), the tlog read by mavlogdump.py and by pymavlink with the SM2P dialect,
MAVProxy routing between the SITL and a companion (both directions, lockstep), and a MAVSDK client
reading position and attitude."""
from __future__ import annotations

import json
import math
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion import mavlink as dialect
from sim_bridge.outcome import EXIT_MISSION_FAILED, EXIT_SUCCESS
from sim_bridge.run import RunOptions, execute, prepare
from test_sitl_support import Client, running_sitl, world

BIN = Path(sys.executable).parent


def tool(name: str) -> Path:
    path = BIN / name
    if not path.exists():
        found = shutil.which(name)
        if not found:
            pytest.skip(f"{name} is not installed")
        path = Path(found)
    return path


def stop_process(proc) -> None:
    """terminate, then kill if it does not go within 10 s."""
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def sink():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def test_exit_codes_outcome_json_and_tlog(tmp_path):
    udp = sink()
    try:
        ok = execute(prepare(RunOptions(scenario="1", seed=2, pilot="scripted", speedup=math.inf,
                                        mission_control="internal", out_dir=tmp_path, run_name="ok", echo=False,
                                        endpoints=(f"udpout:127.0.0.1:{udp.getsockname()[1]}",)), world=world("1")))
        failed = execute(prepare(RunOptions(scenario="1", seed=2, pilot="scripted", speedup=math.inf, max_steps=30,
                                            mission_control="none", out_dir=tmp_path, run_name="short", echo=False,
                                            endpoints=()), world=world("1")))
    finally:
        udp.close()
    assert ok == EXIT_SUCCESS and failed == EXIT_MISSION_FAILED
    good = json.loads((tmp_path / "ok.json").read_text())
    assert (good["outcome"], good["cause"], good["victim_picked_up"]) == ("success", "goal", "Victim #1")
    assert good["steps"] > 100 and -2000 < good["reward"]["discounted"] < 0
    assert any(e["kind"] == "landed" for e in good["events"])
    assert good["mission_control"][0]["event"] == "heard"
    short = json.loads((tmp_path / "short.json").read_text())
    assert (short["outcome"], short["cause"], short["steps"]) == ("failure", "step_limit", 30)
    # The tlog holds every packet, readable with the SM2P dialect.
    log = dialect.connection(str(tmp_path / "short.tlog"))
    counts = {}
    stamps = []
    while (m := log.recv_match()) is not None:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        stamps.append(m._timestamp)
    log.close()
    assert counts["GLOBAL_POSITION_INT"] == 30 * 5 and counts["SM2P_PILOT_REPORT"] == 30
    assert counts["HEARTBEAT"] >= 30 * 5 and "BAD_DATA" not in counts
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 600


def test_mavlogdump_reads_the_tlog(tmp_path):
    dump = tool("mavlogdump.py")
    execute(prepare(RunOptions(scenario="1", pilot="scripted", speedup=math.inf, max_steps=10, mission_control="none",
                               out_dir=tmp_path, run_name="d", echo=False, endpoints=()), world=world("1")))
    out = subprocess.run([sys.executable, str(dump), "--types", "GLOBAL_POSITION_INT,ATTITUDE",
                          str(tmp_path / "d.tlog")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert sum("GLOBAL_POSITION_INT" in line for line in lines) == 50
    assert sum("ATTITUDE" in line for line in lines) == 50


def test_sigint_writes_the_partial_outcome(tmp_path):
    udp = sink()
    cmd = [str(BIN / "sm2p"), "sitl", "--scenario", "1", "--speedup", "5", "--mission-control", "none",
           "--endpoint", f"udpout:127.0.0.1:{udp.getsockname()[1]}", "--out-dir", str(tmp_path), "--run-name", "int",
           "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        udp.settimeout(60)
        udp.recv(1000)                     # it flies: its first packet arrived
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        udp.close()
    assert code == 130, proc.stderr.read()
    rec = json.loads((tmp_path / "int.json").read_text())
    assert (rec["outcome"], rec["cause"]) == ("interrupted", "signal") and rec["steps"] >= 1
    assert "SIGINT" in rec["detail"]
    assert (tmp_path / "int.tlog").stat().st_size > 1000


def test_mavproxy_routes_between_sitl_and_companion(tmp_path):
    mavproxy = tool("mavproxy.py")
    master, out = free_udp_port(), None
    companion = Client.listening(1, 191)
    out = companion.port
    proc = subprocess.Popen([sys.executable, str(mavproxy), f"--master=udpin:127.0.0.1:{master}",
                             f"--out=udpout:127.0.0.1:{out}", "--daemon", "--non-interactive",
                             "--default-modules=link", f"--state-basedir={tmp_path}", "--logfile",
                             str(tmp_path / "mavproxy.tlog")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            cwd=tmp_path)
    try:
        with running_sitl(tmp_path, endpoints=(f"udpout:127.0.0.1:{master}",), lockstep=True,
                          lockstep_timeout_s=20.0, mission_control="none") as (run, _):
            reports, advised = [], set()
            deadline = time.monotonic() + 40
            while len(reports) < 4 and time.monotonic() < deadline:
                m = companion.recv(0.1)
                if m is None:
                    companion.hello()
                    continue
                if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcComponent() == 1:
                    k = m.time_boot_ms // 5000
                    if k not in advised:                 # through MAVProxy to the SITL
                        companion.advise(k, 2)
                        advised.add(k)
                elif m.get_type() == "SM2P_PILOT_REPORT":   # a dialect message MAVProxy does not know
                    reports.append(m)
            timeouts = run.sitl.lockstep_timeouts
    finally:
        stop_process(proc)
        companion.close()
    assert len(reports) >= 4, proc.stdout.read()[-2000:] if proc.stdout else ""
    assert all(r.flags & 1 and r.applied_action == 2 for r in reports[1:])
    assert timeouts <= 1          # step 0 may have been emitted before MAVProxy was up


def test_mavsdk_reads_position_and_attitude(tmp_path):
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.telemetry import Telemetry

    port = free_udp_port()
    sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
    try:
        assert sdk.add_any_connection(f"udpin://127.0.0.1:{port}") == mavsdk.ConnectionResult.SUCCESS
        with running_sitl(tmp_path, endpoints=(f"udpout:127.0.0.1:{port}",), lockstep=True, lockstep_timeout_s=30.0,
                          mission_control="none") as (run, _):
            system = sdk.first_autopilot(10.0)
            assert system is not None and system.has_autopilot()
            telemetry = Telemetry(system)
            deadline = time.monotonic() + 10
            pos = att = None
            while time.monotonic() < deadline:
                pos, att = telemetry.position(), telemetry.attitude_euler()
                if not math.isnan(pos.latitude_deg) and not math.isnan(att.yaw_deg):
                    break
                time.sleep(0.1)
            snap = run.sitl.snap                # step 0 (lockstep, no advice): what every sample shows
            step = run.sitl.ac.step
            telemetry.destroy()
    finally:
        sdk.destroy()
    assert step == 0
    assert pos.latitude_deg == pytest.approx(snap.lat_e7 * 1e-7, abs=1e-7)
    assert pos.longitude_deg == pytest.approx(snap.lon_e7 * 1e-7, abs=1e-7)
    assert pos.absolute_altitude_m == pytest.approx(snap.alt_mm / 1000.0, abs=1e-3)
    assert pos.relative_altitude_m == pytest.approx(snap.rel_alt_mm / 1000.0, abs=1e-3)
    assert (att.yaw_deg - math.degrees(snap.yaw) + 180) % 360 - 180 == pytest.approx(0.0, abs=0.01)
    assert att.roll_deg == 0.0 and att.pitch_deg == 0.0


@pytest.mark.parametrize("argv,needle", [
    (["--endpoint", "udp:nowhere"], "--endpoint udp:nowhere"),
    (["--endpoint", "udpout:127.0.0.1:0"], "needs the peer's port"),
    (["--rate", "GLOBAL_POSITION_INT=fast"], "--rate"),
    (["--speedup", "-1"], "--speedup"),
    (["--pilot-delay", "1.5"], "--pilot-delay"),
    (["--max-steps", "0"], "--max-steps"),
])
def test_usage_errors_name_the_flag_and_exit_2(argv, needle, capsys, tmp_path):
    from companion.cli import main

    assert main(["sitl", "--out-dir", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not list(tmp_path.iterdir())            # nothing written
