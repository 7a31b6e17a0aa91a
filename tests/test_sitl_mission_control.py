"""Mission control through the SITL's router, at message level on loopback: the uploads a companion
receives (victims, hospital, fence) with a lost item re-requested, every ACK logged, the cloud
ceiling, scenario 2's fence across the current leg (to the companion and into the SITL's truth, in
lockstep at step 15), scenario 3's Victim #3 at step 20, and a ground station's aborted fence upload
leaving the autopilot's old fence."""
from __future__ import annotations

import math
import time

import pytest

from companion.mavlink import mission_protocol as mp
from companion.mavlink.plan_items import FenceShape, decode_fence, decode_rally, decode_victims, fence_items, validate_plan
from test_sitl_support import Client, running_sitl, world


class Companion:
    """A minimal companion: heartbeats, a PlanReceiver, and advice that keeps the aircraft safe near
    its start: climb for ten steps (to 450 m), then decelerate (the speed stays clipped at 0)."""

    def __init__(self, drop_first_item: bool = False):
        self.client = Client.listening(1, 191)
        self.mav = self.client.mav
        self.committed = []
        # With a lost item both sides time out (1.5 s); a quicker receiver makes sure it is the
        # receiver that asks again (the behaviour under test), not the uploader that repeats itself.
        timing = mp.ProtocolTiming(timeout_s=0.5) if drop_first_item else mp.ProtocolTiming()
        self.receiver = mp.PlanReceiver(self.mav, self.mav.send, validate=validate_plan, timing=timing,
                                        on_commit=lambda t, items, p: self.committed.append((t, items)))
        self.drop_first_item = drop_first_item
        self.ceilings = []
        self.positions = {}
        self.advised = set()
        self.next_beat = 0.0

    def pump(self, advise: bool = True) -> None:
        now = time.monotonic()
        if now >= self.next_beat and self.client.hello():
            self.next_beat = now + 0.5
        m = self.client.recv(0.02)
        budget = 100          # then heartbeat and poll again, however fast the SITL talks
        while m is not None and budget > 0:
            budget -= 1
            kind = m.get_type()
            if kind == "MISSION_ITEM_INT" and self.drop_first_item:
                self.drop_first_item = False        # lost on the way
            elif kind.startswith("MISSION_"):
                self.receiver.handle(m)
            elif kind == "SM2P_CLOUD_CEILING":
                self.ceilings.append(m)
            elif kind == "GLOBAL_POSITION_INT" and m.get_srcComponent() == 1:
                k = m.time_boot_ms // 5000
                self.positions.setdefault(k, m)
                if advise and k not in self.advised:
                    self.client.advise(k, 2 if k < 10 else 1)
                    self.advised.add(k)
            m = self.client.conn.recv_match(blocking=False)
        self.receiver.poll()

    def until(self, cond, timeout: float, advise: bool = True) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < deadline, "timed out"
            self.pump(advise)

    def plan(self, mission_type: int):
        return self.receiver.plans[mission_type]


def control_of(run):
    return run.sitl.participants[0].control


def test_uploads_to_the_companion_with_a_lost_item_and_the_ceiling(tmp_path):
    w = world("1")
    comp = Companion(drop_first_item=True)
    with running_sitl(tmp_path, endpoints=(comp.client.url,), lockstep=True, lockstep_timeout_s=10.0) as (run, _):
        comp.until(lambda: {t for t, _ in comp.committed} >= {mp.MISSION, mp.RALLY, mp.FENCE} and comp.ceilings,
                   timeout=15.0, advise=False)
        comp.until(lambda: control_of(run).idle(), timeout=5.0, advise=False)   # the last ACK got back
        log = list(control_of(run).log)
    (victim,) = decode_victims(comp.plan(mp.MISSION))
    v = w.victims[0]
    assert (round(victim.lat, 7), round(victim.lon, 7)) == (round(v.lat, 7), round(v.lon, 7))
    assert abs(victim.ground_alt_m - v.elevation) < 1e-3
    (hospital,) = decode_rally(comp.plan(mp.RALLY))
    assert abs(hospital[0] - w.hospital.lat) < 1e-7 and abs(hospital[2] - w.hospital.elevation) < 1e-3
    assert comp.plan(mp.FENCE) == ()
    assert comp.receiver.stats["items_rerequested"] >= 1        # the dropped item was asked for again
    acks = [r for r in log if r["event"] == "ack" and tuple(r["target"]) == (1, 191)]
    assert sorted(r["plan"] for r in acks) == ["fence", "mission", "rally"] and all(r["result"] == 0 for r in acks)
    assert comp.ceilings[0].ceiling_m == 800.0 and math.isnan(comp.ceilings[0].previous_ceiling_m)


def test_scenario2_fence_blocks_the_current_leg_in_lockstep(tmp_path):
    w = world("2")
    comp = Companion()
    with running_sitl(tmp_path, scenario="2", endpoints=(comp.client.url,), lockstep=True,
                      lockstep_timeout_s=10.0) as (run, _):
        comp.until(lambda: any(t == mp.FENCE and items for t, items in comp.committed), timeout=30.0)
        comp.until(lambda: control_of(run).idle(), timeout=5.0)
        truth = [z for z in run.sitl.ac.world.zones.active_zones()]
        commit_steps = set(run.sitl.fence_commit_steps)
        log = list(control_of(run).log)
    (shape,) = decode_fence(comp.plan(mp.FENCE))
    assert shape.kind == "circle" and shape.exclusion and shape.radius_m == 600.0
    # Placed from the step-15 position sample: ahead along the track (the heading when the reported
    # ground speed is below 10 m/s, as when hovering), 600 m radius + 1,200 m lead from that position.
    pos = comp.positions[15]
    speed = math.hypot(pos.vx, pos.vy) / 100.0
    direction = math.degrees(math.atan2(pos.vy, pos.vx)) % 360 if speed > 10 else pos.hdg / 100.0
    n0, e0 = (float(x) for x in w.frame.to_local(pos.lat * 1e-7, pos.lon * 1e-7))
    nc, ec = (float(x) for x in w.frame.to_local(*shape.points[0]))
    assert math.hypot(nc - n0, ec - e0) == pytest.approx(1800.0, abs=0.5)
    bearing = math.degrees(math.atan2(ec - e0, nc - n0)) % 360
    assert abs((bearing - direction + 180) % 360 - 180) < 0.05
    # The same zone is the SITL's truth from step 15 on (lockstep waited for the upload).
    assert [z.name for z in truth] == ["fence circle 1"]
    assert math.hypot(truth[0].centre[0] - nc, truth[0].centre[1] - ec) < 0.05
    assert 15 in commit_steps
    fence_acks = [r for r in log if r["event"] == "ack" and r["plan"] == "fence" and r["count"] == 1]
    assert {tuple(r["target"]) for r in fence_acks} == {(1, 1), (1, 191)}


def test_scenario3_announces_victim3_at_step_20(tmp_path):
    comp = Companion()
    with running_sitl(tmp_path, scenario="3", endpoints=(comp.client.url,), lockstep=True,
                      lockstep_timeout_s=10.0) as (run, _):
        comp.until(lambda: len(decode_victims(comp.plan(mp.MISSION))) == 1, timeout=15.0)
        first = decode_victims(comp.plan(mp.MISSION))
        comp.until(lambda: len(decode_victims(comp.plan(mp.MISSION))) == 2, timeout=30.0)
        step_seen = max(comp.positions)
        announced = [r for r in control_of(run).log if r["event"] == "victim_announced"]
    both = decode_victims(comp.plan(mp.MISSION))
    assert both[0] == first[0]                                   # Victim #2 keeps seq 0
    assert abs(both[1].lat - 42.688724) < 1e-7 and abs(both[1].lon - 9.384275) < 1e-7
    assert [r["victim"] for r in announced] == ["Victim #2", "Victim #3"] and announced[1]["at_step"] == 20
    assert step_seen >= 20


def test_aborted_fence_upload_to_the_autopilot_keeps_the_old_fence(tmp_path):
    with running_sitl(tmp_path, speedup=5.0, mission_control="none") as (run, port):
        gcs = Client(port, 254, 190)
        try:
            gcs.wait("HEARTBEAT")

            def upload(shapes, cancel_after=None):
                up = mp.PlanUploader(gcs.mav, gcs.mav.send, 1, 1, mp.FENCE, fence_items(shapes))
                up.start()
                deadline = time.monotonic() + 10
                while not up.finished and time.monotonic() < deadline:
                    m = gcs.recv(0.05)
                    if m is not None:
                        up.handle(m)
                    if cancel_after is not None and len(up.requested) > cancel_after:
                        up.cancel()
                    up.poll()
                return up

            first = upload([FenceShape("circle", True, ((42.75, 9.30),), 300.0)])
            assert first.state == "done"
            deadline = time.monotonic() + 5
            while not run.sitl.ac.world.zones.active_zones() and time.monotonic() < deadline:
                time.sleep(0.05)
            before = [(z.name, z.radius) for z in run.sitl.ac.world.zones.active_zones()]
            second = upload([FenceShape("circle", True, ((42.76, 9.31),), 100.0),
                             FenceShape("circle", True, ((42.77, 9.32),), 100.0)], cancel_after=0)
            time.sleep(0.3)
            after = [(z.name, z.radius) for z in run.sitl.ac.world.zones.active_zones()]
        finally:
            gcs.close()
    assert before == [("fence circle 1", 300.0)]
    assert second.state == "failed" and second.result == mp.CANCELLED
    assert after == before
    assert not run.sitl.receiver.busy
