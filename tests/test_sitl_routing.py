"""The SITL as a MAVLink router and its other participants: a TCP server port with two clients
(broadcasts reach both, a reply only its requester, a targeted message only its target), mission
control as a separate process-like participant (`sm2p mission-control` over UDP) feeding the lockstep
truth, mission control's declared-zone event, and SIGTERM's partial outcome."""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import textwrap
import threading
import time
from importlib import resources

import pytest

from companion import mavlink as dialect
from scenarios.world import load_world
from sim_bridge.mission_control import MissionControl
from sim_bridge.mission_control_cli import run_mission_control
from sim_bridge.outcome import EXIT_MISSION_FAILED
from sim_bridge.run import RunOptions, execute, prepare
from companion.mavlink import mission_protocol as mp
from companion.mavlink.plan_items import decode_fence, read_qgc_wpl
from test_sitl_support import running_sitl, world


def tcp_client(port: int, system: int, component: int):
    conn = dialect.connection(f"tcp:127.0.0.1:{port}", source_system=system, source_component=component)
    conn.mav.heartbeat_send(18, 8, 0, 0, 4)
    return conn


def drain(conn, seconds: float) -> list:
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None:
            out.append(m)
    return out


def test_tcp_server_routes_between_its_clients(tmp_path):
    with running_sitl(tmp_path, endpoints=("tcpin:127.0.0.1:0",), speedup=10.0, mission_control="none") as (run, port):
        a = tcp_client(port, 1, 191)
        b = tcp_client(port, 255, 190)
        try:
            time.sleep(0.5)
            a.mav.heartbeat_send(18, 8, 0, 0, 4)
            b.mav.heartbeat_send(6, 8, 0, 0, 4)
            drain(a, 0.3), drain(b, 0.3)
            b.mav.command_long_send(1, 1, 511, 0, 33, 500_000, 0, 0, 0, 0, 0)        # from b to the autopilot
            a.mav.statustext_send(6, b"from the companion")                           # broadcast from a
            a.mav.command_long_send(255, 190, 31000, 0, 0, 0, 0, 0, 0, 0, 0)           # from a, to b only
            got_a, got_b = drain(a, 0.8), drain(b, 0.8)
        finally:
            a.close()
            b.close()
    kinds_a = [m.get_type() for m in got_a]
    acks_b = [m for m in got_b if m.get_type() == "COMMAND_ACK" and m.command == 511]
    assert acks_b and acks_b[0].result == 0
    assert not [m for m in got_a if m.get_type() == "COMMAND_ACK"]            # the reply went to b only
    assert any(m.get_type() == "STATUSTEXT" and m.text == "from the companion" for m in got_b)
    assert not any(m.get_type() == "STATUSTEXT" and m.text == "from the companion" for m in got_a)  # not echoed
    assert [m.command for m in got_b if m.get_type() == "COMMAND_LONG"] == [31000]
    assert "HEARTBEAT" in kinds_a and "GLOBAL_POSITION_INT" in kinds_a
    assert run.sitl.router.stats["forwarded"] >= 2


def test_external_mission_control_feeds_the_lockstep_truth(tmp_path):
    with running_sitl(tmp_path, scenario="2", pilot="scripted", lockstep=True, lockstep_timeout_s=20.0,
                      mission_control="external", max_steps=18) as (run, port):
        args = argparse.Namespace(scenario="2", terrain=None, connect=f"udpout:127.0.0.1:{port}",
                                  log=str(tmp_path / "mc.jsonl"), no_fence_to_autopilot=False, idle_timeout=10.0,
                                  quiet=True, export_plans=str(tmp_path / "plans"))
        result = {}
        mc = threading.Thread(target=lambda: result.setdefault("code", run_mission_control(args)), daemon=True)
        mc.start()
        mc.join(60)
        steps = run.sitl.ac.step
        commits = set(run.sitl.fence_commit_steps)
        outcome = run.sitl.ac.outcome
    assert result.get("code") == 0
    records = [json.loads(line) for line in (tmp_path / "mc.jsonl").read_text().splitlines()]
    events = [r["event"] for r in records]
    assert "no_fly_zone" in events and events[-1] == "run_ended"
    assert any(r["event"] == "ack" and r["result"] == 0 and r["target"] == [1, 1] for r in records)
    assert 15 in commits and outcome is not None and steps <= 18
    assert run.sitl.lockstep_timeouts == 0
    # The plans as files a ground station loads by hand (MAVProxy `fence load`): the same items.
    from pymavlink import mavwp
    files = sorted(p.name for p in (tmp_path / "plans").iterdir())
    assert files == ["fence_step0.txt", "fence_step15.txt", "mission_step0.txt", "rally_step0.txt"]
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(tmp_path / "plans" / "fence_step15.txt")) == 1
    item = loader.wp(0)
    uploaded = [r for r in records if r["event"] == "no_fly_zone"][0]
    assert (item.command, item.param1) == (5004, 600.0)
    assert abs(item.x - uploaded["lat"]) < 1e-7 and abs(item.y - uploaded["lon"]) < 1e-7
    (back,) = read_qgc_wpl(tmp_path / "plans" / "fence_step15.txt", mp.FENCE)
    assert decode_fence([back])[0].radius_m == 600.0


def test_declared_zone_event_is_uploaded_as_a_polygon(tmp_path):
    text = (resources.files("scenarios") / "data" / "scenario2.toml").read_text()
    text = text.replace('placement = "block_current_leg"', 'placement = "declared"\nzone = "fire near Oletta"')
    text += textwrap.dedent("""
        [[no_fly_zones]]
        name = "fire near Oletta"
        kind = "polygon"
        points = [[42.640, 9.340], [42.650, 9.365], [42.635, 9.372]]
        active_from_step = 15
        """)
    path = tmp_path / "declared.toml"
    path.write_text(text)
    w = load_world(str(path))
    mod = dialect.mavlink()
    mav = mod.MAVLink(None, 255, 190)
    sent = []
    control = MissionControl(w, mav, sent.append)
    ap, comp = mod.MAVLink(None, 1, 1), mod.MAVLink(None, 1, 191)
    parser = mod.MAVLink(None)

    def hear(msg, who):
        msg.pack(who)
        control.handle(parser.parse_buffer(msg.get_msgbuf())[0])

    hear(ap.heartbeat_encode(4, 0, 0, 0, 4), ap)
    hear(comp.heartbeat_encode(18, 8, 0, 0, 4), comp)
    hear(ap.global_position_int_encode(15 * 5000, 426800000, 93020000, 150000, 134000, 0, 0, 0, 10000), ap)
    for _ in range(5):
        control.poll()
    zones = [r for r in control.log if r["event"] == "no_fly_zone"]
    assert len(zones) == 1 and zones[0]["placement"] == "declared" and zones[0]["zone"] == "fire near Oletta"
    fence = [q for q in control.targets[(1, 1)].queue] + [control.targets[(1, 1)].active]
    uploader = next(u for u in fence if u is not None)
    (shape,) = decode_fence(uploader.items)
    assert shape.kind == "polygon" and len(shape.points) == 3
    assert shape.points[1][0] == pytest.approx(42.650, abs=1e-7)
    counts = [m for m in sent if m.get_type() == "MISSION_COUNT" and m.mission_type == mp.FENCE]
    assert {(m.target_system, m.target_component) for m in counts} >= {(1, 1)}


def test_sigterm_writes_the_partial_outcome_with_143(tmp_path):
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    run = prepare(RunOptions(scenario="1", speedup=20.0, mission_control="none", out_dir=tmp_path, run_name="term",
                             echo=False, progress_every_s=0.2,
                             endpoints=(f"udpout:127.0.0.1:{sink.getsockname()[1]}",)), world=world("1"))
    seen = {}

    def killer():
        sink.settimeout(30)
        sink.recv(2000)                       # the run is flying: the handlers are installed
        time.sleep(1.0)
        seen["running"] = json.loads((tmp_path / "term.json").read_text())["outcome"]
        os.kill(os.getpid(), signal.SIGTERM)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    try:
        code = execute(run)
    finally:
        t.join(5)
        sink.close()
    assert code == 143 and code != EXIT_MISSION_FAILED
    assert seen["running"] == "running"
    rec = json.loads((tmp_path / "term.json").read_text())
    assert rec["outcome"] == "interrupted" and "SIGTERM" in rec["detail"]
    assert math.isfinite(rec["reward"]["discounted"]) and rec["steps"] >= 2


def test_a_datagram_ending_inside_a_frame_cannot_swallow_the_next():
    """UDP carries whole frames: a truncated frame (here one announcing a 255-byte payload) is
    dropped at the end of its datagram, and the next datagram's frames are read whole."""
    from companion.mavlink.links import UdpInPort
    from companion.mavlink.router import Router

    mod = dialect.mavlink()
    router = Router(mod, 1, 1)
    port = UdpInPort("127.0.0.1", 0)
    router.add(port)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        addr = port.bound_address
        sender.sendto(b"\xfd\xff\x00\x00\x00\xff\xbe", addr)   # a header promising 255 bytes, cut
        gcs = mod.MAVLink(None, srcSystem=255, srcComponent=190)
        sender.sendto(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs), addr)
        got, deadline = [], time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            got = [m for m in router.poll(0.05) if m.get_type() == "HEARTBEAT"]
        assert got and got[0].get_srcSystem() == 255
        assert router.stats["rx_bad"] >= 1
    finally:
        sender.close()
        router.close()
