"""The SITL of `sm2p fly` as a child process: forked from the warm parent, or started afresh.

A new interpreter pays its imports (numpy, numba, pymavlink, our modules) and numba's first-kernel set-up
again, a second or so of CPU that a campaign of `--via mavlink` flights pays per run. Forked after the
world is loaded, the child has all of that already and runs the very `sm2p sitl` command line the exec'd
process would (`companion.cli.main`), so the SITL's code path is the same either way.

The fork happens before the companion's session exists (its threads would not survive a fork, and a lock
one of them held would stay held in the child): the child waits on a pipe for its command line, which
names the port the session binds afterwards. Without `os.fork` (or when it fails), or when the process
already runs other threads, `launch` starts `python -m companion.cli` instead. Either way the child has
its own session (the terminal's Ctrl-C is for `sm2p fly`, which stops the SITL itself); the forked one,
on Linux, also dies with its parent (the exec'd one is stopped by `sm2p fly` on its way out, as before).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import traceback


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """In a child process: receive `sig` when the parent dies (Linux prctl PR_SET_PDEATHSIG; elsewhere
    nothing), so that a killed `sm2p fly` leaves no SITL flying on, a lost campaign worker no flight."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(sig))
    except (OSError, AttributeError):
        pass


def _read_all(fd: int) -> bytes:
    chunks = []
    while True:
        chunk = os.read(fd, 65536)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)


def _child_main(fd: int, parent: int) -> int:
    """In the forked child: wait for {"argv", "env"} from the parent, then run that command."""
    os.setsid()
    die_with_parent()
    if os.getppid() != parent:       # the parent died before the death signal was armed
        return 0
    data = _read_all(fd)
    os.close(fd)
    if not data:                     # the parent gave up before the launch (an error, a signal)
        return 0
    order = json.loads(data)
    for name, value in order["env"].items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    from companion.cli import main

    return main(order["argv"])


class SitlChild:
    """A `Popen`-like handle (poll, wait, send_signal, kill, returncode) on the SITL's process."""

    def __init__(self) -> None:
        self.pid: int | None = None
        self.returncode: int | None = None
        self.forked = False
        self._pipe: int | None = None
        self._popen: subprocess.Popen | None = None

    @classmethod
    def prefork(cls) -> "SitlChild":
        """Fork now if this process is single-threaded; `launch` later says what the child runs."""
        child = cls()
        if not hasattr(os, "fork") or threading.active_count() > 1:
            return child
        r, w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        parent = os.getpid()
        try:
            pid = os.fork()
        except OSError:                                # no memory, no process slot: the exec'd way
            os.close(r)
            os.close(w)
            return child
        if pid == 0:                                   # the child: never returns into the caller
            code = 1
            try:
                os.close(w)
                code = _child_main(r, parent)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except BaseException:                      # noqa: BLE001 - the child must exit, not unwind
                traceback.print_exc()
            finally:
                try:
                    sys.stdout.flush()
                    sys.stderr.flush()
                finally:
                    os._exit(code)
        os.close(r)
        child.pid, child._pipe, child.forked = pid, w, True
        return child

    def launch(self, argv: list[str], env: dict[str, str | None]) -> None:
        """Run `sm2p <argv>` in the child, with `env`'s variables set (None: removed)."""
        if self.forked:
            payload = json.dumps({"argv": argv, "env": env}).encode()
            try:
                os.write(self._pipe, payload)          # a pipe takes 64 KiB at once; a command line is ~1 KiB
            finally:
                os.close(self._pipe)
                self._pipe = None
            return
        full = dict(os.environ)
        for name, value in env.items():
            if value is None:
                full.pop(name, None)
            else:
                full[name] = value
        self._popen = subprocess.Popen([sys.executable, "-m", "companion.cli", *argv], start_new_session=True,
                                       env=full)
        self.pid = self._popen.pid

    def abandon(self) -> None:
        """Instead of a `launch` that did not happen or failed: a forked child reads an empty order and
        exits without running anything, a started process is killed; either is reaped here."""
        if self._pipe is not None:
            os.close(self._pipe)
            self._pipe = None
        if self.pid is not None and self.poll() is None:
            if self._popen is not None:
                self._popen.kill()
            self.wait(timeout=30)

    def poll(self) -> int | None:
        if self._popen is not None:
            self.returncode = self._popen.poll()
            return self.returncode
        if self.returncode is None and self.pid is not None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self._popen is not None:
            self.returncode = self._popen.wait(timeout)
            return self.returncode
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired("sitl", timeout)
            time.sleep(0.01)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None and self.pid is not None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)
