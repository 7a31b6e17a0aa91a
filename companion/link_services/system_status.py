"""ONBOARD_COMPUTER_STATUS every `config.health_s`: the companion computer's CPU load per core (since
the last report), its memory, the companion's uptime. Fields it cannot know carry common.xml's
'unknown' (UINT8_MAX, INT8_MAX, 0)."""
from __future__ import annotations

import os
import time
from typing import Any, Callable

UINT8_MAX, INT8_MAX = 255, 127
FIRST_REPORT_S = 1.0        # the first CPU load over a second at least


class SystemStatus:
    """Counts "health_reports" in `stats`."""

    def __init__(self, mav: Any, send: Callable[[Any], Any], config, stats: dict) -> None:
        self.mav = mav
        self.send = send
        self.config = config              # a LinkConfig: health_s
        self.stats = stats
        self.started = time.monotonic()
        self.next_report = time.monotonic() + FIRST_REPORT_S
        self.cpu_last = cpu_times()

    def poll(self, now: float) -> None:
        if now >= self.next_report:
            self.report()
            self.next_report = now + self.config.health_s

    def cpu_loads(self) -> tuple[list[int], list[int]]:
        """(per core, combined) percentages since the last call, UINT8_MAX where unknown."""
        now_cpu = cpu_times()
        cores = [UINT8_MAX] * 8
        combined = [UINT8_MAX] * 10
        if now_cpu and self.cpu_last and len(now_cpu) == len(self.cpu_last):
            loads = [cpu_load(a, b) for a, b in zip(self.cpu_last, now_cpu)]
            combined[0] = loads[0]
            for k, v in enumerate(loads[1:9]):
                cores[k] = v
        self.cpu_last = now_cpu
        return cores, combined

    def report(self) -> None:
        """One ONBOARD_COMPUTER_STATUS, now."""
        cores, combined = self.cpu_loads()
        used, total = memory_mib()
        msg = self.mav.onboard_computer_status_encode(
            int(time.time() * 1e6), int((time.monotonic() - self.started) * 1000) & 0xFFFFFFFF, 0, cores, combined,
            [UINT8_MAX] * 4, [UINT8_MAX] * 10, INT8_MAX, [INT8_MAX] * 8, [0] * 4, used, total, [0] * 4, [0] * 4,
            [0] * 4, [0] * 6, [0] * 6, [0] * 6, [0] * 6, [0] * 6)
        self.send(msg)
        self.stats["health_reports"] = self.stats.get("health_reports", 0) + 1


def cpu_times() -> list[tuple[int, int]] | None:
    """(busy, total) jiffies of all CPUs, then of each CPU, from /proc/stat (None where there is none)."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            rows = [line.split() for line in fh if line.startswith("cpu")]
    except OSError:
        return None
    out = []
    for r in rows:
        v = [int(x) for x in r[1:]]
        idle = v[3] + (v[4] if len(v) > 4 else 0)
        out.append((sum(v) - idle, sum(v)))
    return out


def cpu_load(a: tuple[int, int], b: tuple[int, int]) -> int:
    """The percentage of busy jiffies between two (busy, total) readings (UINT8_MAX: none passed)."""
    busy, total = b[0] - a[0], b[1] - a[1]
    return int(round(100.0 * busy / total)) if total > 0 else UINT8_MAX


def memory_mib() -> tuple[int, int]:
    """(used, total) MiB of the computer's RAM (0, 0 where it cannot be read)."""
    try:
        info = {}
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                key, _, rest = line.partition(":")
                info[key] = int(rest.split()[0])
        total = info["MemTotal"]
        return (total - info.get("MemAvailable", info.get("MemFree", 0))) // 1024, total // 1024
    except (OSError, KeyError, ValueError, IndexError):
        pages = os.sysconf("SC_PHYS_PAGES") if hasattr(os, "sysconf") else 0
        return 0, int(pages * os.sysconf("SC_PAGE_SIZE") // 2**20) if pages else 0
