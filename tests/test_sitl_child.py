"""`sm2p fly`'s SITL process (companion/sitl_child.py): forked from a single-threaded parent, or started
afresh when threads exist; the command and the exit code are the `sm2p` command line's either way; a
child never launched exits without running; a killed `sm2p fly` leaves no SITL behind."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from companion.sitl_child import SitlChild

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_a_single_threaded_parent_forks_and_the_child_runs_the_command_it_is_given():
    # The child runs `sm2p sitl --speedup 0`: a usage error, exit code 2, its one line on stderr.
    res = _python("""
        import os
        from companion.sitl_child import SitlChild
        child = SitlChild.prefork()
        assert child.forked and child.pid != os.getpid()
        child.launch(["sitl", "--speedup", "0", "--max-steps", "1"], {"SM2P_UNUSED": None})
        print("exit", child.wait(timeout=60))
    """)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "exit 2"
    assert "sm2p sitl: error: --speedup 0: must be > 0" in res.stderr


def test_a_child_never_launched_exits_without_running():
    res = _python("""
        from companion.sitl_child import SitlChild
        child = SitlChild.prefork()
        assert child.forked
        child.abandon()
        print("exit", child.returncode)
    """)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "exit 0" and res.stderr == ""


def test_with_threads_running_the_sitl_is_a_new_interpreter():
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        child = SitlChild.prefork()
        assert not child.forked and child.pid is None
        child.launch(["sitl", "--speedup", "0"], {})
        assert child.pid is not None and child.pid != os.getpid()
        assert child.wait(timeout=120) == 2 and child.poll() == 2
    finally:
        stop.set()


def _children(pid: int) -> list[int]:
    """Processes whose parent is `pid`, from /proc/*/stat (field 4)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs Linux /proc")
def test_a_killed_fly_leaves_no_sitl_flying(tmp_path):
    fly = subprocess.Popen([sys.executable, "-m", "companion.cli", "fly", "--out-dir", str(tmp_path), "--run-name",
                            "k", "--no-map", "--no-report", "--quiet", "--guide", "straight", "--episodes", "400",
                            "--max-steps", "250"],
                           cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 600      # a cold numba cache compiles first
        sitl = []
        while not sitl and time.monotonic() < deadline and fly.poll() is None:
            sitl = [c for c in _children(fly.pid)
                    if b"companion.cli" in Path(f"/proc/{c}/cmdline").read_bytes()]
            time.sleep(0.05)
        assert sitl, "the SITL's process never appeared"
        # wait for the flight to be under way (the SITL's tlog grows), then kill -9 the parent
        tlog = tmp_path / "k.tlog"
        while time.monotonic() < deadline and (not tlog.exists() or tlog.stat().st_size < 20_000):
            time.sleep(0.05)
        assert tlog.stat().st_size >= 20_000 and fly.poll() is None      # killed mid-flight
        fly.send_signal(signal.SIGKILL)
        fly.wait(timeout=10)
        gone_by = time.monotonic() + 20
        while time.monotonic() < gone_by and Path(f"/proc/{sitl[0]}").exists():
            state = Path(f"/proc/{sitl[0]}/stat").read_text().split()[2] if Path(f"/proc/{sitl[0]}/stat").exists() else "X"
            if state == "Z":
                break
            time.sleep(0.05)
        alive = Path(f"/proc/{sitl[0]}/stat").exists() and Path(f"/proc/{sitl[0]}/stat").read_text().split()[2] != "Z"
        assert not alive, "the SITL kept flying after its sm2p fly was killed"
        # it stopped on the SIGTERM its parent's death sent, and wrote its partial outcome
        import json

        outcome = json.loads((tmp_path / "k.json").read_text())
        assert outcome["outcome"] == "interrupted" and outcome["detail"] == "stopped by SIGTERM"
        assert 0 < outcome["steps"] < 250
    finally:
        if fly.poll() is None:
            fly.kill()
