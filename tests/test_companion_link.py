"""The companion at message level, against a scripted autopilot (system 7) on loopback UDP: the id it
latches, its heartbeat, its telemetry requests, the mission it accepts or refuses, the advice it
publishes, what it does with bad telemetry, and how it survives a planner fault."""
from __future__ import annotations

import json
import math

import pytest

from companion_support import FakeAutopilot, running_companion
from scenarios.helicopter import Action
from companion.mavlink.mission_protocol import MISSION
from companion.mavlink.plan_items import victim_items
from test_sitl_support import world


@pytest.fixture
def w1():
    return world("1")


def _start(w):
    s = w.start_state
    return float(s[0]), float(s[1]), float(s[2]), float(s[3])


def test_latches_the_system_id_heartbeats_and_asks_for_telemetry(tmp_path, w1):
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1, system=7)
        try:
            hb = ap.wait("HEARTBEAT", where=lambda m: m.get_srcComponent() == 191)
            assert hb.get_srcSystem() == 7 and hb.type == 18 and hb.autopilot == 8
            assert hb.system_status == 4                       # ACTIVE
            ap.pump(1.5)
            requested = {int(p1): p2 for cmd, p1, p2, _ in ap.acked_commands if cmd == 511}
            assert requested.get(33) == 1_000_000               # GLOBAL_POSITION_INT at 1 Hz
            assert {30, 245, 1} <= set(requested)
            beats = [m for m in ap.received if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]
            assert len(beats) >= 2
        finally:
            ap.close()
    assert session.link.interval_results[33] == 0


def test_advice_every_step_after_the_mission_upload(tmp_path, w1):
    n, e, alt, yaw = _start(w1)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            advice = ap.fly_straight(3)
            texts = [m.text for m in ap.received if m.get_type() == "STATUSTEXT"]
        finally:
            ap.close()
    for k, a in enumerate(advice):
        assert a.get_srcSystem() == 7 and a.get_srcComponent() == 191
        assert a.time_boot_ms == 5000 * k
        assert 0 <= a.suggested_action <= int(Action.LAND)
        assert a.mission_action == 1                             # MOVE toward Victim #1's zone
        assert a.mission_target_id == 65535                      # straight legs: no roadmap vertex
        assert a.particles == 300 and a.episodes >= 0
        lat, lon = w1.frame.to_geodetic(n, e)
        assert abs(a.mean_lat * 1e-7 - float(lat)) < 0.02 and abs(a.mean_lon * 1e-7 - float(lon)) < 0.02
        assert math.isfinite(a.expected_value) and a.position_std > 0
    assert any(t.startswith("k0 ") for t in texts)
    summary = json.loads((tmp_path / "companion.json").read_text())
    assert summary["victims"] == ["Victim #1 (item 0)"] and summary["advice_sent"] == 3


def test_a_victim_at_sea_is_refused_and_the_old_plan_kept(tmp_path, w1):
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            v = w1.victims[0]
            sea = (42.70, 9.50)                                   # the sea east of Bastia, inside the map
            up = ap.upload(MISSION, victim_items([(v.lat, v.lon, v.elevation), (sea[0], sea[1], 0.0)]))
            # MAV_MISSION_INVALID_PARAM5_X is 10 in common.xml (11, sent before 2026-12-24 from a hand-typed
            # constant, is MAV_MISSION_INVALID_PARAM6_Y)
            assert up.result == 10
            up = ap.upload(MISSION, victim_items([(v.lat, v.lon, v.elevation), (10.0, 10.0, 0.0)]))
            assert up.result == 10
            ap.pump(0.5)
            texts = [m.text for m in ap.received if m.get_type() == "STATUSTEXT"]
        finally:
            ap.close()
    assert any("upload refused" in t for t in texts), texts
    assert session.link.inbox.receiver.stats["uploads_rejected"] == 2
    assert any("upload refused" in w for w in session.copilot.stats.warnings)


def test_bad_telemetry_is_rejected_and_named(tmp_path, w1):
    n, e, alt, yaw = _start(w1)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            ap.position(0, n, e, alt, yaw, hdg_cdeg=65535)          # heading unknown
            ap.mav.global_position_int_send(2000, 95 * 10**7, 10 * 10**7, 500_000, 0, 0, 0, 0, 0)  # latitude 95: no
            warn = ap.wait("STATUSTEXT", where=lambda m: "lat/lon out of range" in m.text)
            assert warn.severity == 4
            ap.position(2, n, e, alt, yaw)                           # a good one is used
            a = ap.wait("SM2P_ADVICE")
        finally:
            ap.close()
    assert a.step == 2
    rejected = session.copilot.observer.state.rejected
    assert rejected == {"GLOBAL_POSITION_INT hdg unknown": 1, "GLOBAL_POSITION_INT lat/lon out of range": 1}


def test_beyond_the_map_the_advice_turns_back_then_planning_resumes(tmp_path, w1):
    """No terrain beyond the mission map: the companion keeps advising, a turn toward the hospital
    flagged STALE, and plans afresh once the aircraft is back over the map. (The fixes are a flight's:
    250 m a step across the northern edge and back; a fix farther than a helicopter flies is refused.)"""
    edge_n, edge_e = (float(x) for x in w1.frame.to_local(w1.scenario.map.bounds().north, 9.40))
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            for k, dn in ((0, -400.0), (1, -150.0)):                              # heading north, inside
                ap.position(k, edge_n + dn, edge_e, 600.0, 0.0)
                ap.wait("SM2P_ADVICE", where=lambda m, k=k: m.step == k)
            ap.position(2, edge_n + 100.0, edge_e, 600.0, 0.0)                      # beyond the edge
            out = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 2)
            ap.position(3, edge_n + 150.0, edge_e, 600.0, math.pi)                  # turning back
            out2 = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 3)
            ap.position(4, edge_n - 100.0, edge_e, 600.0, math.pi)                  # back over the map
            back = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 4)
            ap.pump(0.3)
        finally:
            ap.close()
    for a in (out, out2):
        assert a.flags & 2 and a.suggested_action in (int(Action.TURN_LEFT), int(Action.TURN_RIGHT))
    assert not back.flags & 2 and session.copilot.stats.faults == 0
    assert session.copilot.stats.outside_map_steps == 2
    warnings = [m.text for m in ap.received if m.get_type() == "STATUSTEXT" and "outside the mission map" in m.text]
    assert len(warnings) == 1                          # said once, not at every sample


def test_a_planner_fault_keeps_the_heartbeat_and_advises_from_the_last_plan(tmp_path, w1, monkeypatch):
    from planners.heli.agent import MissionAgent

    real = MissionAgent.decide
    calls = {"n": 0}

    def flaky(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise FloatingPointError("injected")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(MissionAgent, "decide", flaky)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            got = ap.fly_straight(3)
            ap.pump(1.2)
        finally:
            ap.close()
    stale = [a.step for a in got if a.flags & 2]
    assert stale == [1] and got[1].suggested_action != int(Action.LAND)
    assert not got[2].flags & 2                                     # planned afresh the next step
    texts = [m.text for m in ap.received if m.get_type() == "STATUSTEXT"]
    assert any("planner fault at k1" in t for t in texts)
    # A fault is CRITICAL for a ground station (MAV_SEVERITY 2), not a warning.
    assert [m.severity for m in ap.received if m.get_type() == "STATUSTEXT" and "planner fault" in m.text] == [2]
    beats = [m for m in ap.received if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]
    assert 5 in [b.system_status for b in beats]                    # CRITICAL: the fault was announced
    assert beats and beats[-1].system_status == 4                   # ACTIVE again after the good step
    assert session.copilot.stats.faults == 1


def _thread_fault(tmp_path, w, monkeypatch, method: str):
    """Fly 3 steps with `OnlinePlanner.<method>` (a worker thread's body) raising once, during step 0's
    action: what the autopilot receives."""
    from planners.heli.online import OnlinePlanner

    real = getattr(OnlinePlanner, method)
    calls = {"n": 0}

    def flaky(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 1:
            raise ZeroDivisionError("injected")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(OnlinePlanner, method, flaky)
    with running_companion(tmp_path, w) as (session, port):
        ap = FakeAutopilot(port, w)
        try:
            ap.ready()
            got = ap.fly_straight(3)
            ap.pump(1.2)
        finally:
            ap.close()
    assert calls["n"] >= 2
    return session, got, ap.received


@pytest.mark.parametrize("method, thread", [("_propagate", "belief"), ("_improve", "policy")])
def test_an_error_in_a_planner_thread_is_a_fault_the_user_sees(tmp_path, w1, monkeypatch, method, thread):
    """The belief or policy thread raises while step 0's action executes: step 1 is not advised from a
    half-updated tree or an unpropagated belief but reported as a fault -- STATUSTEXT, a CRITICAL
    heartbeat, the last good plan flagged STALE -- and step 2 plans afresh."""
    session, got, received = _thread_fault(tmp_path, w1, monkeypatch, method)
    assert [a.step for a in got if a.flags & 2] == [1]
    assert got[1].suggested_action != int(Action.LAND)
    texts = [m.text for m in received if m.get_type() == "STATUSTEXT"]
    assert any(f"planner fault at k1: {thread}" in t for t in texts), texts
    beats = [m.system_status for m in received if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]
    assert 5 in beats and beats[-1] == 4
    assert session.copilot.stats.faults == 1
    # The step after the fault advises from a belief that took the observation (not a stale prior).
    lat = w1.frame.to_geodetic(*_start(w1)[:2])[0]
    assert abs(got[1].mean_lat * 1e-7 - float(lat)) < 0.02


def _belief_events(monkeypatch):
    """Every propagate (with its action) and update of any SIRBelief, in order, and the copilot's
    `_finish_previous` calls (with the observation's step)."""
    from companion.copilot import Copilot
    from planners.belief import SIRBelief

    events = []
    real_propagate, real_update, real_finish = SIRBelief.propagate, SIRBelief.update, Copilot._finish_previous

    def propagate(self, action, rng=None, deviations=True):
        events.append(("p", int(action)))
        return real_propagate(self, action, rng, deviations)

    def update(self, observation):
        events.append(("u",))
        return real_update(self, observation)

    def finish(self, obs):
        events.append(("finish", obs.step))
        return real_finish(self, obs)

    monkeypatch.setattr(SIRBelief, "propagate", propagate)
    monkeypatch.setattr(SIRBelief, "update", update)
    monkeypatch.setattr(Copilot, "_finish_previous", finish)
    return events


def _propagations_until_update(events, after):
    """The actions propagated from event index `after` up to the next update."""
    out = []
    for e in events[after:]:
        if e[0] == "u":
            return out
        if e[0] == "p":
            out.append(e[1])
    raise AssertionError(f"no update after event {after}: {events}")


def test_missed_observations_step_the_belief_over_the_gap(tmp_path, w1, monkeypatch):
    n, e, alt, yaw = _start(w1)
    events = _belief_events(monkeypatch)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            ap.position(0, n, e, alt, yaw)
            first = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 0)
            ap.position(3, n, e, alt, yaw)                           # steps 1 and 2 never arrived
            a = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 3)
        finally:
            ap.close()
    assert session.copilot.stats.gaps == 1
    assert not a.flags & 2 and session.copilot.stats.faults == 0     # re-planned, not a fallback
    assert math.isfinite(a.expected_value)
    # Steps 0, 1 and 2 were flown with step 0's advice: three propagations before o_3 (the belief
    # thread's one for the step in flight, two for the gap), not four.
    assert _propagations_until_update(events, 0) == [first.suggested_action] * 3


def test_commands_to_the_companion_are_acknowledged(tmp_path, w1):
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            first = ap.fly_straight(1)[0]
            ap.mav.command_long_send(7, 191, 512, 0, 27700, 0, 0, 0, 0, 0, 0)     # REQUEST_MESSAGE the advice
            ap.mav.command_long_send(7, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)         # ARM: not a companion's job
            ap.pump(1.0)
        finally:
            ap.close()
    acks = {m.command: m.result for m in ap.received if m.get_type() == "COMMAND_ACK"}
    assert acks.get(512) == 0 and acks.get(400) == 3
    copies = [m for m in ap.received if m.get_type() == "SM2P_ADVICE" and m.step == first.step]
    assert len(copies) == 2 and copies[1].suggested_action == first.suggested_action
    # The first step's fresh tree was planned at the decision: the summary's decision_ms (what sm2p bench
    # companion discounts) holds it, within the advice's own planning time.
    decided = session.copilot.summary()["decision_ms"][str(first.step)]
    assert 0.0 < decided <= first.planning_ms + 0.1


def _victim_zone_point(w1) -> tuple[float, float, float]:
    """Victim #1's landing zone: its touchdown point (north, east) and the ground there."""
    z = w1.landing_zones.zone_for(w1.victims[0].north, w1.victims[0].east)
    tn, te = z.touchdown_ne
    return tn, te, float(w1.terrain.surface(tn, te))


def _advised_land_over(ap, tn, te, ground):
    """Step 0 hovering 20 m over the touchdown point, in the air: the companion's advice (LAND)."""
    ap.ready()
    ap.position(0, tn, te, ground + 20.0, 0.0)
    ap.mav.extended_sys_state_send(0, 2)                     # in the air
    return ap.wait("SM2P_ADVICE", where=lambda m: m.step == 0)


def test_a_pick_up_then_the_take_off(tmp_path, w1):
    """Hovering low and slow over Victim #1's landing zone: LAND; the autopilot then reports the aircraft
    on the ground, so the victim is on board and the advice is CLIMB (the take-off) until it is airborne."""
    tn, te, ground = _victim_zone_point(w1)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            land = _advised_land_over(ap, tn, te, ground)
            ap.position(1, tn, te, ground, 0.0)
            ap.mav.extended_sys_state_send(0, 1)                     # on the ground
            climb = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 1)
            ap.position(2, tn, te, ground, 0.0)
            ap.mav.extended_sys_state_send(0, 1)                     # the pilot did not take off: again
            again = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 2)
            ap.position(3, tn, te, ground + 30.0, 0.0)
            ap.mav.extended_sys_state_send(0, 2)                     # airborne
            after = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 3)
            ap.pump(0.3)
        finally:
            ap.close()
    assert land.suggested_action == int(Action.LAND) and land.mission_action == 2 and land.flags & 1
    assert land.mission_target_id == 0                                             # the victim's item seq
    assert climb.suggested_action == int(Action.CLIMB) and climb.flags & 8          # goal conditions met
    assert again.suggested_action == int(Action.CLIMB)
    # On the ground again: the belief is put back on the terrain (not left 30 m up by the take-off's
    # propagation); 30 m up the climb-out still advises CLIMB.
    assert abs(again.mean_alt - ground) < 1.0
    assert after.suggested_action == int(Action.CLIMB) and not after.flags & 2
    assert session.copilot.stats.pickups == [{"step": 0, "victim": "Victim #1 (item 0)"}]
    texts = [m.text for m in ap.received if m.get_type() == "STATUSTEXT"]
    assert any("Pick-up: Victim #1 (item 0) on board" in t for t in texts)


def test_on_the_ground_the_belief_sits_on_the_terrain_and_the_take_off_climbs_to_the_safety_floor(tmp_path, w1):
    """After the touch-down the belief's altitude is the terrain under each particle and its speed 0,
    whatever the fix's altitude error (here +12 m); the take-off then climbs until the belief's
    5th-percentile height above the terrain reaches the steering's safety floor (50 m): CLIMB at 30 m,
    the planner's own choice again at 90 m."""
    tn, te, ground = _victim_zone_point(w1)
    seen = {}
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        cp = session.copilot
        try:
            land = _advised_land_over(ap, tn, te, ground)
            ap.position(1, tn, te, ground + 12.0, 0.0)               # on the ground, a fix 12 m high
            ap.mav.extended_sys_state_send(0, 1)
            take_off = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 1)
            ap.position(2, tn, te, ground + 30.0, 0.0)
            ap.mav.extended_sys_state_send(0, 2)                     # airborne, 30 m up
            low = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 2)
            seen["low"] = cp.climb_out_steps
            ap.position(3, tn, te, ground + 90.0, 0.0)
            ap.mav.extended_sys_state_send(0, 2)                     # 90 m up
            high = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 3)
            seen["high"] = cp.climb_out_steps
        finally:
            ap.close()
    assert land.suggested_action == int(Action.LAND) and take_off.suggested_action == int(Action.CLIMB)
    # The take-off advice reports the belief it started from: on the terrain, not 12 m above it.
    assert abs(take_off.mean_alt - ground) < 1.0 and take_off.mean_speed == pytest.approx(0.0, abs=1e-6)
    assert abs(land.mean_alt - (ground + 20.0)) < 12.0                          # in the air: the fixes
    assert low.suggested_action == int(Action.CLIMB) and seen["low"] == 2       # the take-off and this one
    # At 90 m the planner advises again: planned (episodes, a finite value), not stale, no fault.
    assert seen["high"] == 0 and high.episodes > 0 and math.isfinite(high.expected_value)
    assert not high.flags & 2 and cp.stats.faults == 0 and cp.stats.takeoffs == 1


def test_a_landed_state_that_follows_the_position_is_waited_for(tmp_path, w1):
    """LAND advised at step 0; step 1's position puts the aircraft on the ground with a noisy velocity
    (4 m/s: the down-and-still rule cannot tell), and the autopilot's ON_GROUND comes 0.1 s after it, as
    an autopilot's EXTENDED_SYS_STATE follows its position: the companion waits for it and sees the
    touch-down (CLIMB, the victim on board), where deciding on the position alone advised LAND again
    (real-time flights: LAND to an aircraft sitting on the zone, step after step). At step 2 no landed
    state comes at all: the advice comes all the same (the wait is bounded)."""
    tn, te, ground = _victim_zone_point(w1)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            land = _advised_land_over(ap, tn, te, ground)
            ap.position(1, tn, te, ground + 6.0, 0.0, speed=4.0)
            early = [m for m in ap.pump(0.1) if m.get_type() == "SM2P_ADVICE" and m.step == 1]
            ap.mav.extended_sys_state_send(0, 1)                     # on the ground, after the position
            climb = early[0] if early else ap.wait("SM2P_ADVICE", where=lambda m: m.step == 1)
            ap.position(2, tn, te, ground + 30.0, 0.0)               # no landed state this step
            later = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 2)
        finally:
            ap.close()
    assert land.suggested_action == int(Action.LAND)
    assert climb.suggested_action == int(Action.CLIMB) and climb.flags & 8           # goal conditions met
    assert [p["victim"] for p in session.copilot.stats.pickups] == ["Victim #1 (item 0)"]
    assert later.suggested_action == int(Action.CLIMB)                              # the climb-out goes on


def test_a_land_flown_a_step_late_is_a_pick_up_all_the_same(tmp_path, w1):
    """LAND advised at step 0; the aircraft is still in the air at step 1 (the pilot flew the step
    before's advice) and the companion advises again; at step 2 the autopilot reports it on the ground
    (the pilot flew the land a step late): the victim is on board, the advice is CLIMB and the belief
    sits on the terrain."""
    tn, te, ground = _victim_zone_point(w1)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            land = _advised_land_over(ap, tn, te, ground)
            ap.position(1, tn, te, ground + 20.0, 0.0)
            ap.mav.extended_sys_state_send(0, 2)                     # not down: the pilot was late
            ap.wait("SM2P_ADVICE", where=lambda m: m.step == 1)
            ap.position(2, tn, te, ground + 8.0, 0.0)
            ap.mav.extended_sys_state_send(0, 1)                     # down now
            climb = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 2)
        finally:
            ap.close()
    assert land.suggested_action == int(Action.LAND)
    assert [p["victim"] for p in session.copilot.stats.pickups] == ["Victim #1 (item 0)"]
    assert climb.suggested_action == int(Action.CLIMB) and climb.flags & 8           # goal conditions met
    assert abs(climb.mean_alt - ground) < 1.0


def test_a_gap_after_the_take_off_advice_climbs_over_every_missed_step(tmp_path, w1, monkeypatch):
    """CLIMB advised on the ground at step 1, the next observation at step 4: the belief climbs three
    steps (the take-off's own and the gap's two), not one."""
    tn, te, ground = _victim_zone_point(w1)
    events = _belief_events(monkeypatch)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            land = _advised_land_over(ap, tn, te, ground)
            ap.position(1, tn, te, ground, 0.0)
            ap.mav.extended_sys_state_send(0, 1)                     # on the ground
            climb = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 1)
            ap.position(4, tn, te, ground + 90.0, 0.0)               # steps 2 and 3 lost
            ap.mav.extended_sys_state_send(0, 2)
            ap.wait("SM2P_ADVICE", where=lambda m: m.step == 4)
        finally:
            ap.close()
    assert land.suggested_action == int(Action.LAND) and climb.suggested_action == int(Action.CLIMB)
    assert session.copilot.stats.gaps == 1 and session.copilot.stats.faults == 0
    start = events.index(("finish", 1))
    grounded = events.index(("u",), start)     # on the ground: the fix reweights the grounded belief
    assert _propagations_until_update(events, start) == []
    assert _propagations_until_update(events, grounded + 1) == [int(Action.CLIMB)] * 3


def test_an_autopilot_reboot_starts_a_new_flight(tmp_path, w1):
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            first = ap.fly_straight(4)
            n, e, alt, yaw = _start(w1)
            ap.position(2, n, e, alt, yaw, ms_offset=100)   # 4.9 s back: a stale packet, refused
            ap.pump(0.3)
            again = ap.fly_straight(2)                      # 15 s back: a new boot, a new flight from step 0
        finally:
            ap.close()
    assert [a.step for a in first] == [0, 1, 2, 3] and [a.step for a in again] == [0, 1]
    assert session.copilot.stats.reboots == 1 and session.copilot.stats.faults == 0
    assert session.copilot.observer.state.rejected == {"GLOBAL_POSITION_INT time_boot_ms went back": 1}
    assert not again[1].flags & 2
    texts = [m.text for m in ap.received if m.get_type() == "STATUSTEXT"]
    assert any("autopilot rebooted" in t for t in texts)


def test_errors_are_counted_never_dropped_silently(w1):
    """A port's failed reads, the posts made before a system id is latched: counted where the summary
    shows them (the link's statistics)."""
    import time

    from companion import mavlink as dialect
    from companion.link import CompanionLink, LinkConfig
    from companion.mavlink.links import MavutilPort
    from companion.mavlink.router import Router

    class Broken:
        def recv(self, n):
            raise OSError("device gone")

    port = MavutilPort.__new__(MavutilPort)
    port.name, port.conn = "serial:/dev/fake", Broken()
    router = Router(dialect.mavlink(), 1, 191, None)
    router.add(port)
    assert port.recv_chunks() == [] and port.recv_chunks() == []
    assert router.port_errors() == {"serial:/dev/fake": {"recv": 2, "send": 0}}

    link = CompanionLink(w1, LinkConfig(endpoints=("udpin:127.0.0.1:0",)))
    link.start()
    try:
        link.statustext(6, "nobody to send this as")
        deadline = time.monotonic() + 5.0
        while link.stats["dropped_before_latch"] == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        link.stop()
    stats = link.statistics()
    assert stats["dropped_before_latch"] == 1 and stats["posted"] == 0 and stats["errors"] == 0
    assert "router" in stats and stats["port_errors"] == {}


def test_an_error_in_the_fallback_is_counted(tmp_path, w1, monkeypatch):
    """The fault path's own failure (the steering controller raising) still advises (HOLD, STALE) and
    is counted in the summary."""
    from planners.heli.agent import MissionAgent
    from planners.heli.problem import HeliPOMDP

    real_decide, real_controller = MissionAgent.decide, HeliPOMDP.controller_actions
    state = {"n": 0, "break_controller": False}

    def flaky(self, *args, **kwargs):
        state["n"] += 1
        if state["n"] == 2:
            state["break_controller"] = True
            raise FloatingPointError("injected")
        return real_decide(self, *args, **kwargs)

    def controller(self, states):
        if state["break_controller"]:
            state["break_controller"] = False
            raise ValueError("injected into the fallback")
        return real_controller(self, states)

    monkeypatch.setattr(MissionAgent, "decide", flaky)
    monkeypatch.setattr(HeliPOMDP, "controller_actions", controller)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            got = ap.fly_straight(3)
        finally:
            ap.close()
    assert got[1].flags & 2 and got[1].suggested_action == int(Action.HOLD)
    assert session.copilot.stats.faults == 1 and session.copilot.stats.fallback_errors == 1
    summary = json.loads((tmp_path / "companion.json").read_text())
    assert summary["fallback_errors"] == 1 and summary["link"]["dropped_before_latch"] >= 0


def test_warnings_are_paced_by_the_copilots_clock_not_the_wall(w1):
    """A replay runs on the log's clock: the same warning 11 s of log time later is said again, however
    little wall time passed (the wall clock made a replay's warnings depend on the machine)."""
    from companion.copilot import Copilot, CopilotConfig

    class Link:
        def __init__(self):
            self.texts = []

        def statustext(self, severity, text):
            self.texts.append(text)

    now = {"t": 1000.0}
    link = Link()
    copilot = Copilot(w1, link, CopilotConfig(), clock=lambda: now["t"])
    copilot._warn("GLOBAL_POSITION_INT hdg unknown")
    now["t"] += 5.0
    copilot._warn("GLOBAL_POSITION_INT hdg unknown")          # within 10 s of the log: not again
    now["t"] += 6.0
    copilot._warn("GLOBAL_POSITION_INT hdg unknown")
    assert len(link.texts) == 2
