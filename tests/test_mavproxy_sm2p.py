"""Real MAVProxy against `sm2p sitl` + `sm2p companion` (both as processes): its own `param` module reads
and sets the companion's parameters, and the project's MAVProxy module (`module load
companion.mavproxy_sm2p`) shows the advice, the mission target and distance, the belief spread and the
companion's health, with `sm2p status`. The SITL is the hub, as an autopilot routes between its ports:
MAVProxy's ground-station link and the companion's are two of its endpoints."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion import mavlink as dialect
from test_sitl_tools import free_udp_port, stop_process, tool

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


class MavProxy:
    """MAVProxy reading commands from a pipe; its console output collected by a thread."""

    def __init__(self, tmp_path, master_port: int):
        import threading

        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
        self.proc = subprocess.Popen(
            [sys.executable, str(tool("mavproxy.py")), f"--master=udpin:127.0.0.1:{master_port}",
             "--target-system=1", "--target-component=191", "--default-modules=link,param",
             f"--state-basedir={tmp_path}", "--logfile", str(tmp_path / "mavproxy.tlog")],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path, env=env)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            while line.startswith("MAV> "):          # the prompt, printed before the next output
                line = line[5:]
            self.lines.append(line)

    def cmd(self, text: str) -> None:
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, timeout: float = 30.0, since: int = 0) -> re.Match:
        deadline = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < deadline:
            for line in self.lines[since:]:
                m = rx.search(line)
                if m:
                    return m
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy never printed {pattern!r}; its last lines:\n" + "\n".join(self.lines[-40:]))

    def close(self):
        try:
            self.cmd("exit")
        except (BrokenPipeError, OSError):
            pass
        stop_process(self.proc)


def _read_tlog(path):
    log = dialect.connection(str(path))
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            return out
        out.append(m)


def test_mavproxy_param_module_and_the_sm2p_module(tmp_path):
    companion_port, gcs_port = free_udp_port(), free_udp_port()
    cli = [sys.executable, "-m", "companion.cli"]
    companion = subprocess.Popen([*cli, "companion", "--connect", f"udpin:127.0.0.1:{companion_port}", "--scenario",
                                  "1", "--guide", "straight", "--episodes", "24", "--particles", "300",
                                  "--mission-wait", "3", "--out-dir", str(tmp_path), "--name", "comp"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sitl = mavproxy = None
    try:
        _wait_until_ready(companion, companion_port)
        sitl = subprocess.Popen([*cli, "sitl", "--scenario", "1", "--speedup", "2", "--max-steps", "40",
                                 "--endpoint", f"udpout:127.0.0.1:{companion_port}",
                                 "--endpoint", f"udpout:127.0.0.1:{gcs_port}", "--out-dir", str(tmp_path / "sitl"),
                                 "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        mavproxy = MavProxy(tmp_path, gcs_port)
        mavproxy.wait_for(r"change target_component 191", timeout=60)      # MAVProxy hears the vehicle
        mavproxy.cmd("module load companion.mavproxy_sm2p")
        mavproxy.wait_for(r"Loaded module companion.mavproxy_sm2p", timeout=30)
        # The module's console line for the advice (a new action or target is always printed).
        advice = mavproxy.wait_for(r"SM2P k(\d+): (\S+)", timeout=60)
        mavproxy.cmd("param fetch")
        mavproxy.wait_for(r"Received 9 parameters", timeout=60)
        mark = len(mavproxy.lines)
        mavproxy.cmd("param show SM2P*")
        shown = {m.group(1): float(m.group(2)) for m in
                 (re.match(r"^(SM2P_\w+)\s+(\S+)", line) for line in
                  _settle(mavproxy, mark, lambda ls: sum(1 for x in ls if x.startswith("SM2P_")) >= 9))
                 if m}
        mark = len(mavproxy.lines)
        mavproxy.cmd("param set SM2P_BUDGET 0.5")
        mavproxy.cmd("param set SM2P_PARTICLES 5")
        refused = mavproxy.wait_for(r"refused SM2P_PARTICLES: 5 outside", timeout=30, since=mark)
        time.sleep(6.0)                       # more than a step at --speedup 2: the change is applied
        mark = len(mavproxy.lines)
        mavproxy.cmd("param show SM2P*")
        after = {m.group(1): float(m.group(2)) for m in
                 (re.match(r"^(SM2P_\w+)\s+(\S+)", line) for line in
                  _settle(mavproxy, mark, lambda ls: sum(1 for x in ls if x.startswith("SM2P_")) >= 9))
                 if m}
        # ONBOARD_COMPUTER_STATUS comes every 10 s (the first a second after start, possibly before
        # the module was loaded): ask again until the module has heard one.
        deadline = time.monotonic() + 30.0
        while True:
            mark = len(mavproxy.lines)
            mavproxy.cmd("sm2p status")
            status = _settle(mavproxy, mark, lambda ls: any(x.startswith("SM2P belief") for x in ls))
            if any(x.startswith("SM2P computer") for x in status) or time.monotonic() > deadline:
                break
            time.sleep(2.0)
    finally:
        if mavproxy is not None:
            mavproxy.close()
        if sitl is not None:
            stop_process(sitl)
        stop_process(companion)
    assert int(advice.group(1)) >= 0
    # `param show`: the companion's settings as it was started.
    assert shown["SM2P_EPISODES"] == 24 and shown["SM2P_BUDGET"] == 0 and shown["SM2P_PARTICLES"] == 300
    assert shown["SM2P_GUIDE"] == 1 and len([k for k in shown if k.startswith("SM2P_")]) == 9
    # `param set`: the budget taken (the episode budget zeroed with it), the invalid particle count refused.
    assert after["SM2P_BUDGET"] == pytest.approx(0.5) and after["SM2P_EPISODES"] == 0
    assert after["SM2P_PARTICLES"] == 300
    assert refused
    # The companion's own record: PARAM_VALUE answers in its tlog, and its summary's configuration.
    comp = _read_tlog(tmp_path / "comp.tlog")
    values = [(m.param_id, m.param_value) for m in comp if m.get_type() == "PARAM_VALUE"]
    assert ("SM2P_BUDGET", 0.5) in values and ("SM2P_PARTICLES", 300.0) in values
    texts = [(m.severity, m.text) for m in comp if m.get_type() == "STATUSTEXT"]
    assert any(sev == 4 and "refused SM2P_PARTICLES" in t for sev, t in texts)
    import json

    summary = json.loads((tmp_path / "comp.json").read_text())
    assert summary["config"]["budget_s"] == 0.5 and summary["config"]["episodes"] is None
    assert summary["config"]["particles"] == 300
    # `sm2p status`: health, the advice with its target and distance, the belief, the computer.
    text = "\n".join(status)
    assert re.search(r"SM2P companion: ACTIVE, heartbeat \d+\.\d s ago", text), text
    m = re.search(r"SM2P k(\d+): (\S+[^|]*)\| (move|pick-up|none)[^|]*?(\d+\.\d) km \| spread (\d+) m ESS", text)
    assert m, text
    step = int(m.group(1))
    recorded = {a.step: a for a in comp if a.get_type() == "SM2P_ADVICE"}
    assert step in recorded
    a = recorded[step]
    from pyproj import Geod

    from companion.mavproxy_sm2p import ACTIONS

    assert m.group(2).strip() == ACTIONS[a.suggested_action]
    # The distance from the belief mean to the target, on the WGS84 ellipsoid: the module prints it to
    # 0.1 km (0.05 of rounding) on a sphere, which is within 0.5 % of the ellipsoid at this latitude (a
    # 7.46 km distance printed 7.4 once: 0.06 km flat was too tight for a far target).
    _, _, d = Geod(ellps="WGS84").inv(a.mean_lon * 1e-7, a.mean_lat * 1e-7, a.mission_target_lon * 1e-7,
                                      a.mission_target_lat * 1e-7)
    assert float(m.group(4)) == pytest.approx(d / 1000, abs=0.05 + 0.005 * d / 1000 + 1e-9)
    assert int(m.group(5)) == round(a.position_std)
    assert re.search(r"SM2P belief: spread \d+\.\d m horizontal", text)
    assert re.search(r"SM2P computer: CPU \d+ % .*RAM \d+/\d+ MiB", text)
    assert re.search(r"SM2P values: .*SM2P_ESS=", text)


def _wait_until_ready(companion, port: int, timeout: float = 1200.0) -> None:
    """Stand in for the autopilot until the companion heartbeats ACTIVE (it compiles its planner first:
    minutes on a cold cache), so that mission control's uploads find it ready."""
    probe = dialect.connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    try:
        deadline = time.monotonic() + timeout
        next_beat = 0.0
        while time.monotonic() < deadline:
            assert companion.poll() is None, companion.stderr.read()
            if time.monotonic() >= next_beat:
                probe.mav.heartbeat_send(4, 0, 0, 0, 4)
                next_beat = time.monotonic() + 0.5
            m = probe.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191 and m.system_status == 4:
                return
        raise AssertionError("the companion never turned ACTIVE")
    finally:
        probe.close()


def _settle(mp: MavProxy, since: int, done, timeout: float = 20.0) -> list[str]:
    """MAVProxy's lines after `since`, once `done(lines)` holds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        lines = mp.lines[since:]
        if done(lines):
            time.sleep(0.3)
            return mp.lines[since:]
        time.sleep(0.1)
    raise AssertionError("MAVProxy did not print what was expected:\n" + "\n".join(mp.lines[since:][-40:]))
