"""The link's services (companion/link_services/) one at a time, without a socket: each is given a
MAVLink encoder of the dialect and a `send` that keeps what it sends, and the exact messages are
checked against the protocol's answer for the state it is in."""
from __future__ import annotations

from dataclasses import replace

import pytest

from companion import mavlink as dialect
from companion.link import CompanionLink, LinkConfig
from companion.link_services import system_status
from companion.link_services.commands import CompanionCommands
from companion.link_services.heartbeat import HeartbeatService
from companion.link_services.latch import SystemLatch
from companion.link_services.outbox import Outbox
from companion.link_services.refusals import RefusalWarnings
from companion.link_services.status_texts import StatusTexts
from companion.link_services.telemetry_rates import TelemetryRates

BOOT, ACTIVE, CRITICAL = 1, 4, 5                  # MAV_STATE
WARNING, NOTICE, INFO = 4, 5, 6                   # MAV_SEVERITY


@pytest.fixture
def mod():
    return dialect.mavlink()


@pytest.fixture
def mav(mod):
    return mod.MAVLink(None, 7, 191)


def _summary(msgs) -> list[tuple]:
    """What a ground station reads of each message sent."""
    out = []
    for m in msgs:
        kind = m.get_type()
        if kind == "HEARTBEAT":
            out.append((kind, m.type, m.autopilot, m.system_status))
        elif kind == "STATUSTEXT":
            out.append((kind, m.severity, m.text, m.id, m.chunk_seq))
        elif kind == "COMMAND_LONG":
            out.append((kind, m.target_system, m.target_component, m.command, m.confirmation, m.param1, m.param2))
        elif kind == "COMMAND_ACK":
            out.append((kind, m.command, m.result, m.target_system, m.target_component))
        else:
            out.append((kind,))
    return out


# -- heartbeat --------------------------------------------------------------------------------------
def test_the_heartbeat_says_boot_then_active_with_the_boot_texts(mav):
    sent, wakes = [], []
    hb = HeartbeatService(mav, sent.append, LinkConfig(), {"heartbeats": 0}, lambda: wakes.append(1))
    hb.health.boot("loading the map")
    hb.poll(100.0)
    assert _summary(sent) == [("HEARTBEAT", 18, 8, BOOT), ("STATUSTEXT", NOTICE, "SM2P: preparing: loading the map", 0, 0)]
    sent.clear()
    hb.poll(100.5)                                # the beat is due at 101, the boot text again at 110
    assert sent == []
    hb.poll(101.0)
    assert _summary(sent) == [("HEARTBEAT", 18, 8, BOOT)]
    sent.clear()
    hb.poll(110.0)
    assert _summary(sent) == [("HEARTBEAT", 18, 8, BOOT), ("STATUSTEXT", NOTICE, "SM2P: preparing: loading the map", 0, 0)]
    sent.clear()
    hb.health.boot(None)
    hb.poll(110.5)                                # ready: said at once, the beat still on its second
    assert _summary(sent) == [("STATUSTEXT", NOTICE, "SM2P: ready to advise", 0, 0)]
    sent.clear()
    hb.poll(111.0)
    hb.poll(130.0)
    assert _summary(sent) == [("HEARTBEAT", 18, 8, ACTIVE), ("HEARTBEAT", 18, 8, ACTIVE)]
    assert hb.stats["heartbeats"] == 5 and wakes == []


def test_a_fault_is_one_critical_heartbeat_at_once_even_when_cleared_before_it(mav):
    sent, wakes = [], []
    hb = HeartbeatService(mav, sent.append, LinkConfig(), {"heartbeats": 0}, lambda: wakes.append(1))
    hb.poll(100.0)
    hb.health.report_fault("FloatingPointError()")
    hb.health.report_fault(None)                  # the next good step cleared it before the heartbeat
    assert wakes == [1] and hb.next_beat == 0.0
    hb.poll(100.1)                                # not a second later: at once
    hb.poll(101.1)
    assert [m.system_status for m in sent] == [ACTIVE, CRITICAL, ACTIVE]


def test_a_stalled_loop_is_critical_after_stall_s_and_the_config_can_lengthen_it(mav):
    sent = []
    hb = HeartbeatService(mav, sent.append, LinkConfig(stall_s=20.0), {"heartbeats": 0}, lambda: None)
    hb.health.last_tick -= 30.0
    hb.beat()
    hb.config = replace(hb.config, stall_s=40.0)
    hb.beat()
    assert [m.system_status for m in sent] == [CRITICAL, ACTIVE]


# -- status texts -----------------------------------------------------------------------------------
def test_status_texts_are_filtered_and_chunked_by_the_mavlink2_rules(mav):
    texts = StatusTexts(mav, None)
    assert _summary(texts.encode(INFO, "x" * 50)) == [("STATUSTEXT", INFO, "x" * 50, 0, 0)]
    fills = _summary(texts.encode(WARNING, "a" * 50 + "b" * 50))
    assert fills == [("STATUSTEXT", WARNING, "a" * 50, 1, 0), ("STATUSTEXT", WARNING, "b" * 50, 1, 1),
                     ("STATUSTEXT", WARNING, "", 1, 2)]
    assert [m[2:] for m in _summary(texts.encode(INFO, "c" * 70))] == [("c" * 50, 2, 0), ("c" * 20, 2, 1)]
    texts.text_id = 0xFFFF
    assert {m.id for m in texts.encode(INFO, "d" * 60)} == {1}      # the id wraps past 65535 to 1, never 0
    texts.verbosity = 3                                             # SM2P_VERBOSE: errors and worse only
    assert texts.encode(WARNING, "a warning") == [] and len(texts.encode(2, "a fault")) == 1


def test_status_texts_sent_now_go_out_in_chunk_order(mav):
    sent = []
    StatusTexts(mav, sent.append).send_now(NOTICE, "e" * 120)
    assert [(m.id, m.chunk_seq, len(m.text)) for m in sent] == [(1, 0, 50), (1, 1, 50), (1, 2, 20)]


# -- telemetry rates --------------------------------------------------------------------------------
def _rates(mav, sent, **config):
    stats, events, texts = {}, [], []
    cfg = replace(LinkConfig(), intervals_us={33: 1_000_000, 30: 2_000_000}, command_retries=2, **config)
    rates = TelemetryRates(mav, sent.append, cfg, stats, lambda e, d: events.append((e, d)),
                           lambda s, t: texts.append((s, t)))
    return rates, stats, events, texts


def test_one_interval_request_in_flight_retried_then_given_up(mav):
    sent = []
    rates, _, events, _ = _rates(mav, sent)
    rates.last_position = rates.last_autopilot_beat = 0.0       # nothing heard: never "silent"
    for now in (10.0, 11.0, 11.5, 13.0, 14.5):                  # every 1.5 s; 11.0 is not due
        rates.poll(now, (7, 1))
    assert _summary(sent) == [("COMMAND_LONG", 7, 1, 511, k, 33, 1_000_000) for k in (0, 1, 2)] + \
        [("COMMAND_LONG", 7, 1, 511, 0, 30, 2_000_000)]         # 3 tries (2 retries), then the next message
    assert rates.results == {33: -1, 30: None}
    assert events == [("command_unanswered", {"command": 511, "message": 33})]


def test_an_ack_records_the_result_and_the_next_request_leaves_at_once(mod, mav):
    sent = []
    rates, _, _, _ = _rates(mav, sent)
    rates.last_position = rates.last_autopilot_beat = 0.0
    ack = _sent_by(mod, 7, 1, lambda m: m.command_ack_encode(511, 0, 0, 0, 7, 191))
    rates.poll(10.0, (7, 1))
    rates.on_ack(ack, 8)                                         # latched onto system 8: not its answer
    assert rates.results == {33: None, 30: None}
    rates.on_ack(ack, 7)
    rates.poll(10.1, (7, 1))
    rates.on_ack(ack, 7)
    rates.poll(10.2, (7, 1))                                     # nothing left to ask
    assert rates.results == {33: 0, 30: 0}
    assert [m.param1 for m in sent] == [33, 30]


def test_no_position_while_the_autopilot_heartbeats_asks_for_everything_again(mav):
    sent = []
    rates, stats, events, texts = _rates(mav, sent)
    rates.results = {33: 0, 30: 0}
    rates.last_position, rates.last_autopilot_beat, rates.next_try = 100.0, 102.0, 1e9
    rates.poll(102.4, (7, 1))                                   # 2.4 s without position: not yet
    assert sent == [] and texts == []
    rates.poll(103.0, (7, 1))
    assert texts == [(WARNING, "SM2P: no position for 3 s: asking for telemetry again")]
    assert _summary(sent) == [("COMMAND_LONG", 7, 1, 511, 0, 33, 1_000_000)]
    assert rates.results == {33: None, 30: None} and rates.last_position == 103.0
    assert stats == {"telemetry_rerequests": 1}
    assert events == [("telemetry_rerequested", {"silent_s": 3.0, "autopilot_back": False})]


def test_an_autopilot_back_after_a_silence_is_asked_again(mav):
    sent = []
    rates, _, events, texts = _rates(mav, sent)
    rates.results, rates.next_try = {33: 0, 30: 0}, 1e9
    rates.heard("HEARTBEAT")                                   # the first one: not "back"
    assert rates.autopilot_back is None
    rates.last_autopilot_beat -= 10.0                           # 10 s without a heartbeat: rebooted
    rates.heard("HEARTBEAT")
    assert rates.autopilot_back == pytest.approx(10.0, abs=0.4)
    rates.poll(rates.last_autopilot_beat, (7, 1))
    assert texts == [(WARNING, "SM2P: autopilot back after 10 s: asking for telemetry again")]
    assert events[0][0] == "telemetry_rerequested" and events[0][1]["autopilot_back"] is True
    assert rates.autopilot_back is None and [m.param1 for m in sent] == [33]


# -- latching ---------------------------------------------------------------------------------------
def _sent_by(mod, system, component, encode):
    """A message as received from (system, component): packing sets its header's source."""
    msg = encode(mod.MAVLink(None, system, component))
    msg.pack(mod.MAVLink(None, system, component))
    return msg


def _heartbeat_from(mod, system, component, mav_type, autopilot):
    return _sent_by(mod, system, component, lambda m: m.heartbeat_encode(mav_type, autopilot, 0, 0, 4))


def test_the_latch_takes_the_first_autopilot_and_only_the_pinned_system(mod):
    latch = SystemLatch(LinkConfig())
    assert not latch.offer(_heartbeat_from(mod, 255, 190, 6, 8))    # a ground station
    assert not latch.offer(_heartbeat_from(mod, 7, 191, 18, 8))     # another companion
    assert not latch.latched
    assert latch.offer(_heartbeat_from(mod, 7, 1, 4, 3)) and latch.autopilot == (7, 1)
    assert latch.is_autopilot(_heartbeat_from(mod, 7, 1, 4, 3))
    assert not latch.is_autopilot(_heartbeat_from(mod, 7, 2, 4, 3))
    pinned = SystemLatch(LinkConfig(system=9))
    assert not pinned.offer(_heartbeat_from(mod, 7, 1, 4, 3)) and pinned.autopilot is None
    assert pinned.offer(_heartbeat_from(mod, 9, 1, 4, 3)) and pinned.autopilot == (9, 1)


# -- commands ---------------------------------------------------------------------------------------
def test_commands_get_their_ack_then_what_they_asked_for(mod, mav):
    sent, stats = [], {"commands": 0}
    beats = []
    cmds = CompanionCommands(mav, sent.append, mod.MAVLINK_MSG_ID_SM2P_ADVICE, lambda: beats.append(1), stats)

    def command(number, param1):
        return _sent_by(mod, 255, 190, lambda m: m.command_long_encode(7, 191, number, 0, param1, 0, 0, 0, 0, 0, 0))

    cmds.handle(command(512, mod.MAVLINK_MSG_ID_SM2P_ADVICE))     # no advice yet: denied
    cmds.handle(command(512, 0))                                  # a heartbeat: accepted, then sent
    cmds.handle(command(400, 1))                                  # not ours: unsupported
    assert _summary(sent) == [("COMMAND_ACK", 512, 2, 255, 190), ("COMMAND_ACK", 512, 0, 255, 190),
                              ("COMMAND_ACK", 400, 3, 255, 190)]
    assert beats == [1] and stats == {"commands": 3}
    cmds.last_advice = advice = object()
    sent.clear()
    cmds.handle(command(512, mod.MAVLINK_MSG_ID_SM2P_ADVICE))
    assert _summary(sent[:1]) == [("COMMAND_ACK", 512, 0, 255, 190)] and sent[1] is advice


# -- refusals, outbox, system status ----------------------------------------------------------------
def test_refused_traffic_is_warned_with_its_count_at_most_every_10_s():
    class Router:
        stats = {"rx_signature_refused": 3}
        refused_types = {"MISSION_COUNT", "COMMAND_LONG"}

    texts, events = [], []
    warn = RefusalWarnings(Router, lambda s, t: texts.append((s, t)), lambda e, d: events.append((e, d)))
    warn.poll(5.0)
    Router.stats = {"rx_signature_refused": 5}
    warn.poll(14.9)
    warn.poll(15.0)
    warn.poll(30.0)                                               # nothing new refused
    assert texts == [(WARNING, "SM2P: refused 3 unsigned or badly signed COMMAND_LONG, MISSION_COUNT (3 so far)"),
                     (WARNING, "SM2P: refused 2 unsigned or badly signed COMMAND_LONG, MISSION_COUNT (5 so far)")]
    assert events == [("signature_refused", {"count": n, "types": ["COMMAND_LONG", "MISSION_COUNT"]}) for n in (3, 5)]


def test_the_outbox_sends_once_latched_and_counts_what_it_dropped_before():
    stats = {"posted": 0, "dropped_before_latch": 0}
    box, sent = Outbox(stats), []
    try:
        box.put("a")
        box.drain(sent.append, lambda: False)
        box.put("b")
        box.put("c")
        box.drain(sent.append, lambda: True)
        assert sent == ["b", "c"] and stats == {"posted": 2, "dropped_before_latch": 1}
    finally:
        box.wake.close()


def test_cpu_loads_per_core_since_the_last_report(mav, monkeypatch):
    readings = iter([[(0, 0), (0, 0), (0, 0)], [(50, 100), (25, 100), (100, 100)], [(50, 100)]])
    monkeypatch.setattr(system_status, "cpu_times", lambda: next(readings))
    status = system_status.SystemStatus(mav, None, LinkConfig(), {})
    cores, combined = status.cpu_loads()
    assert combined == [50] + [255] * 9 and cores == [25, 100] + [255] * 6
    assert status.cpu_loads() == ([255] * 8, [255] * 10)            # another CPU count: unknown
    assert system_status.cpu_load((10, 100), (10, 100)) == 255


def test_the_onboard_computer_status_is_sent_every_health_s(mav):
    sent, stats = [], {}
    status = system_status.SystemStatus(mav, sent.append, LinkConfig(health_s=10.0), stats)
    status.next_report = 100.0
    for now in (99.0, 100.0, 105.0, 110.0):
        status.poll(now)
    assert [m.get_type() for m in sent] == ["ONBOARD_COMPUTER_STATUS"] * 2 and stats == {"health_reports": 2}
    assert sent[0].temperature_board == 127 and sent[0].ram_total >= sent[0].ram_usage


# -- the composition --------------------------------------------------------------------------------
def test_the_link_routes_the_latch_and_the_acks_to_its_services(mod):
    link = CompanionLink(None, LinkConfig(endpoints=("udpin:127.0.0.1:0",), intervals_us={33: 1_000_000}))
    try:
        assert not link.latched and link.autopilot is None and link.inbox is None
        link._handle(_heartbeat_from(mod, 7, 1, 4, 3))
        assert link.latched and link.autopilot == (7, 1) and link.router.system == 7
        assert link.router.mav.srcSystem == 7 and link.events[-1]["event"] == "latched"
        assert link.incoming.get_nowait().get_type() == "HEARTBEAT"   # the latching one is telemetry too
        link.rates.in_flight = 33
        link._handle(_sent_by(mod, 7, 1, lambda m: m.command_ack_encode(511, 0, 0, 0, 7, 191)))
        assert link.interval_results == {33: 0} and link.incoming.empty()   # the ACK is the rates' alone
        link.verbosity = 3
        assert link.status_texts.verbosity == 3 and link._statustexts(WARNING, "filtered") == []
        link.config = replace(link.config, stall_s=99.0)
        assert link.heartbeat.config.stall_s == 99.0 and link.rates.config.stall_s == 99.0
    finally:
        link.stop()
