"""The command client that asks the autopilot for the telemetry the companion needs: one
MAV_CMD_SET_MESSAGE_INTERVAL per message of `config.intervals_us`, one in flight at a time (a
COMMAND_ACK does not name the message), re-sent every `config.command_retry_s` until a COMMAND_ACK
answers, given up (-1) after `config.command_retries` retries. A rebooted autopilot has forgotten the
rates it was asked for (ArduPilot and PX4 do not keep them): all are asked again, with a STATUSTEXT
WARNING, when its heartbeat comes back after `config.rerequest_s` without one, or it heartbeats but no
GLOBAL_POSITION_INT has come for `config.rerequest_s`."""
from __future__ import annotations

import time
from typing import Any, Callable

from companion.mavlink.enums import MAV_CMD_SET_MESSAGE_INTERVAL, MAV_SEVERITY_WARNING

HEARTBEAT_FRESH_S = 2.0     # the autopilot heartbeats: its last heartbeat came this recently


class TelemetryRates:
    """Counts "telemetry_rerequests" in `stats`; `log(event, data)` records what it gave up and asked
    again; `statustext(severity, text)` sends from the link thread."""

    def __init__(self, mav: Any, send: Callable[[Any], Any], config, stats: dict,
                 log: Callable[[str, dict], None], statustext: Callable[[int, str], None]) -> None:
        self.mav = mav
        self.send = send
        self.config = config              # a LinkConfig: intervals_us, command_retry_s, command_retries, rerequest_s
        self.stats = stats
        self.log = log
        self.statustext = statustext
        # MAV_RESULT per requested message (None: not answered yet, -1: no answer after the retries).
        self.results: dict[int, int | None] = self._unanswered()
        self.in_flight: int | None = None     # the message of the SET_MESSAGE_INTERVAL awaiting its ACK
        self.tries = 0
        self.next_try = 0.0
        self.last_position = time.monotonic()     # the autopilot's last GLOBAL_POSITION_INT
        self.last_autopilot_beat = 0.0
        self.autopilot_back: float | None = None  # the autopilot heartbeats again after this long a silence

    def _unanswered(self) -> dict[int, int | None]:
        return {mid: None for mid in self.config.intervals_us}

    # -- what the link thread hears ---------------------------------------------------------------
    def on_latch(self) -> None:
        """The telemetry is asked for from now: silence counts from here."""
        self.last_position = time.monotonic()

    def heard(self, kind: str) -> None:
        """A message of type `kind` from the autopilot itself."""
        if kind == "GLOBAL_POSITION_INT":
            self.last_position = time.monotonic()
        elif kind == "HEARTBEAT":
            now = time.monotonic()
            if self.last_autopilot_beat and now - self.last_autopilot_beat >= self.config.rerequest_s:
                self.autopilot_back = now - self.last_autopilot_beat   # rebooted, or the link was lost
            self.last_autopilot_beat = now

    def on_ack(self, msg, system: int) -> None:
        """A COMMAND_ACK of MAV_CMD_SET_MESSAGE_INTERVAL: the autopilot's answers the one in flight."""
        if self.in_flight is not None and msg.get_srcSystem() == system:
            self.results[self.in_flight] = int(msg.result)
            self.in_flight = None
            self.next_try = 0.0     # the next request right away

    # -- what the link thread does ----------------------------------------------------------------
    def poll(self, now: float, target: tuple[int, int]) -> None:
        """Once latched onto `target` (system, component): ask again if it fell silent, then send the
        request due."""
        self.ask_again_if_silent(now)
        if now >= self.next_try:
            self.request(target)
            self.next_try = now + self.config.command_retry_s

    def ask_again_if_silent(self, now: float) -> None:
        """The autopilot heartbeats but sends no position: ask for the telemetry again (once every
        `rerequest_s` at most, and only once the previous requests were answered or given up)."""
        silent = now - self.last_position
        back, self.autopilot_back = self.autopilot_back, None
        if back is None and (silent < self.config.rerequest_s or now - self.last_autopilot_beat > HEARTBEAT_FRESH_S
                             or self.in_flight is not None):
            return
        self.in_flight = None
        self.results = self._unanswered()
        self.next_try = 0.0
        self.last_position = now              # the next request in rerequest_s at the earliest
        self.stats["telemetry_rerequests"] = self.stats.get("telemetry_rerequests", 0) + 1
        self.log("telemetry_rerequested", {"silent_s": round(silent, 1), "autopilot_back": back is not None})
        what = f"autopilot back after {back:.0f} s" if back is not None else f"no position for {silent:.0f} s"
        self.statustext(MAV_SEVERITY_WARNING, f"SM2P: {what}: asking for telemetry again")

    def request(self, target: tuple[int, int]) -> None:
        """(Re-)send the one SET_MESSAGE_INTERVAL in flight, or start the next one."""
        if self.in_flight is not None and self.tries > self.config.command_retries:
            self.results[self.in_flight] = -1
            self.log("command_unanswered", {"command": MAV_CMD_SET_MESSAGE_INTERVAL, "message": self.in_flight})
            self.in_flight = None
        if self.in_flight is None:
            waiting = [mid for mid, r in self.results.items() if r is None]
            if not waiting:
                return
            self.in_flight, self.tries = waiting[0], 0
        mid = self.in_flight
        sysid, compid = target
        self.send(self.mav.command_long_encode(sysid, compid, MAV_CMD_SET_MESSAGE_INTERVAL, self.tries, mid,
                                               self.config.intervals_us[mid], 0, 0, 0, 0, 0))
        self.tries += 1
