"""A MAVProxy module for the SM2P co-pilot: `module load companion.mavproxy_sm2p` (the project installed
in MAVProxy's Python, or its directory on PYTHONPATH).

MAVProxy speaks its own dialect (ardupilotmega), to which SM2P_ADVICE is an unknown message: the module
decodes those frames with the SM2P dialect (CRC checked with the dialect's CRC_EXTRA), so it works with
MAVProxy as it comes. It shows the pilot
- the current advice (the suggested action, the mission action and target, the distance to the target
  from the belief mean), as a console line whenever the advice or the target changes and in the
  console's status bar when there is one;
- the belief: position and altitude spread, effective sample size of the particles;
- the companion's health: its heartbeat state (BOOT, ACTIVE, CRITICAL) and age, CPU and memory from
  ONBOARD_COMPUTER_STATUS, planning time and episodes, its last warning.
Command: `sm2p status` (everything above, now), `sm2p advice` (the last advice line).
"""
from __future__ import annotations

import math
import time

from MAVProxy.modules.lib import mp_module

COMPANION_COMPONENT = 191
ACTIONS = ("ACCELERATE", "DECELERATE", "CLIMB", "DESCEND", "TURN LEFT", "TURN RIGHT", "HOLD", "LAND")
MISSION = {0: "none", 1: "move", 2: "pick-up", 3: "give-up"}
STATES = {0: "UNINIT", 1: "BOOT", 2: "CALIBRATING", 3: "STANDBY", 4: "ACTIVE", 5: "CRITICAL", 6: "EMERGENCY",
          7: "POWEROFF", 8: "TERMINATION"}
INT32_MAX = 2**31 - 1
FLAG_STALE = 2


def _distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance (haversine, mean Earth radius): kilometres-scale advice needs no better."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * 6_371_008.8 * math.asin(min(1.0, math.sqrt(a)))


def advice_line(a) -> str:
    """One line of an SM2P_ADVICE: 'SM2P k12: CLIMB | pick-up (item 0) 4.2 km | spread 12 m ESS 240/300'."""
    action = ACTIONS[a.suggested_action] if a.suggested_action < len(ACTIONS) else "NO ADVICE"
    line = f"SM2P k{a.step}: {action}"
    mission = MISSION.get(a.mission_action, str(a.mission_action))
    if a.mission_action:
        line += f" | {mission}"
        if a.mission_action == 2 and a.mission_target_id != 0xFFFF:
            line += f" item {a.mission_target_id}"
        if INT32_MAX not in (a.mission_target_lat, a.mission_target_lon, a.mean_lat, a.mean_lon):
            d = _distance_m(a.mean_lat * 1e-7, a.mean_lon * 1e-7, a.mission_target_lat * 1e-7,
                            a.mission_target_lon * 1e-7)
            line += f" {d / 1000:.1f} km"
    line += f" | spread {a.position_std:.0f} m ESS {a.effective_sample_size:.0f}/{a.particles}"
    if a.flags & FLAG_STALE:
        line += " (stale)"
    return line


class SM2PModule(mp_module.MPModule):
    def __init__(self, mpstate):
        # multi_vehicle: MAVProxy hands a module only its target system's messages, and an unknown
        # message (SM2P_ADVICE in MAVProxy's dialect) carries no header, so no system: we filter ourselves.
        super().__init__(mpstate, "sm2p", "SM2P co-pilot advice", public=True, multi_vehicle=True)
        from companion import mavlink as dialect

        self.dialect = dialect.mavlink()
        self.decoder = self.dialect.MAVLink(None, use_native=False)
        self.advice = None
        self.advice_time = None
        self.advice_count = 0
        self.bad_advice = 0
        self.heartbeat = None
        self.heartbeat_time = None
        self.health = None
        self.values: dict[str, float] = {}
        self.last_text = None
        self.last_warning = None
        self._said = None
        self.add_command("sm2p", self.cmd_sm2p, "SM2P co-pilot: status, advice", ["<status|advice>"])

    # -- what arrives ------------------------------------------------------------------------------
    def _decode_advice(self, m):
        """SM2P_ADVICE from MAVProxy's message: decoded already (a dialect that knows it), or the raw
        frame of an unknown id decoded with the SM2P dialect (None if its CRC does not check)."""
        if m.get_type() == "SM2P_ADVICE":
            return m
        try:
            msg = self.decoder.decode(bytearray(m.get_msgbuf()))
        except Exception:  # noqa: BLE001 - a frame that does not decode is counted, not fatal
            self.bad_advice += 1
            return None
        return msg if msg.get_type() == "SM2P_ADVICE" else None

    def _ours(self, m) -> bool:
        """From the companion of the vehicle MAVProxy targets (any vehicle while it targets none)."""
        target = self.settings.target_system
        return m.get_srcComponent() == COMPANION_COMPONENT and (target == 0 or m.get_srcSystem() == target)

    def mavlink_packet(self, m):
        kind = m.get_type()
        if kind in ("SM2P_ADVICE", f"UNKNOWN_{self.dialect.MAVLINK_MSG_ID_SM2P_ADVICE}"):
            a = self._decode_advice(m)
            if a is None or not self._ours(a):
                return
            self.advice, self.advice_time = a, time.time()
            self.advice_count += 1
            said = (a.suggested_action, a.mission_action, a.mission_target_id)
            line = advice_line(a)
            if said != self._said:
                self.console.writeln(line)
                self._said = said
            self.console.set_status("SM2P", line, row=6)
            return
        if not self._ours(m):
            return
        if kind == "HEARTBEAT":
            self.heartbeat, self.heartbeat_time = m, time.time()
        elif kind == "ONBOARD_COMPUTER_STATUS":
            self.health = m
        elif kind == "NAMED_VALUE_FLOAT":
            name = m.name if isinstance(m.name, str) else m.name.decode("ascii", "replace")
            self.values[name.rstrip("\0")] = float(m.value)
        elif kind == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")
            self.last_text = (m.severity, text.rstrip("\0"))
            if m.severity <= 4:
                self.last_warning = self.last_text

    # -- the command -------------------------------------------------------------------------------
    def status_lines(self) -> list[str]:
        now = time.time()
        out = []
        if self.heartbeat is None:
            out.append("SM2P companion: not heard (no HEARTBEAT from component 191)")
        else:
            state = STATES.get(self.heartbeat.system_status, str(self.heartbeat.system_status))
            out.append(f"SM2P companion: {state}, heartbeat {now - self.heartbeat_time:.1f} s ago")
        if self.advice is None:
            out.append("SM2P advice: none yet")
        else:
            a = self.advice
            out.append(f"{advice_line(a)} ({now - self.advice_time:.1f} s ago, {self.advice_count} received)")
            target = "-"
            if a.mission_target_lat != INT32_MAX:
                target = (f"{a.mission_target_lat * 1e-7:.5f} {a.mission_target_lon * 1e-7:.5f} "
                          f"{a.mission_target_alt:.0f} m")
            out.append(f"SM2P mission: {MISSION.get(a.mission_action, a.mission_action)} target {target} "
                       f"id {a.mission_target_id if a.mission_target_id != 0xFFFF else '-'}")
            out.append(f"SM2P belief: spread {a.position_std:.1f} m horizontal, {a.altitude_std:.1f} m vertical, "
                       f"ESS {a.effective_sample_size:.0f} of {a.particles} particles, fuel {a.mean_fuel:.1f} kg")
            out.append(f"SM2P planning: {a.planning_ms:.0f} ms, {a.episodes} episodes, depth {a.tree_depth}, "
                       f"Q {a.expected_value:.1f}, replans {a.replans}")
        if self.health is not None:
            h = self.health
            cores = [c for c in h.cpu_cores if c != 255]
            cpu = h.cpu_combined[0] if h.cpu_combined[0] != 255 else None
            out.append(f"SM2P computer: CPU {cpu if cpu is not None else '-'} % ({len(cores)} cores: "
                       f"{' '.join(str(c) for c in cores)}), RAM {h.ram_usage}/{h.ram_total} MiB, "
                       f"up {h.uptime / 1000:.0f} s")
        if self.values:
            out.append("SM2P values: " + ", ".join(f"{k}={v:.1f}" for k, v in sorted(self.values.items())))
        if self.last_warning is not None:
            out.append(f"SM2P last warning: {self.last_warning[1]}")
        return out

    def cmd_sm2p(self, args):
        if not args or args[0] == "status":
            for line in self.status_lines():
                print(line)
        elif args[0] == "advice":
            print(advice_line(self.advice) if self.advice is not None else "SM2P advice: none yet")
        else:
            print("usage: sm2p <status|advice>")


def init(mpstate):
    """MAVProxy's module entry point."""
    return SM2PModule(mpstate)
