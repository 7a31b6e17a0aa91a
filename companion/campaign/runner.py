"""The runs of a campaign on Dask distributed.

By default a `LocalCluster` with one single-threaded worker process per core (`--workers N` to choose);
`--scheduler ADDRESS` submits to a running cluster instead (`dask scheduler`, and on each machine
`dask worker ADDRESS --nthreads 1`). Each graph first gets a `prepare` task (its roadmap taken from the
cache or built, once, on a worker); the first one also compiles the planner's kernels, and every other
task waits for it, so that numba compiles once and the other processes load its cache; with `--via model`
each other worker then loads the first graph's world, roadmap and kernels before its first run. A graph's
runs are submitted when its preparation is done, one task each, sent to a worker only when it is free. A worker lost mid-run (killed, crashed, its machine gone) is Dask's to handle: the scheduler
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
            import dask

            n = plan.workers or default_workers()
            # A worker is sent a run only when it is free (saturation 1.0; Dask's default 1.1 gives a
            # one-thread worker a second run to hold while another worker may be idle, and a run held
            # there waits until work stealing moves it). Read when the scheduler starts.
            with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=logging.ERROR, memory_limit=0)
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


def _preload(client, spec, done_on: str, tag: str) -> list:
    """With `--via model`, every other worker loads the first graph's world, roadmap and kernels before
    its first run (a task pinned to it, submitted ahead of the runs, which then wait for a free worker):
    the loading is then the campaign's start, not a run's time. (A `--via mavlink` run is a process of its
    own, which loads everything itself.) Nothing waits for these: a worker lost before its turn leaves its
    task unassigned."""
    if spec.settings.via != "model":
        return []
    return [client.submit(flights.prepare, spec.scenario, spec.graph, spec.settings, warm=True,
                          workers=[addr], allow_other_workers=False, priority=1, key=f"preload-{i}-{tag}",
                          pure=False)
            for i, addr in enumerate(client.scheduler_info().get("workers", {})) if addr != done_on]


def run(plan: Plan, store: RunStore, progress: bool = True, log=print) -> Outcome:
    from dask.distributed import as_completed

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
        client = cluster.client
        tag = uuid.uuid4().hex[:8]          # task keys unique on a long-lived scheduler
        prepares, first = {}, None
        for spec in todo:
            g = (spec.scenario, spec.graph)
            if g not in prepares:
                prepares[g] = client.submit(flights.prepare, spec.scenario, spec.graph, spec.settings,
                                            warm=first is None, after=first,
                                            key=f"prepare-s{spec.scenario}-g{spec.graph}-{tag}", pure=False)
                first = first or prepares[g]
        # A graph's runs are submitted once its preparation is done, as tasks of their own (no Dask
        # dependency on it: a dependent task waits on the worker that holds its input until the other
        # workers steal it, measured at up to 1.2 s idle between a worker's runs). Priority in the plan's
        # order (run seed outermost): an interrupted campaign has whole cells.
        order = {spec.key: i for i, spec in enumerate(todo)}
        by_graph: dict = {}
        for spec in todo:
            by_graph.setdefault((spec.scenario, spec.graph), []).append(spec)
        graph_of = {f.key: g for g, f in prepares.items()}
        futures: dict = {}
        preloads: list = []
        pending = as_completed(list(prepares.values()))
        keys = {s.key for s in specs}
        ok = sum(1 for r in store.records if r.get("success") and r["key"] in keys)
        done_before = len(specs) - len(todo)
        bar = _progress(len(specs), done_before, progress)
        bar.set_postfix_str(f"{ok} ok")
        t_runs = None
        try:
            for fut in pending:
                if fut.key in graph_of:
                    graph_specs = by_graph[graph_of[fut.key]]
                    if fut.status == "finished":
                        if fut.key == first.key:
                            preloads = _preload(client, todo[0], fut.result()["worker"], tag)
                        for spec in graph_specs:
                            run = client.submit(flights.fly, spec, priority=-order[spec.key],
                                                key=f"run-{spec.key}-{tag}", pure=False)
                            futures[run.key] = spec
                            pending.add(run)
                        out.submitted += len(graph_specs)
                        continue
                    exc = fut.exception()
                    msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
                    for spec in graph_specs:            # its runs cannot fly: each reported, left for later
                        out.errors.append((spec.key, msg))
                        bar.write(f"sm2p campaign: run {spec.key} raised {msg} (left for the next start)",
                                  file=sys.stderr)
                        bar.update(1)
                    continue
                spec = futures[fut.key]
                if fut.status == "finished":
                    rec = fut.result()
                    out.received[spec.key] = time.time()
                    if t_runs is None:
                        t_runs = time.perf_counter()
                    store.append(rec)
                    out.written += 1
                    ok += bool(rec.get("success"))
                else:
                    exc = fut.exception()
                    msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
                    out.errors.append((spec.key, msg))
                    bar.write(f"sm2p campaign: run {spec.key} raised {msg} (left for the next start)", file=sys.stderr)
                bar.update(1)
                bar.set_postfix_str(f"{ok} ok")
                fut.release()
        finally:
            bar.close()
        for f in [*prepares.values(), *preloads]:
            if f.status == "finished":
                out.prepared.append(f.result())
        out.runs_s = time.perf_counter() - t0 - out.cluster_s
    finally:
        cluster.close()
    return out
