"""Campaign runs that fly: the same key gives the same run bit for bit (in this process and on a cluster's
worker), another run seed another run, the record's replay command is `sm2p plan` flying the same run;
a campaign killed with kill -9 resumes without redoing or doubling a run; a Dask worker killed mid-run
costs only that run, flown again on the other worker of a real `dask scheduler`.

Small settings throughout: the straight-line guide, 50 episodes a step, 500 particles, 25 steps."""
from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.campaign import flights
from companion.campaign.config import Budget, RunSpec, Settings, run_key
from companion.cli import main

REPO = Path(__file__).resolve().parents[1]
SETTINGS = Settings(guide="straight", particles=500, max_steps=25)
SMALL = ["--scenarios", "1", "--graphs", "1", "--episodes", "50", "--guide", "straight", "--particles", "500",
         "--max-steps", "25"]


def _spec(seed: int, out_dir, settings=SETTINGS) -> RunSpec:
    b = Budget("ep", 50.0)
    return RunSpec(run_key("1", 0, seed, b, "mass"), "1", 0, seed, b, "mass", settings, str(out_dir))


def _strip(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k not in flights.TIMING_FIELDS}


@pytest.fixture(scope="module")
def compiled():
    """The planner's kernels compiled once in this process (the run's numba cache): the workers of the
    clusters below load them instead of compiling each for itself."""
    return flights.prepare("1", 0, SETTINGS, warm=True)


def test_a_model_campaigns_worker_builds_the_truths_exact_check_before_its_first_run(compiled):
    """The terrain's fcl BVH (seconds) is built by the preparation, not in a run's first step; a world
    just loaded has none yet."""
    from scenarios.world import load_world

    assert not load_world("1").collision.exact_ready
    assert flights.worker_world("1", SETTINGS.terrain).collision.exact_ready


def test_same_key_same_run_bit_for_bit_another_seed_another(compiled, tmp_path):
    a = flights.fly(_spec(3, tmp_path))
    b = flights.fly(_spec(4, tmp_path))
    again = flights.fly(_spec(3, tmp_path))
    assert _strip(again) == _strip(a)
    assert a["track"] != b["track"]
    assert len(a["track"]) == a["steps"] or a["cause"] != "step_limit"
    for rec in (a, b):
        assert rec["cause"] in ("goal", "terrain", "obstacle", "no_fly_zone", "landing_failed", "fuel", "step_limit")
        assert rec["steps"] <= 25 and rec["guide"] == "straight" and rec["region"] == "mass"
        assert rec["discounted_reward_with_landing"] >= rec["discounted_reward"]


def test_the_replay_command_is_sm2p_plan_flying_the_same_run(compiled, tmp_path, capsys):
    rec = flights.fly(_spec(5, tmp_path))
    argv = shlex.split(rec["replay"])
    assert argv[:2] == ["sm2p", "plan"] and argv[argv.index("--seed") + 1] == "5"
    (tmp_path / "replays").mkdir()
    assert main(argv[1:]) == 0
    capsys.readouterr()
    plan = json.loads((tmp_path / "replays" / f"{rec['key']}.jsonl").read_text().splitlines()[-1])
    assert plan["steps"] == rec["steps"]
    assert plan["outcome"] == {"step_limit": "steps", "landing_failed": "land_failed"}.get(rec["cause"], rec["cause"])
    assert plan["discounted_reward"] == rec["discounted_reward_with_landing"]
    assert plan["discounted_reward_no_landing"] == rec["discounted_reward"]
    assert plan["fuel_left_kg"] == pytest.approx(rec["fuel_left_kg"], abs=1e-6)


def _lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def _campaign_cmd(out, *extra) -> list[str]:
    return [sys.executable, "-m", "companion.cli", "campaign", *SMALL, "--out", str(out), *extra]


@pytest.mark.slow
def test_kill_9_mid_campaign_then_resume_redoes_and_doubles_nothing(compiled, tmp_path):
    out = tmp_path / "c"
    cmd = _campaign_cmd(out, "--runs", "6", "--workers", "2", "--no-tracks", "--no-progress")
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    runs = out / "runs.jsonl"
    try:
        deadline = time.monotonic() + 300
        while len(_lines(runs)) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        os.kill(proc.pid, signal.SIGKILL)                # the campaign process only; its cluster is its own
        proc.wait()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    before = runs.read_bytes()
    first = [json.loads(x) for x in before.decode().splitlines()]          # every line whole JSON
    assert 2 <= len(first) < 6
    # The same arguments again: only the missing runs, the lines on disk untouched.
    done = subprocess.run(cmd[:-1], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    after = runs.read_bytes()
    assert after.startswith(before)
    keys = [r["key"] for r in _lines(runs)]
    assert sorted(keys) == sorted(f"s1-g0-r{k}-50ep-mass" for k in range(6))          # each once
    assert f"{len(first)}/6" in done.stderr and "6/6" in done.stderr                  # tqdm: resumed from there
    assert "| 1 | 6 |" in done.stdout                                                 # Table 1 printed
    # A record flown on a cluster worker is the run this process flies for the same key.
    rec = _lines(runs)[-1]
    spec = _spec(rec["run_seed"], out)
    here = flights.fly(spec)
    assert rec["worker"].startswith("tcp://") and here["worker"] == f"local-{os.getpid()}"
    assert _strip(here) == _strip(rec)
    # Restart with everything done: nothing flown, the tables written again.
    again = subprocess.run(cmd[:-1], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and runs.read_bytes() == after
    assert "(6 done already, 0 to fly)" in again.stderr


def _dask(*args) -> list[str]:
    return [str(Path(sys.executable).parent / "dask"), *args]


@pytest.mark.slow
def test_a_worker_killed_mid_run_costs_that_run_only(compiled, tmp_path):
    from dask.distributed import Client

    sched_file = tmp_path / "scheduler.json"
    procs = {}
    log = open(tmp_path / "dask.log", "w")
    try:
        procs["scheduler"] = subprocess.Popen(
            _dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file",
                  str(sched_file)), stdout=log, stderr=log, start_new_session=True)
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        for name in ("a", "b"):
            procs[name] = subprocess.Popen(
                _dask("worker", "--scheduler-file", str(sched_file), "--nthreads", "1", "--no-nanny",
                      "--no-dashboard", "--name", name), cwd=REPO, stdout=log, stderr=log, start_new_session=True)
        client = Client(scheduler_file=str(sched_file), timeout="30s")
        client.wait_for_workers(2, timeout=120)
        address = client.scheduler.address
        out = tmp_path / "c"
        campaign = subprocess.Popen(_campaign_cmd(out, "--runs", "4", "--scheduler", address, "--no-tracks",
                                                  "--no-progress"),
                                    cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        victim_key = None   # the first run seen in flight, on whichever worker took it
        deadline = time.monotonic() + 300
        while victim_key is None and time.monotonic() < deadline and campaign.poll() is None:
            names = {a: w["name"] for a, w in client.scheduler_info()["workers"].items()}
            for addr, keys in client.processing().items():
                runs = [k for k in keys if str(k).startswith("run-")]
                if runs and addr in names:
                    victim_key, victim_addr, victim_name = runs[0], addr, names[addr]
                    break
            time.sleep(0.05)
        if victim_key is None:     # say why: the campaign's own error, if it stopped
            ended = campaign.poll()
            why = campaign.stderr.read()[-1500:] if ended is not None else "still running after 300 s"
            pytest.fail(f"no run reached a worker (campaign exit {ended}): {why}")
        os.kill(procs[victim_name].pid, signal.SIGKILL)   # that worker dies mid-run
        procs[victim_name].wait()
        stdout, stderr = campaign.communicate(timeout=600)
        assert campaign.returncode == 0, stderr[-2000:]
        recs = _lines(out / "runs.jsonl")
        keys = [r["key"] for r in recs]
        assert sorted(keys) == sorted(f"s1-g0-r{k}-50ep-mass" for k in range(4))
        lost = next(r for r in recs if victim_key.startswith(f"run-{r['key']}-"))
        assert lost["worker"] != victim_addr              # flown again, on the other worker
        other = "b" if victim_name == "a" else "a"
        survivor = next(a for a, w in client.scheduler_info()["workers"].items() if w["name"] == other)
        assert lost["worker"] == survivor
        client.close()
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
        log.close()
