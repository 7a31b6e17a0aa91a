"""The SITL autopilot: the truth (sim_bridge.aircraft) behind a MAVLink vehicle, system 1 component 1.

Time is simulated: step k spans time_boot_ms [5000 k, 5000 k + 5000). With `speedup` K a step takes
5/K s of wall time (K = inf: as fast as the machine goes). The pilot commits the action of step k at
the end of the step's wall window, from the advice received by then; the truth then integrates the
step. With `lockstep` the step instead waits (up to `lockstep_timeout_s` of wall time) for the advice
of that step -- and, at a step where the scenario schedules a no-fly-zone event, for mission control's
fence upload -- then runs the rest of the step at once; simulated time does not advance while waiting
(every wall second meanwhile the HEARTBEAT and the step's GLOBAL_POSITION_INT and ATTITUDE are
repeated, so that links stay up and a client that joined late still sees the step's observation).
A component of our system that heartbeats MAV_STATE_BOOT (a companion still loading its world or
compiling its planner) holds the lockstep: the timeout counts from its last BOOT heartbeat (for at most
`boot_hold_max_s`, as long as the companion's own warm-up may take), so a companion may start its
preparation and the SITL side by side.

Per step, in order: the schedule (ceiling, declared zones, announcements), the observation o_k, the
telemetry due at the step's start, the wait (pacing or lockstep), the rest of the step's telemetry,
the pilot's decision, SM2P_PILOT_REPORT, the truth's step and the outcome checks.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from scenarios.helicopter import ALT, SPEED, YAW, Action
from sim_bridge.aircraft import Aircraft, Outcome
from sim_bridge.pilot import PilotDecision, PilotModel
from sim_bridge.telemetry import (ATTITUDE, AUTOPILOT_VERSION, GLOBAL_POSITION_INT, MESSAGE_INTERVAL, REQUESTABLE,
                                  Snapshot, Streams, TelemetryEncoder, home_of, snapshot)
from companion.mavlink.command_server import CommandReply, CommandServer
from companion.mavlink.enums import (MAV_CMD_GET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                     MAV_CMD_REQUEST_MESSAGE, MAV_CMD_SET_MESSAGE_INTERVAL, MAV_RESULT_ACCEPTED,
                                     MAV_RESULT_DENIED, MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, MAV_SEVERITY_NOTICE,
                                     MAV_SEVERITY_WARNING, MAV_STATE_EMERGENCY, MAV_STATE_FLIGHT_TERMINATION,
                                     MAV_STATE_STANDBY)
from companion.mavlink.fastpack import FastPacker
from companion.mavlink.mission_protocol import FENCE, PlanReceiver, ProtocolTiming
from companion.mavlink.plan_items import decode_fence, validate_plan

MISSION_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK",
                              "MISSION_CLEAR_ALL", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                              "MISSION_REQUEST"})


@dataclass(frozen=True)
class SitlConfig:
    speedup: float = 1.0                  # inf: no pacing
    lockstep: bool = False
    lockstep_timeout_s: float = 5.0
    wait_for_events: bool = True          # lockstep: also wait for mission control's fence at event steps
    boot_hold_max_s: float = 1800.0       # lockstep: a peer heartbeating BOOT holds a step this long at most
    keepalive_s: float = 1.0
    rates_us: dict = field(default_factory=dict)   # msg id -> interval (simulated us), -1 disables
    slice_s: float = 0.1                  # longest single wait, so a stop request is seen quickly
    timing: ProtocolTiming = ProtocolTiming()


class Sitl:
    def __init__(self, aircraft: Aircraft, pilot: PilotModel, router, config: SitlConfig = SitlConfig(),
                 participants=(), advisor=None, on_progress=None):
        self.ac = aircraft
        self.world = aircraft.world
        self.pilot = pilot
        self.router = router
        self.cfg = config
        self.participants = list(participants)
        self.advisor = advisor              # a ScriptedAdvisor replaces the companion's advice
        self.on_progress = on_progress      # called after every step (partial outcome writing)
        self.mod = router.mod
        self.mav = router.mav
        self.dt_us = int(round(self.world.model.vehicle.dt_s * 1e6))
        self.streams = Streams(config.rates_us)
        self.encoder = TelemetryEncoder(self.mav, int(time.time()) * 1_000_000, home_of(self.world), self.mod)
        self._report_packer = FastPacker(self.mod, self.mod.MAVLink_sm2p_pilot_report_message, router.system,
                                         router.component, signer=router.mav)
        self.advice: dict[int, int] = {}
        self.advice_messages = 0
        self.advice_rejected = 0
        self.lockstep_timeouts = 0
        self.peer_boot_at = -math.inf       # time.monotonic() of the last BOOT heartbeat of a peer
        self.fence_commit_steps: set[int] = set()
        self.stop_reason: str | None = None
        self.snap: Snapshot | None = None
        self.last_report = None
        self.track: list[list[float]] = []  # [north, east] of the truth at each step's start (as SIM_STATE)
        self.commands = CommandServer(self.mav, self.router.send, {
            MAV_CMD_SET_MESSAGE_INTERVAL: self._set_interval, MAV_CMD_GET_MESSAGE_INTERVAL: self._get_interval,
            MAV_CMD_REQUEST_MESSAGE: self._request_message,
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._request_message})
        self.receiver = PlanReceiver(self.mav, self.router.send, mission_types=(FENCE,), timing=config.timing,
                                     validate=validate_plan, on_commit=self._on_fence, log=self._receiver_log)
        self.event_steps = {ev.step for ev in self.world.scenario.events
                            if ev.kind == "no_fly_zone" and ev.placement == "block_current_leg"}
        self.wall_started = time.monotonic()
        self._anchor_wall = self.wall_started
        self._anchor_sim_us = 0

    # -- clock -------------------------------------------------------------------------------
    @property
    def paced(self) -> bool:
        return math.isfinite(self.cfg.speedup) and not self.cfg.lockstep

    def _wall_at(self, sim_us: int) -> float:
        return self._anchor_wall + (sim_us - self._anchor_sim_us) / 1e6 / self.cfg.speedup

    def now_sim_us(self) -> int:
        k0 = self.ac.step * self.dt_us
        if not self.paced:
            return k0
        sim = self._anchor_sim_us + int((time.monotonic() - self._anchor_wall) * self.cfg.speedup * 1e6)
        return min(max(sim, k0), k0 + self.dt_us - 1)

    def stop(self, reason: str) -> None:
        self.stop_reason = reason

    # -- I/O ---------------------------------------------------------------------------------
    def pump(self, timeout: float = 0.0) -> None:
        for msg in self.router.poll(min(timeout, self.cfg.slice_s)):
            self._handle(msg)
        for p in self.participants:
            p.poll()
        self.receiver.poll()
        self.encoder.errors_comm = self.router.stats["rx_bad"]

    def statustext(self, severity: int, text: str) -> None:
        self.router.send(self.mav.statustext_encode(severity, text[:50].encode()))

    def _emit(self, t_us: int, msg_id: int) -> None:
        if msg_id in self.encoder.packers:
            self.router.send_broadcast_frame(self.encoder.frame(msg_id, t_us, self.snap, self.router.next_seq()))
        else:
            self.router.send(self.encoder.message(msg_id, t_us, self.snap))

    def _emit_due(self, until_us: int, inclusive: bool) -> None:
        """Every sample due, grouped by instant: one datagram and one tlog timestamp per instant."""
        due = self.streams.due(until_us, inclusive)
        if not due:
            return
        packers, fields, snap, seq = self.encoder.packers, self.encoder.fields, self.snap, self.router.next_seq
        frames = []
        now = due[0][0]
        for t, mid in due:
            if t != now:
                self.router.send_broadcast_frames(frames)
                frames, now = [], t
            packer = packers.get(mid)
            if packer is None:
                self.router.send(self.encoder.message(mid, t, snap))
            else:
                frames.append(packer.pack(seq(), *fields(mid, t, snap)))
        self.router.send_broadcast_frames(frames)

    # -- incoming messages -------------------------------------------------------------------
    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "SM2P_ADVICE":
            self._on_advice(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg)
        elif kind in MISSION_MESSAGES:
            # Plans addressed to the whole system (component 0) of a type we do not keep are left to
            # the other components (the companion keeps missions and rally points).
            mission_type = int(getattr(msg, "mission_type", 0) or 0)
            if msg.target_component == self.router.component or mission_type == FENCE:
                self.receiver.handle(msg)
        elif kind == "HEARTBEAT":
            self._on_heartbeat(msg)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self.router.send(self.mav.timesync_encode(self.now_sim_us() * 1000, msg.ts1))

    def _on_heartbeat(self, msg) -> None:
        ours = msg.get_srcSystem() == self.router.system and msg.get_srcComponent() != self.router.component
        if ours and msg.system_status == self.mod.MAV_STATE_BOOT:
            self.peer_boot_at = time.monotonic()

    def _on_advice(self, msg) -> None:
        if msg.get_srcSystem() != self.router.system:
            return
        self.advice_messages += 1
        if not 0 <= msg.suggested_action <= int(Action.LAND):
            self.advice_rejected += 1
            return
        self.advice[int(msg.step)] = int(msg.suggested_action)

    def _on_command(self, msg) -> None:
        if msg.target_component in (0, self.router.component):
            self.commands.handle(msg)

    # The command handlers (COMMAND_LONG and COMMAND_INT: param1 and param2 mean the same here).
    def _set_interval(self, msg) -> CommandReply:
        mid, interval = int(msg.param1), int(msg.param2)
        if mid not in self.streams.intervals or interval < -1:
            return CommandReply(MAV_RESULT_DENIED)
        self.streams.set(mid, interval, self.now_sim_us())
        return CommandReply(MAV_RESULT_ACCEPTED)

    def _get_interval(self, msg) -> CommandReply:
        mid = int(msg.param1)
        return CommandReply(MAV_RESULT_ACCEPTED, lambda: self._send_interval(mid))

    def _send_interval(self, mid: int) -> None:
        interval = self.streams.interval(mid) if mid in self.streams.intervals else 0  # 0: not available
        self.router.send(self.mav.message_interval_encode(mid, interval))

    def _request_message(self, msg) -> CommandReply:
        cmd, p1, p2 = int(msg.command), msg.param1, msg.param2
        mid = int(p1) if cmd == MAV_CMD_REQUEST_MESSAGE else AUTOPILOT_VERSION
        if mid == MESSAGE_INTERVAL and int(p2) in self.streams.intervals:
            return CommandReply(MAV_RESULT_ACCEPTED, lambda: self._send_interval(int(p2)))
        if mid == self.mod.MAVLINK_MSG_ID_SM2P_PILOT_REPORT and self.last_report is not None:
            report = self.last_report
            return CommandReply(MAV_RESULT_ACCEPTED,
                                lambda: self.router.send(self.mav.sm2p_pilot_report_encode(*report)))
        if mid not in REQUESTABLE:
            return CommandReply(MAV_RESULT_DENIED)
        return CommandReply(MAV_RESULT_ACCEPTED, lambda: self._emit(self.now_sim_us(), mid))

    def _receiver_log(self, event: str, data: dict) -> None:
        self.ac.event(f"autopilot_{event}", **{k: (list(v) if isinstance(v, tuple) else v) for k, v in data.items()})

    def _on_fence(self, mission_type: int, items, partner) -> None:
        shapes = decode_fence(items)
        self.ac.set_fence(shapes)
        self.fence_commit_steps.add(self.ac.step)
        n = sum(1 for s in shapes if s.exclusion)
        self.statustext(MAV_SEVERITY_NOTICE, f"Fence: {n} no-fly zone{'s' if n != 1 else ''} active")

    # -- the step loop -----------------------------------------------------------------------
    def run(self) -> Outcome:
        self.wall_started = time.monotonic()
        self._anchor_wall, self._anchor_sim_us = self.wall_started, self.ac.step * self.dt_us
        self.statustext(MAV_SEVERITY_INFO, f"SM2P SITL {self.world.scenario.name} ready")
        while self.ac.outcome is None and self.stop_reason is None:
            self._one_step()
            if self.on_progress is not None:
                self.on_progress(self)
        if self.ac.outcome is None:
            self.ac.outcome = Outcome("interrupted", "signal", f"stopped by {self.stop_reason}", self.ac.step)
            self.ac.event("outcome", outcome="interrupted", cause="signal", detail=self.ac.outcome.detail)
        self._finish()
        return self.ac.outcome

    def _one_step(self) -> None:
        k = self.ac.step
        t0 = k * self.dt_us
        t1 = t0 + self.dt_us
        self.snap = snapshot(self.ac, self.encoder.home_alt_m)
        self.track.append([round(float(self.ac.state[0]), 1), round(float(self.ac.state[1]), 1)])
        self._emit_due(t0, inclusive=True)
        self._send_truth()
        self.pump(0.0)
        timed_out = False
        if self.cfg.lockstep:
            timed_out = self._wait_lockstep(k)
            self._emit_due(t1, inclusive=False)
            self.pump(0.0)
        elif self.paced:
            self._pace(t1)
        else:
            self._emit_due(t1, inclusive=False)
            self.pump(0.0)
        if self.stop_reason is not None:
            return
        decision = self._decide(k)
        events_before = len(self.ac.events)
        self.ac.apply(decision.action)
        self._report(decision, timed_out, events_before)
        self._announce_events(events_before)
        for old in [s for s in self.advice if s < k - 1]:
            del self.advice[old]
        if self.router.tlog is not None:
            self.router.tlog.maybe_flush()

    def _pace(self, t1: int) -> None:
        """Wall-clock pacing of one step: emit each sample at its time, serve the links meanwhile."""
        now = time.monotonic()
        if now > self._wall_at(t1 - self.dt_us) + 1.0:   # fell more than a second behind: re-anchor
            self._anchor_wall, self._anchor_sim_us = now, t1 - self.dt_us
        while self.stop_reason is None:
            nxt = min([t for t in self.streams.next_due.values()] + [t1])
            wait = self._wall_at(nxt) - time.monotonic()
            if wait > 0:
                self.pump(wait)
                continue
            if nxt >= t1:
                return
            self._emit_due(nxt, inclusive=True)

    def _send_truth(self) -> None:
        """Simulation only: SIM_STATE (common.xml, as ArduPilot's SITL sends it) with the true state at
        the start of the step, right after the step's first samples (their time_boot_ms dates it). A
        companion must not use it (it does not); `sm2p report` draws the true track from it."""
        s = self.ac.state
        lat, lon = self.world.frame.to_geodetic(float(s[0]), float(s[1]))
        lat, lon = float(lat), float(lon)
        yaw, speed = float(s[YAW]), float(s[SPEED])
        half = 0.5 * yaw
        self.router.send(self.mav.sim_state_encode(
            math.cos(half), 0.0, 0.0, math.sin(half), 0.0, 0.0, yaw, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            lat, lon, float(s[ALT]), 0.0, 0.0, speed * math.cos(yaw), speed * math.sin(yaw), 0.0,
            int(round(lat * 1e7)), int(round(lon * 1e7))))

    def _wait_lockstep(self, k: int) -> bool:
        """Wait for the advice of step k (and the event's fence); True when the timeout expired."""
        start = time.monotonic()
        deadline = start + self.cfg.lockstep_timeout_s
        next_keepalive = start + self.cfg.keepalive_s
        need_fence = self.cfg.wait_for_events and k in self.event_steps
        while self.stop_reason is None:
            advised = k in self.advice or self.advisor is not None
            if advised and (not need_fence or k in self.fence_commit_steps):
                return False
            now = time.monotonic()
            held = min(self.peer_boot_at + self.cfg.lockstep_timeout_s, start + self.cfg.boot_hold_max_s)
            deadline = max(deadline, held)
            if now >= deadline:
                self.lockstep_timeouts += 1
                return True
            if now >= next_keepalive:
                # Links stay up, and a client that joined late still gets this step's observation
                # (the same samples again: same time_boot_ms, same values).
                self.router.send(self.encoder.heartbeat(self.ac.on_ground))
                for mid in (GLOBAL_POSITION_INT, ATTITUDE):
                    if self.streams.intervals.get(mid):
                        self._emit(k * self.dt_us, mid)
                self.router.flush()
                next_keepalive = now + self.cfg.keepalive_s
            self.pump(min(deadline, next_keepalive) - now)
        return False

    def _decide(self, k: int) -> PilotDecision:
        if self.advisor is not None:
            return self.pilot.decide(k, {k: self.advisor.advise(self.ac)})
        return self.pilot.decide(k, self.advice)

    def _report(self, d: PilotDecision, timed_out: bool, events_before: int) -> None:
        m = self.mod
        flags = 0
        if d.advice_present:
            flags |= m.SM2P_PILOT_REPORT_FLAGS_ADVICE_PRESENT
        if d.deviated:
            flags |= m.SM2P_PILOT_REPORT_FLAGS_DEVIATED
        if d.delayed:
            flags |= m.SM2P_PILOT_REPORT_FLAGS_DELAYED
        if self.ac.on_ground:
            flags |= m.SM2P_PILOT_REPORT_FLAGS_ON_GROUND
        if any(e["kind"] == "landed" and e.get("picked_up") for e in self.ac.events[events_before:]):
            flags |= m.SM2P_PILOT_REPORT_FLAGS_VICTIM_PICKED_UP
        if timed_out:
            flags |= m.SM2P_PILOT_REPORT_FLAGS_LOCKSTEP_TIMEOUT
        self.last_report = (d.step * self.dt_us // 1000, d.step, d.action, d.advised,
                            0xFFFFFFFF if d.advice_step is None else d.advice_step, flags, min(self.ac.patients, 255))
        self.router.send_broadcast_frame(self._report_packer.pack(self.router.next_seq(), *self.last_report))
        self.router.flush()

    def _announce_events(self, since: int) -> None:
        for e in self.ac.events[since:]:
            if e["kind"] == "landed":
                who = e.get("victim")
                text = (f"Landed: {who} on board" if e.get("picked_up") else
                        f"Landed (no pick-up{': ' + e['reason'] if e.get('reason') else ''})")
                self.statustext(MAV_SEVERITY_NOTICE, text)
            elif e["kind"] == "takeoff":
                self.statustext(MAV_SEVERITY_INFO, "Take-off")
            elif e["kind"] == "no_fly_zone_active":
                self.statustext(MAV_SEVERITY_WARNING, f"No-fly zone active: {e['zone']}")

    def _finish(self) -> None:
        o = self.ac.outcome
        if o.outcome == "success":
            self.encoder.system_status = MAV_STATE_STANDBY
        elif o.outcome == "failure":
            self.encoder.system_status = (MAV_STATE_FLIGHT_TERMINATION if o.cause in ("terrain", "obstacle",
                                          "no_fly_zone", "landing_failed") else MAV_STATE_EMERGENCY)
        self.encoder.armed = False
        self.snap = snapshot(self.ac, self.encoder.home_alt_m) if o.outcome != "interrupted" else self.snap
        if self.snap is not None:
            self.router.send(self.encoder.heartbeat(self.ac.on_ground))
        if o.outcome != "interrupted":
            self._send_truth()      # where the flight ended (the crash, the goal area)
        severity = MAV_SEVERITY_INFO if o.outcome == "success" else MAV_SEVERITY_CRITICAL
        self.statustext(severity, f"SM2P outcome {o.outcome}: {o.cause} at step {o.step}")
        # Let the last packets and any final ACK reach the peers before the ports close.
        for _ in range(3):
            self.pump(0.0)
        if self.router.tlog is not None:
            self.router.tlog.flush()
