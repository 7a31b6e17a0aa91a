"""The online planner's two worker threads, kept alive between steps.

Each step used to start two fresh threads. `Thread.start()` returns only once the new thread runs,
which cost about 0.3 ms a step alone and over 1 ms with two runs sharing two cores (a campaign's
workers): the new thread waits for a core and for the GIL before start() can return. A parked
worker is woken by an event instead, which does not wait for it.

A worker that hangs cannot be killed: it is abandoned (it exits when its job ever returns) and the
planner makes a new one for the next step. The threads are daemons and hold no reference to the
planner between jobs, so a planner dropped without close() does not keep them (or itself) alive:
`weakref.finalize` on the owner stops them.
"""
from __future__ import annotations

import threading
from typing import Callable


class StepWorker:
    """One daemon thread that runs one job at a time, parked between jobs."""

    def __init__(self, name: str) -> None:
        self._wake = threading.Event()
        self._done = threading.Event()
        self._done.set()
        self._job: tuple[Callable, tuple] | None = None
        self._quit = False
        self.thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self.thread.start()

    @property
    def busy(self) -> bool:
        return not self._done.is_set()

    def submit(self, job: Callable, *args) -> None:
        if self.busy or self._quit:
            raise RuntimeError(f"{self.thread.name}: a job is already running (or the worker has quit)")
        self._job = (job, args)
        self._done.clear()
        self._wake.set()

    def wait(self, timeout: float | None) -> bool:
        """True when the job (if any) has finished within `timeout` seconds."""
        return self._done.wait(timeout)

    def quit(self) -> None:
        """Exit after the running job, or at once when parked (never waits)."""
        self._quit = True
        self._wake.set()

    def _loop(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            job, self._job = self._job, None
            if job is not None:
                try:
                    job[0](*job[1])   # the job catches its own errors (OnlinePlanner._guarded)
                finally:
                    job = None        # no reference to the job's owner while parked
                    self._done.set()
            if self._quit:
                return


def quit_all(workers: list) -> None:
    """Stop every worker of the list (None entries skipped) and empty its slots (never waits)."""
    for slot, w in enumerate(workers):
        if w is not None:
            w.quit()
            workers[slot] = None
