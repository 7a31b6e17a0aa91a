"""The companion's MAVLink link, in a thread of its own (SPEC section 7).

The link thread owns the ports (any URL the SITL accepts: udpin/udpout/tcp/tcpin/serial), the tlog
and the mission protocol; the decision loop never touches a socket. CompanionLink is the composition:
it owns the I/O thread and routes every message to one service per protocol (companion/link_services/):
- latches the vehicle's system id from the first autopilot HEARTBEAT (a component that is not a
  ground station, an onboard computer or another companion; `system` pins it instead; latch.py);
- then sends the companion's HEARTBEAT (component 191, type ONBOARD_CONTROLLER, autopilot INVALID)
  every second. Its system_status says what the thread sees of the planners: ACTIVE while the
  decision loop makes progress, CRITICAL when it has stalled for `stall_s` or reported a fault --
  the heartbeat never stops while the process lives (heartbeat.py);
- asks the autopilot for the telemetry it needs with MAV_CMD_SET_MESSAGE_INTERVAL, re-sent until a
  COMMAND_ACK answers (the result is kept per message), and asks again (with a STATUSTEXT WARNING) when
  the autopilot's heartbeat comes back after `rerequest_s` without one, or it heartbeats but no position
  has come for `rerequest_s`: a rebooted autopilot has forgotten the rates it was asked for (ArduPilot
  and PX4 do not keep them; telemetry_rates.py);
- answers the commands addressed to it (commands.py);
- answers mission, fence and rally uploads (mission_inbox.py) and keeps the cloud ceiling (mission.py);
- serves the companion's settings as MAVLink parameters (params.py);
- sends ONBOARD_COMPUTER_STATUS (CPU load, memory, uptime) every `health_s` (system_status.py);
- sends STATUSTEXT as ground stations expect: severities by kind (advice INFO, mission changes
  NOTICE, warnings WARNING, faults CRITICAL), filtered by the SM2P_VERBOSE parameter, texts longer
  than 50 characters split by the MAVLink 2 chunk rules (one non-zero id, chunk_seq 0, 1, ...; the
  last chunk shorter than 50 characters, an empty one when the text fills its last chunk exactly;
  status_texts.py);
- warns (STATUSTEXT) when it refuses unsigned or badly signed traffic (a signing key set; refusals.py);
- hands telemetry to the decision loop (`incoming`) and sends what the loop posts (`post`; outbox.py).
"""
from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion import mavlink as dialect
from companion.link_services.commands import CompanionCommands
from companion.link_services.heartbeat import Health, HeartbeatService
from companion.link_services.latch import SystemLatch, is_autopilot_heartbeat
from companion.link_services.mission import MissionDesk
from companion.link_services.outbox import Outbox, WakePort
from companion.link_services.refusals import RefusalWarnings
from companion.link_services.status_texts import STATUSTEXT_CHUNK, StatusTexts
from companion.link_services.system_status import INT8_MAX, UINT8_MAX, SystemStatus
from companion.link_services.telemetry_rates import TelemetryRates
from companion.params import ParamServer
from companion.mavlink.enums import MAV_CMD_SET_MESSAGE_INTERVAL
from companion.mavlink.links import open_endpoint
from companion.mavlink.mission_protocol import ProtocolTiming
from companion.mavlink.router import Router
from companion.mavlink.tlog import TlogWriter

__all__ = ["COMPANION_COMPONENT", "DEFAULT_INTERVALS_US", "INT8_MAX", "STATUSTEXT_CHUNK", "TELEMETRY", "UINT8_MAX",
           "CompanionLink", "Health", "LinkConfig", "WakePort", "is_autopilot_heartbeat"]

COMPANION_COMPONENT = 191          # MAV_COMP_ID_ONBOARD_COMPUTER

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


class CompanionLink:
    def __init__(self, world, config: LinkConfig) -> None:
        self._config = config
        self.mod = dialect.mavlink()
        self.tlog = TlogWriter(config.tlog) if config.tlog is not None else None
        self.router = Router(self.mod, config.system or 0, COMPANION_COMPONENT, self.tlog,
                             signing_key=config.signing_key)
        self.endpoints = self._open_endpoints(config.endpoints)
        # Counters of statistics(), shared with the services that count
        self.stats = {"heartbeats": 0, "posted": 0, "commands": 0, "errors": 0,
                      "dropped_before_latch": 0}     # posts with no system id to send them as
        self.events: list[dict] = []
        self.incoming: queue.SimpleQueue = queue.SimpleQueue()
        self._make_services()
        if world is not None:
            self.set_world(world)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _open_endpoints(self, urls) -> list:
        endpoints = []
        try:
            for url in urls:
                ep = open_endpoint(url, "--connect")
                endpoints.append(ep)
                self.router.add(ep)
        except Exception:
            self.router.close()
            raise
        return endpoints

    def _make_services(self) -> None:
        mav, send, config = self.router.mav, self.router.send, self._config
        self.outbox = Outbox(self.stats)
        self.router.add(self.outbox.wake)
        self.latch = SystemLatch(config)
        self.status_texts = StatusTexts(mav, send)
        self.heartbeat = HeartbeatService(mav, send, config, self.stats, self.outbox.wake.poke)
        self.rates = TelemetryRates(mav, send, config, self.stats, self._log, self.status_texts.send_now)
        self.command_service = CompanionCommands(mav, send, self.mod.MAVLINK_MSG_ID_SM2P_ADVICE,
                                                 self.heartbeat.beat, self.stats)
        self.commands = self.command_service.server
        self.system_status = SystemStatus(mav, send, config, self.stats)
        self.refusals = RefusalWarnings(self.router, self.status_texts.send_now, self._log)
        self.mission = MissionDesk(mav, send, self._log)
        # The parameter protocol (params.py): answered in this thread, applied by the decision loop.
        self.params = ParamServer(mav, send, self.status_texts.send_now, log=self._log)

    # -- the services' state, as the rest of the companion reads it ---------------------------------
    @property
    def config(self) -> LinkConfig:
        return self._config

    @config.setter
    def config(self, config: LinkConfig) -> None:
        """A new configuration (the copilot lengthens stall_s to its planning budget): every service
        reads it from now on."""
        self._config = config
        for service in (self.latch, self.heartbeat, self.rates, self.system_status):
            service.config = config

    @property
    def health(self) -> Health:
        return self.heartbeat.health

    @property
    def autopilot(self) -> tuple[int, int] | None:
        return self.latch.autopilot

    @property
    def latched(self) -> bool:
        return self.latch.latched

    @property
    def interval_results(self) -> dict[int, int | None]:
        """MAV_RESULT per requested message (None: no answer yet, -1: no answer after the retries)."""
        return self.rates.results

    @property
    def inbox(self):
        return self.mission.inbox

    @property
    def verbosity(self) -> int:
        return self.status_texts.verbosity

    @verbosity.setter
    def verbosity(self, severity: int) -> None:
        self.status_texts.verbosity = severity

    @property
    def last_advice(self):
        return self.command_service.last_advice

    @last_advice.setter
    def last_advice(self, msg) -> None:
        self.command_service.last_advice = msg

    # -- lifecycle ----------------------------------------------------------------------------
    def set_world(self, world) -> None:
        """The mission map is loaded: uploads can be validated from now on."""
        self.mission.set_world(world, self.config.timing)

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

    # -- what the decision loop calls -----------------------------------------------------------
    def post(self, msg) -> None:
        """Send a message now (from any thread): queued, and the link thread woken."""
        if msg.get_type() == "SM2P_ADVICE":
            self.last_advice = msg
        self.outbox.put(msg)

    def statustext(self, severity: int, text: str) -> None:
        """A STATUSTEXT (chunked when longer than 50 characters), unless SM2P_VERBOSE filters it out."""
        for msg in self._statustexts(severity, text):
            self.post(msg)

    def _statustexts(self, severity: int, text: str) -> list:
        return self.status_texts.encode(severity, text)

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
        self.mission.poll()
        now = time.monotonic()
        if self.latched:
            self.heartbeat.poll(now)              # the heartbeat when due, then the boot text
            self.system_status.poll(now)
            self.refusals.poll(now)
            self.rates.poll(now, self.autopilot)  # asked again if silent, then the request due
        self._drain_outgoing()
        if self.tlog is not None:
            self.tlog.maybe_flush()

    def _drain_outgoing(self) -> None:
        self.outbox.drain(self.router.send, lambda: self.latched)

    def _latch(self, msg) -> bool:
        """The first autopilot heartbeat fixes the vehicle's system id."""
        if not self.latch.offer(msg):
            return False
        sysid, compid = self.autopilot
        self.rates.on_latch()
        self.router.system = sysid
        self.router.mav.srcSystem = sysid
        self._log("latched", {"system": sysid, "autopilot_component": compid})
        return True

    def _handle(self, msg) -> None:
        """Route one received message to the service whose protocol it is (the first that takes it)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT" and self.autopilot is None:
            self._latch(msg)
        if self.autopilot is None:
            return
        system = self.autopilot[0]
        if self.latch.is_autopilot(msg):
            self.rates.heard(kind)
        if kind == "COMMAND_ACK" and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            self.rates.on_ack(msg, system)
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT") and msg.target_system == system \
                and msg.target_component == COMPANION_COMPONENT:
            self.command_service.handle(msg)
            return
        if kind.startswith("PARAM_") and getattr(msg, "target_system", -1) == system \
                and msg.target_component in (0, COMPANION_COMPONENT) and self.params.handle(msg):
            return
        if kind == "SM2P_CLOUD_CEILING":
            self.mission.on_ceiling(msg)
            return
        if self.mission.handle(msg):
            return
        if msg.get_srcSystem() == system and kind in TELEMETRY:
            self.incoming.put(msg)
