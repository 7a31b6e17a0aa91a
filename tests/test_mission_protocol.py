"""The mission protocol state machines over an in-memory lossy wire with a controlled clock: uploads,
lost items and requests, lost final ACK, cancel and timeouts leaving the old plan, concurrent partners,
downloads, clear, legacy MISSION_ITEM, fence validation, and the plan item encodings."""
from __future__ import annotations

import math
from collections import deque

import pytest

from companion import mavlink as dialect
from companion.mavlink import mission_protocol as mp
from companion.mavlink.plan_items import (FENCE_POLYGON_EXCLUSION, MAV_CMD_NAV_LAND, FenceShape, decode_fence,
                                     decode_rally, decode_victims, fence_items, rally_items, validate_plan,
                                     victim_items)

GCS = (255, 190)
COMPANION = (1, 191)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Wire:
    """Two MAVLink identities; messages are packed, parsed back (real headers) and queued. `drops`
    are predicates consulted for every message; one returning True eats it (and is used up)."""

    def __init__(self, a=GCS, b=COMPANION):
        self.mod = dialect.mavlink()
        self.mav = {a: self.mod.MAVLink(None, *a), b: self.mod.MAVLink(None, *b)}
        self.parser = {a: self.mod.MAVLink(None), b: self.mod.MAVLink(None)}
        self.peer = {a: b, b: a}
        self.inbox = {a: deque(), b: deque()}
        self.drops = []
        self.log = []

    def sender(self, ident):
        def send(msg):
            buf = msg.pack(self.mav[ident])
            self.mav[ident].seq = (self.mav[ident].seq + 1) % 256
            peer = self.peer[ident]
            got = self.parser[peer].parse_buffer(buf)[0]
            self.log.append((ident, got.get_type(), getattr(got, "seq", None)))
            for i, drop in enumerate(self.drops):
                if drop(ident, got):
                    del self.drops[i]
                    return
            self.inbox[peer].append(got)
        return send


def drop_once(kind, seq=None, frm=None):
    def pred(ident, msg):
        return msg.get_type() == kind and (seq is None or msg.seq == seq) and (frm is None or ident == frm)
    return pred


def items(n, mission_type=mp.MISSION):
    return [mp.PlanItem(0, 0, MAV_CMD_NAV_LAND, x=426000000 + k, y=93000000 + k, z=float(k), mission_type=mission_type)
            for k in range(n)]


def make(wire, clock, **kw):
    receiver = mp.PlanReceiver(wire.mav[COMPANION], wire.sender(COMPANION), clock=clock, **kw)
    return receiver


def upload(wire, clock, receiver, plan, mission_type=mp.MISSION, src=GCS, start=True):
    up = mp.PlanUploader(wire.mav[src], wire.sender(src), *COMPANION, mission_type, plan, clock=clock)
    if start:
        up.start()
    return up


def run(wire, clock, receiver, uploaders, limit_s=60.0):
    """Deliver until quiet; then let time pass in 0.1 s ticks (timeouts) until everything finished."""
    while clock.t < limit_s:
        moved = False
        for ident, box in wire.inbox.items():
            while box:
                msg = box.popleft()
                moved = True
                if ident == COMPANION:
                    receiver.handle(msg)
                else:
                    for up in uploaders:
                        if up.handle(msg):
                            break
        if not moved:
            if all(u.finished for u in uploaders) and not receiver.busy:
                return
            clock.t += 0.1
            receiver.poll()
            for up in uploaders:
                up.poll()


def test_upload_commits_and_acks():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock)
    up = upload(wire, clock, rx, items(4))
    run(wire, clock, rx, [up])
    assert up.state == "done" and up.result == mp.ACCEPTED
    assert [it.seq for it in rx.plans[mp.MISSION]] == [0, 1, 2, 3]
    assert rx.plans[mp.MISSION][2].x == 426000002
    assert rx.versions[mp.MISSION] == 1
    assert [k for _, k, _ in wire.log].count("MISSION_REQUEST_INT") == 4
    assert clock.t == 0.0  # no timeout was needed


def test_lost_item_is_requested_again():
    wire, clock = Wire(), Clock()
    wire.drops.append(drop_once("MISSION_ITEM_INT", seq=2))
    rx = make(wire, clock)
    up = upload(wire, clock, rx, items(5))
    run(wire, clock, rx, [up])
    assert up.state == "done"
    assert [it.z for it in rx.plans[mp.MISSION]] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert up.requested.count(2) == 2          # asked twice for the lost one
    assert rx.stats["items_rerequested"] >= 1
    assert 1.4 < clock.t < 3.1                 # one timeout of 1.5 s


def test_out_of_order_item_makes_the_receiver_ask_for_the_missing_one():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock)
    send = wire.sender(GCS)
    mav = wire.mav[GCS]
    send(mav.mission_count_encode(*COMPANION, 3, mp.MISSION))
    rx.handle(wire.inbox[COMPANION].popleft())
    first = [m for m in wire.inbox[GCS]]
    assert first[-1].get_type() == "MISSION_REQUEST_INT" and first[-1].seq == 0
    send(mp.renumber(items(3), mp.MISSION)[1].to_message(mav, *COMPANION))  # seq 1 while 0 is expected
    rx.handle(wire.inbox[COMPANION].popleft())
    assert wire.inbox[GCS][-1].seq == 0
    assert rx.plans[mp.MISSION] == ()


def test_lost_count_and_lost_request_are_resent_by_the_uploader():
    wire, clock = Wire(), Clock()
    wire.drops += [drop_once("MISSION_COUNT"), drop_once("MISSION_REQUEST_INT", seq=1)]
    rx = make(wire, clock)
    up = upload(wire, clock, rx, items(3))
    run(wire, clock, rx, [up])
    assert up.state == "done" and up.resends >= 2
    assert len(rx.plans[mp.MISSION]) == 3


def test_lost_final_ack_is_answered_again_not_restarted():
    wire, clock = Wire(), Clock()
    wire.drops.append(drop_once("MISSION_ACK", frm=COMPANION))
    rx = make(wire, clock)
    up = upload(wire, clock, rx, items(2))
    run(wire, clock, rx, [up])
    assert up.state == "done" and up.result == mp.ACCEPTED
    assert rx.versions[mp.MISSION] == 1        # committed once
    assert [k for i, k, _ in wire.log if i == COMPANION].count("MISSION_ACK") == 2


def test_cancelled_upload_leaves_the_old_plan():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock)
    up = upload(wire, clock, rx, items(2))
    run(wire, clock, rx, [up])
    old = rx.plans[mp.MISSION]
    new = upload(wire, clock, rx, items(6))
    # deliver the count and the first request/item, then cancel half-way
    for _ in range(3):
        for ident, box in wire.inbox.items():
            while box:
                msg = box.popleft()
                rx.handle(msg) if ident == COMPANION else new.handle(msg)
    new.cancel()
    run(wire, clock, rx, [new])
    assert new.state == "failed" and new.result == mp.CANCELLED
    assert rx.plans[mp.MISSION] == old and not rx.busy


def test_silent_uploader_times_out_and_the_old_plan_stays():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock)
    run(wire, clock, rx, [upload(wire, clock, rx, items(1))])
    old = rx.plans[mp.MISSION]
    send = wire.sender(GCS)
    send(wire.mav[GCS].mission_count_encode(*COMPANION, 4, mp.MISSION))
    rx.handle(wire.inbox[COMPANION].popleft())
    for _ in range(100):                      # the ground station vanished: nobody answers
        clock.t += 0.5
        rx.poll()
    assert not rx.busy
    assert rx.plans[mp.MISSION] == old
    assert rx.stats["uploads_abandoned"] == 1
    sent = [m for m in wire.inbox[GCS]]
    assert sum(m.get_type() == "MISSION_REQUEST_INT" for m in sent) == 1 + mp.ProtocolTiming().retries
    assert sent[-1].get_type() == "MISSION_ACK" and sent[-1].type == mp.CANCELLED


def test_uploader_gives_up_after_its_retries():
    wire, clock = Wire(), Clock()
    wire.drops += [drop_once("MISSION_COUNT") for _ in range(10)]
    rx = make(wire, clock)
    up = upload(wire, clock, rx, items(2))
    run(wire, clock, rx, [up])
    assert up.state == "failed" and up.result == mp.CANCELLED and "retries" in up.error
    assert up.resends == mp.ProtocolTiming().retries
    assert rx.plans[mp.MISSION] == ()


def test_second_partner_is_denied_during_an_upload():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock)
    up = upload(wire, clock, rx, items(3))
    rx.handle(wire.inbox[COMPANION].popleft())  # the count: transfer open with the GCS
    other = wire.mod.MAVLink(None, 254, 190)
    intruder = other.mission_count_encode(*COMPANION, 1, mp.MISSION)
    intruder.pack(other)
    parsed = wire.parser[COMPANION].parse_buffer(intruder.get_msgbuf())[0]
    replies_before = len(wire.inbox[GCS])
    rx.handle(parsed)
    deny = wire.inbox[GCS][-1]
    assert len(wire.inbox[GCS]) == replies_before + 1
    assert deny.get_type() == "MISSION_ACK" and deny.type == mp.DENIED and deny.target_system == 254
    run(wire, clock, rx, [up])
    assert up.state == "done" and len(rx.plans[mp.MISSION]) == 3


def test_validation_refusal_keeps_the_old_fence():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock, validate=validate_plan)
    good = fence_items([FenceShape("circle", True, ((42.7, 9.4),), 500.0)])
    run(wire, clock, rx, [upload(wire, clock, rx, good, mp.FENCE)])
    bad = list(fence_items([FenceShape("polygon", True, ((42.7, 9.4), (42.71, 9.4), (42.71, 9.41)))]))[:2]
    up = upload(wire, clock, rx, bad, mp.FENCE)
    run(wire, clock, rx, [up])
    assert up.state == "failed" and up.result == 6  # MAV_MISSION_INVALID_PARAM1
    assert decode_fence(rx.plans[mp.FENCE])[0].radius_m == 500.0


def test_unsupported_type_and_empty_upload():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock, mission_types=(mp.FENCE,))
    up = upload(wire, clock, rx, items(1), mp.MISSION)
    run(wire, clock, rx, [up])
    assert up.state == "failed" and up.result == mp.UNSUPPORTED
    run(wire, clock, rx, [upload(wire, clock, rx, fence_items([FenceShape("circle", True, ((42.7, 9.4),), 50.0)]),
                                 mp.FENCE)])
    empty = upload(wire, clock, rx, [], mp.FENCE)   # count 0 clears the fence
    run(wire, clock, rx, [empty])
    assert empty.state == "done" and rx.plans[mp.FENCE] == ()


def test_download_and_clear():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock)
    run(wire, clock, rx, [upload(wire, clock, rx, items(3))])
    send = wire.sender(GCS)
    mav = wire.mav[GCS]
    send(mav.mission_request_list_encode(*COMPANION, mp.MISSION))
    rx.handle(wire.inbox[COMPANION].popleft())
    count = wire.inbox[GCS].pop()
    assert count.get_type() == "MISSION_COUNT" and count.count == 3
    got = []
    for seq in range(3):
        send(mav.mission_request_int_encode(*COMPANION, seq, mp.MISSION))
        rx.handle(wire.inbox[COMPANION].popleft())
        got.append(wire.inbox[GCS].pop())
    assert [m.seq for m in got] == [0, 1, 2] and got[1].x == 426000001
    send(mav.mission_request_encode(*COMPANION, 1, mp.MISSION))   # legacy: answered with MISSION_ITEM
    rx.handle(wire.inbox[COMPANION].popleft())
    legacy = wire.inbox[GCS].pop()
    assert legacy.get_type() == "MISSION_ITEM" and math.isclose(legacy.x, 42.6000001, abs_tol=5e-6)  # float32
    send(mav.mission_ack_encode(*COMPANION, mp.ACCEPTED, mp.MISSION))
    rx.handle(wire.inbox[COMPANION].popleft())
    assert not rx.busy and rx.stats["downloads"] == 1
    send(mav.mission_request_int_encode(*COMPANION, 9, mp.MISSION))
    rx.handle(wire.inbox[COMPANION].popleft())
    assert wire.inbox[GCS].pop().type == mp.INVALID_SEQUENCE
    send(mav.mission_clear_all_encode(*COMPANION, mp.ALL_TYPES))
    rx.handle(wire.inbox[COMPANION].popleft())
    assert wire.inbox[GCS].pop().type == mp.ACCEPTED
    assert all(p == () for p in rx.plans.values())


def test_legacy_float_items_are_accepted():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock)
    send = wire.sender(GCS)
    mav = wire.mav[GCS]
    send(mav.mission_count_encode(*COMPANION, 1, mp.MISSION))
    rx.handle(wire.inbox[COMPANION].popleft())
    send(mav.mission_item_encode(*COMPANION, 0, 0, MAV_CMD_NAV_LAND, 0, 1, 0, 0, 0, math.nan, 42.6676170, 9.3927340,
                                 255.0, mp.MISSION))
    rx.handle(wire.inbox[COMPANION].popleft())
    (v,) = decode_victims(rx.plans[mp.MISSION])
    # float32 degrees: about 4e-6 deg (0.4 m) of resolution, the reason MISSION_ITEM_INT exists
    assert abs(v.lat - 42.667617) < 5e-6 and abs(v.lon - 9.392734) < 5e-6 and v.ground_alt_m == 255.0


def test_not_addressed_to_us_is_ignored():
    wire, clock = Wire(), Clock()
    rx = make(wire, clock)
    mav = wire.mav[GCS]
    msg = mav.mission_count_encode(1, 1, 2, mp.MISSION)   # for the autopilot, not the companion
    msg.pack(mav)
    assert not rx.handle(wire.parser[COMPANION].parse_buffer(msg.get_msgbuf())[0])
    assert not rx.busy


def test_plan_item_encodings_roundtrip():
    v = victim_items([(42.667617, 9.392734, 255.3), (42.688724, 9.384275, 310.0)])
    assert [(it.seq, it.command, it.frame) for it in v] == [(0, 21, 0), (1, 21, 0)]
    assert math.isnan(v[0].param4)
    assert [(round(x.lat, 6), x.ground_alt_m) for x in decode_victims(v)] == [(42.667617, 255.3), (42.688724, 310.0)]
    (h,) = decode_rally(rally_items([(42.740105, 9.457107, 23.9)]))
    assert round(h[0], 6) == 42.740105 and h[2] == 23.9
    shapes = [FenceShape("circle", True, ((42.7, 9.4),), 600.0),
              FenceShape("polygon", True, ((42.64, 9.34), (42.65, 9.365), (42.635, 9.372))),
              FenceShape("circle", False, ((42.7, 9.35),), 20000.0)]
    fence = fence_items(shapes)
    assert [it.command for it in fence] == [5004, FENCE_POLYGON_EXCLUSION, FENCE_POLYGON_EXCLUSION,
                                            FENCE_POLYGON_EXCLUSION, 5003]
    back = decode_fence(fence)
    assert [(s.kind, s.exclusion, len(s.points)) for s in back] == [("circle", True, 1), ("polygon", True, 3),
                                                                    ("circle", False, 1)]
    assert back[1].points[1] == pytest.approx((42.65, 9.365), abs=1e-7)
