"""Faults of the fault matrix (`sm2p bench faults`) that the matrix found or that need the worker-fault
hook, checked at message level against the scripted autopilot: what the user sees (the advice's STALE
flag, the CRITICAL heartbeat, the STATUSTEXT) against what was injected."""
from __future__ import annotations

import json
import math
import time

import pytest

from companion.fault_injection import ENV, WorkerFault, from_env, parse
from companion_support import FAST_PLANNING, FakeAutopilot, running_companion, warmed
from scenarios.errors import UserError
from test_sitl_support import world

STALE = 2
MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 4, 5


@pytest.fixture
def w1():
    return world("1")


def statustexts(received) -> list:
    """(severity, text) of every STATUSTEXT, the MAVLink 2 chunks of a long one joined (by id, in order)."""
    out, parts = [], {}
    for m in received:
        if m.get_type() != "STATUSTEXT":
            continue
        if not m.id:
            out.append((m.severity, m.text))
            continue
        chunks = parts.setdefault(m.id, [m.severity, {}])[1]
        chunks[m.chunk_seq] = m.text
        if len(m.text) < 50:
            out.append((m.severity, "".join(chunks[k] for k in sorted(chunks))))
            del parts[m.id]
    return out


def _fly(tmp_path, w, steps=3, **kwargs):
    with running_companion(tmp_path, w, **kwargs) as (session, port):
        ap = FakeAutopilot(port, w)
        try:
            ap.ready()
            got = ap.fly_straight(steps)
            ap.pump(1.2)
        finally:
            ap.close()
    texts = [t for _, t in statustexts(ap.received)]
    beats = [m.system_status for m in ap.received if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]
    return session, got, texts, beats


def test_a_worker_that_hangs_past_its_budget_is_a_fault_not_a_wait(tmp_path, w1, monkeypatch):
    """The policy thread stalls 6 s while step 0's action executes (real time: the observation of step 1
    ends the action). The decision loop used to join it for the whole 6 s and then advise as if nothing
    had happened; now the worker is abandoned after its grace, step 1 is a fault the user sees (STALE
    advice from the last good plan, CRITICAL heartbeat, STATUSTEXT naming the hung thread) and step 2
    plans afresh."""
    from planners.heli.online import OnlinePlanner

    real = OnlinePlanner._improve
    calls = {"n": 0}

    def hanging(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 1:
            time.sleep(6.0)
        return real(self, *args, **kwargs)

    warmed(w1, FAST_PLANNING)              # the warm-up's own workers first: the stall is the companion's
    monkeypatch.setattr(OnlinePlanner, "_improve", hanging)
    session, got, texts, beats = _fly(tmp_path, w1, lockstep=False)
    assert [a.step for a in got if a.flags & STALE] == [1]
    assert any("planner fault at k1: policy WorkerHung" in t for t in texts), texts
    assert MAV_STATE_CRITICAL in beats and beats[-1] == MAV_STATE_ACTIVE
    assert session.copilot.stats.faults == 1 and calls["n"] >= 2


def test_the_worker_fault_hook_raises_in_the_thread_it_names_and_says_so(tmp_path, w1):
    """CopilotConfig(worker_faults=...): the policy thread raises during step 0's action; the user sees
    the fault at step 1 as for any worker error, the hook announced itself, the summary says it fired."""
    session, got, texts, beats = _fly(tmp_path, w1, worker_faults=parse("policy:raise@0"))
    assert [a.step for a in got if a.flags & STALE] == [1]
    assert any("planner fault at k1: policy InjectedWorkerFault" in t for t in texts), texts
    assert any(t.startswith("SM2P: test hook: worker faults policy:raise@0") for t in texts), texts
    assert MAV_STATE_CRITICAL in beats and beats[-1] == MAV_STATE_ACTIVE
    summary = json.loads((tmp_path / "companion.json").read_text())
    assert [f["fault"] for f in summary["fault_injection"]["fired"]] == ["policy:raise@0"]


def test_a_hung_belief_thread_cannot_write_into_the_belief_that_follows(tmp_path, w1, monkeypatch):
    """The belief thread stalls 2 s during step 0's action: abandoned at step 1 (a fault, STALE), the
    filter restarts in a new object, so the thread, when it wakes and propagates, moves only the old
    one -- not the belief the companion advises from."""
    from planners.heli.online import OnlinePlanner

    real_worker = OnlinePlanner._propagate
    in_worker = {}                              # call number -> the belief object the thread propagated
    calls = {"n": 0}

    def stalling(self, *args, **kwargs):
        calls["n"] += 1
        mine = calls["n"]
        if mine == 1:
            time.sleep(2.0)
        in_worker[mine] = self.belief
        return real_worker(self, *args, **kwargs)

    warmed(w1, FAST_PLANNING)              # the warm-up's own workers first: the stall is the companion's
    monkeypatch.setattr(OnlinePlanner, "_propagate", stalling)
    with running_companion(tmp_path, w1, lockstep=False) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            got = ap.fly_straight(3)
            deadline = time.monotonic() + 10.0
            while calls["n"] and len(in_worker) < calls["n"] and time.monotonic() < deadline:
                ap.pump(0.2)                     # until the stalled thread has woken and propagated
            final = session.copilot.belief
        finally:
            ap.close()
    texts = [t for _, t in statustexts(ap.received)]
    assert [a.step for a in got if a.flags & STALE] == [1]
    assert any("planner fault at k1: belief WorkerHung" in t for t in texts), texts
    assert len(in_worker) == calls["n"] >= 2
    assert in_worker[1] is not final            # the late write went to the abandoned filter
    assert all(in_worker[k] is final for k in range(2, calls["n"] + 1))


def test_the_hook_is_parsed_in_one_place_and_refused_in_one_line():
    faults = parse("policy:raise@12, belief:hang@30:3")
    assert faults.faults == (WorkerFault("policy", "raise", 12), WorkerFault("belief", "hang", 30, 3.0))
    assert from_env({}) is None
    for bad in ("policy@3", "policy:boom@3", "gpu:raise@3", "policy:hang@3", "policy:raise@-1", " , "):
        with pytest.raises(UserError, match=ENV):
            parse(bad)


def test_sm2p_companion_refuses_a_malformed_hook_with_exit_2(tmp_path, monkeypatch, capsys):
    from companion.cli import main

    monkeypatch.setenv(ENV, "policy:explode@3")
    code = main(["companion", "--connect", "udpin:127.0.0.1:0", "--out-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and ENV in err[0] and "Traceback" not in err[0]


def _start(w):
    s = w.start_state
    return float(s[0]), float(s[1]), float(s[2]), float(s[3])


def _interval_requests(ap) -> list[int]:
    return [int(p1) for cmd, p1, _, _ in ap.acked_commands if cmd == 511]


def test_an_autopilot_that_stops_sending_positions_is_asked_again(tmp_path, w1):
    """Heartbeats but no position for seconds (a rebooted autopilot forgets the rates it was asked for):
    the companion asks for its telemetry again and says so."""
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            ap.pump(1.0)
            first = len(_interval_requests(ap))
            ap.pump(4.0)                                 # heartbeats, no GLOBAL_POSITION_INT
        finally:
            ap.close()
    again = _interval_requests(ap)[first:]
    assert first >= 4 and {33, 30, 245, 1} <= set(again), (first, again)
    warned = [(sev, t) for sev, t in statustexts(ap.received) if "asking for telemetry again" in t]
    assert warned and warned[0][0] == 4 and warned[0][1].startswith("SM2P: no position for "), warned


def test_an_autopilot_heard_again_after_a_silence_is_asked_for_its_telemetry_again(tmp_path, w1):
    """Positions and heartbeats, then 3.5 s of nothing (a reboot), then heartbeats again: the companion
    asks again at once, not after another silence of positions."""
    n, e, alt, yaw = _start(w1)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            for _ in range(6):
                ap.position(0, n, e, alt, yaw)
                ap.pump(0.4)
            first = len(_interval_requests(ap))
            time.sleep(3.5)                              # rebooting: nothing sent
            ap.heartbeat()
            ap.pump(1.0)
        finally:
            ap.close()
    again = _interval_requests(ap)[first:]
    assert 33 in again, (first, again)
    texts = [t for _, t in statustexts(ap.received)]
    assert any(t.startswith("SM2P: autopilot back after ") for t in texts), texts
    assert not any(t.startswith("SM2P: no position for ") for t in texts), texts


def test_an_absurd_altitude_is_rejected_and_the_belief_keeps_its_height(tmp_path, w1):
    """A fix 100 km up with a sound heading used to be an observation (only a non-finite altitude was
    refused): the belief was dragged up. It is rejected and named; the next fix is advised on a belief
    at the aircraft's height."""
    n, e, alt, yaw = _start(w1)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            ap.position(0, n, e, alt, yaw)
            ap.wait("SM2P_ADVICE", where=lambda m: m.step == 0)
            ap.position(1, n, e, 100_000.0, yaw)
            warn = ap.wait("STATUSTEXT", where=lambda m: "altitude implausible" in m.text)
            ap.position(2, n, e, alt, yaw)
            after = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 2)
        finally:
            ap.close()
    assert warn.severity == 4
    assert session.copilot.observer.state.rejected == {"GLOBAL_POSITION_INT altitude implausible": 1}
    assert not [m for m in ap.received if m.get_type() == "SM2P_ADVICE" and m.step == 1]
    assert abs(after.mean_alt - alt) < 50.0


def _track(w, k):
    """fly_straight's position of step k (50 m/s along the start heading)."""
    n, e, alt, yaw = _start(w)
    return n + 250.0 * k * math.cos(yaw), e + 250.0 * k * math.sin(yaw), alt, yaw


def _error_m(w, advice, n, e) -> float:
    north, east = w.frame.to_local(advice.mean_lat * 1e-7, advice.mean_lon * 1e-7)
    return math.hypot(float(north) - n, float(east) - e)


def test_a_teleported_fix_is_rejected_and_the_belief_stays_with_the_aircraft(tmp_path, w1):
    """One fix 5 km off the track (no helicopter flies that in 5 s), then the track again: the far fix is
    rejected and named, and the next advice's belief is on the track. Accepted, it used to drag the
    belief kilometres away for several steps (measured by `sm2p bench faults`: 4.7 km after the fault)."""
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            ap.fly_straight(3)
            n, e, alt, yaw = _track(w1, 3)
            ap.position(3, n + 3000.0, e + 4000.0, alt, yaw)
            warn = ap.wait("STATUSTEXT", where=lambda m: "jump implausible" in m.text)
            n, e, alt, yaw = _track(w1, 4)
            ap.position(4, n, e, alt, yaw)
            after = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 4)
        finally:
            ap.close()
    assert warn.severity == 4
    assert session.copilot.observer.state.rejected == {"GLOBAL_POSITION_INT jump implausible": 1}
    assert not [m for m in ap.received if m.get_type() == "SM2P_ADVICE" and m.step == 3]
    # The belief crossed the missed step with the last advice (not the straight track flown): some
    # hundred metres off; dragged by the far fix it was kilometres off.
    assert _error_m(w1, after, n, e) < 1000.0


def test_a_far_position_that_stays_is_where_the_belief_restarts(tmp_path, w1):
    """Three fixes in a row 5 km off the track that agree with each other: the aircraft is there (the
    filter had it wrong). The first two are rejected, the third restarts the belief at it (said)."""
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            ap.fly_straight(2)
            for k in (2, 3, 4):
                n, e, alt, yaw = _track(w1, k)
                ap.position(k, n + 3000.0, e + 4000.0, alt, yaw)
                ap.pump(0.6)
            got = [m for m in ap.received if m.get_type() == "SM2P_ADVICE" and m.step == 4]
            there = got[0] if got else ap.wait("SM2P_ADVICE", where=lambda m: m.step == 4)
        finally:
            ap.close()
    assert not [m for m in ap.received if m.get_type() == "SM2P_ADVICE" and m.step in (2, 3)]
    assert session.copilot.observer.state.rejected == {"GLOBAL_POSITION_INT jump implausible": 2}
    assert _error_m(w1, there, n + 3000.0, e + 4000.0) < 100.0
    texts = [t for _, t in statustexts(ap.received)]
    assert any("position jumped and stayed there" in t for t in texts), texts


def test_after_an_autopilot_reboot_in_the_air_the_belief_takes_the_reported_speed(tmp_path, w1):
    """The autopilot reboots in flight (its clock from zero again) while the aircraft flies at 40 m/s:
    the new flight's belief starts at the ground speed it reports, not at the flight plan's start speed
    (0 m/s in scenario 1), which left the belief 490 m behind in `sm2p bench faults`."""
    n, e, alt, yaw = _start(w1)
    with running_companion(tmp_path, w1) as (session, port):
        ap = FakeAutopilot(port, w1)
        try:
            ap.ready()
            for k in range(60, 63):                        # up for 5 minutes: the companion joins late
                ap.position(k, n + 200.0 * (k - 60) * math.cos(yaw), e + 200.0 * (k - 60) * math.sin(yaw), alt,
                            yaw, speed=40.0)
                ap.wait("SM2P_ADVICE", where=lambda m, k=k: m.step == k)
            ap.position(0, n + 600.0 * math.cos(yaw), e + 600.0 * math.sin(yaw), alt, yaw, speed=40.0)
            first = ap.wait("SM2P_ADVICE", where=lambda m: m.step == 0)
        finally:
            ap.close()
    assert session.copilot.stats.reboots == 1
    assert abs(first.mean_speed - 40.0) < 5.0, first.mean_speed
