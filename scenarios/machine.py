"""The machine a benchmark ran on, as every bench line reports it under "machine".

One record for all benches (the world's, the roadmap's, the SITL's, ABT's, the companion's, the
campaigns'): the CPU model, the logical CPUs, Python and the platform; the 1-minute load average
is `load_1min()`, read when the bench starts or ends (these 2-core machines are shared and noisy, so
a figure is only comparable with the load it was measured under).
"""
from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (Linux: /proc/cpuinfo), else what `platform` knows."""
    fallback = platform.processor() or platform.machine() or "unknown"
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:  # not Linux
        return fallback
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return names[0] if names else fallback


def load_1min() -> float | None:
    """The 1-minute load average now, rounded to 0.01 (None where the system has none)."""
    return round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None


def machine_info() -> dict:
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform()}
