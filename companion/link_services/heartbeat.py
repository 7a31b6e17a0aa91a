"""The companion's HEARTBEAT (component 191, type ONBOARD_CONTROLLER, autopilot INVALID) every
`config.heartbeat_s`, and what its system_status says of the decision loop: BOOT while the companion
prepares, ACTIVE while the loop makes progress, CRITICAL when it has stalled for `config.stall_s` or
reported a fault (each reported fault makes one heartbeat CRITICAL at least, at once). While booting,
a STATUSTEXT NOTICE names the stage (again every 10 s), then says the companion is ready."""
from __future__ import annotations

import time
from typing import Any, Callable

from companion.mavlink.enums import (MAV_AUTOPILOT_INVALID, MAV_SEVERITY_NOTICE, MAV_STATE_ACTIVE, MAV_STATE_BOOT,
                                     MAV_STATE_CRITICAL, MAV_TYPE_ONBOARD_CONTROLLER)

BOOT_TEXT_EVERY_S = 10.0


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


class HeartbeatService:
    """Sends the heartbeat and the boot texts through `send`; counts "heartbeats" in `stats`. `wake`
    wakes the link thread (a fault's heartbeat leaves at once)."""

    def __init__(self, mav: Any, send: Callable[[Any], Any], config, stats: dict, wake: Callable[[], None]) -> None:
        self.mav = mav
        self.send = send
        self.config = config              # a LinkConfig: heartbeat_s, stall_s
        self.stats = stats
        self.wake = wake
        self.health = Health()
        self.health.on_fault = self.beat_now
        self.faults_announced = 0         # Health.faults_reported as of the last heartbeat
        self.next_beat = 0.0
        self.boot_said: str | None = None  # the boot stage last announced by STATUSTEXT
        self.next_boot_text = 0.0

    def poll(self, now: float) -> None:
        """The link thread, once latched: the heartbeat when it is due, then the boot text."""
        if now >= self.next_beat:
            self.beat()
            self.next_beat = now + self.config.heartbeat_s
        self.announce_boot(now)

    def beat_now(self) -> None:
        """From any thread: the next iteration of the link thread sends a heartbeat."""
        self.next_beat = 0.0
        self.wake()

    def system_status(self) -> int:
        """The MAV_STATE the heartbeat sends now (a newly reported fault counts as announced by it)."""
        h = self.health
        booting = h.booting is not None
        stalled = not booting and time.monotonic() - h.last_tick > self.config.stall_s
        reported = h.faults_reported
        unannounced = reported != self.faults_announced
        self.faults_announced = reported
        return (MAV_STATE_CRITICAL if (h.fault or unannounced or stalled) else
                MAV_STATE_BOOT if booting else MAV_STATE_ACTIVE)

    def beat(self) -> None:
        """One HEARTBEAT, now."""
        status = self.system_status()
        self.send(self.mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, status))
        self.stats["heartbeats"] += 1

    def announce_boot(self, now: float) -> None:
        """STATUSTEXT: what the companion is preparing (again every 10 s), then that it is ready."""
        stage = self.health.booting
        if stage == self.boot_said and (stage is None or now < self.next_boot_text):
            return
        if stage is None:
            text = "SM2P: ready to advise"
        else:
            text = f"SM2P: preparing: {stage}"
            self.next_boot_text = now + BOOT_TEXT_EVERY_S
        if stage is not None or self.boot_said is not None:
            self.send(self.mav.statustext_encode(MAV_SEVERITY_NOTICE, text[:50].encode("ascii", "replace")))
        self.boot_said = stage
