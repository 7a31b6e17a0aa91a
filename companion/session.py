"""One companion session: the link thread and the decision loop of copilot.py, with the files a run
leaves (the companion's tlog and its summary JSON) and signal handling (nothing is lost on Ctrl-C).

The link is up first: it starts when the session is made, before the world is loaded and the
planner's kernels are compiled (tens of seconds on a cold numba cache), so the companion answers and
heartbeats from its first second -- state BOOT, with a STATUSTEXT naming what it prepares -- and
turns ACTIVE when it can advise. (This module imports the planner only when it prepares it.)
"""
from __future__ import annotations

import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from typing import Callable

from companion.link import CompanionLink, LinkConfig


@dataclass(frozen=True)
class SessionOptions:
    endpoints: tuple[str, ...] = ("udpin:0.0.0.0:14550",)
    system: int | None = None
    copilot: object = None           # companion.copilot.CopilotConfig (None: its defaults, or from `prepare`)
    out_dir: Path = Path("out")
    name: str = "companion"
    tlog: bool = True
    signing_key: bytes | None = None


def warm_up(world, planning, isolated: bool = False) -> float:
    """Compile the planner's kernels before flying: two steps of the model's own closed loop at a few
    episodes, and the steering controller the fallback uses. Seconds the first time on a machine (numba
    writes its cache), about one afterwards; without it the first steps of a flight would wait for the
    compiler (a lockstep autopilot times out, a real-time pilot gets no advice).

    isolated=True compiles in a child process first (same sources, same cache directory), so that this
    process only loads the cached kernels: numba's compiler runs in Python for minutes on a cold cache,
    and on a loaded machine the link thread then waited seconds for the interpreter (heartbeat gaps of
    2-3 s measured on 2 busy cores)."""
    from dataclasses import replace as _replace

    from planners.belief import BeliefConfig
    from planners.heli.mission import MissionRun, reset_zones
    from scenarios.jit import mark_kernels_warm

    t0 = time.perf_counter()
    if isolated:
        _warm_up_in_child(world, planning)
    # The truth's exact collision check (fcl) is no kernel of the planner: its BVH build would hold the
    # interpreter for seconds.
    options = _replace(planning, budget_s=None, budget_episodes=8, max_steps=2, exact_collisions=False,
                       belief=BeliefConfig(num_particles=64, deviation_prob=planning.belief.deviation_prob))
    run = MissionRun(world, options, seed=0, run=0)
    run.fly()
    if run.agent.planner is not None:
        run.agent.planner.problem.controller_actions(run.belief.mean()[None, :])
    reset_zones(world)
    mark_kernels_warm()
    return time.perf_counter() - t0


def _warm_up_in_child(world, planning) -> bool:
    """warm_up in a child process (it writes numba's cache); False if it could not run (this process
    then compiles by itself)."""
    import pickle
    import subprocess
    import sys
    import tempfile

    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p))
    with tempfile.TemporaryDirectory(prefix="sm2p-warm-") as d:
        job = Path(d) / "job.pkl"
        try:
            job.write_bytes(pickle.dumps((world, planning)))
            code = ("import pickle, sys; from companion.session import warm_up; "
                    "world, planning = pickle.loads(open(sys.argv[1], 'rb').read()); warm_up(world, planning)")
            return subprocess.run([sys.executable, "-c", code, str(job)], env=env, capture_output=True,
                                  timeout=1800).returncode == 0
        except (OSError, pickle.PicklingError, TypeError, AttributeError, subprocess.SubprocessError):
            return False


class CompanionSession:
    """`CompanionSession(world, options)`: the link starts at once, the copilot is made at once.
    `CompanionSession(None, options, prepare=f, budget_s=B)`: the link starts at once and heartbeats
    BOOT; `prepare(stage)` -- run by `prepare()` (or at the start of `run()`) in the caller's thread --
    loads what the companion needs, calling `stage(text)` as it goes, and returns (world, CopilotConfig).
    `warm=True` compiles the planner's kernels (warm_up) before the first advice, still heartbeating;
    `warm="isolated"` compiles them in a child process (this one then loads them from numba's cache)."""

    def __init__(self, world, options: SessionOptions, prepare: Callable | None = None, warm: bool = False,
                 budget_s: float | None = None) -> None:
        if world is None and prepare is None:
            raise ValueError("CompanionSession: a world, or a prepare() that loads it")
        out = Path(options.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.options = options
        self.tlog_path = out / f"{options.name}.tlog" if options.tlog else None
        self.summary_path = out / f"{options.name}.json"
        # The decision loop blocks while it plans (a budget, twice on a fresh tree): only silence well
        # beyond that is a stall for the heartbeat.
        if budget_s is None and options.copilot is not None:
            budget_s = options.copilot.planning.budget_s
        budget = budget_s or 0.0
        self.link = CompanionLink(world, LinkConfig(endpoints=tuple(options.endpoints), system=options.system,
                                                    tlog=self.tlog_path, signing_key=options.signing_key,
                                                    stall_s=max(20.0, 3.0 * budget + 5.0)))
        self.world = world
        self.copilot = None
        self._prepare_fn, self._warm = prepare, warm
        self._stop = threading.Event()
        self.stop_reason: str | None = None
        self.boot_s: float | None = None          # seconds from the link's start to ready to advise
        self._t0 = time.monotonic()
        if prepare is not None or warm:
            self.link.health.boot("loading the map" if world is None else "compiling the planner")
        else:
            self._make_copilot(options.copilot)
        self.link.start()

    def _make_copilot(self, config) -> None:
        from companion.copilot import Copilot, CopilotConfig

        config = config if config is not None else CopilotConfig()
        config = CopilotConfig(**{**config.__dict__, "summary_path": self.summary_path})
        self.copilot = Copilot(self.world, self.link, config)
        # The settings as MAVLink parameters from now on (link thread answers, the loop applies).
        self.link.params.publish(self.copilot.param_values(), check=self.copilot.check_param)

    def prepare(self) -> None:
        """Load the world, make the copilot and compile the kernels (whatever is still to do) while the
        link heartbeats BOOT; then the heartbeat turns ACTIVE. Idempotent."""
        if self.copilot is not None and self.link.health.booting is None:
            return
        health = self.link.health
        config = self.options.copilot
        if self._prepare_fn is not None:
            self.world, config = self._prepare_fn(health.boot)
            self._prepare_fn = None
            self.link.set_world(self.world)
        if self._warm:
            health.boot("compiling the planner")
            warm_up(self.world, config.planning, isolated=self._warm == "isolated")
            self._warm = False
        if self.copilot is None:
            self._make_copilot(config)
        self.boot_s = time.monotonic() - self._t0
        health.boot(None)

    def stop(self, reason: str) -> None:
        self.stop_reason = reason
        self._stop.set()

    def run(self, until=lambda: False) -> dict:
        """Fly until `until()` is true or a stop; the summary (also written to summary_path)."""
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda num, frame: self.stop(signal.Signals(num).name))
        try:
            self.prepare()
            self.copilot.run(lambda: self._stop.is_set() or until())
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.link.stop()
            if self.copilot is not None:
                self.copilot.write_summary(force=True)
        if self.copilot is None:
            return {"advice_sent": 0, "link": self.link.statistics()}
        return self.copilot.summary()
