"""The companion's settings as MAVLink parameters (the parameter protocol of the MAVLink developer
guide): PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET addressed to the companion (component 191,
or component 0 = all) are answered with PARAM_VALUE.

- Values travel C-cast in PARAM_VALUE's float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST, as ArduPilot
  does and as MAVProxy expects from a non-PX4 system); each parameter has its MAV_PARAM_TYPE.
- PARAM_SET of a valid value is answered at once with the new value and takes effect at the next
  decision step (the decision loop takes the changes before it decides).
- PARAM_SET of an invalid value (out of range, not one of the choices, not a whole number for an
  integer, refused by the companion's own check -- e.g. the roadmap guide with no roadmap loaded) is
  answered with PARAM_VALUE holding the *old* value and a STATUSTEXT WARNING saying why.
- With a signing key, unsigned or badly signed PARAM_SET is refused by the router like the other
  commands (companion/mavlink/signing.py: counted, and the link warns).

The server lives in the link thread (the protocol wants prompt answers); `take()` hands the decision
loop what changed since its last step.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from companion.mavlink.enums import (MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_UINT8,
                                     MAV_SEVERITY_WARNING)

TYPE_NAMES = {MAV_PARAM_TYPE_UINT8: "UINT8", MAV_PARAM_TYPE_INT32: "INT32", MAV_PARAM_TYPE_REAL32: "REAL32"}


@dataclass(frozen=True)
class ParamSpec:
    name: str                       # at most 16 characters, SM2P_ prefix
    type: int                       # MAV_PARAM_TYPE
    lo: float
    hi: float
    doc: str
    choices: tuple[str, ...] = ()   # an enumeration: value k means choices[k]
    units: str = ""

    def check(self, value: float) -> str | None:
        """Why `value` is not a value of this parameter (None: it is)."""
        if not math.isfinite(value):
            return f"{self.name}: {value} is not a number"
        if self.type != MAV_PARAM_TYPE_REAL32 and value != int(value):
            return f"{self.name}: {value:g} is not a whole number"
        if not self.lo <= value <= self.hi:
            return f"{self.name}: {value:g} outside {self.lo:g}..{self.hi:g}"
        return None

    def describe(self, value: float) -> str:
        if self.choices:
            return f"{int(value)} ({self.choices[int(value)]})"
        return f"{value:g}{' ' + self.units if self.units else ''}"


REGIONS = ("mass", "mean")
SOLVERS = ("sweep", "ssipp", "ssipp-hroc")
GUIDES = ("roadmap", "straight")

SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("SM2P_BUDGET", MAV_PARAM_TYPE_REAL32, 0.0, 60.0,
              "planning seconds a step; > 0 plans by time and sets SM2P_EPISODES to 0", units="s"),
    ParamSpec("SM2P_EPISODES", MAV_PARAM_TYPE_INT32, 0, 1_000_000,
              "ABT episodes a step (reproducible); > 0 plans by episodes and sets SM2P_BUDGET to 0"),
    ParamSpec("SM2P_PARTICLES", MAV_PARAM_TYPE_INT32, 50, 100_000,
              "particles of the belief (resampled to the new count at the next step; the tree is rebuilt)"),
    ParamSpec("SM2P_REGION", MAV_PARAM_TYPE_UINT8, 0, 1, "region rule: 0 the region holding most particle "
              "mass, 1 the mean state's region (the paper's)", choices=REGIONS),
    ParamSpec("SM2P_DEV_MODEL", MAV_PARAM_TYPE_REAL32, 0.0, 0.95,
              "probability the belief gives the pilot flying another action than advised"),
    ParamSpec("SM2P_SOLVER", MAV_PARAM_TYPE_UINT8, 0, 2, "mission SSP solver: 0 sweep, 1 ssipp, 2 ssipp-hroc "
              "(roadmap guide)", choices=SOLVERS),
    ParamSpec("SM2P_GUIDE", MAV_PARAM_TYPE_UINT8, 0, 1, "mission guide: 0 roadmap (needs a roadmap loaded at "
              "start), 1 straight lines", choices=GUIDES),
    ParamSpec("SM2P_ADV_RATE", MAV_PARAM_TYPE_UINT8, 1, 60, "advice STATUSTEXT every N steps (a new action or "
              "mission target is always said; SM2P_ADVICE itself goes every step)", units="steps"),
    ParamSpec("SM2P_VERBOSE", MAV_PARAM_TYPE_UINT8, 0, 7, "STATUSTEXT verbosity: the least severe MAV_SEVERITY "
              "sent (6 INFO: the advice in words too; 5 NOTICE: mission changes and worse; 4: warnings and "
              "faults)"),
)
BY_NAME = {s.name: s for s in SPECS}
PLANNING_PAIR = {"SM2P_BUDGET": "SM2P_EPISODES", "SM2P_EPISODES": "SM2P_BUDGET"}
assert all(len(s.name) <= 16 and s.name.startswith("SM2P_") for s in SPECS)


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0].strip()


class ParamServer:
    """PARAM_* for the companion's settings. `publish(values, check)` makes the table live (values: name ->
    float; check(name, value) -> reason or None for the companion's own rules); before that requests
    are not answered (a ground station asks again)."""

    def __init__(self, mav, send, statustext, log=None) -> None:
        self.mav = mav
        self._send = send
        self._statustext = statustext
        self._log = log
        self.values: dict[str, float] | None = None
        self._check = None
        self._pending: dict[str, float] = {}
        self._lock = threading.Lock()
        self.stats = {"requests": 0, "sets": 0, "refused": 0}

    def publish(self, values: dict, check=None) -> None:
        with self._lock:
            self.values = {s.name: float(values[s.name]) for s in SPECS}
            self._check = check

    def take(self) -> dict:
        """The values set since the last call (name -> value), for the decision loop."""
        with self._lock:
            out, self._pending = self._pending, {}
        return out

    # -- the protocol ----------------------------------------------------------------------------
    def _value(self, name: str) -> None:
        spec = BY_NAME[name]
        index = [s.name for s in SPECS].index(name)
        self._send(self.mav.param_value_encode(name.encode("ascii"), float(self.values[name]), spec.type, len(SPECS),
                                               index))

    def handle(self, msg) -> bool:
        """True if the message was a parameter message for us (answered, or ignored before publish)."""
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return False
        if self.values is None:
            return True
        self.stats["requests" if kind != "PARAM_SET" else "sets"] += 1
        if kind == "PARAM_REQUEST_LIST":
            for s in SPECS:
                self._value(s.name)
            return True
        if kind == "PARAM_REQUEST_READ":
            if 0 <= int(msg.param_index) < len(SPECS):
                self._value(SPECS[int(msg.param_index)].name)
            else:
                name = _param_id(msg.param_id)
                if name in BY_NAME:
                    self._value(name)
            return True
        name = _param_id(msg.param_id)
        spec = BY_NAME.get(name)
        if spec is None:
            return True              # not ours (the protocol: no answer for an unknown name)
        value = float(msg.param_value)
        why = spec.check(value)
        partner = PLANNING_PAIR.get(name)
        if why is None and partner is not None and value == 0.0 and self.values[partner] == 0.0:
            why = f"{name}: 0 with {partner} 0 leaves no planning budget"
        if why is None and self._check is not None:
            why = self._check(name, value)
        if why is not None:
            self.stats["refused"] += 1
            self._value(name)                                    # the old value
            self._statustext(MAV_SEVERITY_WARNING, f"SM2P: refused {why}")
            if self._log is not None:
                self._log("param_refused", {"param": name, "value": value, "why": why})
            return True
        with self._lock:
            self.values[name] = value
            self._pending[name] = value
            # One planning budget rules: a time budget > 0 zeroes the episode budget, and back.
            zeroed = partner if partner is not None and value > 0.0 and self.values[partner] != 0.0 else None
            if zeroed is not None:
                self.values[zeroed] = 0.0
                self._pending[zeroed] = 0.0
        self._value(name)
        if zeroed is not None:
            self._value(zeroed)
        if self._log is not None:
            self._log("param_set", {"param": name, "value": value})
        return True


def readme_table() -> str:
    """The parameters as a Markdown table (README)."""
    rows = ["| name | type | range | meaning |", "| --- | --- | --- | --- |"]
    for s in SPECS:
        rng = ", ".join(f"{k} {c}" for k, c in enumerate(s.choices)) if s.choices else f"{s.lo:g} .. {s.hi:g}"
        rows.append(f"| `{s.name}` | {TYPE_NAMES[s.type]} | {rng}{' ' + s.units if s.units else ''} | {s.doc} |")
    return "\n".join(rows)
