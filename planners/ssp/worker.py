"""The mission planner as a worker beside the decision loop (SPEC section 9).

`MissionWorker` owns a `MissionPlanner` and one daemon thread. Events go to a FIFO queue, each
with the current `MissionState` given by the caller:

    remove_edges(pairs, state, reason)  a new no-fly zone: the edges it cuts
    restore_edges(pairs, state)         a zone lifted: its edges come back (not those reported unflyable)
    add_victim(victim, state)           a victim announced mid-flight
    report_ceiling(ceiling_m, state)    a cloud-ceiling report
    set_hospital(vertex, state)         a new hospital (goal) vertex
    report_unflyable(u, v, state)       the trajectory planner cannot fly edge u-v: removed, counted

The thread processes them in order, one replan each, and after each publishes an immutable
`PolicySnapshot`: version 1 is the initial plan, every event adds one (no coalescing, so version
n + 1 is always the result of the first n events, in either mode). `latest()` returns the newest
snapshot at once (a lock held only for the pointer swap); the decision step keeps the snapshot it
started with (its arrays are read-only and never reused) and the next step reads the newest.
`wait(version)` blocks until a version exists, for reproducible runs. Each event method returns the
version its replan will publish.

synchronous=True processes each event in the caller's thread before returning: the same planner
calls in the same order, so the same snapshots bit for bit as the threaded mode once waited for
(provided the per-replan budget does not bind: a replan cut short depends on the clock).

Errors: an exception in a replan is kept (`error`, `check()` re-raises it as a `MissionWorkerError`
naming the event and version); `latest()` keeps returning the last good snapshot; the worker stops
(the planner may be half-updated), so later events are refused and `wait` for a version that will
never come raises instead of blocking. `close()` stops the thread (the replan in progress, if any,
finishes; queued events are dropped); it is idempotent.

Threads and the GIL: the solvers' compiled kernels hold the GIL while they run (numba without
nogil); the sweep runs in chunks of four fuel levels (2-5 ms each on the real roadmap), and the
decision thread gets the interpreter back between chunks, after CPython's 5 ms switch interval.
`sm2p bench mission` reports the cost of picking up a new snapshot (`replan_step_overhead_ms`,
about 0.1 ms) and, separately, the worst delay of a step that wants the interpreter while a replan
runs (`replan_step_contention_ms`: about 20-30 ms on a loaded 2-core machine; about 8 ms when the
sweep kernel is compiled with nogil=True, measured by patching it).
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from planners.ssp.model import MissionSSP, MissionState, Victim
from planners.ssp.policy import Policy
from planners.ssp.queries import table_indices, vertex_actions
from planners.ssp.replan import MissionPlanner


class MissionWorkerError(RuntimeError):
    """A replan failed in the mission worker; `event` and `version` name it, `__cause__` is the error."""

    def __init__(self, message: str, event: str | None = None, version: int | None = None):
        super().__init__(message)
        self.event = event
        self.version = version


@dataclass(frozen=True)
class PolicySnapshot:
    """One published mission policy. Immutable: its policy's arrays are read-only and no later event
    touches them (a replan builds new ones).

    version: 1 for the initial plan, +1 per event. event: the worker method that produced it ("plan",
    "remove_edges", "restore_edges", "add_victim", "report_ceiling", "set_hospital",
    "report_unflyable"); detail: the reason given with removed edges. replan_s: the replan's wall
    time in the worker; queued_s: how long the event waited before it started. edges_removed /
    edges_restored: edges this event took out / brought back. unflyable: every edge reported
    unflyable so far (sorted vertex pairs). state: the state the event was given (vertex, fuel,
    ceiling, flags of the replan's start).
    """

    version: int
    problem: MissionSSP
    policy: Policy
    event: str
    replan_s: float
    edges_removed: int = 0
    edges_restored: int = 0
    detail: str = ""
    state: MissionState | int | None = None
    queued_s: float = 0.0
    published_at: float = 0.0  # time.perf_counter() when it was published
    unflyable: tuple[tuple[int, int], ...] = ()

    @property
    def complete(self) -> bool:
        return self.policy.complete

    @property
    def n_edges(self) -> int:
        return self.problem.graph.n_edges

    def table_indices(self, state: MissionState | int) -> tuple[int, int, int]:
        """(fuel level, ceiling index, flags) of `state` in this snapshot's problem."""
        return table_indices(self.problem, state)

    def vertex_actions(self, level: int, ceiling_index: int, flags: int) -> tuple[np.ndarray, np.ndarray]:
        """`queries.vertex_actions` of this snapshot's policy."""
        return vertex_actions(self.policy, level, ceiling_index, flags)


def _frozen(policy: Policy) -> Policy:
    """The published copy of a policy: its own stats, read-only arrays (the planner never writes a
    policy it has returned, so no copy of the arrays is needed)."""
    for array in (policy.value, policy.action, policy.table_values):
        if array is not None:
            array.setflags(write=False)
    return replace(policy, stats=dict(policy.stats))


def _edge_key(u: int, v: int) -> tuple[int, int]:
    return (int(u), int(v)) if u <= v else (int(v), int(u))


@dataclass
class _Event:
    version: int
    name: str
    run: Callable[[float], tuple[Policy, dict]]
    state: MissionState | int | None
    budget_s: float
    submitted_at: float


class MissionWorker:
    """The mission planner beside the decision loop (see module docstring).

    planner: the `MissionPlanner` the worker owns from now on (do not call it from another thread);
    state: the initial state (the first plan is version 1; threaded, `latest()` is None until it is
    published: `wait(1)` before the first step). budget_s: the time budget of each replan (an event
    may override it). synchronous: process every event in the caller's thread.
    """

    def __init__(self, planner: MissionPlanner, state: MissionState | int, *, budget_s: float = 10.0,
                 synchronous: bool = False, name: str = "sm2p-mission-planner"):
        self.planner = planner
        self.budget_s = float(budget_s)
        self.synchronous = bool(synchronous)
        self._swap = threading.Lock()           # held only to swap / read the latest snapshot
        self._cond = threading.Condition()      # queue, publication, errors, closing
        self._queue: deque[_Event] = deque()
        self._latest: PolicySnapshot | None = None
        self._submitted = 0                     # highest version promised
        self._error: BaseException | None = None
        self._failed: _Event | None = None
        self._closed = False
        self._dropped = 0
        self._unflyable: set[tuple[int, int]] = set()
        self._warm = False
        self._running = 0                       # version of the replan in progress (0: none)
        self.unflyable_reports = 0
        self.events_processed = 0
        self._thread: threading.Thread | None = None
        self._submit("plan", lambda budget: (planner.plan(state, budget), {}), state, None)
        if not self.synchronous:
            self._thread = threading.Thread(target=self._run, name=name, daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ reading
    def latest(self) -> PolicySnapshot | None:
        """The newest published snapshot (None before the initial plan is out). Never blocks on a replan."""
        with self._swap:
            return self._latest

    def wait(self, version: int, timeout: float | None = None) -> PolicySnapshot:
        """Block until `version` is published; returns the newest snapshot (version >= `version`).
        Raises MissionWorkerError if the worker failed or was closed before it, TimeoutError after
        `timeout` seconds, ValueError for a version no event will produce."""
        version = int(version)
        deadline = math.inf if timeout is None else time.monotonic() + timeout
        with self._cond:
            if version > self._submitted:
                raise ValueError(f"mission worker: version {version} was never submitted "
                                 f"(latest promised: {self._submitted})")
            while True:
                snap = self.latest()
                if snap is not None and snap.version >= version:
                    return snap
                if self._error is not None:
                    raise self._worker_error(f"before version {version} was published")
                if self._closed and not (self._running >= version and self._thread is not None
                                         and self._thread.is_alive()):
                    raise MissionWorkerError(f"mission worker closed before version {version} was published")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"mission worker: version {version} not published within {timeout} s")
                self._cond.wait(None if math.isinf(remaining) else remaining)

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the worker, or None."""
        return self._error

    @property
    def failed_event(self) -> tuple[int, str] | None:
        """(version, event name) of the event that failed, or None."""
        return None if self._failed is None else (self._failed.version, self._failed.name)

    def check(self) -> None:
        """Raise MissionWorkerError (caused by the worker's exception) if a replan failed."""
        if self._error is not None:
            raise self._worker_error()

    @property
    def submitted(self) -> int:
        """The highest version promised so far (published or queued)."""
        return self._submitted

    @property
    def pending(self) -> int:
        """Events queued and not yet started."""
        with self._cond:
            return len(self._queue)

    @property
    def dropped(self) -> int:
        """Events that never ran (queued when the worker failed or was closed)."""
        return self._dropped

    def close(self, timeout: float | None = None) -> None:
        """Stop the thread: queued events are dropped, a replan in progress finishes. Idempotent."""
        with self._cond:
            if not self._closed:
                self._closed = True
                self._dropped += len(self._queue)
                self._queue.clear()
            self._cond.notify_all()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "MissionWorker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ events
    def remove_edges(self, pairs, state: MissionState | int, reason: str = "no-fly zone", *,
                     budget_s: float | None = None) -> int:
        """Remove undirected edges (e.g. every edge a new no-fly zone cuts) and replan."""
        pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        planner = self.planner

        def run(budget):
            policy = planner.remove_edges(pairs, state, budget)
            return policy, {"edges_removed": int(policy.stats.get("edges_removed", 0)), "detail": str(reason)}

        return self._submit("remove_edges", run, state, budget_s)

    def restore_edges(self, pairs, state: MissionState | int, *, budget_s: float | None = None) -> int:
        """Bring back removed roadmap edges (e.g. a zone lifted; the caller lists the edges no other
        zone still cuts) and replan from scratch. Edges reported unflyable stay removed."""
        pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        planner = self.planner

        def run(budget):
            keep = [p for p in pairs.tolist() if _edge_key(*p) not in self._unflyable]
            policy = planner.restore_edges(np.array(keep, dtype=np.int64).reshape(-1, 2), state, budget)
            return policy, {"edges_restored": int(policy.stats.get("edges_restored", 0))}

        return self._submit("restore_edges", run, state, budget_s)

    def add_victim(self, victim: Victim, state: MissionState, *, budget_s: float | None = None) -> int:
        """A victim announced mid-flight (a new state variable; replans from `state`)."""
        planner = self.planner
        return self._submit("add_victim", lambda budget: (planner.add_victim(victim, state, budget), {}), state,
                            budget_s)

    def report_ceiling(self, ceiling_m: float, state: MissionState, *, budget_s: float | None = None) -> int:
        """A cloud-ceiling report (a lookup for the sweep, a continued search for SSiPP)."""
        planner = self.planner
        ceiling_m = float(ceiling_m)
        return self._submit("report_ceiling",
                            lambda budget: (planner.report_ceiling(ceiling_m, state, budget), {}), state, budget_s)

    def set_hospital(self, vertex: int, state: MissionState, *, budget_s: float | None = None) -> int:
        """A new hospital vertex (replans from scratch)."""
        planner = self.planner
        vertex = int(vertex)
        return self._submit("set_hospital", lambda budget: (planner.set_hospital(vertex, state, budget), {}),
                            state, budget_s)

    def report_unflyable(self, u: int, v: int, state: MissionState | int, *, budget_s: float | None = None) -> int:
        """The trajectory planner cannot fly edge u-v: remove exactly that edge and replan. Counted in
        `unflyable_reports` and listed in the snapshots' `unflyable`."""
        key = _edge_key(u, v)
        planner = self.planner

        def run(budget):
            policy = planner.remove_edges(np.array([key], dtype=np.int64), state, budget)
            self._unflyable.add(key)
            self.unflyable_reports += 1
            return policy, {"edges_removed": int(policy.stats.get("edges_removed", 0)),
                            "detail": f"unflyable {key[0]}-{key[1]}"}

        return self._submit("report_unflyable", run, state, budget_s)

    # ------------------------------------------------------------------ machinery
    def _submit(self, name: str, run, state, budget_s: float | None) -> int:
        budget = self.budget_s if budget_s is None else float(budget_s)
        with self._cond:
            if self._error is not None:
                raise self._worker_error(f"refusing event {name!r}")
            if self._closed:
                raise MissionWorkerError(f"mission worker is closed: refusing event {name!r}", name)
            self._submitted += 1
            event = _Event(self._submitted, name, run, state, budget, time.perf_counter())
            if not self.synchronous:
                self._queue.append(event)
                self._cond.notify_all()
        if self.synchronous:
            self._process(event)
        return event.version

    def _worker_error(self, context: str = "") -> MissionWorkerError:
        failed = self._failed
        name = failed.name if failed else "?"
        version = failed.version if failed else None
        message = f"mission worker failed on event {name!r} (version {version}): " \
                  f"{type(self._error).__name__}: {self._error}"
        if context:
            message += f" [{context}]"
        error = MissionWorkerError(message, name, version)
        error.__cause__ = self._error
        return error

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closed:
                    self._cond.wait()
                if self._closed or self._error is not None:
                    return
                event = self._queue.popleft()
                self._running = event.version
            self._process(event)
            if self._error is not None:
                with self._cond:
                    self._dropped += len(self._queue)
                    self._queue.clear()
                    self._cond.notify_all()
                return

    def _process(self, event: _Event) -> None:
        started = time.perf_counter()
        try:
            policy, info = event.run(event.budget_s)
            replan_s = time.perf_counter() - started
            snapshot = PolicySnapshot(
                version=event.version, problem=policy.problem, policy=_frozen(policy), event=event.name,
                replan_s=replan_s, state=event.state, queued_s=started - event.submitted_at,
                unflyable=tuple(sorted(self._unflyable)), published_at=time.perf_counter(), **info)
            if not self._warm and policy.solver != "sweep":
                # Compile (or load) the greedy fill for read-only arrays here, not in the decision step.
                snapshot.vertex_actions(*snapshot.table_indices(policy.start))
                self._warm = True
        except BaseException as exc:  # kept for the caller: never lost in the thread
            with self._cond:
                self._error = exc
                self._failed = event
                self._running = 0
                self._cond.notify_all()
            return
        with self._swap:
            self._latest = snapshot
        with self._cond:
            self.events_processed += 1
            self._running = 0
            self._cond.notify_all()
