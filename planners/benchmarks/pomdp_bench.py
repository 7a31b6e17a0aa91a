"""`sm2p bench pomdp`: ABT (and pomdp-py's POMCP) on RockSample(7,8), RockSample(11,11) and Tag.

Each run is one task on a `concurrent.futures` process pool (the campaign runner's Dask cluster
lives in companion/, which the planners layer must not import). With `--out DIR` every finished
run is appended to DIR/runs.jsonl at once and a later start skips the runs already there, so a
long bench can be stopped and resumed. One JSON line per problem: mean discounted return with a
95 % Student-t interval, episodes and model steps per second of planning, for each planner, the
ABT/POMCP ratios, and the load averages seen by the runs.

Where the problem's fully observed MDP is solved, each planner's summary also carries the mean
V*(s0) of its runs' start states beside its exact mean over the initial distribution, and the
return adjusted for the difference (a regression estimate with V*(s0) as the control variate): on
RockSample V*(s0) explains most of a run's return (which rocks are good), so the adjusted mean
says how the planner would do on average start states with a far narrower interval. The plain
mean stays the headline and the target is judged on it.
"""
from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planners.benchmarks.bench_runs import RunKey, RunRecord, problem_of, prior_start_value, run_one
from planners.benchmarks.suite import PROBLEMS
from scenarios.machine import machine_info


@dataclass(frozen=True)
class PomdpBenchOptions:
    problems: tuple[str, ...]
    runs: int = 50
    seconds_per_step: float = 1.0
    max_steps: int = 90           # cap on real steps (gamma^90 < 0.01)
    seed: int = 0
    workers: int = 2
    planners: tuple[str, ...] = ("abt", "pomcp")
    out: Path | None = None       # DIR: runs.jsonl appended and resumed
    pomcp_runs: int | None = None  # POMCP's runs when fewer than `runs` (None: `runs`)
    first_run: int = 0            # run only k >= first_run (split one bench over processes)
    starts: str = "stratified"    # start states: "stratified" over the initial support, or "sampled"


def runs_of(options: PomdpBenchOptions, planner: str) -> int:
    if planner == "pomcp" and options.pomcp_runs is not None:
        return min(options.runs, options.pomcp_runs)
    return options.runs


def run_keys(options: PomdpBenchOptions) -> list[RunKey]:
    # ABT and POMCP of one run are adjacent, so the two see about the same load.
    return [RunKey(p, planner, k, options.seed, options.seconds_per_step, options.max_steps, options.starts)
            for p in options.problems for k in range(options.first_run, options.runs) for planner in options.planners
            if k < runs_of(options, planner)]


class RunStore:
    """DIR/runs.jsonl: one record a line, appended as runs finish (a torn last line is ignored)."""

    def __init__(self, folder: Path | None) -> None:
        self.path = folder / "runs.jsonl" if folder is not None else None
        if self.path is not None:
            folder.mkdir(parents=True, exist_ok=True)

    def load(self) -> dict[tuple, RunRecord]:
        if self.path is None or not self.path.exists():
            return {}
        done = {}
        for line in self.path.read_text().splitlines():
            try:
                record = RunRecord.from_dict(json.loads(line))
            except (ValueError, TypeError, KeyError):
                continue  # a line torn by a kill mid-write
            done[record.key.as_tuple()] = record
        return done

    def append(self, record: RunRecord) -> None:
        if self.path is None:
            return
        with self.path.open("a") as f:
            f.write(json.dumps(record.as_dict()) + "\n")
            f.flush()
            os.fsync(f.fileno())


def execute(keys: list[RunKey], workers: int, store: RunStore) -> dict[tuple, RunRecord]:
    done = store.load()
    todo = [k for k in keys if k.as_tuple() not in done]
    if todo and workers == 1:
        for key in todo:
            record = run_one(key)
            store.append(record)
            done[key.as_tuple()] = record
    elif todo:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(run_one, key) for key in todo]
            for future in as_completed(futures):
                record = future.result()
                store.append(record)
                done[record.key.as_tuple()] = record
    return {k.as_tuple(): done[k.as_tuple()] for k in keys}


def interval95(values: list[float]) -> float | None:
    """Half-width of the 95 % Student-t interval of the mean."""
    if len(values) < 2:
        return None
    from scipy.stats import t

    return float(t.ppf(0.975, len(values) - 1) * np.std(values, ddof=1) / np.sqrt(len(values)))


def adjusted_mean(returns: list[float], values: list[float], prior: float) -> tuple[float, float] | None:
    """The regression (control-variate) estimate of the mean return at start value `prior`, and the
    half-width of its 95 % interval: the least-squares line of return on V*(s0) read at the prior
    mean, with the t(n-2) interval of a fitted line's value there. None with fewer than 3 runs or
    start values that do not vary."""
    r, v = np.asarray(returns, dtype=float), np.asarray(values, dtype=float)
    n = len(r)
    spread = float(np.sum((v - v.mean()) ** 2)) if n else 0.0
    if n < 3 or spread <= 1e-12:
        return None
    from scipy.stats import t

    slope = float(np.sum((v - v.mean()) * (r - r.mean())) / spread)
    residuals = r - r.mean() - slope * (v - v.mean())
    scale = np.sqrt(np.sum(residuals ** 2) / (n - 2))
    half = t.ppf(0.975, n - 2) * scale * np.sqrt(1.0 / n + (v.mean() - prior) ** 2 / spread)
    return float(r.mean() - slope * (v.mean() - prior)), float(half)


def start_value_summary(records: list[RunRecord], prior: float | None) -> dict:
    values = [r.start_value for r in records]
    if prior is None or not values or any(v is None for v in values):
        return {}
    out = {"start_value_mean": round(float(np.mean(values)), 3), "start_value_prior": round(prior, 3)}
    adjusted = adjusted_mean([r.discounted_return for r in records], values, prior)
    if adjusted is not None:
        out["return_mean_adjusted"], out["return_ci95_adjusted"] = round(adjusted[0], 3), round(adjusted[1], 3)
    return out


def planner_summary(records: list[RunRecord]) -> dict:
    returns = [r.discounted_return for r in records]
    seconds = sum(r.planning_seconds for r in records)
    half = interval95(returns)
    return {
        "runs": len(records),
        "return_mean": round(float(np.mean(returns)), 3),
        "return_ci95": round(half, 3) if half is not None else None,
        "episodes_per_s": round(sum(r.episodes for r in records) / seconds) if seconds > 0 else 0,
        "model_steps_per_s": round(sum(r.model_steps for r in records) / seconds) if seconds > 0 else 0,
        "steps_mean": round(float(np.mean([r.steps for r in records])), 2),
        "terminated": sum(r.terminated for r in records),
        "planning_s_per_step": round(seconds / max(1, sum(r.steps for r in records)), 3),
        # the 1-minute load average over this planner's runs (start and end of each)
        "load1_mean": round(float(np.mean([x for r in records for x in (r.load_before, r.load_after)])), 2),
    }


def problem_line(name: str, options: PomdpBenchOptions, records: list[RunRecord]) -> dict:
    spec = PROBLEMS[name]
    problem = problem_of(spec)
    prior = prior_start_value(problem)
    out: dict = {"bench": "pomdp", "problem": spec.title, "seconds_per_step": options.seconds_per_step,
                 "max_steps": options.max_steps, "seed": options.seed, "starts": options.starts,
                 "discount": problem.discount}
    for planner in options.planners:
        mine = [r for r in records if r.key.planner == planner]
        out[planner] = planner_summary(mine) | start_value_summary(mine, prior)
        if planner == "pomcp":
            out[planner]["deprivations"] = sum(r.deprivations for r in mine)
    if "abt" in out and "pomcp" in out and out["pomcp"]["model_steps_per_s"] > 0:
        out["model_steps_ratio"] = round(out["abt"]["model_steps_per_s"] / out["pomcp"]["model_steps_per_s"], 1)
        out["episodes_ratio"] = round(out["abt"]["episodes_per_s"] / max(1, out["pomcp"]["episodes_per_s"]), 1)
    if "abt" in out:
        out["target"] = spec.target
        out["target_met"] = out["abt"]["return_mean"] >= spec.target
    out["published"] = {f.planner: f.value for f in spec.published}
    loads = [x for r in records for x in (r.load_before, r.load_after)]
    out["load1_min_max"] = [round(min(loads), 2), round(max(loads), 2)] if loads else None
    out["machine"] = machine()
    return out


def machine() -> str:
    """The CPU and its logical count (the bench lines since 2026-12-17 carry it as this string)."""
    info = machine_info()
    return f"{info['cpu']}, {info['cores']} logical CPUs"


def run_pomdp_bench(options: PomdpBenchOptions) -> list[dict]:
    t0 = time.perf_counter()
    records = execute(run_keys(options), options.workers, RunStore(options.out))
    lines = []
    for name in options.problems:
        mine = [r for k, r in records.items() if k[0] == name]
        line = problem_line(name, options, mine)
        line["bench_seconds"] = round(time.perf_counter() - t0, 1)
        lines.append(line)
    return lines
