"""The runs of a campaign on Dask distributed.

By default a `LocalCluster` with one single-threaded worker process per core (`--workers N` to choose);
`--scheduler ADDRESS` submits to a running cluster instead (`dask scheduler`, and on each machine
`dask worker ADDRESS --nthreads 1`). Each graph first gets a `prepare` task (its roadmap taken from the
cache or built, once, on a worker); the first one also compiles the planner's kernels, and every other
task waits for it, so that numba compiles once and the other processes load its cache; with `--via model`
each other worker then loads the first graph's world, roadmap and kernels before its first run. A graph's
runs are submitted when its preparation is done, one task each, and never more at a time than the cluster
has free threads (a loading worker counts as busy), so that each goes to a free worker. A worker lost
mid-run (killed, crashed, its machine gone) is Dask's to handle: the scheduler
gives the task to another worker (up to `distributed.scheduler.allowed-failures` times), so the loss
costs that run's time only. Results are taken as they complete and written to the store at once;
a run that raises is reported (one line) and left for the next start of the campaign.
"""
from __future__ import annotations

import logging
import os
import sys
import time
import uuid
from dataclasses import dataclass, field

from companion.campaign import flights
from companion.campaign.config import Plan
from companion.campaign.store import RunStore
from scenarios.errors import UserError


@dataclass
class Outcome:
    submitted: int = 0
    written: int = 0
    errors: list[tuple[str, str]] = field(default_factory=list)
    workers: int = 0
    cluster_s: float = 0.0
    prepare_s: float = 0.0
    runs_s: float = 0.0
    prepared: list[dict] = field(default_factory=list)
    received: dict = field(default_factory=dict)     # key -> time.time() the result reached this process


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


class _Cluster:
    """A Client on a LocalCluster (closed with it) or on a running scheduler."""

    def __init__(self, plan: Plan) -> None:
        from dask.distributed import Client, LocalCluster

        self.cluster = None
        if plan.scheduler:
            try:
                self.client = Client(plan.scheduler, timeout="20s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise UserError(f"--scheduler {plan.scheduler}: cannot connect ({exc})") from None
        else:
            n = plan.workers or default_workers()
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                        silence_logs=logging.ERROR, memory_limit=0)
            self.client = Client(self.cluster)

    def workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="run", desc="campaign", file=sys.stderr, disable=not enabled,
                dynamic_ncols=True, smoothing=0.1)


def _preload(client, spec, done_on: str, tag: str) -> dict:
    """With `--via model`, every other worker loads the first graph's world, roadmap and kernels before
    its first run (a task pinned to it, counted as busy until it is done): the loading is then the
    campaign's start, not a run's time. (A `--via mavlink` run is a process of its own, which loads
    everything itself.) {worker address: future}."""
    if spec.settings.via != "model":
        return {}
    return {addr: client.submit(flights.prepare, spec.scenario, spec.graph, spec.settings, warm=True,
                                workers=[addr], allow_other_workers=False, priority=1,
                                key=f"preload-{i}-{tag}", pure=False)
            for i, addr in enumerate(client.scheduler_info().get("workers", {})) if addr != done_on}


def _threads(client) -> dict:
    """The cluster's workers now and their threads (workers may join or leave a running scheduler)."""
    try:
        return dict(client.nthreads())
    except (OSError, TimeoutError):
        return {}


def run(plan: Plan, store: RunStore, progress: bool = True, log=print) -> Outcome:
    specs = plan.specs()
    todo = [s for s in specs if s.key not in store.done]
    out = Outcome()
    if not todo:
        return out
    t0 = time.perf_counter()
    cluster = _Cluster(plan)
    try:
        out.workers = cluster.workers()
        out.cluster_s = time.perf_counter() - t0
        keys = {s.key for s in specs}
        ok = sum(1 for r in store.records if r.get("success") and r["key"] in keys)
        bar = _progress(len(specs), len(specs) - len(todo), progress)
        try:
            flow = _TaskFlow(cluster.client, todo, store, out, bar, ok)
            for fut in flow.pending:
                if flow.handle(fut):
                    break        # every run is in: a preload pinned to a lost worker is not waited for
        finally:
            bar.close()
        for f in [*flow.prepares.values(), *flow.preloads.values()]:
            if f.status == "finished":
                out.prepared.append(f.result())
        out.runs_s = time.perf_counter() - t0 - out.cluster_s
    finally:
        cluster.close()
    return out


class _TaskFlow:
    """One campaign's tasks on the cluster: each graph's preparation, then its runs.

    A graph's runs are submitted once its preparation is done, as tasks of their own (no Dask
    dependency on it: a dependent task waits on the worker that holds its input until another worker
    steals it, measured at up to 1.2 s idle between a worker's runs), and no more at a time than the
    cluster has threads: Dask hands a task to the least busy worker, so each goes to a free one (a
    few tasks are not queued on the scheduler whatever its worker-saturation, and a worker holding
    a second run while another is idle waits for work stealing). In the plan's order (run seed
    outermost): an interrupted campaign has whole cells."""

    def __init__(self, client, todo: list, store: RunStore, out: Outcome, bar, ok: int) -> None:
        from dask.distributed import as_completed

        self.client, self.todo, self.store, self.out, self.bar, self.ok = client, todo, store, out, bar, ok
        self.tag = uuid.uuid4().hex[:8]          # task keys unique on a long-lived scheduler
        self.order = {spec.key: i for i, spec in enumerate(todo)}
        self.by_graph: dict = {}
        for spec in todo:
            self.by_graph.setdefault((spec.scenario, spec.graph), []).append(spec)
        self.prepares, self.first = self._submit_prepares()
        self.graph_of = {f.key: g for g, f in self.prepares.items()}
        self.futures: dict = {}                  # run key -> its spec, while it runs
        self.preloads: dict = {}                 # worker -> its preload (all of them, for the outcome)
        self.loading: dict = {}                  # worker -> its preload, while it runs: that worker is busy
        self.preload_of: dict = {}               # preload key -> worker
        self.ready: list = []                    # runs whose graph is prepared, not yet submitted
        self.prepared = 0
        self.pending = as_completed(list(self.prepares.values()))   # every task, in the order they finish
        self.bar.set_postfix_str(f"{ok} ok")

    def _submit_prepares(self):
        prepares, first = {}, None
        for spec in self.todo:
            g = (spec.scenario, spec.graph)
            if g not in prepares:
                prepares[g] = self.client.submit(flights.prepare, spec.scenario, spec.graph, spec.settings,
                                                 warm=first is None, after=first,
                                                 key=f"prepare-s{spec.scenario}-g{spec.graph}-{self.tag}",
                                                 pure=False)
                first = first or prepares[g]
        return prepares, first

    def handle(self, fut) -> bool:
        """Act on a finished task; True once every run is in."""
        if fut.key in self.preload_of:           # a worker has loaded (or failed to): free now
            self.loading.pop(self.preload_of[fut.key], None)
            self.top_up()
            return False
        if fut.key in self.graph_of:
            return self._on_prepared(fut)
        self._on_run(fut)
        return self._all_in()

    def _all_in(self) -> bool:
        return self.prepared == len(self.prepares) and not self.futures and not self.ready

    def _on_prepared(self, fut) -> bool:
        self.prepared += 1
        graph_specs = self.by_graph[self.graph_of[fut.key]]
        if fut.status == "finished":
            if fut.key == self.first.key:
                self._start_preloads(fut.result()["worker"])
            self.ready = sorted(self.ready + graph_specs, key=lambda sp: self.order[sp.key])
            self.top_up()
            return False
        msg = _first_line(fut.exception())
        for spec in graph_specs:                 # its runs cannot fly: each reported, left for later
            self._report_error(spec, msg)
            self.bar.update(1)
        return self._all_in()

    def _start_preloads(self, done_on: str) -> None:
        self.preloads = _preload(self.client, self.todo[0], done_on, self.tag)
        self.loading = dict(self.preloads)
        self.preload_of.update({f.key: a for a, f in self.preloads.items()})
        for f in self.preloads.values():
            self.pending.add(f)

    def _on_run(self, fut) -> None:
        spec = self.futures.pop(fut.key)
        if fut.status == "finished":
            rec = fut.result()
            self.out.received[spec.key] = time.time()
            self.store.append(rec)
            self.out.written += 1
            self.ok += bool(rec.get("success"))
        else:
            self._report_error(spec, _first_line(fut.exception()))
        self.bar.update(1)
        self.bar.set_postfix_str(f"{self.ok} ok")
        fut.release()
        self.top_up()

    def _report_error(self, spec, msg: str) -> None:
        self.out.errors.append((spec.key, msg))
        self.bar.write(f"sm2p campaign: run {spec.key} raised {msg} (left for the next start)", file=sys.stderr)

    def top_up(self) -> None:
        """Submit ready runs while the cluster has a free thread (a worker still preloading is busy)."""
        threads = _threads(self.client)
        for addr in [a for a in self.loading if a not in threads]:      # a preload's worker is gone
            del self.loading[addr]
        free = max(1, sum(threads.values())) - len(self.futures) - len(self.loading)
        while self.ready and free > 0:
            spec = self.ready.pop(0)
            fut = self.client.submit(flights.fly, spec, key=f"run-{spec.key}-{self.tag}", pure=False)
            self.futures[fut.key] = spec
            self.pending.add(fut)
            self.out.submitted += 1
            free -= 1


def _first_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".splitlines()[0]
