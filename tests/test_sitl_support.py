"""Shared helpers of the SITL tests (no tests here): one world per scenario per session, a SITL
running in a background thread on loopback, and a pymavlink client with bounded waits."""
from __future__ import annotations

import contextlib
import functools
import math
import threading
import time
from pathlib import Path

import numpy as np

from companion import mavlink as dialect
from scenarios.world import load_world
from sim_bridge.run import RunOptions, prepare

NAN = float("nan")
INT32_MAX = 2**31 - 1


@functools.lru_cache(maxsize=None)
def world(name: str = "1"):
    w = load_world(name)
    w.collision.check_exact(w.start_state)        # build the fcl terrain once per session
    w.landing_zones.over_landing_zone(np.zeros(1), np.zeros(1))
    return w


@contextlib.contextmanager
def running_sitl(tmp_path: Path, scenario: str = "1", endpoints=("udpin:127.0.0.1:0",), **options):
    """A SITL in a thread (by default on udpin:127.0.0.1:<ephemeral>); yields (run, port of its first
    endpoint). Always stopped and joined."""
    opts = RunOptions(scenario=scenario, endpoints=tuple(endpoints), out_dir=tmp_path, run_name="run",
                      echo=False, **options)
    run = prepare(opts, world=world(scenario))
    port = int(run.endpoints[0].rsplit(":", 1)[1]) if run.endpoints else None
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("outcome", run.sitl.run()), daemon=True)
    thread.start()
    try:
        yield run, port
    finally:
        run.sitl.stop("test")
        thread.join(15)
        assert not thread.is_alive(), "the SITL did not stop"
        run.sitl.router.close()
        if run.tlog is not None:
            run.tlog.close()


class Client:
    """A MAVLink participant on loopback: talking to a SITL's udpin port (`Client(port)`), or listening
    on its own ephemeral port for a SITL's udpout (`Client.listening()`, then `.url`)."""

    def __init__(self, port: int | None, system: int = 1, component: int = 191):
        url = f"udpout:127.0.0.1:{port}" if port is not None else "udpin:127.0.0.1:0"
        self.conn = dialect.connection(url, source_system=system, source_component=component)
        self.mav = self.conn.mav
        self.port = self.conn.port.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        if port is not None:
            self.hello()

    @classmethod
    def listening(cls, system: int = 1, component: int = 191) -> "Client":
        return cls(None, system, component)

    def hello(self) -> bool:
        """A heartbeat, so that the SITL's udpin port learns where we are (a listening client has no
        peer until the SITL has spoken: then nothing is sent and False returned)."""
        if self.conn.udp_server and not self.conn.clients:
            return False
        self.mav.heartbeat_send(18, 8, 0, 0, 4)
        return True

    def recv(self, timeout: float = 0.2):
        return self.conn.recv_match(blocking=True, timeout=timeout)

    def wait(self, kind: str, timeout: float = 5.0, where=lambda m: True):
        deadline = time.monotonic() + timeout
        next_hello = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() > next_hello:
                self.hello()
                next_hello = time.monotonic() + 0.5
            m = self.recv(0.1)
            if m is not None and m.get_type() == kind and where(m):
                return m
        raise AssertionError(f"no {kind} within {timeout} s")

    def advise(self, step: int, action: int) -> None:
        self.mav.sm2p_advice_send(step * 5000, step, action, 0, 65535, INT32_MAX, INT32_MAX, NAN, 0.0, INT32_MAX,
                                  INT32_MAX, NAN, NAN, NAN, NAN, NAN, NAN, NAN, 0, 65535, 0, 0, 0.0, 0, 0)

    def command(self, command: int, *params, target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(target[0], target[1], command, 0, *p)

    def ack_for(self, command: int, timeout: float = 5.0):
        return self.wait("COMMAND_ACK", timeout, lambda m: m.command == command)

    def close(self) -> None:
        self.conn.close()


def wrap_deg(x: float) -> float:
    return (x + 180.0) % 360.0 - 180.0


def close_deg(a: float, b: float, tol: float) -> bool:
    return abs(wrap_deg(a - b)) <= tol


def isfinite(*xs) -> bool:
    return all(math.isfinite(x) for x in xs)
