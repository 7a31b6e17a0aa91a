"""One run on a worker, as the campaign's record of it.

--via model    the closed loop of `sm2p plan` (planners.heli.mission.MissionRun(world, options, seed, 0).fly()):
               run seed S is `sm2p plan --seed S --runs 1`, bit for bit with an episode budget.
--via mavlink  `sm2p fly` as a child process (the SITL and the companion as processes over loopback UDP): the
               companion binds udpin:127.0.0.1:0, so the kernel hands each flight its own free port and parallel
               flights never collide; the SITL sends to that port. Its files (both tlogs, the outcome, the
               companion's summary) stay in DIR/flights/<key>/ for `sm2p replay`.

A worker process keeps one world per (scenario, terrain) and one roadmap per graph for each of its
threads (a world's live zone set belongs to the run flying in it). Every record carries the fields every
run reports (guide, roadmap, roadmap_seed, mission_solver, region, victim_chosen, picked_up, steps, the
discounted reward without the landing bonus -- the paper's -- and with it, cause, wall time) and the flown
track (north, east metres, one point a step) for the pictures.
"""
from __future__ import annotations

import json
import math
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from companion.campaign.config import RunSpec, Settings
from companion.sitl_child import die_with_parent

MODEL_CAUSES = {"goal": "goal", "terrain": "terrain", "obstacle": "obstacle", "no_fly_zone": "no_fly_zone",
                "land_failed": "landing_failed", "fuel": "fuel", "steps": "step_limit"}
# Fields that are measurements of the machine, not of the run: left out when two runs are compared.
TIMING_FIELDS = ("wall_time_s", "planning_s", "worker", "pid", "started_at", "finished_at", "port",
                 "roadmap_s")

_LOCAL = threading.local()


def _cache() -> dict:
    c = getattr(_LOCAL, "cache", None)
    if c is None:
        c = _LOCAL.cache = {}
    return c


def worker_world(scenario: str, terrain: str | None):
    from scenarios.world import load_world

    c = _cache()
    key = ("world", scenario, terrain)
    if key not in c:
        c[key] = load_world(scenario, terrain=terrain)
    return c[key]


def worker_guide(spec_scenario: str, graph: int, region: str, settings: Settings) -> dict:
    """MissionOptions' guide fields (planners.heli.guide_args.guide_options, as `sm2p plan` resolves them)."""
    from planners.heli.guide_args import guide_options

    c = _cache()
    key = ("guide", spec_scenario, settings.terrain, settings.guide, graph, settings.mission_solver)
    if key not in c:
        world = worker_world(spec_scenario, settings.terrain)
        args = SimpleNamespace(guide=settings.guide, roadmap=None, roadmap_seed=graph,
                               mission_solver=settings.mission_solver, region=region)
        t0 = time.perf_counter()
        g = guide_options(args, world)
        g.pop("roadmap_s", None)
        c[key] = (g, round(time.perf_counter() - t0, 2))
    g, built = c[key]
    return {**g, "region_mode": region}, built


def mission_options(spec_budget, region: str, guide: dict, settings: Settings, trace: bool = True):
    from planners.belief import BeliefConfig
    from planners.heli.mission import MissionOptions

    return MissionOptions(budget_s=spec_budget.seconds, budget_episodes=spec_budget.episodes,
                          max_steps=settings.max_steps, belief=BeliefConfig(num_particles=settings.particles),
                          trace=trace, **guide)


def prepare(scenario: str, graph: int, settings: Settings, warm: bool = False, after=None) -> dict:
    """A graph's roadmap taken from the cache or built on this worker (once, before its runs), and with
    `warm` the planner's kernels compiled (numba's cache is then loaded by the other processes)."""
    t0 = time.perf_counter()
    guide, built_s = worker_guide(scenario, graph, "mass", settings)
    warm_s = 0.0
    if warm:
        from companion.session import warm_up
        from companion.campaign.config import Budget

        from dataclasses import replace

        from planners.belief import BeliefConfig

        options = mission_options(Budget("ep", 8.0), "mass", guide, settings, trace=False)
        if settings.via == "mavlink":   # `sm2p fly`'s belief expects pilot deviations (--deviation-model)
            options = replace(options, belief=BeliefConfig(num_particles=settings.particles,
                                                           deviation_prob=settings.deviation_model))
        warm_s = warm_up(worker_world(scenario, settings.terrain), options)
        if settings.via == "model":   # the truth's checks run in this process: set them up before the runs
            world = worker_world(scenario, settings.terrain)
            world.collision.prepare_exact()
            world.collision.check_exact(world.start_state)
            if world.victims:             # the landing zones' locator (and the mesh it is built on)
                world.landing_zones.over_landing_zone(np.zeros(1), np.zeros(1))
    return {"scenario": scenario, "graph": graph, "roadmap": guide.get("roadmap_label"),
            "roadmap_s": built_s, "warm_s": round(warm_s, 2), "seconds": round(time.perf_counter() - t0, 2),
            "worker": _worker_name(), "finished_at": time.time()}


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"local-{os.getpid()}"


def _finite(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def replay_command(spec: RunSpec) -> str:
    """The one command that flies (model) or replays (mavlink) this run again."""
    s = spec.settings
    common = [*spec.budget.flags(), "--particles", str(s.particles), "--guide", s.guide, "--region", spec.region]
    if s.guide == "roadmap":
        common += ["--roadmap-seed", str(spec.graph), "--mission-solver", s.mission_solver]
    if s.terrain:
        common += ["--terrain", s.terrain]
    if s.via == "model":
        cmd = ["sm2p", "plan", "--scenario", spec.scenario, "--seed", str(spec.run_seed), "--runs", "1", *common]
        if s.max_steps:
            cmd += ["--max-steps", str(s.max_steps)]
        cmd += ["--out", str(Path(spec.out_dir) / "replays" / f"{spec.key}.jsonl")]
    else:
        tlog = flight_dir(spec) / f"{spec.key}-companion.tlog"
        cmd = ["sm2p", "replay", str(tlog), "--scenario", spec.scenario, "--seed", str(spec.run_seed), *common,
               "--out", str(flight_dir(spec) / f"{spec.key}-replay.jsonl")]
    return shlex.join(cmd)


def _base(spec: RunSpec) -> dict:
    return {"key": spec.key, "scenario": spec.scenario, "graph": spec.graph, "run_seed": spec.run_seed,
            "budget": spec.budget.label, "region": spec.region, "via": spec.settings.via,
            "settings": spec.settings.to_dict()}


def fly(spec: RunSpec) -> dict:
    """The task a worker runs: one run, its record."""
    started = time.time()
    rec = fly_model(spec) if spec.settings.via == "model" else fly_mavlink(spec)
    rec.update(worker=_worker_name(), pid=os.getpid(), started_at=round(started, 3),
               finished_at=round(time.time(), 3), replay=replay_command(spec))
    return {k: _finite(v) for k, v in rec.items()}


# ----- --via model ------------------------------------------------------------------------------
def fly_model(spec: RunSpec) -> dict:
    from planners.heli.mission import MissionRun

    world = worker_world(spec.scenario, spec.settings.terrain)
    guide, roadmap_s = worker_guide(spec.scenario, spec.graph, spec.region, spec.settings)
    options = mission_options(spec.budget, spec.region, guide, spec.settings)
    run = MissionRun(world, options, seed=spec.run_seed, run=0)
    res = run.fly()
    cause = MODEL_CAUSES.get(res.outcome, res.outcome)
    track = [[round(float(p["truth"][0]), 1), round(float(p["truth"][1]), 1)] for p in run.trace]
    detail = _model_detail(res, cause)
    return {**_base(spec), "outcome": "success" if res.success else "failure", "success": bool(res.success),
            "cause": cause, "detail": detail, "steps": int(res.steps),
            "discounted_reward": float(res.discounted_reward_no_landing),
            "discounted_reward_with_landing": float(res.discounted_reward),
            "guide": res.guide, "roadmap": res.roadmap, "roadmap_seed": res.roadmap_seed,
            "mission_solver": res.mission_solver, "victim_chosen": res.victim_chosen, "picked_up": list(res.picked_up),
            "policy_versions": res.policy_versions, "approach_steps": res.approach_steps,
            "fuel_left_kg": round(float(res.fuel_left_kg), 6), "episodes_per_step": float(res.episodes_per_step),
            "wall_time_s": round(float(res.seconds), 3),
            "planning_s": round(float(res.planning_s_per_step) * int(res.steps), 3),
            "roadmap_s": roadmap_s, "events": list(res.events), "track": track,
            "fail_point": track[-1] if (not res.success and track) else None}


def _model_detail(res, cause: str) -> str:
    if cause == "landing_failed":
        for e in res.events:
            if "land failed" in e:
                return e
    if cause == "step_limit":
        return f"step limit {res.steps} reached"
    if cause == "goal":
        return "reached the hospital"
    return f"{cause.replace('_', ' ')} at step {res.steps}"


# ----- --via mavlink ----------------------------------------------------------------------------
def flight_dir(spec: RunSpec) -> Path:
    return Path(spec.out_dir) / "flights" / spec.key


def _die_with_parent() -> None:
    """In the child before exec: SIGKILL when the worker that started it dies."""
    die_with_parent(signal.SIGKILL)


def fly_command(spec: RunSpec) -> list[str]:
    s = spec.settings
    cmd = [sys.executable, "-m", "companion.cli", "fly", "--scenario", spec.scenario, "--seed", str(spec.run_seed),
           *spec.budget.flags(), "--out-dir", str(flight_dir(spec)), "--run-name", spec.key, "--no-map", "--no-report",
           "--quiet",
           "--particles", str(s.particles), "--guide", s.guide, "--region", spec.region]
    if s.guide == "roadmap":
        cmd += ["--roadmap-seed", str(spec.graph), "--mission-solver", s.mission_solver]
    if s.terrain:
        cmd += ["--terrain", s.terrain]
    if s.max_steps:
        cmd += ["--max-steps", str(s.max_steps)]
    if s.pilot_deviation:
        cmd += ["--pilot-deviation", repr(s.pilot_deviation)]
    if s.pilot_delay:
        cmd += ["--pilot-delay", repr(s.pilot_delay)]
    cmd += ["--deviation-model", repr(s.deviation_model)]
    return cmd


def fly_mavlink(spec: RunSpec) -> dict:
    d = flight_dir(spec)
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(d / "fly.stderr", "w", encoding="utf-8") as err:
        proc = subprocess.run(fly_command(spec), stdout=subprocess.PIPE, stderr=err, text=True,
                              preexec_fn=_die_with_parent, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    line = None
    for text in reversed(proc.stdout.splitlines()):
        if text.startswith("{"):
            try:
                line = json.loads(text)
                break
            except ValueError:
                continue
    if proc.returncode not in (0, 3) or line is None or line.get("outcome") not in ("success", "failure"):
        tail = (d / "fly.stderr").read_text(encoding="utf-8", errors="replace").strip().splitlines()[-1:]
        raise RuntimeError(f"sm2p fly for {spec.key} exited {proc.returncode}: {tail[0] if tail else 'no output'}")
    companion = line.get("companion") or {}
    steps = int(line.get("steps") or 0)
    bonus = float(line.get("landing_bonus_discounted") or 0.0)
    disc = float(line.get("discounted_reward") or 0.0)
    planning_s = (companion.get("mean_planning_ms") or 0.0) / 1000.0 * (companion.get("advice_sent") or 0)
    track = sitl_track(line.get("outcome_file")) or tlog_track(d / f"{spec.key}.tlog", spec.scenario)
    success = line["outcome"] == "success"
    return {**_base(spec), "outcome": line["outcome"], "success": success, "cause": line.get("cause"),
            "detail": line.get("detail"), "steps": steps, "discounted_reward": disc,
            "discounted_reward_with_landing": disc + bonus,
            **{k: line.get(k) for k in ("guide", "roadmap", "roadmap_seed", "mission_solver", "victim_chosen",
                                        "policy_versions", "approach_steps")},
            "picked_up": list(line.get("picked_up") or []), "wall_time_s": round(wall, 3),
            "planning_s": round(planning_s, 3), "port": _port(d / "fly.stderr"),
            "episodes_per_step": companion.get("mean_episodes_per_step"), "track": track,
            "fail_point": track[-1] if (not success and track) else None,
            "files": {"outcome": line.get("outcome_file"), "tlogs": line.get("tlogs")}}


def _port(stderr_path: Path) -> int | None:
    import re

    m = re.search(r"companion on udp 127\.0\.0\.1:(\d+)", stderr_path.read_text(encoding="utf-8", errors="replace"))
    return int(m.group(1)) if m else None


def sitl_track(outcome_file: str | None) -> list[list[float]]:
    """The flown track the SITL wrote into its outcome file (one point a step); [] when it has none."""
    try:
        track = json.loads(Path(outcome_file).read_text(encoding="utf-8")).get("track") if outcome_file else None
        return [[float(n), float(e)] for n, e in track] if isinstance(track, list) else []
    except (OSError, ValueError, TypeError):   # unreadable, or not a list of pairs: the tlog then
        return []


def tlog_track(path: Path, scenario: str) -> list[list[float]]:
    """The flown track from the SITL's tlog: the true state (SIM_STATE) when the SITL sends it, else the
    reported GLOBAL_POSITION_INT of the autopilot; one point a step, in the scenario's local metres.

    A step is dated by the autopilot's time_boot_ms (step k = time_boot_ms // 5000, the MAVLink
    contract): the SITL sends SIM_STATE once a step, right after the step's first samples. Steps at
    rest repeat a position and count all the same (a de-duplication of equal points lost them)."""
    from companion import mavlink as dialect
    from companion.telemetry import MS_PER_STEP
    from scenarios.geodesy import LocalFrame
    from scenarios.scenario import load_scenario

    if not path.is_file():
        return []
    frame = LocalFrame.for_bounds(load_scenario(scenario).map.bounds())
    conn = dialect.connection(str(path))
    truth: dict[int, tuple] = {}
    reported: dict[int, tuple] = {}
    step = None
    try:
        while True:
            m = conn.recv_match()
            if m is None:
                break
            kind = m.get_type()
            from_autopilot = m.get_srcSystem() == 1 and m.get_srcComponent() == 1
            if from_autopilot and getattr(m, "time_boot_ms", None) is not None:
                step = int(m.time_boot_ms) // MS_PER_STEP
            if kind == "SIM_STATE" and step is not None:
                truth.setdefault(step, (m.lat, m.lon))
            elif kind == "GLOBAL_POSITION_INT" and from_autopilot:
                reported.setdefault(step, (m.lat / 1e7, m.lon / 1e7))
    finally:
        conn.close()
    by_step = truth or reported
    if not by_step:
        return []
    pts = [by_step[k] for k in sorted(by_step)]
    n, e = frame.to_local([p[0] for p in pts], [p[1] for p in pts])
    return [[round(float(a), 1), round(float(b), 1)] for a, b in zip(n, e)]