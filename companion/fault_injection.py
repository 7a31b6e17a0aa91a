"""The worker-fault hook of `sm2p bench faults` and of the tests: a worker thread of the trajectory
planner (planners/heli/online.py: the belief thread, the policy thread) that raises, or hangs past its
budget, while the action advised at a chosen step executes.

Explicit, in two forms and nowhere else:
- a constructor argument, `CopilotConfig(worker_faults=WorkerFaults([...]))` (the tests);
- the environment variable SM2P_INJECT_WORKER_FAULT, read only by `from_env()`, which `sm2p companion`
  and `sm2p fly` call once at their start (a malformed value: one line naming the variable, exit 2).
  Its value is a comma-separated list of THREAD:KIND@STEP[:SECONDS]:
      policy:raise@12        the policy thread raises during the first action advised at step 12 or later
      belief:hang@30:3       the belief thread stalls 3 s before propagating the first action of step 30
                             or later (steps without a tree -- a take-off, a landing -- start no worker)
Unset, nothing is injected. Set, the companion says so at its first step (STATUSTEXT WARNING "test hook")
and its summary lists the faults and the steps they fired at: a test hook is never silent.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

from scenarios.errors import UserError

ENV = "SM2P_INJECT_WORKER_FAULT"
THREADS = ("belief", "policy")
KINDS = ("raise", "hang")


class InjectedWorkerFault(RuntimeError):
    """What an injected `raise` raises (its name says it was injected)."""


@dataclass(frozen=True)
class WorkerFault:
    thread: str          # "belief" or "policy"
    kind: str            # "raise" or "hang"
    step: int            # the step whose advised action is executing
    seconds: float = 0.0  # hang: how long the worker stalls

    def text(self) -> str:
        return f"{self.thread}:{self.kind}@{self.step}" + (f":{self.seconds:g}" if self.kind == "hang" else "")


class WorkerFaults:
    """The hook OnlineConfig.worker_hook calls in each worker; `arm(step)` names the step whose action
    starts next (the decision loop calls it before the workers start). Each fault fires once, in the
    first action at or after its step."""

    def __init__(self, faults) -> None:
        self.faults = tuple(faults)
        self.fired: list[dict] = []
        self._step: int | None = None
        self._lock = threading.Lock()

    def arm(self, step: int) -> None:
        self._step = int(step)

    def __call__(self, thread: str) -> None:
        with self._lock:
            due = [f for f in self.faults if f.thread == thread and self._step is not None and f.step <= self._step
                   and f.text() not in {d["fault"] for d in self.fired}]
            for f in due:
                self.fired.append({"fault": f.text(), "at": round(time.time(), 3)})
        for f in due:
            if f.kind == "raise":
                raise InjectedWorkerFault(f"injected by {ENV}: {f.text()}")
            time.sleep(f.seconds)

    def report(self) -> dict:
        return {"faults": [f.text() for f in self.faults], "fired": list(self.fired)}


def parse(text: str) -> WorkerFaults:
    """WorkerFaults from THREAD:KIND@STEP[:SECONDS],...; UserError naming the variable otherwise."""
    faults = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            head, _, tail = part.partition("@")
            thread, kind = head.split(":")
            step_text, _, seconds_text = tail.partition(":")
            step = int(step_text)
            seconds = float(seconds_text) if seconds_text else 0.0
        except ValueError:
            raise UserError(f"{ENV}: {part!r} is not THREAD:KIND@STEP[:SECONDS]") from None
        if thread not in THREADS or kind not in KINDS:
            raise UserError(f"{ENV}: {part!r}: THREAD is belief or policy, KIND raise or hang")
        if step < 0 or not 0.0 <= seconds <= 600.0 or (kind == "hang" and seconds <= 0.0):
            raise UserError(f"{ENV}: {part!r}: STEP >= 0, a hang's SECONDS in (0, 600]")
        faults.append(WorkerFault(thread, kind, step, seconds))
    if not faults:
        raise UserError(f"{ENV}: set but empty (unset it to inject nothing)")
    return WorkerFaults(faults)


def from_env(environ=os.environ) -> WorkerFaults | None:
    """The faults SM2P_INJECT_WORKER_FAULT asks for (None when it is unset)."""
    text = environ.get(ENV)
    return None if text is None else parse(text)
