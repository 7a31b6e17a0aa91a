"""Lockstep over loopback: each step waits for its SM2P_ADVICE, the pilot applies it (or deviates, or
reacts a step late, as configured) and says so in SM2P_PILOT_REPORT; without advice the step times out
and the pilot keeps its last action. The same seed and advice give the same telemetry."""
from __future__ import annotations

import dataclasses
import time

import pytest

from scenarios.helicopter import Action
from sim_bridge.pilot import PilotConfig
from test_sitl_support import Client, running_sitl

ADVICE_PRESENT, DEVIATED, DELAYED, LOCKSTEP_TIMEOUT = 1, 2, 4, 32
PLAN = [Action.CLIMB, Action.ACCELERATE, Action.HOLD, Action.TURN_RIGHT, Action.CLIMB, Action.DECELERATE]


def fly(client: Client, steps: int, plan=PLAN, timeout: float = 10.0):
    """Answer the first position sample of each step with the plan's action; return reports and the
    position samples at step boundaries."""
    reports, positions, advised = [], [], set()
    deadline = time.monotonic() + timeout
    while len(reports) < steps and time.monotonic() < deadline:
        m = client.recv(0.1)
        if m is None:
            client.hello()
            continue
        kind = m.get_type()
        if kind == "GLOBAL_POSITION_INT" and m.time_boot_ms % 5000 == 0:
            k = m.time_boot_ms // 5000
            positions.append((k, m.lat, m.lon, m.alt, m.hdg))
            if k not in advised:
                client.advise(k, int(plan[k % len(plan)]))
                advised.add(k)
        elif kind == "SM2P_PILOT_REPORT":
            reports.append(m)
    assert len(reports) >= steps, f"only {len(reports)} steps in {timeout} s"
    return reports, positions


def test_each_step_waits_for_its_advice(tmp_path):
    c = Client.listening()
    with running_sitl(tmp_path, endpoints=(c.url,), lockstep=True, lockstep_timeout_s=5.0,
                      mission_control="none") as (run, _):
        try:
            reports, positions = fly(c, 6)
        finally:
            c.close()
    assert [r.step for r in reports] == list(range(6))
    assert [r.applied_action for r in reports] == [int(a) for a in PLAN]
    assert [r.advised_action for r in reports] == [int(a) for a in PLAN]
    assert all(r.flags == ADVICE_PRESENT for r in reports)
    assert [r.time_boot_ms for r in reports] == [5000 * k for k in range(6)]
    assert run.sitl.lockstep_timeouts == 0
    assert [k for k, *_ in positions] == list(range(len(positions)))


@pytest.mark.slow
def test_same_seed_same_advice_same_flight(tmp_path):
    flights = []
    for i, seed in enumerate((42, 42, 43)):
        c = Client.listening()
        with running_sitl(tmp_path / str(i), endpoints=(c.url,), seed=seed, lockstep=True, lockstep_timeout_s=5.0,
                          mission_control="none") as (run, _):
            try:
                flights.append(fly(c, 5)[1][:5])
            finally:
                c.close()
    assert flights[0] == flights[1]
    assert flights[2] != flights[0]      # the seed decides: another seed, another flight


def test_without_advice_the_step_times_out_and_the_pilot_keeps_its_action(tmp_path):
    with running_sitl(tmp_path, lockstep=True, lockstep_timeout_s=0.25, mission_control="none") as (run, port):
        c = Client(port)
        try:
            t0 = time.monotonic()
            reports = []
            while len(reports) < 3 and time.monotonic() - t0 < 5:
                m = c.recv(0.1)
                if m is None:
                    c.hello()
                elif m.get_type() == "SM2P_PILOT_REPORT":
                    reports.append(m)
            elapsed = time.monotonic() - t0
        finally:
            c.close()
    assert len(reports) == 3
    assert all(r.flags & LOCKSTEP_TIMEOUT and not r.flags & ADVICE_PRESENT for r in reports)
    assert all(r.applied_action == Action.HOLD and r.advised_action == 255 for r in reports)
    assert all(r.advice_step == 0xFFFFFFFF for r in reports)
    assert elapsed >= 0.5                                 # the steps really waited
    assert run.sitl.lockstep_timeouts >= 3


def test_deviating_pilot(tmp_path):
    c = Client.listening()
    with running_sitl(tmp_path, endpoints=(c.url,), lockstep=True, lockstep_timeout_s=5.0, mission_control="none",
                      pilot_config=PilotConfig(deviation_prob=1.0)) as (run, _):
        try:
            reports, _ = fly(c, 4)
        finally:
            c.close()
    for r, a in zip(reports, PLAN):
        assert r.flags & DEVIATED and r.advised_action == a
        assert r.applied_action != a and r.applied_action in range(6)
    assert run.sitl.pilot.stats["deviations"] == 4


def test_pilot_one_step_late(tmp_path):
    c = Client.listening()
    with running_sitl(tmp_path, endpoints=(c.url,), lockstep=True, lockstep_timeout_s=5.0, mission_control="none",
                      pilot_config=PilotConfig(delay_prob=1.0)) as (run, _):
        try:
            reports, _ = fly(c, 4)
        finally:
            c.close()
    assert reports[0].flags == ADVICE_PRESENT                 # nothing earlier to be late with
    for k in (1, 2, 3):
        r = reports[k]
        assert r.flags & DELAYED and r.advice_step == k - 1
        assert r.applied_action == PLAN[k - 1]


def test_a_late_joiner_gets_the_waiting_steps_observation_again(tmp_path):
    """The SITL speaks first and nobody listens yet (udpin learns its peer from the peer's first packet):
    while lockstep waits, the step's position sample is repeated each wall second."""
    with running_sitl(tmp_path, lockstep=True, lockstep_timeout_s=8.0, mission_control="none") as (run, port):
        time.sleep(0.3)
        c = Client(port)
        try:
            t0 = time.monotonic()
            reports, positions = fly(c, 2)
            waited = time.monotonic() - t0
        finally:
            c.close()
    assert positions[0][0] == 0 and reports[0].step == 0 and reports[0].flags == ADVICE_PRESENT
    assert waited < 4.0 and run.sitl.lockstep_timeouts == 0


def test_a_companion_heartbeating_boot_holds_the_lockstep(tmp_path):
    """A peer of system 1 that says MAV_STATE_BOOT (a companion compiling its planner) keeps step 0
    waiting past the lockstep timeout; once it says ACTIVE and advises, the step runs with that advice,
    and without BOOT the same wait times out."""
    held = Client.listening()
    with running_sitl(tmp_path / "a", endpoints=(held.url,), lockstep=True, lockstep_timeout_s=0.6,
                      mission_control="none") as (run, _):
        try:
            end = time.monotonic() + 2.0                 # over three timeouts of booting
            while time.monotonic() < end:
                held.mav.heartbeat_send(18, 8, 0, 0, 1)   # MAV_STATE_BOOT
                held.recv(0.2)
            assert run.sitl.lockstep_timeouts == 0 and run.sitl.ac.step == 0
            held.mav.heartbeat_send(18, 8, 0, 0, 4)       # ACTIVE, and step 0's advice at once
            held.advise(0, int(PLAN[0]))
            reports, _ = fly(held, 2)
        finally:
            held.close()
    assert [r.flags for r in reports[:2]] == [ADVICE_PRESENT, ADVICE_PRESENT]
    assert run.sitl.lockstep_timeouts == 0

    silent = Client.listening()
    with running_sitl(tmp_path / "b", endpoints=(silent.url,), lockstep=True, lockstep_timeout_s=0.6,
                      mission_control="none") as (run, _):
        try:
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                silent.mav.heartbeat_send(18, 8, 0, 0, 4)  # MAV_STATE_ACTIVE, but no advice
                silent.recv(0.2)
        finally:
            silent.close()
        assert run.sitl.lockstep_timeouts >= 2


def test_a_companion_that_never_leaves_boot_holds_a_step_only_so_long(tmp_path):
    c = Client.listening()
    with running_sitl(tmp_path, endpoints=(c.url,), lockstep=True, lockstep_timeout_s=0.5,
                      mission_control="none") as (run, _):
        run.sitl.cfg = dataclasses.replace(run.sitl.cfg, boot_hold_max_s=1.2)   # the wait re-reads it (default 1,800 s)
        try:
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                c.mav.heartbeat_send(18, 8, 0, 0, 1)      # BOOT all along
                c.recv(0.1)
        finally:
            c.close()
        # step 0 held 1.2 s, then each later step its capped wait again: 2 or 3 timeouts in 3 s, not 0
        assert 2 <= run.sitl.lockstep_timeouts <= 3
