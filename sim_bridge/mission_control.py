"""Mission control: the ground station of a scenario (system 255, component 190, MAV_TYPE_GCS).

It speaks only MAVLink. Once it hears the companion's heartbeat (system 1, component 191) it uploads
with the standard mission protocol (companion.mavlink.mission_protocol, timeouts and retries as the guide
says) the announced victims (mission plan), the hospital (rally plan) and the active no-fly zones
(fence plan); see companion.mavlink.plan_items for the item encodings. The fence also goes to the
autopilot (system 1, component 1), as a ground station uploads a geofence to a vehicle: the SITL
makes it part of its truth. Then it plays the scenario's events at their steps, reading the step from
the autopilot's time_boot_ms (step = time_boot_ms // 5000):
- a victim announced at step s (scenario 3: Victim #3 at t = 20): the whole victim list is uploaded
  again with the new one appended;
- a declared no-fly zone switching on (event placement "declared", or active_from_step): the fence
  is uploaded again with it;
- a "block_current_leg" no-fly zone (scenario 2, t = 15): a circle of the event's radius centred on
  the aircraft's track as the step's GLOBAL_POSITION_INT shows it: from the reported position, along
  the ground-velocity direction (the heading when slower than 10 m/s), at a distance of radius + lead,
  lead = max(1,200 m, 4 steps of flight at the reported ground speed) -- so the aircraft is outside it
  when it appears, meets it within a few steps if it keeps its course, and can still turn away: at
  60 m/s and 4 deg/s its turn radius is 860 m, and missing a 600 m circle dead ahead needs its centre
  sqrt(600^2 + 2 * 600 * 860) = 1,180 m away, plus the step the companion may take to hear of it
  (a lead of 300 m, as before, made the zone a trap: 2 of 4 companion flights entered it);
- the cloud ceiling: SM2P_CLOUD_CEILING, broadcast, at start, at every change of weather.reports and
  repeated every 12 steps.
Every MISSION_ACK, upload start and failure is logged (`log` records, also returned in the SITL's
outcome). Uploads to one target run one at a time; a newer version of a plan replaces one still
waiting in the queue. With `export_dir`, every plan version is also written as a QGC WPL 110 file
(`<plan>_step<k>.txt`) that MAVProxy's `wp load` / `fence load` / `rally load` uploads by hand.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from scenarios.zone_placement import BlockingLead, blocking_circle_centre
from companion.mavlink.mission_protocol import FENCE, MISSION, RALLY, TYPE_NAMES, PlanUploader, ProtocolTiming
from companion.mavlink.plan_items import FenceShape, fence_items, rally_items, victim_items, victim_number, write_qgc_wpl
from companion.mavlink.signing import check_incoming, protected_ids, sign_outgoing
from companion.mavlink.enums import MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE, MAV_TYPE_GCS

TRACK_MIN_SPEED_MPS = 10.0


@dataclass(frozen=True)
class MissionControlConfig:
    system: int = 255
    component: int = 190                  # MAV_COMP_ID_MISSIONPLANNER
    companion: tuple[int, int] = (1, 191)
    autopilot: tuple[int, int] = (1, 1)
    fence_to_autopilot: bool = True
    timing: ProtocolTiming = ProtocolTiming()
    heartbeat_s: float = 1.0              # wall clock: a ground station lives in real time
    ceiling_repeat_steps: int = 12
    lead_steps: float = 4.0
    min_lead_m: float = 1200.0


@dataclass
class _Target:
    ident: tuple[int, int]
    queue: deque = field(default_factory=deque)   # (mission_type, items, label)
    active: PlanUploader | None = None


class MissionControl:
    def __init__(self, world, mav, send, config: MissionControlConfig = MissionControlConfig(),
                 clock=time.monotonic, echo=None, export_dir=None):
        self.world = world
        self.mav = mav
        self.send = send
        self.cfg = config
        self.clock = clock
        self.echo = echo                  # optional callable(str) for a human-readable line per record
        self.export_dir = Path(export_dir) if export_dir is not None else None
        self.log: list[dict] = []
        self.step: int | None = None      # the aircraft's step, from its time_boot_ms
        self.last_position = None         # latest GLOBAL_POSITION_INT of the autopilot
        self.heard: set[tuple[int, int]] = set()
        self.targets = {config.companion: _Target(config.companion), config.autopilot: _Target(config.autopilot)}
        self.announced: list = []         # Sites, in announcement order
        self.zones: dict[str, FenceShape] = {}
        self.ceiling_m: float | None = None
        self._ceiling_seq = 0
        self._previous_ceiling = math.nan
        self._ceiling_next_step = 0
        self._played: set[tuple[int, int]] = set()   # (step, index in that step's list)
        self._started = False
        self._next_heartbeat = 0.0
        self.outcome_text: str | None = None
        self._schedule = self._build_schedule()

    # -- records -------------------------------------------------------------------------------
    def record(self, event: str, **data) -> None:
        entry = {"wall": round(time.time(), 3), "step": self.step, "event": event, **data}
        self.log.append(entry)
        if self.echo is not None:
            self.echo(f"mission control: {event} " + " ".join(f"{k}={v}" for k, v in data.items()))

    def _protocol_log(self, event: str, data: dict) -> None:
        data = dict(data)
        if "mission_type" in data:
            data["plan"] = TYPE_NAMES.get(data["mission_type"], data["mission_type"])
        self.record(event, **data)

    # -- the scenario as a timetable -----------------------------------------------------------
    def _build_schedule(self) -> dict[int, list[tuple]]:
        s = self.world.scenario
        sched: dict[int, list[tuple]] = {}
        for v in self.world.victims:
            sched.setdefault(v.announced_step, []).append(("victim", v))
        declared = {z.name: z for z in s.no_fly_zones}
        for z in s.no_fly_zones:
            sched.setdefault(z.active_from_step, []).append(("zone_declared", z.name))
        for ev in s.events:
            if ev.kind == "remove_mission_edge":
                sched.setdefault(ev.step, []).append(("edge_removal", ev))
            elif ev.placement == "declared":
                sched.setdefault(ev.step, []).append(("zone_declared", ev.zone))
            else:
                sched.setdefault(ev.step, []).append(("zone_block_leg", ev))
        sched.setdefault(0, []).append(("ceiling", s.weather.ceiling_m))
        for rep in s.weather.reports:
            sched.setdefault(rep.step, []).append(("ceiling", rep.ceiling_m))
        self._declared_specs = declared
        return sched

    def _shape_of_declared(self, name: str) -> FenceShape:
        spec = self._declared_specs[name]
        if spec.kind == "circle":
            return FenceShape("circle", True, ((spec.lat, spec.lon),), float(spec.radius_m))
        return FenceShape("polygon", True, tuple((float(a), float(b)) for a, b in spec.points))

    def _block_leg_shape(self, ev, step: int) -> FenceShape | None:
        m = self.last_position
        dt_ms = int(self.world.model.vehicle.dt_s * 1000)
        if m is None or m.time_boot_ms // dt_ms < step:
            return None
        n0, e0 = (float(x) for x in self.world.frame.to_local(m.lat * 1e-7, m.lon * 1e-7))
        vn, ve = m.vx / 100.0, m.vy / 100.0
        speed = math.hypot(vn, ve)
        # The reported velocity differences two noisy fixes (sigma about 2.8 m/s per axis): below
        # TRACK_MIN_SPEED_MPS its direction is noise, and the heading says better where the aircraft goes.
        track = math.atan2(ve, vn) if speed > TRACK_MIN_SPEED_MPS else math.radians(m.hdg / 100.0)
        cn, ce = blocking_circle_centre(n0, e0, track, speed, ev.radius_m, self.world.model.vehicle.dt_s,
                                        BlockingLead(self.cfg.min_lead_m, self.cfg.lead_steps))
        lat, lon = self.world.frame.to_geodetic(cn, ce)
        return FenceShape("circle", True, ((float(lat), float(lon)),), float(ev.radius_m))

    # -- plans ---------------------------------------------------------------------------------
    def _mission(self):
        # Each victim's own number rides in its item (param3): the companion names it as we do.
        numbers = {v.name: victim_number(v.name, i) for i, v in enumerate(self.world.victims)}
        return victim_items([(v.lat, v.lon, v.elevation, numbers.get(v.name)) for v in self.announced])

    def _rally(self):
        h = self.world.hospital
        return rally_items([(h.lat, h.lon, h.elevation)])

    def _fence(self):
        return fence_items(self.zones.values())

    def _queue(self, target: tuple[int, int], mission_type: int, items, label: str, step: int) -> None:
        if self.export_dir is not None:
            self.export_dir.mkdir(parents=True, exist_ok=True)
            write_qgc_wpl(self.export_dir / f"{TYPE_NAMES[mission_type]}_step{step}.txt", items)
        t = self.targets[target]
        t.queue = deque(q for q in t.queue if q[0] != mission_type)  # the newest version wins
        t.queue.append((mission_type, items, label))

    def _queue_fence(self, label: str, step: int) -> None:
        items = self._fence()
        self._queue(self.cfg.companion, FENCE, items, label, step)
        if self.cfg.fence_to_autopilot:
            self._queue(self.cfg.autopilot, FENCE, items, label, step)

    # -- MAVLink in ----------------------------------------------------------------------------
    def handle(self, msg) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and src not in self.heard:
            self.heard.add(src)
            if src in self.targets:
                self.record("heard", system=src[0], component=src[1])
            if src == self.cfg.companion and self.ceiling_m is not None and self.step is not None:
                self._send_ceiling(self.step)  # a late joiner hears the weather at once
        if src == self.cfg.autopilot:
            if kind == "GLOBAL_POSITION_INT":
                self.last_position = msg
            ms = getattr(msg, "time_boot_ms", None)
            if isinstance(ms, int) and kind in ("GLOBAL_POSITION_INT", "ATTITUDE", "SYSTEM_TIME"):
                self.step = ms // int(self.world.model.vehicle.dt_s * 1000)
            if kind == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
                if text.startswith("SM2P outcome"):
                    self.outcome_text = text
        for t in self.targets.values():
            if t.active is not None and t.active.handle(msg):
                break

    # -- timers --------------------------------------------------------------------------------
    def poll(self) -> None:
        now = self.clock()
        if now >= self._next_heartbeat:
            self.send(self.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3))
            self._next_heartbeat = now + self.cfg.heartbeat_s
        if self.step is not None:
            self._play_until(self.step)
        for ident, t in self.targets.items():
            if t.active is not None:
                t.active.poll()
                if t.active.finished:
                    t.active = None
            if t.active is None and t.queue and ident in self.heard:
                mission_type, items, label = t.queue.popleft()
                t.active = PlanUploader(self.mav, self.send, *ident, mission_type, items, timing=self.cfg.timing,
                                        log=self._protocol_log, clock=self.clock, label=label)
                t.active.start()

    def _play_until(self, step: int) -> None:
        for s in sorted(k for k in self._schedule if k <= step):
            fence_changed = False
            for i, (kind, what) in enumerate(self._schedule[s]):
                if (s, i) in self._played:
                    continue
                if kind == "edge_removal":
                    # The paper's protocol names the companion's own roadmap edge, which mission
                    # control cannot know over MAVLink: recorded as not played (sm2p plan plays it).
                    self.record("event_not_played", kind="remove_mission_edge", at_step=s,
                                why="a roadmap edge of the companion cannot be named over MAVLink")
                elif kind == "zone_block_leg":
                    shape = self._block_leg_shape(what, s)
                    if shape is None:
                        continue  # no telemetry of that step yet: try again with the next message
                    name = f"no-fly zone of step {s}"
                    self.zones[name] = shape
                    self.record("no_fly_zone", zone=name, placement="block_current_leg", at_step=s,
                                lat=round(shape.points[0][0], 7), lon=round(shape.points[0][1], 7),
                                radius_m=shape.radius_m)
                    fence_changed = True
                elif kind == "victim":
                    self.announced.append(what)
                    self.record("victim_announced", victim=what.name, at_step=s)
                    self._queue(self.cfg.companion, MISSION, self._mission(), f"victims v{len(self.announced)}", s)
                elif kind == "zone_declared" and what not in self.zones:
                    self.zones[what] = self._shape_of_declared(what)
                    self.record("no_fly_zone", zone=what, placement="declared", at_step=s)
                    fence_changed = True
                elif kind == "ceiling":
                    self._report_ceiling(what, s)
                self._played.add((s, i))
            if s == 0 and not self._started:
                self._queue(self.cfg.companion, RALLY, self._rally(), "hospital", 0)
                self._queue(self.cfg.companion, FENCE, self._fence(), "fence v0", 0)
                self._started = True
            if fence_changed:
                self._queue_fence(f"fence at step {s}", s)
        if self.ceiling_m is not None and step >= self._ceiling_next_step:
            self._send_ceiling(step)

    def _report_ceiling(self, ceiling_m: float, step: int) -> None:
        previous = self.ceiling_m
        if previous is not None and previous == ceiling_m:
            return
        self.ceiling_m = float(ceiling_m)
        self._ceiling_seq += 1
        self._previous_ceiling = math.nan if previous is None else previous
        self.record("cloud_ceiling", ceiling_m=self.ceiling_m, at_step=step)
        self._send_ceiling(step, effective=step)

    def _send_ceiling(self, step: int, effective: int | None = None) -> None:
        self.send(self.mav.sm2p_cloud_ceiling_encode(0xFFFFFFFF if effective is None else effective, self.ceiling_m,
                                                     self._previous_ceiling, self._ceiling_seq))
        self._ceiling_next_step = step + self.cfg.ceiling_repeat_steps

    # -- status --------------------------------------------------------------------------------
    def idle(self) -> bool:
        """Nothing queued or in flight."""
        return all(t.active is None and not t.queue for t in self.targets.values())

    def busy(self) -> bool:
        """An upload in flight (queued ones may wait for a target that never shows up)."""
        return any(t.active is not None for t in self.targets.values())

    def uploads(self) -> list[dict]:
        return [r for r in self.log if r["event"] in ("upload_started", "ack", "upload_failed")]


class PipeParticipant:
    """Mission control living in the SITL's loop, on one end of an in-process pipe (real MAVLink bytes).

    The pipe carries whole packets, so the participant reads each one's header and decodes only what
    mission control uses: heartbeats of components it has not heard yet, the newest position/time
    sample of each batch, and every other message (mission protocol, STATUSTEXT, commands). Decoding
    the autopilot's whole telemetry stream with pymavlink would cost more than simulating it.
    """

    CLOCKS = (33, 2)                                # GLOBAL_POSITION_INT, else SYSTEM_TIME: newest only
    SKIP = frozenset({1, 24, 30, 245, 242, 27702})  # SYS_STATUS, GPS_RAW_INT, ATTITUDE, EXT_SYS_STATE, HOME,
    #                                                 the pilot report

    def __init__(self, world, mav_module, port, config: MissionControlConfig = MissionControlConfig(), echo=None,
                 signing_key: bytes | None = None):
        self.port = port
        self.mav = mav_module.MAVLink(self, srcSystem=config.system, srcComponent=config.component,
                                      use_native=False)
        self.parser = mav_module.MAVLink(None, use_native=False)
        self.parser.robust_parsing = True
        if signing_key is not None:
            sign_outgoing(self.mav, signing_key)
            check_incoming(self.parser, signing_key, protected_ids(mav_module))
        self.control = MissionControl(world, self.mav, self.mav.send, config, echo=echo)

    def write(self, data: bytes) -> None:  # the file the MAVLink object writes to
        self.port.send(data)

    @staticmethod
    def _peek(packet: bytes) -> tuple[int, int, int] | None:
        """(msg id, source system, source component) from a MAVLink 2 or 1 header."""
        if len(packet) >= 10 and packet[0] == 0xFD:
            return packet[7] | (packet[8] << 8) | (packet[9] << 16), packet[5], packet[6]
        if len(packet) >= 6 and packet[0] == 0xFE:
            return packet[5], packet[3], packet[4]
        return None

    def _wanted(self, packets: list[bytes]) -> list[bytes]:
        latest: dict[int, int] = {}
        keep = []
        for i, pkt in enumerate(packets):
            head = self._peek(pkt)
            if head is None:
                keep.append(i)
                continue
            mid, sysid, compid = head
            if mid in self.SKIP:
                continue
            if mid == 0 and (sysid, compid) in self.control.heard:
                continue
            if mid in self.CLOCKS:
                latest[mid] = i
                continue
            keep.append(i)
        for mid in self.CLOCKS:
            if mid in latest:
                keep.append(latest[mid])
                break
        return [packets[i] for i in sorted(keep)]

    def poll(self) -> None:
        packets = list(self.port.inbox)
        self.port.inbox.clear()
        for pkt in self._wanted(packets):
            for msg in self.parser.parse_buffer(pkt) or []:
                if msg.get_type() != "BAD_DATA":
                    self.control.handle(msg)
        self.control.poll()
