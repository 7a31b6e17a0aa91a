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
        # dependency on it: a dependent task waits on the worker that holds its input until another worker
        # steals it, measured at up to 1.2 s idle between a worker's runs), and no more at a time than the
        # cluster has threads: Dask hands a task to the least busy worker, so each goes to a free one (a
        # few tasks are not queued on the scheduler whatever its worker-saturation, and a worker holding
        # a second run while another is idle waits for work stealing). In the plan's order (run seed
        # outermost): an interrupted campaign has whole cells.
        order = {spec.key: i for i, spec in enumerate(todo)}
        by_graph: dict = {}
        for spec in todo:
            by_graph.setdefault((spec.scenario, spec.graph), []).append(spec)
        graph_of = {f.key: g for g, f in prepares.items()}
        futures: dict = {}
        preloads: dict = {}                    # worker -> its preload (all of them, for the outcome)
        loading: dict = {}                     # worker -> its preload, while it runs: that worker is busy
        preload_of: dict = {}                  # preload key -> worker
        ready: list = []                       # runs whose graph is prepared, not yet submitted
        pending = as_completed(list(prepares.values()))
        prepared = 0

        def top_up() -> None:
            threads = _threads(client)
            for addr in [a for a in loading if a not in threads]:      # a preload's worker is gone
                del loading[addr]
            free = max(1, sum(threads.values())) - len(futures) - len(loading)
            while ready and free > 0:
                spec = ready.pop(0)
                fut = client.submit(flights.fly, spec, key=f"run-{spec.key}-{tag}", pure=False)
                futures[fut.key] = spec
                pending.add(fut)
                out.submitted += 1
                free -= 1

        keys = {s.key for s in specs}
        ok = sum(1 for r in store.records if r.get("success") and r["key"] in keys)
        done_before = len(specs) - len(todo)
        bar = _progress(len(specs), done_before, progress)
        bar.set_postfix_str(f"{ok} ok")
        try:
            for fut in pending:
                if fut.key in preload_of:                 # a worker has loaded (or failed to): free now
                    loading.pop(preload_of[fut.key], None)
                    top_up()
                    continue
                if fut.key in graph_of:
                    prepared += 1
                    graph_specs = by_graph[graph_of[fut.key]]
                    if fut.status == "finished":
                        if fut.key == first.key:
                            preloads = _preload(client, todo[0], fut.result()["worker"], tag)
                            loading = dict(preloads)
                            preload_of.update({f.key: a for a, f in preloads.items()})
                            for f in preloads.values():
                                pending.add(f)
                        ready = sorted(ready + graph_specs, key=lambda sp: order[sp.key])
                        top_up()
                        continue
                    exc = fut.exception()
                    msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
                    for spec in graph_specs:            # its runs cannot fly: each reported, left for later
                        out.errors.append((spec.key, msg))
                        bar.write(f"sm2p campaign: run {spec.key} raised {msg} (left for the next start)",
                                  file=sys.stderr)
                        bar.update(1)
                    if prepared == len(prepares) and not futures and not ready:
                        break
                    continue
                spec = futures.pop(fut.key)
                if fut.status == "finished":
                    rec = fut.result()
                    out.received[spec.key] = time.time()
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
                top_up()
                if prepared == len(prepares) and not futures and not ready:
                    break        # every run is in: a preload pinned to a lost worker is not waited for
        finally:
            bar.close()
        for f in [*prepares.values(), *preloads.values()]:
            if f.status == "finished":
                out.prepared.append(f.result())
        out.runs_s = time.perf_counter() - t0 - out.cluster_s
    finally:
        cluster.close()
    return out
