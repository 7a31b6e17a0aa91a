"""The SITL as a MAVLink vehicle on loopback UDP: units and frames of its telemetry, the heartbeat
rate in simulated time, SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, denials for what it does not
support, and garbage, CRC-broken and unknown frames ignored without harm."""
from __future__ import annotations

import math
import os
import struct
import time

import numpy as np

from companion import mavlink as dialect
from test_sitl_support import Client, close_deg, running_sitl, world

GPI, ATTITUDE, HOME, SYS_STATUS, SYSTEM_TIME = 33, 30, 242, 1, 2
SET_INTERVAL, GET_INTERVAL, REQUEST_MESSAGE = 511, 510, 512


def collect(client: Client, kinds: set[str], seconds: float) -> list:
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = client.recv(0.05)
        if m is not None and m.get_type() in kinds:
            out.append(m)
    return out


def test_units_and_frames_of_the_telemetry(tmp_path):
    w = world("1")
    start = w.start_state
    lat0, lon0 = (float(x) for x in w.frame.to_geodetic(start[0], start[1]))
    ground = float(w.terrain.surface(start[0], start[1]))
    with running_sitl(tmp_path, lockstep=True, lockstep_timeout_s=0.2, mission_control="none") as (run, port):
        c = Client(port)
        try:
            c.wait("HEARTBEAT")
            got = collect(c, {"GLOBAL_POSITION_INT", "ATTITUDE", "HOME_POSITION", "HEARTBEAT", "SYS_STATUS",
                              "SYSTEM_TIME", "EXTENDED_SYS_STATE"}, 1.0)
        finally:
            c.close()
    first = {}
    for m in got:
        first.setdefault(m.get_type(), m)
    pos, home, hb, status, clock, ext = (first[k] for k in ("GLOBAL_POSITION_INT", "HOME_POSITION", "HEARTBEAT",
                                                            "SYS_STATUS", "SYSTEM_TIME", "EXTENDED_SYS_STATE"))
    att = next(m for m in got if m.get_type() == "ATTITUDE" and m.time_boot_ms == pos.time_boot_ms)
    # Position: degE7 and mm MSL, the start state plus eq. 3 noise (sigma 10 m, 10 m, 2 deg).
    assert abs(pos.lat * 1e-7 - lat0) * 111_000 < 60 and abs(pos.lon * 1e-7 - lon0) * 82_000 < 60
    assert abs(pos.alt - 150_000) < 60_000
    assert abs(pos.relative_alt - (pos.alt - ground * 1000)) <= 1                              # above home
    assert 0 <= pos.hdg < 36000 and close_deg(pos.hdg / 100.0, 100.0, 12.0)        # cdeg
    assert pos.time_boot_ms % 1000 == 0
    # ATTITUDE yaw in radians, the same observation as hdg (to the cdeg rounding).
    assert -math.pi <= att.yaw < math.pi
    assert close_deg(math.degrees(att.yaw), pos.hdg / 100.0, 0.01)
    assert (att.roll, att.pitch) == (0.0, 0.0)
    # HOME: the start point at the ground below it.
    assert (home.latitude, home.longitude) == (round(lat0 * 1e7), round(lon0 * 1e7))
    assert home.altitude == round(ground * 1000)
    # A helicopter, armed (128), manual input (64) and custom mode (1) flags, active.
    assert (hb.type, hb.autopilot, hb.base_mode, hb.system_status) == (4, 0, 193, 4)
    assert status.battery_remaining == 100 and status.onboard_control_sensors_health & 32      # fuel %, GPS
    assert clock.time_boot_ms % 5000 == 0 and clock.time_unix_usec > 1.6e15
    assert ext.landed_state == 2                                                               # in air


def test_heartbeat_rate_is_one_hertz_of_simulated_time(tmp_path):
    with running_sitl(tmp_path, speedup=25.0, mission_control="none") as (run, port):
        c = Client(port)
        try:
            c.wait("GLOBAL_POSITION_INT")
            t0 = time.monotonic()
            msgs = collect(c, {"HEARTBEAT", "GLOBAL_POSITION_INT"}, 1.6)
            wall = time.monotonic() - t0
        finally:
            c.close()
    times = [m.time_boot_ms for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    beats = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    span_s = (times[-1] - times[0]) / 1000.0
    assert 0.6 * 25 * wall <= span_s <= 25 * wall + 2     # --speedup 25: 25 simulated seconds per wall second
    assert abs(len(beats) - span_s) <= 2         # one per simulated second
    assert np.all(np.diff(times) == 1000)        # position at 1 Hz of simulated time, none lost


def test_set_and_get_message_interval(tmp_path):
    with running_sitl(tmp_path, speedup=10.0, mission_control="none") as (run, port):
        c = Client(port)
        try:
            c.wait("GLOBAL_POSITION_INT")
            c.command(SET_INTERVAL, GPI, 200_000)                  # 5 Hz
            assert c.ack_for(SET_INTERVAL).result == 0
            c.command(SET_INTERVAL, ATTITUDE, -1)                  # off
            assert c.ack_for(SET_INTERVAL).result == 0
            c.command(GET_INTERVAL, GPI)
            assert c.ack_for(GET_INTERVAL).result == 0
            assert c.wait("MESSAGE_INTERVAL").interval_us == 200_000
            time.sleep(0.2)
            msgs = collect(c, {"GLOBAL_POSITION_INT", "ATTITUDE"}, 1.0)
            fast = [m.time_boot_ms for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
            assert len(fast) >= 20 and set(np.diff(fast)) == {200}
            assert not [m for m in msgs if m.get_type() == "ATTITUDE"]
            c.command(SET_INTERVAL, GPI, 0)                        # back to the default
            assert c.ack_for(SET_INTERVAL).result == 0
            time.sleep(0.2)
            slow = [m.time_boot_ms for m in collect(c, {"GLOBAL_POSITION_INT"}, 0.8)]
            assert set(np.diff(slow)) == {1000}
        finally:
            c.close()


def test_request_message_and_denials(tmp_path):
    with running_sitl(tmp_path, speedup=10.0, mission_control="none") as (run, port):
        c = Client(port)
        try:
            c.wait("HEARTBEAT")
            c.command(REQUEST_MESSAGE, HOME)
            assert c.ack_for(REQUEST_MESSAGE).result == 0
            assert c.wait("HOME_POSITION", timeout=2.0)
            c.command(REQUEST_MESSAGE, 148)                        # AUTOPILOT_VERSION
            assert c.ack_for(REQUEST_MESSAGE).result == 0
            version = c.wait("AUTOPILOT_VERSION")
            assert version.capabilities & 8192 and version.capabilities & 4       # MAVLink 2, MISSION_INT
            c.command(REQUEST_MESSAGE, 9999)                       # a message we cannot produce
            assert c.ack_for(REQUEST_MESSAGE).result == 2          # DENIED
            c.command(SET_INTERVAL, dialect.MSG_ID_ADVICE, 100_000)
            assert c.ack_for(SET_INTERVAL).result == 2
            c.command(400, 1)                                      # COMPONENT_ARM_DISARM: not ours
            ack = c.ack_for(400)
            assert ack.result == 3 and (ack.target_system, ack.target_component) == (1, 191)   # UNSUPPORTED
            c.mav.timesync_send(0, 123456789)
            assert c.wait("TIMESYNC", where=lambda m: m.ts1 == 123456789).tc1 > 0
        finally:
            c.close()


def test_garbage_crc_broken_and_unknown_frames_are_ignored(tmp_path):
    with running_sitl(tmp_path, speedup=10.0, mission_control="none") as (run, port):
        c = Client(port)
        try:
            c.wait("GLOBAL_POSITION_INT")
            sock = c.conn.port
            addr = ("127.0.0.1", port)
            sock.sendto(os.urandom(300), addr)                     # noise
            sock.sendto(b"\xfd\x09" + os.urandom(5), addr)         # a truncated frame
            # A valid SET_MESSAGE_INTERVAL (ATTITUDE off) with its CRC broken: must not act.
            msg = c.mav.command_long_encode(1, 1, SET_INTERVAL, 0, ATTITUDE, -1, 0, 0, 0, 0, 0)
            frame = bytearray(msg.pack(c.mav))
            frame[-1] ^= 0xFF
            sock.sendto(bytes(frame), addr)
            # A well-formed frame of an id no dialect knows (54321), with a zero CRC.
            payload = b"\x01\x02\x03"
            header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 191, 54321 & 0xFFFF, 54321 >> 16)
            sock.sendto(header + payload + b"\x00\x00", addr)
            time.sleep(0.3)
            assert run.sitl.router.stats["rx_bad"] >= 2
            # Still alive and obeying: ATTITUDE still flows, and a good command works.
            assert c.wait("ATTITUDE", timeout=2.0)
            c.command(SET_INTERVAL, ATTITUDE, -1)
            assert c.ack_for(SET_INTERVAL).result == 0
            assert run.sitl.streams.interval(ATTITUDE) == -1
        finally:
            c.close()
    assert run.sitl.stop_reason == "test"
