"""The companion at start: on the link and heartbeating at once -- state BOOT, a STATUSTEXT saying what
it prepares -- while the world loads and the planner's kernels compile; then ACTIVE. Never a silent
second: the heartbeat comes from the link thread, which starts before anything slow."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion_support import FAST_PLANNING, FakeAutopilot
from companion.copilot import CopilotConfig
from companion.session import CompanionSession, SessionOptions
from test_sitl_support import world

MAV_STATE_BOOT, MAV_STATE_ACTIVE = 1, 4
REPO = Path(__file__).resolve().parents[1]


def _beats(received):
    return [m for m in received if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]


def test_heartbeats_boot_while_it_prepares_then_active(tmp_path):
    """A preparation that takes 3.5 s (the world, the guide): BOOT heartbeats at 1 Hz from the
    autopilot's first heartbeat on, STATUSTEXT naming each stage, then ACTIVE; the mission upload is
    answered once the map is in."""
    w = world("1")
    stages = []

    def prepare(stage):
        for text in ("loading the map", "the mission guide"):
            stage(text)
            stages.append(text)
            time.sleep(1.75)
        return w, CopilotConfig(planning=FAST_PLANNING, lockstep=True, mission_wait_s=3.0)

    options = SessionOptions(endpoints=("udpin:127.0.0.1:0",), out_dir=tmp_path, name="companion")
    session = CompanionSession(None, options, prepare=prepare)
    port = session.link.bound_port
    import threading

    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("summary", session.run()), daemon=True)
    ap = FakeAutopilot(port, w)
    t0 = time.monotonic()
    thread.start()
    try:
        first = ap.wait("HEARTBEAT", timeout=5.0, where=lambda m: m.get_srcComponent() == 191)
        t_first = time.monotonic() - t0
        ap.wait("HEARTBEAT", timeout=10.0, where=lambda m: m.get_srcComponent() == 191 and m.system_status == 4)
        ap.upload_mission()                          # the inbox validates against the loaded map
        ap.pump(0.5)
    finally:
        session.stop("test")
        thread.join(30)
        ap.close()
    assert t_first < 1.5 and first.system_status == MAV_STATE_BOOT
    states = [b.system_status for b in _beats(ap.received)]
    assert states[0] == MAV_STATE_BOOT and states[-1] == MAV_STATE_ACTIVE
    assert sorted(set(states)) == [MAV_STATE_BOOT, MAV_STATE_ACTIVE]
    assert states.count(MAV_STATE_BOOT) >= 2                 # it kept beating while it prepared
    texts = [m.text for m in ap.received if m.get_type() == "STATUSTEXT"]
    assert "SM2P: preparing: loading the map" in texts and "SM2P: preparing: the mission guide" in texts
    assert "SM2P: ready to advise" in texts
    assert stages == ["loading the map", "the mission guide"] and session.boot_s >= 3.5
    assert session.copilot.have_victims and session.copilot.have_hospital


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.slow
def test_sm2p_companion_heartbeats_within_2_s_from_cold_caches(tmp_path):
    """`sm2p companion` as a process with empty caches (numba's and the terrain's: everything compiles):
    the first HEARTBEAT within 2 s of the start, BOOT until it can advise, then ACTIVE, and no gap
    over 1.5 s between heartbeats, compiling included."""
    port = _free_udp_port()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), SM2P_CACHE_DIR=str(tmp_path / "cache"))
    ap = FakeAutopilot(port, None)
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "companion.cli", "companion", "--connect", f"udpin:127.0.0.1:{port}",
                             "--scenario", "1", "--episodes", "8", "--particles", "100", "--guide", "straight",
                             "--out-dir", str(tmp_path), "--name", "c", "--no-tlog"],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    times = []
    try:
        deadline = t0 + 300.0
        active_at = None
        while time.monotonic() < deadline and proc.poll() is None:
            for m in ap.pump(0.1):
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191:
                    times.append((time.monotonic() - t0, m.system_status))
            if active_at is None and times and times[-1][1] == MAV_STATE_ACTIVE:
                active_at = time.monotonic()
            if active_at is not None and time.monotonic() - active_at > 3.0:
                break
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=60)
        ap.close()
    assert times, err
    texts = [m.text for m in ap.received if m.get_type() == "STATUSTEXT"]
    first_s = times[0][0]
    gaps = [b[0] - a[0] for a, b in zip(times, times[1:])]
    states = [s for _, s in times]
    report = {"first_heartbeat_s": round(first_s, 2), "max_gap_s": round(max(gaps), 2), "boot_beats":
              states.count(MAV_STATE_BOOT), "texts": texts[:4]}
    assert first_s <= 2.0, report
    assert states[0] == MAV_STATE_BOOT and MAV_STATE_ACTIVE in states, report
    assert states[:states.index(MAV_STATE_ACTIVE)] == [MAV_STATE_BOOT] * states.index(MAV_STATE_ACTIVE), report
    assert max(gaps) <= 1.5, report
    assert any(t.startswith("SM2P: preparing: ") for t in texts), report
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["command"] == "companion" and summary["stopped_by"] == "SIGTERM"
