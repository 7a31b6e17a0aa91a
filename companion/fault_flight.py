"""The vehicle of `sm2p bench faults`: the scripted autopilot (scripted_autopilot.py) flying eq. 2 with
whatever the companion advises, on its own clock, as a foreign autopilot would.

- Its own clock: `time_boot_ms` started long before the companion (`boot_offset_s`), paced `speedup`
  times faster than the wall; step k is time_boot_ms // 5000, as for the SITL.
- The truth: the scenario's start state, one eq. 2 step (control noise from its own seed) per 5 s with
  the last advice received for the step that ends (none: the last action kept); LAND puts it on the
  ground when low and slow (it reports ON_GROUND until a CLIMB); the terrain is a floor 20 m below which
  it is held (the bench judges the companion, not the flight).
- Telemetry as a real autopilot streams it: only what SET_MESSAGE_INTERVAL asked for since its boot, at
  the asked interval of its own clock (GLOBAL_POSITION_INT samples of step k show the eq. 3 observation
  drawn once at the start of step k); a reboot forgets the intervals, as ArduPilot and PX4 do.
- No SM2P_PILOT_REPORT, system id 42 (not the SITL's 1).
Everything it sends and receives that the bench measures is recorded with its wall time (`Record`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from companion.scripted_autopilot import ScriptedAutopilot
from scenarios.helicopter import ALT, EAST, NORTH, SPEED, YAW, Action
from companion.mavlink.enums import MAV_CMD_SET_MESSAGE_INTERVAL

MS_PER_STEP = 5000
GPI, ATTITUDE, SYS_STATUS, EXT_SYS_STATE = 33, 30, 1, 245
LANDED_ON_GROUND, LANDED_IN_AIR = 1, 2
FLOOR_M = 20.0


@dataclass
class Record:
    """What the bench measures, with wall times (time.time())."""

    step_start: dict = field(default_factory=dict)    # (boot, step) -> wall time the step began
    quiet: set = field(default_factory=set)           # (boot, step) of steps in which the vehicle was silent a while
    obs_sent: dict = field(default_factory=dict)      # (boot, step) -> wall time of the step's first GPI
    obs_usable: dict = field(default_factory=dict)    # (boot, step) -> the first GPI was a sound fix
    truth: dict = field(default_factory=dict)         # (boot, step) -> (north, east, alt) at the step's start
    advice: dict = field(default_factory=dict)        # (boot, step) -> (arrival wall time, SM2P_ADVICE)
    beats: list = field(default_factory=list)         # (arrival, system_status) of the companion's heartbeats
    texts: list = field(default_factory=list)         # (arrival, severity, text)
    acks: list = field(default_factory=list)          # (arrival, MISSION_ACK type, result)
    frame: object = None                              # the map's frame (lat/lon <-> north/east)


class BenchVehicle:
    def __init__(self, port: int, world, system: int = 42, speedup: float = 5.0, seed: int = 0,
                 signing_key: bytes | None = None, boot_offset_s: float = 600.0) -> None:
        self.ap = ScriptedAutopilot(port, world, system=system, signing_key=signing_key)
        self.world = world
        self.speedup = speedup
        self.rng = np.random.default_rng([seed, 42])
        self.record = Record(frame=world.frame)
        self.state = np.array(world.start_state, dtype=np.float64)
        self.action = int(Action.HOLD)
        self.on_ground = False
        self.boot = 0
        self.silent = False                 # a fault: nothing at all is sent (the radio is down)
        self.fix_fault = None               # a fault: rewrites the fields of a step's GLOBAL_POSITION_INT
        self.uploads: list = []             # PlanUploaders in progress (fed what arrives)
        self._chunks: dict = {}             # STATUSTEXT id -> chunks received so far
        self.floor_holds = 0
        self.steps_flown = 0                # step boundaries passed since go() (across reboots)
        self.streaming = False              # go(): the clock runs and telemetry streams from now on
        self._offset_s = boot_offset_s
        self._start(boot_offset_s)

    def go(self) -> None:
        """In radio range from now on: the clock starts at its boot offset and telemetry streams."""
        self.streaming = True
        self._start(self._offset_s, keep_intervals=True)

    # ----- the clock ----------------------------------------------------------------------------
    def _start(self, offset_s: float, keep_intervals: bool = False) -> None:
        self._t0 = time.monotonic() - offset_s / self.speedup
        if not keep_intervals:
            self.intervals_ms: dict[int, float] = {}    # what was asked since this boot (own clock)
        self._next_send: dict[int, float] = {}
        self.step = self.time_ms() // MS_PER_STEP
        self.record.step_start[(self.boot, self.step)] = time.time()
        self._obs = self._observe()
        self._next_beat = 0.0

    def time_ms(self) -> int:
        return int((time.monotonic() - self._t0) * self.speedup * 1000.0)

    def reboot(self) -> None:
        """The autopilot boots again: its clock from zero, the stream rates forgotten."""
        self.boot += 1
        self._start(0.0)

    # ----- one pass of the bench loop -----------------------------------------------------------
    def tick(self) -> None:
        self.ap.answer_commands = not self.silent
        for m in self.ap.poll():
            self._on_message(m)
        now_ms = self.time_ms()
        while self.streaming and now_ms // MS_PER_STEP > self.step:
            self._advance()                 # the truth flies on, silent or not
        if self.silent:
            if self.streaming:
                self.record.quiet.add((self.boot, self.step))
            return
        if time.monotonic() >= self._next_beat:
            self.ap.heartbeat()
            self._next_beat = time.monotonic() + 1.0
        for up in self.uploads:
            up.poll()
        if not self.streaming:
            return
        for mid, interval in self.intervals_ms.items():
            if now_ms >= self._next_send.get(mid, 0.0):
                self._send(mid, now_ms)
                self._next_send[mid] = now_ms + interval
        self.ap.wire.release()

    def _on_message(self, m) -> None:
        kind, t = m.get_type(), time.time()
        if kind == "COMMAND_LONG" and m.command == MAV_CMD_SET_MESSAGE_INTERVAL and not self.silent:
            if m.param2 > 0:
                self.intervals_ms[int(m.param1)] = m.param2 / 1000.0
        elif kind == "SM2P_ADVICE":
            self.record.advice.setdefault((self.boot, int(m.step)), (t, m))
        elif kind == "HEARTBEAT" and m.get_srcComponent() == 191:
            self.record.beats.append((t, int(m.system_status)))
        elif kind == "STATUSTEXT":
            self._text(t, m)
        elif kind == "MISSION_ACK":
            self.record.acks.append((t, int(m.mission_type), int(m.type)))
        for up in self.uploads:
            up.handle(m)

    def _text(self, t: float, m) -> None:
        """A STATUSTEXT, its MAVLink 2 chunks joined (recorded when the last, shorter one arrives)."""
        if not m.id:
            self.record.texts.append((t, int(m.severity), m.text))
            return
        chunks = self._chunks.setdefault(int(m.id), {})
        chunks[int(m.chunk_seq)] = m.text
        if len(m.text) < 50:
            self.record.texts.append((t, int(m.severity), "".join(chunks[k] for k in sorted(chunks))))
            del self._chunks[int(m.id)]

    # ----- the truth --------------------------------------------------------------------------
    def _advance(self) -> None:
        """Step `self.step` ends: fly its advice (or the last action), start the next step."""
        got = self.record.advice.get((self.boot, self.step))
        if got is not None:
            self.action = int(got[1].suggested_action)
        model = self.world.model
        if self.action == int(Action.LAND):
            agl = self.state[ALT] - float(self.world.terrain.surface(self.state[NORTH], self.state[EAST]))
            if agl <= 75.0 and self.state[SPEED] < 10.0:
                self.on_ground = True
                self.state[ALT] -= agl
                self.state[SPEED] = 0.0
        elif not self.on_ground or self.action == int(Action.CLIMB):
            self.on_ground = False
            self.state = model.step(self.state[None, :], self.action, self.rng)[0]
        ground = max(float(self.world.terrain.surface(self.state[NORTH], self.state[EAST])), 0.0)
        if not self.on_ground and self.state[ALT] < ground + FLOOR_M:
            self.state[ALT] = ground + FLOOR_M
            self.floor_holds += 1
        self.step += 1
        self.steps_flown += 1
        self.record.step_start[(self.boot, self.step)] = time.time()
        self._obs = self._observe()
        self._next_send[GPI] = 0.0          # the new step's first sample at once
        self._next_send[EXT_SYS_STATE] = 0.0

    def _observe(self) -> np.ndarray:
        self.record.truth[(self.boot, self.step)] = (float(self.state[NORTH]), float(self.state[EAST]),
                                                     float(self.state[ALT]))
        return self.world.model.observe(self.state[None, :], self.rng)[0]

    # ----- telemetry ----------------------------------------------------------------------------
    def gpi_fields(self, now_ms: int) -> dict:
        """GLOBAL_POSITION_INT of the step's observation (a fault may rewrite them)."""
        n, e, alt, yaw = (float(x) for x in self._obs)
        lat, lon = self.world.frame.to_geodetic(n, e)
        v = float(self.state[SPEED])
        ground = max(float(self.world.terrain.surface(n, e)), 0.0)
        return {"time_boot_ms": now_ms, "lat": int(round(float(lat) * 1e7)), "lon": int(round(float(lon) * 1e7)),
                "alt": int(alt * 1000), "relative_alt": int((alt - ground) * 1000),
                "vx": int(100 * v * math.cos(yaw)), "vy": int(100 * v * math.sin(yaw)), "vz": 0,
                "hdg": int(round(math.degrees(yaw) * 100)) % 36000}

    def _send(self, mid: int, now_ms: int) -> None:
        mav = self.ap.mav
        if mid == GPI:
            fields = self.gpi_fields(now_ms)
            key = (self.boot, self.step)
            sound = True
            if self.fix_fault is not None:
                fields, sound = self.fix_fault(self, fields)
            if key not in self.record.obs_sent:
                self.record.obs_sent[key] = time.time()
                self.record.obs_usable[key] = sound
            mav.global_position_int_send(*(fields[k] for k in ("time_boot_ms", "lat", "lon", "alt", "relative_alt",
                                                               "vx", "vy", "vz", "hdg")))
        elif mid == ATTITUDE:
            mav.attitude_send(now_ms, 0.0, 0.0, float(self._obs[3]), 0.0, 0.0, 0.0)
        elif mid == EXT_SYS_STATE:
            mav.extended_sys_state_send(0, LANDED_ON_GROUND if self.on_ground else LANDED_IN_AIR)
        elif mid == SYS_STATUS:
            fuel = float(self.state[6]) / float(self.world.scenario.fuel.full_kg)
            mav.sys_status_send(0, 0, 0, 500, 12000, -1, int(max(0.0, min(1.0, fuel)) * 100), 0, 0, 0, 0, 0, 0)

    def close(self) -> None:
        self.ap.close()
