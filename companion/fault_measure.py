"""What `sm2p bench faults` measures of one fault, from the bench vehicle's record (what the autopilot
received, with its arrival times) and the companion's own files (its tlog and its summary JSON).

- `heartbeat_max_gap_s`: the longest wait between two companion HEARTBEATs arriving, over the fault and
  its recovery (the last beat before the window counts, so a silence at its start is seen).
- `advice_missed_epochs`: the epochs of the window the fault did not blank that got no SM2P_ADVICE
  before the next epoch began (the pilot acts at the end of the step). An epoch is the fault's own when
  its observation was kept from the companion: no sound fix sent early in the step (within the first
  half of its window) while the autopilot was silent, or a fix the fault made unusable (NaN, absurd).
  An epoch in which the autopilot was up the whole time but sent no fix -- nobody asked it to
  stream -- is not the fault's: the companion must ask again.
- `alive`: the companion's process still runs and its heartbeats still arrive at the window's end.
- `log_intact`: the companion's summary JSON parses at the window's end, and its tlog (read once the
  companion has stopped: decoding 100,000 flood records takes the bench seconds, which it must not
  spend while it flies) holds records from inside the window, every one of which decodes.
"""
from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

from companion import mavlink as dialect
from companion.mavlink.enums import MAV_STATE_CRITICAL

STALE = 2
_STAMP = struct.Struct(">Q")


@dataclass
class TlogFollower:
    """Reads a growing tlog record by record; a torn tail waits for the next read."""

    path: Path
    offset: int = 0
    records: int = 0
    bad: int = 0
    beats_sent: list = field(default_factory=list)  # wall times of the companion's own HEARTBEATs
    times: list = field(default_factory=list)       # wall time of every record
    bad_times: list = field(default_factory=list)   # wall time of every record that did not decode

    def read_new(self) -> tuple[float | None, float | None]:
        parser = dialect.mavlink().MAVLink(None, use_native=False)
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                data = fh.read()
        except OSError:
            return None, None
        i, first, last = 0, None, None
        while i + 9 <= len(data):
            n = _frame_length(data, i + 8)
            if n is None:
                self.bad += 1
                break
            if i + 8 + n > len(data):
                break                                   # torn tail: the rest is still being written
            try:
                msgs = parser.parse_buffer(data[i + 8:i + 8 + n]) or []
            except Exception:                           # noqa: BLE001 - any decoding error is a bad record
                msgs = []
            t = _STAMP.unpack_from(data, i)[0] * 1e-6
            self.times.append(t)
            if len(msgs) != 1 or msgs[0].get_type() == "BAD_DATA":
                self.bad += 1
                self.bad_times.append(t)
            if _is_companion_heartbeat(data, i + 8):
                self.beats_sent.append((t, 0))
            first = t if first is None else first
            last = t
            self.records += 1
            i += 8 + n
        self.offset += i
        return first, last

    def intact_within(self, t_a: float, t_b: float) -> bool:
        """Records from inside the window, none of them undecodable."""
        return any(t_a <= t <= t_b for t in self.times) and not any(t_a <= t <= t_b for t in self.bad_times)

    def tail_bytes(self) -> int:
        try:
            return self.path.stat().st_size - self.offset
        except OSError:
            return -1


def _is_companion_heartbeat(data: bytes, j: int) -> bool:
    if data[j] == 0xFD:
        return data[j + 6] == 191 and data[j + 7] == 0 and data[j + 8] == 0 and data[j + 9] == 0
    return data[j] == 0xFE and data[j + 4] == 191 and data[j + 5] == 0


def _frame_length(data: bytes, j: int) -> int | None:
    magic = data[j]
    if magic == 0xFD and j + 3 <= len(data):
        signed = data[j + 2] & 0x01
        return 10 + data[j + 1] + 2 + (13 if signed else 0)
    if magic == 0xFE:
        return 6 + data[j + 1] + 2
    return None


def summary_ok(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def max_gap(beats: list, t_a: float, t_b: float) -> float:
    before = [t for t, _ in beats if t < t_a]
    inside = [t for t, _ in beats if t_a <= t <= t_b]
    times = ([before[-1]] if before else []) + inside
    if len(times) < 2:
        return math.inf
    gaps = [b - a for a, b in zip(times, times[1:])]
    return max(gaps + [t_b - times[-1]])


def epochs(record, t_a: float, t_b: float, window_s: float, t_stop: float) -> dict:
    """The window's epochs: expected (not blanked), blanked, missed, stale; the belief error of the
    advice (the largest, and the largest once the fault has stopped: did the belief come back?)."""
    out = {"epochs": 0, "blanked_epochs": 0, "advice_missed_epochs": 0, "stale_advice": 0, "missed_steps": []}
    errors, alt_errors, after = [], [], []
    for key, t0 in sorted(record.step_start.items(), key=lambda kv: kv[1]):
        t_next = record.step_start.get((key[0], key[1] + 1), t0 + window_s)
        if t0 < t_a or t_next > t_b:
            continue
        out["epochs"] += 1
        sent = record.obs_sent.get(key)
        quiet = key in record.quiet
        sound = record.obs_usable.get(key, False)
        early = sent is not None and sent - t0 <= 0.5 * window_s
        if (sent is None and quiet) or (sent is not None and (not sound or (quiet and not early))):
            out["blanked_epochs"] += 1
            continue
        got = record.advice.get(key)
        if got is None or got[0] > t_next:
            out["advice_missed_epochs"] += 1
            out["missed_steps"].append(key[1])
            continue
        msg = got[1]
        out["stale_advice"] += int(bool(msg.flags & STALE))
        truth = record.truth.get(key)
        if truth is not None and msg.mean_lat and msg.mean_lon:
            n, e = record.frame.to_local(msg.mean_lat * 1e-7, msg.mean_lon * 1e-7)
            errors.append(math.hypot(float(n) - truth[0], float(e) - truth[1]))
            alt_errors.append(abs(float(msg.mean_alt) - truth[2]))
            if t0 >= t_stop:
                after.append(max(errors[-1], alt_errors[-1]))
    out["belief_error_m_max"] = round(max(errors), 1) if errors else None
    out["belief_error_m_after"] = round(max(after), 1) if after else None
    out["belief_alt_error_m_max"] = round(max(alt_errors), 1) if alt_errors else None
    out["missed_steps"] = out["missed_steps"][:10]
    return out


def said(record, t_a: float, t_b: float) -> dict:
    """What the user saw in the window: the CRITICAL heartbeats, the distinct warnings and faults."""
    texts = []
    for t, severity, text in record.texts:
        if t_a <= t <= t_b and severity <= 4 and text not in texts:
            texts.append(text)
    return {"critical_heartbeats": sum(1 for t, s in record.beats if t_a <= t <= t_b and s == MAV_STATE_CRITICAL),
            "warnings": texts[:4]}
