"""What a tlog says about a flight, step by step: the reading half of `sm2p report`.

Everything is read from the log's packets (no replanning): the autopilot's telemetry (the reported
positions, the fuel gauge), the SITL's SIM_STATE (the true state, simulation only), the companion's
SM2P_ADVICE (advice, belief mean and spread, ESS, planning statistics, the mission target and the
planner's fuel need), mission control's uploads (victims, hospital, no-fly zones) and cloud-ceiling
reports, STATUSTEXTs (reassembled from MAVLink 2 chunks) and the SITL's final outcome text.

A packet is dated by the autopilot's clock: the step of the newest time_boot_ms the autopilot has sent
(GLOBAL_POSITION_INT, ATTITUDE, SYSTEM_TIME), so an upload or a text falls in the step it happened in.
The log can be either side's (the SITL's or the companion's: each records what it sent and received)
or a foreign one; `missing` lists what could not be found, in words.
"""
from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

from companion import mavlink as dialect
from companion.mavlink.mission_protocol import FENCE, MISSION, RALLY, PlanItem
from companion.mavlink.plan_items import decode_fence, decode_rally, decode_victims, victim_label

STEP_MS = 5000
COMPANION_COMPONENT = 191
OUTCOME_RE = re.compile(r"SM2P outcome (\w+): (\w+) at step (\d+)")
SITL_READY_RE = re.compile(r"SM2P SITL (\S+) ready")
ACTION_NAMES = ("ACCELERATE", "DECELERATE", "CLIMB", "DESCEND", "TURN LEFT", "TURN RIGHT", "HOLD", "LAND")
SEVERITY_NAMES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
INT32_MAX = 2**31 - 1


def action_name(a: int) -> str:
    return ACTION_NAMES[a] if 0 <= a < len(ACTION_NAMES) else "NO ADVICE"


@dataclass
class Fix:
    step: int
    lat: float
    lon: float
    alt: float
    speed: float = math.nan      # ground speed (reported) or the model's forward speed (truth)
    yaw: float = math.nan


@dataclass
class AdviceRecord:
    step: int
    action: int
    mission_action: int
    target_id: int
    target: tuple | None         # (lat, lon, alt) or None
    expected_value: float
    mean: tuple | None           # (lat, lon, alt, yaw, speed, fuel)
    position_std: float
    altitude_std: float
    ess: float
    particles: int
    episodes: int
    planning_ms: float
    flags: int
    policy_version: int
    fuel_need: float


@dataclass
class Event:
    step: int
    kind: str                    # "victims" | "hospital" | "zones" | "ceiling" | "pickup" | "landing" | "text"
    text: str
    severity: int = 6
    data: dict = field(default_factory=dict)


@dataclass
class FlightLog:
    path: Path
    packets: int = 0
    bad_packets: int = 0
    autopilot: tuple | None = None          # (system, component)
    autopilot_type: int | None = None
    companion_seen: bool = False
    sitl_seen: bool = False
    scenario_name: str | None = None        # from the SITL's ready text
    reported: dict = field(default_factory=dict)   # step -> Fix (the first position of the step)
    truth: dict = field(default_factory=dict)      # step -> Fix (SIM_STATE)
    fuel_pct: dict = field(default_factory=dict)   # step -> battery_remaining (%)
    advice: dict = field(default_factory=dict)     # step -> AdviceRecord
    pilot: dict = field(default_factory=dict)      # step -> (applied, advised, flags)
    ceilings: list = field(default_factory=list)   # (step, ceiling m)
    victims: list = field(default_factory=list)    # the last accepted list: (label, lat, lon, alt, step announced)
    hospital: tuple | None = None                  # (lat, lon, alt)
    zones: list = field(default_factory=list)      # (step, FenceShape)
    events: list = field(default_factory=list)
    texts: list = field(default_factory=list)      # (step, severity, text, (sys, comp))
    params: dict = field(default_factory=dict)     # PARAM_VALUE of the companion: name -> value
    outcome: dict | None = None                    # {"outcome", "cause", "step"} from the SITL's text
    last_step: int = 0

    @property
    def is_sm2p(self) -> bool:
        return bool(self.advice) or self.sitl_seen or self.companion_seen

    @property
    def steps(self) -> list[int]:
        return sorted(set(self.reported) | set(self.advice) | set(self.truth))

    def track(self, kind: str = "best") -> tuple[str, list[Fix]]:
        """The flown track: ("truth", fixes) when the log has SIM_STATE, else ("reported", fixes)."""
        if kind in ("best", "truth") and self.truth:
            return "truth", [self.truth[k] for k in sorted(self.truth)]
        return "reported", [self.reported[k] for k in sorted(self.reported)]

    def missing(self) -> list[str]:
        """What the report cannot draw from this log, one sentence each."""
        out = []
        if not self.reported and not self.truth:
            out.append("no GLOBAL_POSITION_INT or SIM_STATE from an autopilot: no track")
        if not self.truth:
            out.append("no SIM_STATE (the SITL's true state): the track drawn is the reported positions")
        if not self.advice:
            out.append("no SM2P_ADVICE from a companion (component 191): no advice, belief, mission target, "
                       "planning statistics or fuel need")
        if not self.ceilings:
            out.append("no SM2P_CLOUD_CEILING report: the ceiling shown is the scenario's")
        if self.outcome is None:
            out.append("no 'SM2P outcome' STATUSTEXT from the SITL: the outcome is unknown unless the run's JSON "
                       "is beside the log")
        if not self.fuel_pct:
            out.append("no SYS_STATUS battery_remaining: no fuel gauge")
        return out


class _Transfers:
    """Mission-protocol uploads seen in the log, completed by an ACCEPTED MISSION_ACK."""

    def __init__(self) -> None:
        self.open: dict = {}           # (receiver, mission_type) -> {"count": n, "items": {seq: PlanItem}}

    def count(self, msg) -> None:
        key = ((msg.target_system, msg.target_component), int(getattr(msg, "mission_type", 0) or 0))
        self.open[key] = {"count": int(msg.count), "items": {}}

    def item(self, msg) -> None:
        key = ((msg.target_system, msg.target_component), int(getattr(msg, "mission_type", 0) or 0))
        t = self.open.get(key)
        if t is not None:
            it = PlanItem.from_message(msg)
            t["items"][it.seq] = it

    def ack(self, msg) -> tuple[int, tuple, list] | None:
        """(mission type, receiver, items) of the upload this ACCEPTED ack completes."""
        key = ((msg.get_srcSystem(), msg.get_srcComponent()), int(getattr(msg, "mission_type", 0) or 0))
        t = self.open.pop(key, None)
        if t is None or int(msg.type) != 0 or len(t["items"]) != t["count"]:
            return None
        return key[1], key[0], [t["items"][s] for s in sorted(t["items"])]


def read_flight_log(path: str | Path) -> FlightLog:
    """Read a tlog; raises ValueError when the file is not a tlog at all."""
    path = Path(path)
    log = FlightLog(path)
    mod = dialect.mavlink()
    data = path.read_bytes()
    if len(data) < 9:
        raise ValueError(f"{path}: empty or not a tlog")
    parser = mod.MAVLink(None, use_native=False)
    parser.robust_parsing = True
    transfers = _Transfers()
    chunks: dict = {}
    step = 0
    first_fix_step: set = set()
    truth_pending: list = []
    fence_seen: set = set()
    pos = 0
    while pos + 8 < len(data):
        (usec,) = struct.unpack_from(">Q", data, pos)
        pos += 8
        # The packet's length from its header (MAVLink 2: 0xFD, MAVLink 1: 0xFE).
        magic = data[pos]
        if magic == 0xFD and pos + 10 <= len(data):
            n = 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
        elif magic == 0xFE and pos + 6 <= len(data):
            n = 8 + data[pos + 1]
        else:
            log.bad_packets += 1
            nxt = _resync(data, pos)
            if nxt is None:
                break
            pos = nxt
            continue
        raw = data[pos:pos + n]
        pos += n
        try:
            msgs = parser.parse_buffer(raw) or []
        except Exception:  # noqa: BLE001 - a broken packet in a log is counted, never fatal
            log.bad_packets += 1
            continue
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                log.bad_packets += 1
                continue
            log.packets += 1
            step = _on_message(log, m, step, transfers, chunks, first_fix_step, truth_pending, fence_seen)
    log.last_step = max([step] + log.steps)
    for k, fix in truth_pending:
        log.truth.setdefault(k, fix)
    return log


def _resync(data: bytes, pos: int) -> int | None:
    """After a damaged record: the next offset that looks like a record (a MAVLink start byte after an
    8-byte stamp within a day of the damaged record's), or None."""
    (ref,) = struct.unpack_from(">Q", data, pos - 8)
    for i in range(pos - 7, len(data) - 9):
        if data[i + 8] in (0xFD, 0xFE):
            (usec,) = struct.unpack_from(">Q", data, i)
            if abs(usec - ref) < 86_400_000_000:
                return i
    return None


def _text_of(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]


def _on_message(log: FlightLog, m, step: int, transfers, chunks, first_fix_step, truth_pending, fence_seen) -> int:
    kind = m.get_type()
    src = (m.get_srcSystem(), m.get_srcComponent())
    if kind == "HEARTBEAT":
        if src[1] == COMPANION_COMPONENT and m.type == 18:
            log.companion_seen = True
        elif log.autopilot is None and m.type not in (6, 18) and m.autopilot != 8:
            log.autopilot, log.autopilot_type = src, int(m.type)
        return step
    autopilot = log.autopilot
    from_autopilot = autopilot is not None and src == autopilot
    if from_autopilot and kind in ("GLOBAL_POSITION_INT", "ATTITUDE", "SYSTEM_TIME"):
        step = max(step, int(m.time_boot_ms) // STEP_MS) if kind != "SYSTEM_TIME" else step
        if kind == "GLOBAL_POSITION_INT":
            k = int(m.time_boot_ms) // STEP_MS
            if k not in first_fix_step and m.lat != INT32_MAX:
                first_fix_step.add(k)
                speed = math.hypot(m.vx, m.vy) / 100.0
                yaw = math.radians(m.hdg / 100.0) if m.hdg != 65535 else math.nan
                log.reported[k] = Fix(k, m.lat * 1e-7, m.lon * 1e-7, m.alt / 1000.0, speed, yaw)
        return step
    if kind == "SIM_STATE" and from_autopilot:
        lat = m.lat_int * 1e-7 if getattr(m, "lat_int", 0) else float(m.lat)
        lon = m.lon_int * 1e-7 if getattr(m, "lon_int", 0) else float(m.lon)
        # The SITL sends it right after the step's first samples; a second one in a step (the end of
        # the flight) is the state after that step.
        k = step if step not in log.truth else step + 1
        log.truth[k] = Fix(k, lat, lon, float(m.alt), math.hypot(m.vn, m.ve), float(m.yaw))
        return step
    if kind == "SYS_STATUS" and from_autopilot:
        if m.battery_remaining >= 0:
            log.fuel_pct.setdefault(step, int(m.battery_remaining))
        return step
    if kind == "SM2P_ADVICE" and src[1] == COMPANION_COMPONENT:
        log.companion_seen = True
        log.advice[int(m.step)] = _advice_record(m)
        return step
    if kind == "SM2P_PILOT_REPORT":
        log.sitl_seen = True
        log.pilot[int(m.step)] = (int(m.applied_action), int(m.advised_action), int(m.flags))
        if m.flags & 16:
            log.events.append(Event(int(m.step), "pickup", "victim picked up", 5))
        return step
    if kind == "SM2P_CLOUD_CEILING":
        at = int(m.step) if m.step != 0xFFFFFFFF else step
        if not log.ceilings or log.ceilings[-1][1] != float(m.ceiling_m):
            log.ceilings.append((at, float(m.ceiling_m)))
            if len(log.ceilings) > 1:
                log.events.append(Event(at, "ceiling", f"ceiling {m.ceiling_m:.0f} m", 5))
        return step
    if kind == "STATUSTEXT":
        text = _reassemble(m, src, chunks)
        if text is None:
            return step
        log.texts.append((step, int(m.severity), text, src))
        mo = OUTCOME_RE.search(text)
        if mo:
            log.outcome = {"outcome": mo.group(1), "cause": mo.group(2), "step": int(mo.group(3))}
        mr = SITL_READY_RE.search(text)
        if mr:
            log.sitl_seen = True
            log.scenario_name = mr.group(1)
        return step
    if kind == "PARAM_VALUE" and src[1] == COMPANION_COMPONENT:
        log.params[_text_of(m.param_id)] = float(m.param_value)
        return step
    if kind == "MISSION_COUNT":
        transfers.count(m)
    elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
        transfers.item(m)
    elif kind == "MISSION_ACK":
        done = transfers.ack(m)
        if done is not None:
            _on_upload(log, step, *done, fence_seen=fence_seen)
    return step


def _reassemble(m, src, chunks) -> str | None:
    """The whole text of a STATUSTEXT: chunks of one id (MAVLink 2) joined until the one that ends
    before 50 characters; None while a chunked text is incomplete."""
    raw = m.text if isinstance(m.text, bytes) else m.text.encode("latin-1", "replace")
    full = len(raw.split(b"\0", 1)[0]) >= 50
    text = _text_of(raw)
    tid = int(getattr(m, "id", 0) or 0)
    if tid == 0:
        return text
    key = (src, tid)
    parts = chunks.setdefault(key, {})
    parts[int(getattr(m, "chunk_seq", 0) or 0)] = text
    if full:
        return None
    del chunks[key]
    return "".join(parts[i] for i in sorted(parts))


def _on_upload(log: FlightLog, step: int, mission_type: int, receiver: tuple, items: list, fence_seen: set) -> None:
    if receiver[1] == 1 and mission_type != FENCE:
        return
    if mission_type == MISSION and receiver[1] == COMPANION_COMPONENT or (mission_type == MISSION and
                                                                          not log.victims):
        victims = decode_victims(items)
        known = {(v[1], v[2]) for v in log.victims}
        new = [v for v in victims if (v.lat, v.lon) not in known]
        log.victims = [(victim_label(v), v.lat, v.lon, v.ground_alt_m,
                        next((x[4] for x in log.victims if (x[1], x[2]) == (v.lat, v.lon)), step)) for v in victims]
        for v in new:
            log.events.append(Event(step, "victims", f"{victim_label(v)} announced", 5))
    elif mission_type == RALLY:
        points = decode_rally(items)
        if points and log.hospital != points[0]:
            log.hospital = points[0]
    elif mission_type == FENCE:
        key = tuple((it.command, it.x, it.y, round(it.param1, 1)) for it in items)
        if key in fence_seen:
            return              # the same fence to the autopilot and to the companion
        fence_seen.add(key)
        shapes = [s for s in decode_fence(items) if s.exclusion]
        old = {(s.kind, s.points, s.radius_m) for _, s in log.zones}
        for s in shapes:
            if (s.kind, s.points, s.radius_m) not in old:
                log.zones.append((step, s))
                size = f"r {s.radius_m / 1000:.1f} km" if s.kind == "circle" else f"{len(s.points)} vertices"
                log.events.append(Event(step, "zones", f"no-fly zone ({s.kind}, {size})", 4))


def _advice_record(m) -> AdviceRecord:
    def deg(v: int) -> float:
        return v * 1e-7 if v != INT32_MAX else math.nan

    target = None if m.mission_target_lat == INT32_MAX else (deg(m.mission_target_lat), deg(m.mission_target_lon),
                                                            float(m.mission_target_alt))
    mean = None if m.mean_lat == INT32_MAX else (deg(m.mean_lat), deg(m.mean_lon), float(m.mean_alt),
                                                 float(m.mean_yaw), float(m.mean_speed), float(m.mean_fuel))
    return AdviceRecord(int(m.step), int(m.suggested_action), int(m.mission_action), int(m.mission_target_id),
                        target, float(m.expected_value), mean, float(m.position_std), float(m.altitude_std),
                        float(m.effective_sample_size), int(m.particles), int(m.episodes), float(m.planning_ms),
                        int(m.flags), int(getattr(m, "policy_version", 0) or 0),
                        float(getattr(m, "fuel_need", math.nan)))


def outcome_line(log: FlightLog, outcome: dict | None) -> str:
    o = outcome or log.outcome
    if not o:
        return "Outcome: unknown (the log has no outcome)"
    text = f"Outcome: {str(o.get('outcome', '?')).upper()}"
    if o.get("cause"):
        text += f" - {o['cause']}"
    if o.get("steps") is not None or o.get("step") is not None:
        text += f" at step {o.get('steps', o.get('step'))}"
    if o.get("detail"):
        text += f" ({o['detail']})"
    return text
