"""The companion's MAVLink link, in a thread of its own (SPEC section 7).

The link thread owns the ports (any URL the SITL accepts: udpin/udpout/tcp/tcpin/serial), the tlog
and the mission protocol; the decision loop never touches a socket. It
- latches the vehicle's system id from the first autopilot HEARTBEAT (a component that is not a
  ground station, an onboard computer or another companion; `system` pins it instead);
- then sends the companion's HEARTBEAT (component 191, type ONBOARD_CONTROLLER, autopilot INVALID)
  every second. Its system_status says what the thread sees of the planners: ACTIVE while the
  decision loop makes progress, CRITICAL when it has stalled for `stall_s` or reported a fault --
  the heartbeat never stops while the process lives;
- asks the autopilot for the telemetry it needs with MAV_CMD_SET_MESSAGE_INTERVAL, re-sent until a
  COMMAND_ACK answers (the result is kept per message), and asks again (with a STATUSTEXT WARNING) when
  the autopilot's heartbeat comes back after `rerequest_s` without one, or it heartbeats but no position
  has come for `rerequest_s`: a rebooted autopilot has forgotten the rates it was asked for (ArduPilot
  and PX4 do not keep them);
- answers mission, fence and rally uploads (mission_inbox.py) and keeps the cloud ceiling;
- serves the companion's settings as MAVLink parameters (params.py);
- sends ONBOARD_COMPUTER_STATUS (CPU load, memory, uptime) every `health_s`;
- sends STATUSTEXT as ground stations expect: severities by kind (advice INFO, mission changes
  NOTICE, warnings WARNING, faults CRITICAL), filtered by the SM2P_VERBOSE parameter, texts longer
  than 50 characters split by the MAVLink 2 chunk rules (one non-zero id, chunk_seq 0, 1, ...; the
  last chunk shorter than 50 characters, an empty one when the text fills its last chunk exactly);
- warns (STATUSTEXT) when it refuses unsigned or badly signed traffic (a signing key set);
- hands telemetry to the decision loop (`incoming`) and sends what the loop posts (`post`).
"""
from __future__ import annotations

import os
import queue
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion import mavlink as dialect
from companion.mission_inbox import MissionInbox
from companion.params import ParamServer
from companion.mavlink.command_server import CommandReply, CommandServer
from companion.mavlink.enums import (MAV_AUTOPILOT_INVALID, MAV_CMD_REQUEST_MESSAGE, MAV_CMD_SET_MESSAGE_INTERVAL,
                                     MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_SEVERITY_INFO, MAV_SEVERITY_NOTICE,
                                     MAV_SEVERITY_WARNING, MAV_STATE_ACTIVE, MAV_STATE_BOOT, MAV_STATE_CRITICAL,
                                     MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER, MSG_ID_HEARTBEAT)
from companion.mavlink.links import Port, open_endpoint
from companion.mavlink.mission_protocol import ProtocolTiming
from companion.mavlink.router import Router
from companion.mavlink.tlog import TlogWriter

COMPANION_COMPONENT = 191          # MAV_COMP_ID_ONBOARD_COMPUTER
STATUSTEXT_CHUNK = 50
UINT8_MAX, INT8_MAX = 255, 127

# What the belief needs (GLOBAL_POSITION_INT: the observation), and what helps it (the landed state
# after a pick-up, the fuel gauge, the yaw); simulated-time microseconds.
DEFAULT_INTERVALS_US = {33: 1_000_000, 30: 1_000_000, 245: 5_000_000, 1: 5_000_000}
TELEMETRY = frozenset({"GLOBAL_POSITION_INT", "ATTITUDE", "EXTENDED_SYS_STATE", "SYS_STATUS", "HEARTBEAT",
                       "STATUSTEXT", "SM2P_PILOT_REPORT"})


@dataclass(frozen=True)
class LinkConfig:
    endpoints: tuple[str, ...] = ("udpin:0.0.0.0:14550",)
    system: int | None = None               # None: latch from the autopilot's heartbeat
    heartbeat_s: float = 1.0
    stall_s: float = 20.0                   # decision loop silent this long: heartbeat says CRITICAL
    intervals_us: dict = field(default_factory=lambda: dict(DEFAULT_INTERVALS_US))
    command_retry_s: float = 1.5
    command_retries: int = 5
    timing: ProtocolTiming = ProtocolTiming()
    tlog: Path | None = None
    signing_key: bytes | None = None        # MAVLink 2 signing (companion/mavlink/signing.py)
    health_s: float = 10.0                  # ONBOARD_COMPUTER_STATUS period
    rerequest_s: float = 2.5                # autopilot silent, or no GLOBAL_POSITION_INT, this long: ask again


def is_autopilot_heartbeat(msg) -> bool:
    """A vehicle's autopilot, not a ground station, an onboard computer or another companion."""
    return msg.type not in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER) and msg.autopilot != MAV_AUTOPILOT_INVALID


class WakePort(Port):
    """A port that carries no MAVLink: poking it wakes the link thread's select at once, so advice the
    decision loop posts leaves now instead of at the end of the current 50 ms wait."""

    name = "wake"

    def __init__(self) -> None:
        self._rx, self._tx = socket.socketpair()
        self._rx.setblocking(False)
        self._tx.setblocking(False)

    def fileno(self) -> int:
        return self._rx.fileno()

    def poke(self) -> None:
        try:
            self._tx.send(b"\0")
        except (BlockingIOError, OSError):
            return  # already poked (the buffer is full) or closing: either way the thread wakes

    def recv_chunks(self) -> list[bytes]:
        """Empty the wake-up bytes (until the socket would block); they carry nothing."""
        try:
            while self._rx.recv(4096):
                continue
        except (BlockingIOError, OSError):
            return []
        return []

    def send(self, data: bytes) -> None:
        return None

    def close(self) -> None:
        self.closed = True
        self._rx.close()
        self._tx.close()


class Health:
    """The decision loop's pulse, read by the link thread for the heartbeat."""

    def __init__(self) -> None:
        self.last_tick = time.monotonic()
        self.fault: str | None = None
        # Faults reported so far: a heartbeat after a new one says CRITICAL even when the next good
        # step has already cleared the fault (a fault never goes unannounced).
        self.faults_reported = 0
        self.on_fault = None            # the link's hook: a heartbeat at once when a fault is reported
        # What the companion is preparing before it can advise (None: ready). While it is set the
        # heartbeat says BOOT (the loop is not expected to tick yet) and STATUSTEXT names it.
        self.booting: str | None = None

    def tick(self) -> None:
        self.last_tick = time.monotonic()

    def boot(self, stage: str | None) -> None:
        """The preparation stage now under way (None: ready to advise, the heartbeat turns ACTIVE)."""
        if stage is None:
            self.tick()
        self.booting = stage

    def report_fault(self, text: str | None) -> None:
        self.fault = text
        if text is not None:
            self.faults_reported += 1
            if self.on_fault is not None:
                self.on_fault()


class CompanionLink:
    def __init__(self, world, config: LinkConfig) -> None:
        self.config = config
        mod = dialect.mavlink()
        self.mod = mod
        self.tlog = TlogWriter(config.tlog) if config.tlog is not None else None
        self.router = Router(mod, config.system or 0, COMPANION_COMPONENT, self.tlog, signing_key=config.signing_key)
        self.commands = CommandServer(self.router.mav, self.router.send,
                                      {MAV_CMD_REQUEST_MESSAGE: self._request_message})
        self.endpoints = []
        try:
            for url in config.endpoints:
                ep = open_endpoint(url, "--connect")
                self.endpoints.append(ep)
                self.router.add(ep)
        except Exception:
            self.router.close()
            raise
        self._wake = WakePort()
        self.router.add(self._wake)
        # Without the world (the map is still loading) the mission protocol waits: the uploader's
        # retries find the inbox once `set_world` has made it.
        self.inbox: MissionInbox | None = None
        self._early_ceilings: list = []
        if world is not None:
            self.set_world(world)
        self.health = Health()
        self.health.on_fault = self._heartbeat_now
        self._faults_announced = 0
        self.incoming: queue.SimpleQueue = queue.SimpleQueue()
        self._outgoing: queue.SimpleQueue = queue.SimpleQueue()
        self.autopilot: tuple[int, int] | None = None
        # MAV_RESULT per requested message (-1: no answer after the retries); one command in flight
        # at a time, as the command protocol has it (a COMMAND_ACK does not name the message).
        self.interval_results: dict[int, int | None] = {mid: None for mid in config.intervals_us}
        self._command_mid: int | None = None
        self._command_tries = 0
        self._next_interval_try = 0.0
        self._last_position = time.monotonic()   # the autopilot's last GLOBAL_POSITION_INT
        self._last_autopilot_beat = 0.0
        self._autopilot_back: float | None = None   # the autopilot heartbeats again after this long a silence
        self._next_heartbeat = 0.0
        self._boot_said: str | None = None   # the boot stage last announced by STATUSTEXT
        self._next_boot_text = 0.0
        self.events: list[dict] = []
        self.stats = {"heartbeats": 0, "posted": 0, "commands": 0, "errors": 0,
                      "dropped_before_latch": 0}     # posts with no system id to send them as
        self.last_advice = None
        # The parameter protocol (params.py): answered in this thread, applied by the decision loop.
        self.params = ParamServer(self.router.mav, self.router.send, self._statustext_now, log=self._log)
        self.verbosity = MAV_SEVERITY_INFO          # the least severe STATUSTEXT sent (SM2P_VERBOSE)
        self._text_id = 0
        self._started = time.monotonic()
        self._next_health = time.monotonic() + 1.0   # the first CPU load over a second at least
        self._cpu_last = _cpu_times()
        self._refused_warned = 0
        self._next_refusal_warning = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle ----------------------------------------------------------------------------
    def set_world(self, world) -> None:
        """The mission map is loaded: uploads can be validated from now on."""
        inbox = MissionInbox(self.router.mav, self.router.send, world, self.config.timing, log=self._log)
        early, self._early_ceilings = self._early_ceilings, []
        for msg in early:
            inbox.on_ceiling(msg)
        self.inbox = inbox

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="mavlink-link", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._drain_outgoing()
        self.router.close()
        if self.tlog is not None:
            self.tlog.close()

    @property
    def bound_port(self) -> int | None:
        """The local port of the first udpin endpoint (for an ephemeral `udpin:HOST:0`)."""
        for ep in self.endpoints:
            addr = getattr(ep, "bound_address", None)
            if addr is not None:
                return int(addr[1])
        return None

    def statistics(self) -> dict:
        """The link's counters, the router's, and every port's failed reads and sends."""
        return {**self.stats, "router": dict(self.router.stats), "port_errors": self.router.port_errors()}

    @property
    def latched(self) -> bool:
        return self.autopilot is not None

    # -- what the decision loop calls -----------------------------------------------------------
    def post(self, msg) -> None:
        """Send a message now (from any thread): queued, and the link thread woken."""
        if msg.get_type() == "SM2P_ADVICE":
            self.last_advice = msg
        self._outgoing.put(msg)
        self._wake.poke()

    def statustext(self, severity: int, text: str) -> None:
        """A STATUSTEXT (chunked when longer than 50 characters), unless SM2P_VERBOSE filters it out."""
        for msg in self._statustexts(severity, text):
            self.post(msg)

    def _statustext_now(self, severity: int, text: str) -> None:
        """As statustext, from the link thread itself."""
        for msg in self._statustexts(severity, text):
            self.router.send(msg)

    def _statustexts(self, severity: int, text: str) -> list:
        if severity > self.verbosity:
            return []
        data = text.encode("ascii", "replace")
        mav = self.router.mav
        if len(data) <= STATUSTEXT_CHUNK:
            return [mav.statustext_encode(severity, data, 0, 0)]
        self._text_id = self._text_id % 0xFFFF + 1
        chunks = [data[i:i + STATUSTEXT_CHUNK] for i in range(0, len(data), STATUSTEXT_CHUNK)]
        if len(chunks[-1]) == STATUSTEXT_CHUNK:
            chunks.append(b"")          # the receiver knows the text ended by a chunk shorter than 50
        return [mav.statustext_encode(severity, c, self._text_id, k) for k, c in enumerate(chunks[:256])]

    # -- the thread ------------------------------------------------------------------------------
    def _log(self, event: str, data: dict) -> None:
        self.events.append({"t": round(time.time(), 3), "event": event,
                            **{k: (list(v) if isinstance(v, tuple) else v) for k, v in data.items()}})

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._iteration()
            except Exception as exc:  # noqa: BLE001 - a bad packet or a port error must not silence the link
                self.stats["errors"] += 1
                if self.stats["errors"] <= 20:
                    self._log("link_error", {"error": repr(exc)})
                time.sleep(0.05)

    def _iteration(self) -> None:
        for msg in self.router.poll(0.05):
            self._handle(msg)
        if self.inbox is not None:
            self.inbox.poll()
        now = time.monotonic()
        if self.latched:
            if now >= self._next_heartbeat:
                self._heartbeat()
                self._next_heartbeat = now + self.config.heartbeat_s
            self._announce_boot(now)
            if now >= self._next_health:
                self._health_status()
                self._next_health = now + self.config.health_s
            self._warn_refusals(now)
            self._ask_again_if_silent(now)
            if now >= self._next_interval_try:
                self._request_intervals()
                self._next_interval_try = now + self.config.command_retry_s
        self._drain_outgoing()
        if self.tlog is not None:
            self.tlog.maybe_flush()

    def _drain_outgoing(self) -> None:
        while True:
            try:
                msg = self._outgoing.get_nowait()
            except queue.Empty:
                return
            if self.latched:
                self.router.send(msg)
                self.stats["posted"] += 1
            else:
                self.stats["dropped_before_latch"] += 1

    def _on_command(self, msg) -> None:
        """Commands addressed to the companion get their COMMAND_ACK (the command protocol): it sends
        its last advice or its heartbeat on MAV_CMD_REQUEST_MESSAGE; anything else is unsupported."""
        self.stats["commands"] += 1
        self.commands.handle(msg)

    def _request_message(self, msg) -> CommandReply:
        wanted, advice = int(msg.param1), self.last_advice
        if wanted == self.mod.MAVLINK_MSG_ID_SM2P_ADVICE and advice is not None:
            return CommandReply(MAV_RESULT_ACCEPTED, lambda: self.router.send(advice))
        if wanted == MSG_ID_HEARTBEAT:
            return CommandReply(MAV_RESULT_ACCEPTED, self._heartbeat)
        return CommandReply(MAV_RESULT_DENIED)

    def _health_status(self) -> None:
        """ONBOARD_COMPUTER_STATUS: the companion computer's CPU load per core (since the last report),
        its memory, the companion's uptime. Fields it cannot know carry common.xml's 'unknown'."""
        now_cpu = _cpu_times()
        cores = [UINT8_MAX] * 8
        combined = [UINT8_MAX] * 10
        if now_cpu and self._cpu_last and len(now_cpu) == len(self._cpu_last):
            loads = [_load(a, b) for a, b in zip(self._cpu_last, now_cpu)]
            combined[0] = loads[0]
            for k, v in enumerate(loads[1:9]):
                cores[k] = v
        self._cpu_last = now_cpu
        used, total = _memory_mib()
        msg = self.router.mav.onboard_computer_status_encode(
            int(time.time() * 1e6), int((time.monotonic() - self._started) * 1000) & 0xFFFFFFFF, 0, cores, combined,
            [UINT8_MAX] * 4, [UINT8_MAX] * 10, INT8_MAX, [INT8_MAX] * 8, [0] * 4, used, total, [0] * 4, [0] * 4,
            [0] * 4, [0] * 6, [0] * 6, [0] * 6, [0] * 6, [0] * 6)
        self.router.send(msg)
        self.stats["health_reports"] = self.stats.get("health_reports", 0) + 1

    def _warn_refusals(self, now: float) -> None:
        """A STATUSTEXT WARNING when unsigned or badly signed traffic was refused (at most every 10 s)."""
        refused = self.router.stats.get("rx_signature_refused", 0)
        if refused <= self._refused_warned or now < self._next_refusal_warning:
            return
        names = ", ".join(sorted(self.router.refused_types)) or "messages"
        self._statustext_now(MAV_SEVERITY_WARNING, f"SM2P: refused {refused - self._refused_warned} unsigned or badly "
                                               f"signed {names} ({refused} so far)")
        self._log("signature_refused", {"count": refused, "types": sorted(self.router.refused_types)})
        self._refused_warned = refused
        self._next_refusal_warning = now + 10.0

    def _heartbeat_now(self) -> None:
        """From any thread: the next iteration of the link thread sends a heartbeat."""
        self._next_heartbeat = 0.0
        self._wake.poke()

    def _announce_boot(self, now: float) -> None:
        """STATUSTEXT: what the companion is preparing (again every 10 s), then that it is ready."""
        stage = self.health.booting
        if stage == self._boot_said and (stage is None or now < self._next_boot_text):
            return
        if stage is None:
            text = "SM2P: ready to advise"
        else:
            text = f"SM2P: preparing: {stage}"
            self._next_boot_text = now + 10.0
        if stage is not None or self._boot_said is not None:
            text_bytes = text[:50].encode("ascii", "replace")
            self.router.send(self.router.mav.statustext_encode(MAV_SEVERITY_NOTICE, text_bytes))
        self._boot_said = stage

    def _heartbeat(self) -> None:
        h = self.health
        booting = h.booting is not None
        stalled = not booting and time.monotonic() - h.last_tick > self.config.stall_s
        reported = h.faults_reported
        unannounced = reported != self._faults_announced
        self._faults_announced = reported
        status = (MAV_STATE_CRITICAL if (h.fault or unannounced or stalled) else
                  MAV_STATE_BOOT if booting else MAV_STATE_ACTIVE)
        self.router.send(self.router.mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                                                          status))
        self.stats["heartbeats"] += 1

    def _ask_again_if_silent(self, now: float) -> None:
        """The autopilot heartbeats but sends no position: ask for the telemetry again (once every
        `rerequest_s` at most, and only once the previous requests were answered or given up)."""
        silent = now - self._last_position
        back, self._autopilot_back = self._autopilot_back, None
        if back is None and (silent < self.config.rerequest_s or now - self._last_autopilot_beat > 2.0
                             or self._command_mid is not None):
            return
        self._command_mid = None
        self.interval_results = {mid: None for mid in self.config.intervals_us}
        self._next_interval_try = 0.0
        self._last_position = now              # the next request in rerequest_s at the earliest
        self.stats["telemetry_rerequests"] = self.stats.get("telemetry_rerequests", 0) + 1
        self._log("telemetry_rerequested", {"silent_s": round(silent, 1), "autopilot_back": back is not None})
        what = f"autopilot back after {back:.0f} s" if back is not None else f"no position for {silent:.0f} s"
        self._statustext_now(MAV_SEVERITY_WARNING, f"SM2P: {what}: asking for telemetry again")

    def _request_intervals(self) -> None:
        """(Re-)send the one SET_MESSAGE_INTERVAL in flight, or start the next one."""
        if self._command_mid is not None and self._command_tries > self.config.command_retries:
            self.interval_results[self._command_mid] = -1
            self._log("command_unanswered", {"command": MAV_CMD_SET_MESSAGE_INTERVAL, "message": self._command_mid})
            self._command_mid = None
        if self._command_mid is None:
            waiting = [mid for mid, r in self.interval_results.items() if r is None]
            if not waiting:
                return
            self._command_mid, self._command_tries = waiting[0], 0
        mid = self._command_mid
        sysid, compid = self.autopilot
        self.router.send(self.router.mav.command_long_encode(sysid, compid, MAV_CMD_SET_MESSAGE_INTERVAL,
                                                             self._command_tries, mid,
                                                             self.config.intervals_us[mid], 0, 0, 0, 0, 0))
        self._command_tries += 1

    def _latch(self, msg) -> bool:
        """The first autopilot heartbeat fixes the vehicle's system id."""
        if not is_autopilot_heartbeat(msg):
            return False
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if self.config.system is not None and sysid != self.config.system:
            return False
        self.autopilot = (sysid, compid)
        self._last_position = time.monotonic()    # the telemetry is asked for now: silence counts from here
        self.router.system = sysid
        self.router.mav.srcSystem = sysid
        self._log("latched", {"system": sysid, "autopilot_component": compid})
        return True

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT" and self.autopilot is None:
            self._latch(msg)
        if self.autopilot is None:
            return
        if msg.get_srcSystem() == self.autopilot[0] and msg.get_srcComponent() == self.autopilot[1]:
            if kind == "GLOBAL_POSITION_INT":
                self._last_position = time.monotonic()
            elif kind == "HEARTBEAT":
                now = time.monotonic()
                if self._last_autopilot_beat and now - self._last_autopilot_beat >= self.config.rerequest_s:
                    self._autopilot_back = now - self._last_autopilot_beat   # rebooted, or the link was lost
                self._last_autopilot_beat = now
        if kind == "COMMAND_ACK" and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            if self._command_mid is not None and msg.get_srcSystem() == self.autopilot[0]:
                self.interval_results[self._command_mid] = int(msg.result)
                self._command_mid = None
                self._next_interval_try = 0.0     # the next request right away
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT") and msg.target_system == self.autopilot[0] \
                and msg.target_component == COMPANION_COMPONENT:
            self._on_command(msg)
            return
        if kind.startswith("PARAM_") and getattr(msg, "target_system", -1) == self.autopilot[0] \
                and msg.target_component in (0, COMPANION_COMPONENT) and self.params.handle(msg):
            return
        if kind == "SM2P_CLOUD_CEILING":
            if self.inbox is None:
                self._early_ceilings = self._early_ceilings[-9:] + [msg]   # applied once the map is in
            else:
                self.inbox.on_ceiling(msg)
            return
        if self.inbox is not None and self.inbox.handle(msg):
            return
        if msg.get_srcSystem() == self.autopilot[0] and kind in TELEMETRY:
            self.incoming.put(msg)


def _cpu_times() -> list[tuple[int, int]] | None:
    """(busy, total) jiffies of all CPUs, then of each CPU, from /proc/stat (None where there is none)."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            rows = [line.split() for line in fh if line.startswith("cpu")]
    except OSError:
        return None
    out = []
    for r in rows:
        v = [int(x) for x in r[1:]]
        idle = v[3] + (v[4] if len(v) > 4 else 0)
        out.append((sum(v) - idle, sum(v)))
    return out


def _load(a: tuple[int, int], b: tuple[int, int]) -> int:
    busy, total = b[0] - a[0], b[1] - a[1]
    return int(round(100.0 * busy / total)) if total > 0 else UINT8_MAX


def _memory_mib() -> tuple[int, int]:
    """(used, total) MiB of the computer's RAM (0, 0 where it cannot be read)."""
    try:
        info = {}
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                key, _, rest = line.partition(":")
                info[key] = int(rest.split()[0])
        total = info["MemTotal"]
        return (total - info.get("MemAvailable", info.get("MemFree", 0))) // 1024, total // 1024
    except (OSError, KeyError, ValueError, IndexError):
        pages = os.sysconf("SC_PHYS_PAGES") if hasattr(os, "sysconf") else 0
        return 0, int(pages * os.sysconf("SC_PAGE_SIZE") // 2**20) if pages else 0
