"""What the SITL autopilot says about the aircraft, and how often (in simulated time).

Which state a sample shows: the model advances in 5 s steps, and every sample sent during step k
(simulated time [5k, 5k + 5) s; time_boot_ms is the sample's own time) shows the eq. 3 observation o_k
of the state at the start of the step, drawn once per step. Re-drawing the noise per sample would let
a companion average several fixes and beat the paper's sensor model; interpolating would show a
motion the model does not have (eq. 2 holds heading and speed over the step). So:
- GLOBAL_POSITION_INT / GPS_RAW_INT lat, lon, alt and ATTITUDE yaw, GLOBAL_POSITION_INT hdg: o_k;
- velocities (vx, vy, vz, GPS vel/cog) and yawspeed: (o_k - o_{k-1}) / 5 s, what a receiver
  differencing its fixes would see -- they add no information beyond the observations (0 at step 0);
- roll and pitch: 0 (the model has no attitude dynamics);
- SYS_STATUS battery_remaining: fuel on board in % of the full tank (a helicopter's energy);
- EXTENDED_SYS_STATE landed_state: ON_GROUND while the aircraft sits on a landing zone, else IN_AIR;
- HOME_POSITION: the start point at the ground (terrain surface) below it; relative_alt is above it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from companion.mavlink.enums import MAV_AUTOPILOT_GENERIC, MAV_STATE_ACTIVE, MAV_STATE_STANDBY, MAV_TYPE_HELICOPTER
from scenarios.helicopter import FUEL

# message ids
HEARTBEAT = 0
SYS_STATUS = 1
SYSTEM_TIME = 2
GPS_RAW_INT = 24
ATTITUDE = 30
GLOBAL_POSITION_INT = 33
AUTOPILOT_VERSION = 148
HOME_POSITION = 242
MESSAGE_INTERVAL = 244
EXTENDED_SYS_STATE = 245

# Default intervals, simulated microseconds.
# Default intervals, simulated microseconds. HEARTBEAT, position and attitude at 1 Hz as ground
# stations expect; the rest once per step, since their content changes only once per step.
DEFAULT_INTERVALS_US = {
    HEARTBEAT: 1_000_000,
    GLOBAL_POSITION_INT: 1_000_000,
    ATTITUDE: 1_000_000,
    SYS_STATUS: 5_000_000,
    GPS_RAW_INT: 5_000_000,
    SYSTEM_TIME: 5_000_000,
    EXTENDED_SYS_STATE: 5_000_000,
    HOME_POSITION: 10_000_000,
}
MIN_INTERVAL_US = 10_000          # 100 Hz of simulated time at most
STREAM_NAMES = {HEARTBEAT: "HEARTBEAT", SYS_STATUS: "SYS_STATUS", SYSTEM_TIME: "SYSTEM_TIME",
                GPS_RAW_INT: "GPS_RAW_INT", ATTITUDE: "ATTITUDE", GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
                EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE", HOME_POSITION: "HOME_POSITION"}

SENSORS = (1 | 2 | 4 | 8 | 32 | 0x200000)   # gyro, accel, mag, absolute pressure, GPS, AHRS
CAPABILITIES = 4 | 8 | 8192 | 65536         # MISSION_INT, COMMAND_INT, MAVLINK2, MISSION_FENCE
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255   # 0.1.0 official

MODE_FLAGS = 1 | 64            # custom mode enabled, manual input enabled (a human flies)
ARMED = 128


class Streams:
    """Per-message intervals (simulated us) and next due times; SET_MESSAGE_INTERVAL edits them."""

    def __init__(self, overrides: dict[int, int] | None = None):
        self.intervals: dict[int, int | None] = dict(DEFAULT_INTERVALS_US)
        for mid, us in (overrides or {}).items():
            if mid not in DEFAULT_INTERVALS_US:
                raise KeyError(mid)
            self.intervals[mid] = None if us is None or us < 0 else max(int(us), MIN_INTERVAL_US)
        self.next_due: dict[int, int] = {m: 0 for m, us in self.intervals.items() if us}

    def set(self, msg_id: int, interval_us: int, now_us: int) -> None:
        """-1 disables, 0 restores the default, > 0 sets (clamped to the 100 Hz floor)."""
        if interval_us == -1:
            self.intervals[msg_id] = None
            self.next_due.pop(msg_id, None)
            return
        us = DEFAULT_INTERVALS_US[msg_id] if interval_us == 0 else max(int(interval_us), MIN_INTERVAL_US)
        self.intervals[msg_id] = us
        self.next_due[msg_id] = now_us  # the first sample at once, then every interval

    def interval(self, msg_id: int) -> int:
        """For MESSAGE_INTERVAL: us, or -1 when disabled."""
        us = self.intervals.get(msg_id)
        return -1 if us is None else us

    def due(self, until_us: int, inclusive: bool) -> list[tuple[int, int]]:
        """(time, msg_id) of every sample due before (or at) `until_us`, in time order; advances."""
        out = []
        for mid, t in self.next_due.items():
            us = self.intervals[mid]
            while t < until_us or (inclusive and t == until_us):
                out.append((t, mid))
                t += us
            self.next_due[mid] = t
        out.sort()
        return out


@dataclass
class Snapshot:
    """The per-step quantities every sample of step k repeats (computed once per step)."""

    lat_e7: int
    lon_e7: int
    alt_mm: int
    rel_alt_mm: int
    vx: int
    vy: int
    vz: int
    hdg_cdeg: int
    yaw: float
    yawspeed: float
    ground_speed_cms: int
    cog_cdeg: int
    fuel_pct: int
    on_ground: bool


def _i16(x: float) -> int:
    return int(max(-32767, min(32767, round(x))))


def snapshot(aircraft, home_alt_m: float) -> Snapshot:
    o = aircraft.observation
    lat, lon = aircraft.world.frame.to_geodetic(o[0], o[1])
    dt = aircraft.world.model.vehicle.dt_s
    prev = aircraft.previous_observation
    if prev is None:
        vn = ve = vu = yawspeed = 0.0
    else:
        vn, ve, vu = (o[0] - prev[0]) / dt, (o[1] - prev[1]) / dt, (o[2] - prev[2]) / dt
        d = o[3] - prev[3]
        yawspeed = (d + math.pi) % (2 * math.pi) - math.pi
        yawspeed /= dt
    gs = math.hypot(vn, ve)
    full = aircraft.world.scenario.fuel.full_kg
    return Snapshot(
        lat_e7=int(round(float(lat) * 1e7)), lon_e7=int(round(float(lon) * 1e7)),
        alt_mm=int(round(o[2] * 1000.0)), rel_alt_mm=int(round((o[2] - home_alt_m) * 1000.0)),
        vx=_i16(vn * 100), vy=_i16(ve * 100), vz=_i16(-vu * 100),
        hdg_cdeg=int(round(math.degrees(o[3]) * 100.0)) % 36000, yaw=float(o[3]), yawspeed=float(yawspeed),
        ground_speed_cms=int(round(gs * 100)),
        cog_cdeg=int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000 if gs > 0.5 else 65535,
        fuel_pct=int(max(0, min(100, round(100.0 * float(aircraft.state[FUEL]) / full)))),
        on_ground=aircraft.on_ground)


class TelemetryEncoder:
    """Builds the autopilot's messages for a sample time from a Snapshot.

    The streamed types are packed by FastPacker straight from their fields (`frame`); `message` gives
    the pymavlink object of any type (one-shot requests, types with array fields)."""

    FAST = (HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT, ATTITUDE, GLOBAL_POSITION_INT, EXTENDED_SYS_STATE)

    def __init__(self, mav, epoch_unix_us: int, home: tuple[float, float, float], mav_module=None):
        from companion.mavlink.fastpack import FastPacker

        self.mav = mav
        self.epoch_unix_us = epoch_unix_us
        self.home_lat_e7 = int(round(home[0] * 1e7))
        self.home_lon_e7 = int(round(home[1] * 1e7))
        self.home_alt_m = float(home[2])
        self.system_status = MAV_STATE_ACTIVE
        self.armed = True
        self.errors_comm = 0
        self.packers = {}
        if mav_module is not None:
            for mid in self.FAST:
                self.packers[mid] = FastPacker(mav_module, mav_module.mavlink_map[mid], mav.srcSystem,
                                               mav.srcComponent, signer=mav)

    def fields(self, msg_id: int, t_us: int, s: Snapshot) -> tuple:
        """The message's fields in its encode-function order."""
        ms = t_us // 1000
        if msg_id == GLOBAL_POSITION_INT:
            return (ms, s.lat_e7, s.lon_e7, s.alt_mm, s.rel_alt_mm, s.vx, s.vy, s.vz, s.hdg_cdeg)
        if msg_id == ATTITUDE:
            return (ms, 0.0, 0.0, s.yaw, 0.0, 0.0, s.yawspeed)
        if msg_id == HEARTBEAT:
            return self._heartbeat_fields(s.on_ground)
        if msg_id == GPS_RAW_INT:
            return (self.epoch_unix_us + t_us, 3, s.lat_e7, s.lon_e7, s.alt_mm, 100, 100, s.ground_speed_cms,
                    s.cog_cdeg, 12, 0, 10_000, 10_000, 0, 0, 0)
        if msg_id == SYS_STATUS:
            return (SENSORS, SENSORS, SENSORS, 0, 65535, -1, s.fuel_pct, 0, min(self.errors_comm, 65535), 0, 0, 0, 0,
                    0, 0, 0)
        if msg_id == SYSTEM_TIME:
            return (self.epoch_unix_us + t_us, ms)
        if msg_id == EXTENDED_SYS_STATE:
            return (0, 1 if s.on_ground else 2)
        raise KeyError(msg_id)

    def frame(self, msg_id: int, t_us: int, s: Snapshot, seq: int) -> bytes:
        return self.packers[msg_id].pack(seq, *self.fields(msg_id, t_us, s))

    def message(self, msg_id: int, t_us: int, s: Snapshot):
        mav = self.mav
        if msg_id == HOME_POSITION:
            return mav.home_position_encode(self.home_lat_e7, self.home_lon_e7, int(round(self.home_alt_m * 1000)),
                                            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                            self.epoch_unix_us + t_us)
        if msg_id == AUTOPILOT_VERSION:
            return mav.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                0, 0, 0)
        encode = getattr(mav, mav_name(msg_id) + "_encode")
        return encode(*self.fields(msg_id, t_us, s))

    def _heartbeat_fields(self, on_ground: bool) -> tuple:
        base = MODE_FLAGS | (ARMED if self.armed else 0)
        status = self.system_status
        if status == MAV_STATE_ACTIVE and on_ground:
            status = MAV_STATE_STANDBY
        return (MAV_TYPE_HELICOPTER, MAV_AUTOPILOT_GENERIC, base, 0, status, 3)

    def heartbeat(self, on_ground: bool):
        return self.mav.heartbeat_encode(*self._heartbeat_fields(on_ground))


def mav_name(msg_id: int) -> str:
    return STREAM_NAMES[msg_id].lower()


REQUESTABLE = frozenset({*DEFAULT_INTERVALS_US, AUTOPILOT_VERSION})


def home_of(world) -> tuple[float, float, float]:
    s = world.start_state
    lat, lon = world.frame.to_geodetic(s[0], s[1])
    return float(lat), float(lon), float(world.terrain.surface(s[0], s[1]))

