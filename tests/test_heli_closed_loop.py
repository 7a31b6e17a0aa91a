"""Short closed loops of `sm2p plan`: scenario 1 with the straight-line guide, events of scenario 2."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from planners.belief import BeliefConfig
from planners.heli.mission import MissionOptions, MissionRun, place_blocking_zone
from scenarios.helicopter import Action
from scenarios.world import load_world

FAST = dict(budget_s=None, budget_episodes=256, belief=BeliefConfig(num_particles=800))


@pytest.fixture(scope="module")
def world1():
    return load_world("1")


@pytest.mark.slow
def test_scenario_1_reaches_the_victim_and_the_hospital(world1):
    run = MissionRun(world1, MissionOptions(**FAST, trace=True), seed=0, run=0)
    result = run.fly()
    assert result.success and result.outcome == "goal", result
    assert result.picked_up == ["Victim #1"]
    kinds = [rec["mission"] for rec in run.trace]
    assert "pickup" in kinds and kinds[-1] == "deliver"
    assert result.steps < 300 and result.fuel_left_kg > 0


def test_closed_loop_is_reproducible(world1):
    opts = MissionOptions(**{**FAST, "budget_episodes": 16}, max_steps=25, trace=True)

    def flight(seed):
        run = MissionRun(world1, opts, seed=seed, run=1)
        result = run.fly()
        return result.outcome, result.steps, [(r["action"], r["truth"]) for r in run.trace]

    a, b, c = flight(4), flight(4), flight(5)
    assert a == b
    assert a[2] != c[2]


def test_scenario_2_zone_is_placed_across_the_leg_and_avoided():
    world = load_world("2")
    run = MissionRun(world, MissionOptions(**FAST, max_steps=40), seed=0, run=0)
    result = run.fly()
    assert any("no-fly zone" in e for e in result.events), result.events
    assert result.outcome in ("steps", "goal") and result.outcome != "no_fly_zone"
    zone = world.zones.active_zones()[0]
    assert zone.radius == world.scenario.events[0].radius_m


def test_blocking_zone_placement_is_mission_controls_rule():
    """One rule for the model loop and the SITL's mission control: centred on the track, radius +
    max(1,200 m, 4 steps at the ground speed) ahead (hand-computed)."""
    from scenarios.helicopter import make_state

    east = make_state(100.0, 200.0, 300.0, np.pi / 2, 60.0, 100.0, 800.0)
    z = place_blocking_zone(east, 600.0, "z", -1e3, 1e4, dt_s=5.0)
    assert z.centre == pytest.approx((100.0, 200.0 + 600.0 + 1200.0))        # 4 x 5 s x 60 m/s = 1,200 m
    slow_north = make_state(0.0, 0.0, 300.0, 0.0, 10.0, 100.0, 800.0)
    assert place_blocking_zone(slow_north, 500.0, "z", -1e3, 1e4, dt_s=5.0).centre == pytest.approx((1700.0, 0.0))
    fast = make_state(0.0, 0.0, 300.0, np.pi, 80.0, 100.0, 800.0)            # 4 x 5 x 80 = 1,600 m > 1,200
    assert place_blocking_zone(fast, 600.0, "z", -1e3, 1e4, dt_s=5.0).centre == pytest.approx((-2200.0, 0.0))


@pytest.mark.slow
def test_cli_writes_one_line_per_run_and_a_summary(tmp_path):
    out = tmp_path / "runs.jsonl"
    cmd = [sys.executable, "-m", "companion.cli", "plan", "--scenario", "1", "--runs", "2", "--episodes", "8",
           "--max-steps", "6", "--particles", "300", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["runs"] == 2 and summary["outcomes"] == {"steps": 2}
    lines = out.read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[0])["steps"] == 6
    first = json.loads(lines[0])
    # The paper's loop by default, and every run says what it flew with.
    assert (first["guide"], first["roadmap_seed"], first["mission_solver"], first["region"]) == ("roadmap", 0, "sweep",
                                                                                               "mass")
    assert first["roadmap"].startswith("cache:") and first["roadmap"] == summary["roadmap"]
    assert first["policy_versions"] == 1 and first["victim_chosen"] == "Victim #1" and first["approach_steps"] is None
    assert summary["victims_chosen"] == {"Victim #1": 2} and summary["approach_steps_median"] is None
    assert "outcome" in proc.stderr
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "plan", "--scenario", "7"], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "--scenario 7" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "plan", "--scenario", "1", "--budget", "0"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--budget" in bad.stderr


@pytest.mark.slow
def test_controller_flies_scenario_1_on_the_real_terrain(real_terrain_path):
    world = load_world("1", terrain=str(real_terrain_path))
    options = MissionOptions(controller_only=True, belief=BeliefConfig(num_particles=1000), guide_kind="straight")
    results = [MissionRun(world, options, seed=0, run=k).fly() for k in range(3)]
    assert all(r.success for r in results), [(r.outcome, r.steps) for r in results]


@pytest.mark.slow
def test_cli_jobs_fly_the_same_runs_in_worker_processes(tmp_path):
    """--jobs 2: the runs go to worker processes; a run depends only on (seed, run), so the
    (deterministic) controller-only runs match the serial ones line for line."""
    lines = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"runs{jobs}.jsonl"
        cmd = [sys.executable, "-m", "companion.cli", "plan", "--scenario", "1", "--runs", "3", "--controller-only",
               "--max-steps", "40", "--particles", "300", "--jobs", jobs, "--out", str(out)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout.strip().splitlines()[-1])["jobs"] == int(jobs)
        rows = sorted((json.loads(line) for line in out.read_text().splitlines()), key=lambda r: r["run"])
        lines[jobs] = [(r["run"], r["outcome"], r["steps"], r["discounted_reward"]) for r in rows]
    assert lines["1"] == lines["2"] and [r[0] for r in lines["2"]] == [0, 1, 2]


def test_a_failed_landing_records_why(world1):
    run = MissionRun(world1, MissionOptions(**FAST), seed=0, run=0)
    zone = run.guide.mission_action(run.belief.particles).zone_id  # the first leg's target zone
    run.truth[4] = 25.0  # too fast, wherever it is
    _, reward, outcome = run._truth_step(Action.LAND, zone, 7)
    assert outcome == "land_failed" and reward == MissionOptions().pomdp.rewards.land_failure
    assert run.events[-1].startswith("t=7: land failed:") and "25.0 m/s" in run.events[-1]


def _spy_decisions(run):
    """(truth, belief mean, decision) at every step of `run`."""
    seen, decide = [], run.agent.decide

    def spy(changed=False, zones=(), truth=None):
        decision = decide(changed, zones, truth=truth)
        seen.append((run.truth.copy(), run.belief.mean(), decision))
        return decision
    run.agent.decide = spy
    return seen


def _steered_on(states, seen) -> list[bool]:
    return [int(d.planner.problem.controller_actions(s[None, :])[0]) == int(d.action) for s, d in zip(states, seen)]


@pytest.mark.parametrize("perfect", [True, False])
def test_perfect_information_steers_the_controller_on_the_true_state(world1, perfect):
    """--perfect-information: every action is the controller's at the true state; without it, at the
    belief mean (the two differ somewhere in the first 60 steps, so either assertion can fail)."""
    options = MissionOptions(**FAST, controller_only=True, perfect_information=perfect, max_steps=60)
    run = MissionRun(world1, options, seed=0, run=0)
    seen = _spy_decisions(run)
    run.fly()
    decisions = [d for _, _, d in seen]
    on_truth = _steered_on([t for t, _, _ in seen], decisions)
    on_mean = _steered_on([m for _, m, _ in seen], decisions)
    assert len(seen) >= 40
    if perfect:
        assert all(on_truth) and not all(on_mean)
    else:
        assert all(on_mean) and not all(on_truth)


def test_perfect_information_needs_the_controller_baseline(tmp_path):
    with pytest.raises(ValueError, match="controller_only"):
        MissionOptions(perfect_information=True)
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "plan", "--scenario", "1", "--perfect-information",
                          "--out", str(tmp_path / "x.jsonl")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--perfect-information" in bad.stderr and "Traceback" not in bad.stderr


def test_a_pick_up_in_progress_sticks_until_a_new_mission_policy_says_otherwise(world1):
    """The agent keeps a pick-up it is flying when the guide's next action is a move read from the same
    policy version (the approach left the victim's region), and takes the move when it comes from a
    newer version (a mission planner in its own thread answers an announcement a step later: the old
    pick-up's zone then no longer matched the guide's table, and the run raised)."""
    from dataclasses import replace

    run = MissionRun(world1, MissionOptions(**FAST, guide_kind="straight"), seed=0, run=0)
    agent, real = run.agent, run.agent.guide
    tn, te, _ = real.guide.leg.points[-1]
    near = np.repeat(np.array([[tn - 300.0, te, 300.0, 0.0, 20.0, 80.0, 800.0]]), 50, axis=0)
    pick = replace(real.mission_action(near), detail={"policy_version": 1})
    move = replace(real.mission_action(run.belief.particles), detail={"policy_version": 1})
    assert pick.kind == "pickup" and move.kind == "move"

    class Scripted:
        def __init__(self, actions):
            self.actions = list(actions)

        def mission_action(self, particles):
            return self.actions.pop(0)

        def __getattr__(self, name):
            return getattr(real, name)

    agent.guide = Scripted([pick, move, replace(move, detail={"policy_version": 2})])
    assert agent.decide().mission_action is pick
    assert agent.decide().mission_action is pick             # same policy: the pick-up sticks
    assert agent.decide().mission_action.detail["policy_version"] == 2   # a newer one: the move
    agent.close()
