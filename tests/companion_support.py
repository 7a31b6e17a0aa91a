"""Shared helpers of the companion tests (no tests here): a companion session in a background thread,
and the scripted autopilot that speaks to it over loopback UDP (companion/scripted_autopilot.py, which
`sm2p bench faults` flies too: one owner)."""
from __future__ import annotations

import contextlib
import threading

from companion.copilot import CopilotConfig
from companion.session import CompanionSession, SessionOptions, warm_up
from planners.belief import BeliefConfig
from planners.heli.mission import MissionOptions
from companion.scripted_autopilot import ScriptedAutopilot as FakeAutopilot  # noqa: F401 - the tests' name

# The straight-line guide: these tests are about the companion at message level, not the mission guide.
FAST_PLANNING = MissionOptions(budget_s=None, budget_episodes=24, belief=BeliefConfig(num_particles=300),
                               guide_kind="straight")


_WARMED: set = set()


def warmed(world, planning) -> None:
    """The planner's kernels compiled once per test run (the run has its own numba cache, cold at
    first: minutes on a busy machine), before a test waits seconds for an advice."""
    key = (world.scenario.name, planning.guide_kind, planning.belief.deviation_prob > 0)
    if key not in _WARMED:
        warm_up(world, planning)
        _WARMED.add(key)


@contextlib.contextmanager
def running_companion(tmp_path, world, lockstep=True, mission_wait_s=3.0, system=None, planning=FAST_PLANNING,
                      signing_key=None, worker_faults=None):
    """A companion session on udpin:127.0.0.1:<ephemeral>; yields (session, port). Always stopped."""
    warmed(world, planning)
    options = SessionOptions(endpoints=("udpin:127.0.0.1:0",), system=system,
                             copilot=CopilotConfig(planning=planning, lockstep=lockstep, mission_wait_s=mission_wait_s,
                                                   worker_faults=worker_faults),
                             out_dir=tmp_path, name="companion", signing_key=signing_key)
    session = CompanionSession(world, options)
    port = session.link.bound_port
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("summary", session.run()), daemon=True)
    thread.start()
    try:
        yield session, port
    finally:
        session.stop("test")
        thread.join(30)
        assert not thread.is_alive(), "the companion did not stop"
