"""A scripted autopilot that speaks to a companion over loopback UDP: the companion tests' stand-in and
the vehicle of `sm2p bench faults` (companion/fault_flight.py flies it).

System `system` (not the SITL's 1: the companion must latch it), component 1: it heartbeats,
acknowledges commands and sends the telemetry its user scripts. Every frame it sends goes through
`wire`, where a fault (companion/fault_matrix.py) may garble, duplicate, hold back or reorder it.
"""
from __future__ import annotations

import math
import time

from companion import mavlink as dialect
from companion.mavlink.mission_protocol import MISSION, RALLY, PlanUploader
from companion.mavlink.plan_items import rally_items, victim_items, victim_number
from companion.mavlink.signing import sign_outgoing
from companion.mavlink.enums import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_STATE_ACTIVE, MAV_TYPE_HELICOPTER



class Wire:
    """Between the autopilot's encoder and its socket: `fault(buf) -> [bufs]` rewrites each frame (None:
    frames pass untouched); `release()` sends what a fault held back."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self.fault = None
        self.sent = 0

    def write(self, buf) -> None:
        for chunk in (self.fault.rewrite(bytes(buf)) if self.fault is not None else (bytes(buf),)):
            self.conn.write(chunk)
            self.sent += 1

    def release(self) -> None:
        if self.fault is not None:
            for chunk in self.fault.release():
                self.conn.write(chunk)
                self.sent += 1


class ScriptedAutopilot:
    """System `system`, component 1: heartbeats, answers COMMAND_LONG, sends the telemetry we script.
    With `signing_key` every frame it sends is signed (MAVLink 2 signing)."""

    def __init__(self, port: int, world, system: int = 7, component: int = 1, signing_key: bytes | None = None,
                 host: str = "127.0.0.1"):
        self.world = world
        self.system = system
        self.conn = dialect.connection(f"udpout:{host}:{port}", source_system=system,
                                            source_component=component)
        self.mav = self.conn.mav
        self.wire = Wire(self.conn)
        self.mav.file = self.wire
        if signing_key is not None:
            sign_outgoing(self.mav, signing_key)
        self.received: list = []
        self.acked_commands: list = []

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(MAV_TYPE_HELICOPTER, MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, MAV_STATE_ACTIVE)

    def position(self, step: int, north: float, east: float, alt: float, yaw_rad: float, hdg_cdeg=None,
                 ms_offset: int = 0, speed: float = 0.0) -> None:
        """GLOBAL_POSITION_INT of step k; `speed` (m/s along the heading) gives vx/vy."""
        lat, lon = self.world.frame.to_geodetic(north, east)
        hdg = int(round(math.degrees(yaw_rad) * 100)) % 36000 if hdg_cdeg is None else hdg_cdeg
        vx, vy = int(100 * speed * math.cos(yaw_rad)), int(100 * speed * math.sin(yaw_rad))
        self.mav.global_position_int_send(step * 5000 + ms_offset, int(round(float(lat) * 1e7)),
                                          int(round(float(lon) * 1e7)), int(alt * 1000), int(alt * 1000), vx, vy, 0,
                                          hdg)

    def on_message(self, m) -> None:
        """What the autopilot does with a message it received (commands to it are acknowledged)."""
        if m.get_type() == "COMMAND_LONG" and m.target_system == self.system:
            self.acked_commands.append((m.command, m.param1, m.param2, m.confirmation))
            self.mav.command_ack_send(m.command, 0, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        self.received.append(m)

    def poll(self) -> list:
        """Everything received so far, without waiting."""
        out = []
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return out
            self.on_message(m)
            out.append(m)

    def pump(self, seconds: float) -> list:
        """Receive for `seconds` (heartbeat each 0.5 s, commands acknowledged); the messages."""
        out, deadline, next_hb = [], time.monotonic() + seconds, 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_hb:
                self.heartbeat()
                next_hb = time.monotonic() + 0.5
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            self.on_message(m)
            out.append(m)
        return out

    def wait(self, kind: str, timeout: float = 60.0, where=lambda m: True):
        """The first `kind` message that satisfies `where` (generous: a cold numba cache compiles first)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.pump(0.1):
                if m.get_type() == kind and where(m):
                    return m
        raise AssertionError(f"no {kind} within {timeout} s")

    def upload(self, mission_type: int, items, target=None, timeout: float = 15.0) -> PlanUploader:
        up = PlanUploader(self.mav, self.mav.send, self.system if target is None else target[0],
                          191 if target is None else target[1], mission_type, items)
        up.start()
        deadline = time.monotonic() + timeout
        while not up.finished and time.monotonic() < deadline:
            for m in self.pump(0.05):
                up.handle(m)
            up.poll()
        assert up.finished, "upload did not finish"
        return up

    def upload_mission(self, victims=None) -> None:
        w = self.world
        # As mission control uploads them: each victim's own number in its item (plan_items.victim_items).
        victims = victims if victims is not None else [(v.lat, v.lon, v.elevation, victim_number(v.name, i))
                                                       for i, v in enumerate(w.victims) if v.announced_step == 0]
        assert self.upload(MISSION, victim_items(victims)).result == 0
        h = w.hospital
        assert self.upload(RALLY, rally_items([(h.lat, h.lon, h.elevation)])).result == 0

    def ready(self) -> None:
        """Heard the companion, gave it its mission (the world's step-0 victims and hospital)."""
        self.wait("HEARTBEAT", where=lambda m: m.get_srcComponent() == 191)
        self.upload_mission()

    def fly_straight(self, steps: int, speed: float = 50.0) -> list:
        """Observations of a straight flight from the world's start, one a step; the advice of each."""
        s = self.world.start_state
        n, e, alt, yaw = (float(x) for x in s[:4])
        out = []
        for k in range(steps):
            d = speed * 5.0 * k
            self.position(k, n + d * math.cos(yaw), e + d * math.sin(yaw), alt, yaw)
            # Generous: on a cold numba cache (a fresh clone) the first steps compile the planner's kernels.
            out.append(self.wait("SM2P_ADVICE", timeout=90.0, where=lambda m, k=k: m.step == k))
        return out

    def close(self) -> None:
        self.conn.close()
