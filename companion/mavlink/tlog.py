"""Telemetry logs in the pymavlink/MAVProxy .tlog format: per packet an 8-byte big-endian timestamp
(microseconds since the Unix epoch, wall clock at send/receive, as MAVProxy writes it) followed by
the raw MAVLink packet. `mavlogdump.py` and `mavutil.mavlink_connection(path)` read it.

The file is flushed every `flush_interval_s` (0.25 s of wall time, checked at every step boundary), so
a killed run loses at most its last quarter of a second; SIGINT/SIGTERM close it with nothing lost.
"""
from __future__ import annotations

import struct
import time
from pathlib import Path

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str | Path, flush_interval_s: float = 0.25):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb", buffering=1 << 16)
        self._flush_interval = flush_interval_s
        self._next_flush = time.monotonic() + flush_interval_s
        self.packets = 0

    def write(self, packet: bytes, usec: int | None = None) -> None:
        if self._fh is None:
            return
        if usec is None:
            usec = int(time.time() * 1e6)
        self._fh.write(_STAMP.pack(usec) + bytes(packet))
        self.packets += 1

    def write_many(self, packets, usec: int | None = None) -> None:
        """Packets sent at one instant, with one timestamp."""
        if self._fh is None or not packets:
            return
        stamp = _STAMP.pack(int(time.time() * 1e6) if usec is None else usec)
        self._fh.write(b"".join(stamp + bytes(p) for p in packets))
        self.packets += len(packets)

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if self._fh is not None and now >= self._next_flush:
            self._fh.flush()
            self._next_flush = now + self._flush_interval

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            self._fh.close()
            self._fh = None
