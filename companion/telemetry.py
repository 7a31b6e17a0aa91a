"""The aircraft's telemetry as the planner's observations (the companion's side of SPEC section 7).

One observation per 5 s decision epoch: step k is time_boot_ms // 5000 of the autopilot's
GLOBAL_POSITION_INT; its lat/lon (degE7) go to the mission map's local frame, alt (mm MSL) and hdg
(cdeg) complete eq. 3's [north, east, altitude, heading]. The autopilot repeats the step's sample
(1 Hz, and keep-alives in lockstep): only the first sample of a new step is an observation.

Everything is validated as it arrives, because a MAVLink stream is user input: a sample with an
unknown heading (UINT16_MAX), a position outside the map, a non-finite value, an altitude no helicopter
flies at or a time going back is rejected, counted and named in the reason; it never reaches the belief.
So is a fix farther from the last accepted one than the aircraft can fly in the time between (v_max
for every step, plus a margin for the sensor's noise): a teleported fix. Only when JUMP_CONFIRM such
fixes in a row agree with each other is the aircraft taken to be there (`relocated`: the belief then
restarts at it) -- a glitch of a step or two used to drag the belief kilometres away for many steps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.mavlink.enums import MAV_LANDED_STATE_ON_GROUND

MS_PER_STEP = 5000
REBOOT_BACKWARDS_MS = 10_000     # time_boot_ms this far back is a new boot of the autopilot, not a stale packet
UNKNOWN_HDG = 65535
# MSL altitudes a helicopter can report (the Dead Sea shore to above any EMS helicopter's service
# ceiling): outside them a fix is a sensor fault. An absurd altitude accepted used to drag the belief.
ALT_MIN_M, ALT_MAX_M = -500.0, 9000.0
JUMP_MARGIN_M = 150.0     # beyond v_max x the time: 10 m sensor noise on both fixes, with room
JUMP_CONFIRM = 3          # consecutive far fixes that agree with each other: the aircraft is there


@dataclass(frozen=True)
class Observation:
    step: int
    time_boot_ms: int
    vector: np.ndarray          # [north, east, altitude MSL, heading rad] (eq. 3)
    ground_speed_mps: float     # from vx/vy (cm/s), for the first belief only
    lat: float
    lon: float
    outside_map: bool = False   # beyond the mission map: no terrain to plan over (the advice turns back)
    relocated: bool = False     # far from the last fix, confirmed by the fixes since: the belief restarts


@dataclass
class TelemetryState:
    """What the companion knows of the aircraft besides the observations."""

    landed_state: int = 0               # MAV_LANDED_STATE of the latest EXTENDED_SYS_STATE (0: unknown)
    landed_state_ms: int = -1           # time_boot_ms of the GLOBAL_POSITION_INT it arrived after
    fuel_pct: int | None = None         # SYS_STATUS battery_remaining (the SITL: fuel in % of full)
    system_status: int | None = None    # the autopilot HEARTBEAT's MAV_STATE
    rejected: dict[str, int] = field(default_factory=dict)


class StepObserver:
    """Turns GLOBAL_POSITION_INT samples into one `Observation` per step."""

    def __init__(self, frame, bounds, max_step_m: float = 300.0) -> None:
        self.frame = frame
        self.bounds = bounds
        self.max_step_m = max_step_m     # the farthest the aircraft flies in one step (v_max x 5 s)
        self._accepted: tuple | None = None   # (step, north, east) of the last fix accepted
        self._jumps: list[tuple] = []          # far fixes since then
        self.last_step = -1
        self.last_ms = -1
        self.state = TelemetryState()
        self.last_reason = ""
        self.rebooted = False            # set when a new boot was seen; the caller clears it
        self._landed_state_seen = False  # an EXTENDED_SYS_STATE has arrived (kept over a reboot)

    def _reject(self, why: str) -> None:
        self.state.rejected[why] = self.state.rejected.get(why, 0) + 1
        self.last_reason = why

    def on_global_position(self, msg) -> Observation | None:
        """The observation of a new step, or None (a repeat of the current step, or rejected)."""
        ms = int(msg.time_boot_ms)
        step = ms // MS_PER_STEP
        if step == self.last_step:
            return None
        if ms < self.last_ms - REBOOT_BACKWARDS_MS:
            # The autopilot booted again (a new flight): start over from this sample.
            self.rebooted = True
            self.last_step, self.last_ms = -1, -1
            self._accepted, self._jumps = None, []
            self.state.landed_state, self.state.landed_state_ms = 0, -1
        elif ms < self.last_ms:
            # A stale or reordered packet: never step the belief backwards.
            self._reject("GLOBAL_POSITION_INT time_boot_ms went back")
            return None
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        alt = msg.alt * 1e-3
        if msg.hdg == UNKNOWN_HDG or not 0 <= msg.hdg < 36000:
            self._reject("GLOBAL_POSITION_INT hdg unknown")
            return None
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
            self._reject("GLOBAL_POSITION_INT lat/lon out of range")
            return None
        if not ALT_MIN_M <= alt <= ALT_MAX_M:
            self._reject("GLOBAL_POSITION_INT altitude implausible")
            return None
        outside = not bool(self.bounds.contains(lat, lon))
        if outside:
            # Still an observation (the frame extends beyond the map), but none the planners can use.
            self._reject("GLOBAL_POSITION_INT outside the mission map")
        n, e = self.frame.to_local(lat, lon)
        hdg = math.radians(msg.hdg / 100.0)
        hdg = (hdg + math.pi) % (2.0 * math.pi) - math.pi
        self.last_step, self.last_ms = step, ms        # this step is decided, whatever the gate says
        verdict = self._gate((step, float(n), float(e)))
        if verdict == "jump":
            self._reject("GLOBAL_POSITION_INT jump implausible")
            return None
        return Observation(step, ms, np.array([float(n), float(e), alt, hdg]),
                           math.hypot(msg.vx, msg.vy) / 100.0, lat, lon, outside, relocated=verdict == "relocated")

    def _plausible(self, a: tuple, b: tuple) -> bool:
        steps = max(b[0] - a[0], 1)
        return math.hypot(b[1] - a[1], b[2] - a[2]) <= steps * self.max_step_m + JUMP_MARGIN_M

    def _gate(self, fix: tuple) -> str:
        """'ok', 'jump' (rejected) or 'relocated' (JUMP_CONFIRM far fixes in a row that agree)."""
        if self._accepted is None or self._plausible(self._accepted, fix):
            self._accepted, self._jumps = fix, []
            return "ok"
        self._jumps.append(fix)
        recent = self._jumps[-JUMP_CONFIRM:]
        if len(recent) == JUMP_CONFIRM and all(self._plausible(a, b) for a, b in zip(recent, recent[1:])):
            self._accepted, self._jumps = fix, []
            return "relocated"
        return "jump"

    @property
    def reports_landed_state(self) -> bool:
        """The autopilot has sent a landed state (EXTENDED_SYS_STATE) at least once."""
        return self._landed_state_seen

    def on_extended_sys_state(self, msg) -> None:
        self._landed_state_seen = True
        self.state.landed_state = int(msg.landed_state)
        self.state.landed_state_ms = self.last_ms

    def on_sys_status(self, msg) -> None:
        if 0 <= msg.battery_remaining <= 100:
            self.state.fuel_pct = int(msg.battery_remaining)

    def on_ground_at(self, step: int) -> bool | None:
        """The autopilot's landed state reported during `step` (None when it reported none then)."""
        if self.state.landed_state == 0 or self.state.landed_state_ms // MS_PER_STEP != step:
            return None
        return self.state.landed_state == MAV_LANDED_STATE_ON_GROUND
