"""The machine record every bench line carries (scenarios/machine.py)."""
import os
import platform
from pathlib import Path

from scenarios import machine


def test_cpu_model_reads_cpuinfo_and_falls_back_without_it(monkeypatch):
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: "processor\t: 0\nmodel name\t: Test CPU 9000\n")
    assert machine.cpu_model() == "Test CPU 9000"

    def unreadable(self, *a, **k):
        raise OSError("no /proc here")

    monkeypatch.setattr(Path, "read_text", unreadable)
    assert machine.cpu_model() == (platform.processor() or platform.machine() or "unknown")
    info = machine.machine_info()
    assert info["cores"] == os.cpu_count() and info["python"] == platform.python_version()
