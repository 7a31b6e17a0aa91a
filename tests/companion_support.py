"""Shared helpers of the companion tests (no tests here): a companion session in a background thread,
and a scripted autopilot that speaks to it over loopback UDP."""
from __future__ import annotations

import contextlib
import math
import threading
import time

import sm2p_dialect
from companion.copilot import CopilotConfig
from companion.session import CompanionSession, SessionOptions, warm_up
from planners.belief import BeliefConfig
from planners.heli.mission import MissionOptions
from sm2p_dialect.mission_protocol import MISSION, RALLY, PlanUploader
from sm2p_dialect.plan_items import rally_items, victim_items, victim_number

# The straight-line guide: these tests are about the companion at message level, not the mission guide.
FAST_PLANNING = MissionOptions(budget_s=None, budget_episodes=24, belief=BeliefConfig(num_particles=300),
                               guide_kind="straight")


_WARMED: set = set()


def warmed(world, planning) -> None:
    """The planner's kernels compiled once per test run (the run has its own numba cache, cold at
    first: minutes on a busy machine), before a test waits seconds for an advice."""
    key = (world.scenario.name, planning.guide_kind, planning.belief.deviation_prob > 0)
    if key not in _WARMED:
        warm_up(world, planning)
        _WARMED.add(key)


@contextlib.contextmanager
def running_companion(tmp_path, world, lockstep=True, mission_wait_s=3.0, system=None, planning=FAST_PLANNING,
                      signing_key=None):
    """A companion session on udpin:127.0.0.1:<ephemeral>; yields (session, port). Always stopped."""
    warmed(world, planning)
    options = SessionOptions(endpoints=("udpin:127.0.0.1:0",), system=system,
                             copilot=CopilotConfig(planning=planning, lockstep=lockstep, mission_wait_s=mission_wait_s),
                             out_dir=tmp_path, name="companion", signing_key=signing_key)
    session = CompanionSession(world, options)
    port = session.link.bound_port
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("summary", session.run()), daemon=True)
    thread.start()
    try:
        yield session, port
    finally:
        session.stop("test")
        thread.join(30)
        assert not thread.is_alive(), "the companion did not stop"


class FakeAutopilot:
    """System `system`, component 1: heartbeats, answers COMMAND_LONG, sends the telemetry we script."""

    def __init__(self, port: int, world, system: int = 7):
        self.world = world
        self.system = system
        self.conn = sm2p_dialect.connection(f"udpout:127.0.0.1:{port}", source_system=system, source_component=1)
        self.mav = self.conn.mav
        self.received: list = []
        self.acked_commands: list = []

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(4, 3, 0, 0, 4)       # HELICOPTER, ArduPilot-like, ACTIVE

    def position(self, step: int, north: float, east: float, alt: float, yaw_rad: float, hdg_cdeg=None,
                 ms_offset: int = 0) -> None:
        lat, lon = self.world.frame.to_geodetic(north, east)
        hdg = int(round(math.degrees(yaw_rad) * 100)) % 36000 if hdg_cdeg is None else hdg_cdeg
        self.mav.global_position_int_send(step * 5000 + ms_offset, int(round(float(lat) * 1e7)),
                                          int(round(float(lon) * 1e7)), int(alt * 1000), int(alt * 1000), 0, 0, 0, hdg)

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
            if m.get_type() == "COMMAND_LONG" and m.target_system == self.system:
                self.acked_commands.append((m.command, m.param1, m.param2, m.confirmation))
                self.mav.command_ack_send(m.command, 0, 0, 0, m.get_srcSystem(), m.get_srcComponent())
            out.append(m)
            self.received.append(m)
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
