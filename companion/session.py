"""One companion session: the link thread and the decision loop of copilot.py, with the files a run
leaves (the companion's tlog and its summary JSON) and signal handling (nothing is lost on Ctrl-C).
"""
from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.copilot import Copilot, CopilotConfig
from companion.link import CompanionLink, LinkConfig


@dataclass(frozen=True)
class SessionOptions:
    endpoints: tuple[str, ...] = ("udpin:0.0.0.0:14550",)
    system: int | None = None
    copilot: CopilotConfig = field(default_factory=CopilotConfig)
    out_dir: Path = Path("out")
    name: str = "companion"
    tlog: bool = True
    signing_key: bytes | None = None


def warm_up(world, planning) -> float:
    """Compile the planner's kernels before flying: two steps of the model's own closed loop at a few
    episodes, and the steering controller the fallback uses. Seconds the first time on a machine (numba
    writes its cache), about one afterwards; without it the first steps of a flight would wait for the
    compiler (a lockstep autopilot times out, a real-time pilot gets no advice)."""
    from dataclasses import replace as _replace

    from planners.belief import BeliefConfig
    from planners.heli.mission import MissionRun, reset_zones

    t0 = time.perf_counter()
    options = _replace(planning, budget_s=None, budget_episodes=8, max_steps=2,
                       belief=BeliefConfig(num_particles=64, deviation_prob=planning.belief.deviation_prob))
    run = MissionRun(world, options, seed=0, run=0)
    run.fly()
    if run.agent.planner is not None:
        run.agent.planner.problem.controller_actions(run.belief.mean()[None, :])
    reset_zones(world)
    return time.perf_counter() - t0


class CompanionSession:
    def __init__(self, world, options: SessionOptions) -> None:
        out = Path(options.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.tlog_path = out / f"{options.name}.tlog" if options.tlog else None
        self.summary_path = out / f"{options.name}.json"
        # The decision loop blocks while it plans (a budget, twice on a fresh tree): only silence well
        # beyond that is a stall for the heartbeat.
        budget = options.copilot.planning.budget_s or 0.0
        self.link = CompanionLink(world, LinkConfig(endpoints=tuple(options.endpoints), system=options.system,
                                                    tlog=self.tlog_path, signing_key=options.signing_key,
                                                    stall_s=max(20.0, 3.0 * budget + 5.0)))
        config = CopilotConfig(**{**options.copilot.__dict__, "summary_path": self.summary_path})
        self.copilot = Copilot(world, self.link, config)
        self._stop = threading.Event()
        self.stop_reason: str | None = None

    def stop(self, reason: str) -> None:
        self.stop_reason = reason
        self._stop.set()

    def run(self, until=lambda: False) -> dict:
        """Fly until `until()` is true or a stop; the summary (also written to summary_path)."""
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda num, frame: self.stop(signal.Signals(num).name))
        self.link.start()
        try:
            self.copilot.run(lambda: self._stop.is_set() or until())
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.link.stop()
            self.copilot.write_summary()
        return self.copilot.summary()
