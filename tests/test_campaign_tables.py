"""The campaign's bookkeeping without flying: intervals against hand computations, Tables 1-5 and the
failure analysis recomputed by hand from a small runs.jsonl, the store's loss-free appends, and the
one-line user errors."""
from __future__ import annotations

import csv
import json
import math
import os

import pytest

from companion.campaign import paper, tables
from companion.campaign.config import Budget, Plan, Settings, parse_budgets, run_key
from companion.campaign.stats import bootstrap_half_width, mean_ci, t_half_width, wilson
from companion.campaign.store import RunStore, read_runs
from companion.cli import main
from scenarios.errors import UserError


# ----- intervals --------------------------------------------------------------------------------
def test_wilson_interval_matches_a_hand_computation():
    # 7 of 8: p = 0.875, z^2 = 3.841459; centre = (p + z^2/16) / (1 + z^2/8);
    # half = z sqrt(p q / 8 + z^2 / 256) / (1 + z^2/8)
    z = 1.959963984540054
    denom = 1 + z * z / 8
    centre = (0.875 + z * z / 16) / denom
    half = z * math.sqrt(0.875 * 0.125 / 8 + z * z / 256) / denom
    lo, hi = wilson(7, 8)
    assert (round(lo, 4), round(hi, 4)) == (round(centre - half, 4), round(centre + half, 4)) == (0.5291, 0.9776)
    assert wilson(0, 2) == pytest.approx((0.0, 0.6576), abs=1e-4)       # 0 of 2: upper z^2/(n + z^2)
    assert wilson(0, 2)[1] == pytest.approx(z * z / (2 + z * z), abs=1e-12)
    assert wilson(10, 10)[0] == pytest.approx(10 / (10 + z * z), abs=1e-12)


def test_t_interval_matches_a_hand_computation():
    # [1, 2, 3, 4]: mean 2.5, s = sqrt(5/3), t(0.975, 3) = 3.182446
    assert t_half_width([1, 2, 3, 4]) == pytest.approx(3.182446305 * math.sqrt(5 / 3) / 2, rel=1e-6)
    assert mean_ci([5.0]) == (5.0, None)
    m, h = mean_ci([1, 2, 3, 4], method="bootstrap")
    assert m == 2.5 and 0.5 < h < 2.0                      # narrower than t's 2.05 for n = 4, seeded
    assert bootstrap_half_width([1, 2, 3, 4]) == h


# ----- tables -----------------------------------------------------------------------------------
def _rec(scenario, graph, seed, success, steps, reward, bonus=0.0, cause=None, victim="Victim #1", budget="1s",
         region="mass"):
    key = run_key(scenario, graph, seed, Budget.from_label(budget), region)
    return {"key": key, "scenario": scenario, "graph": graph, "run_seed": seed, "budget": budget, "region": region,
            "success": success, "outcome": "success" if success else "failure",
            "cause": "goal" if success else cause, "detail": None if success else f"{cause} at step {steps}",
            "steps": steps, "discounted_reward": reward, "discounted_reward_with_landing": reward + bonus,
            "victim_chosen": victim, "replay": f"sm2p plan --scenario {scenario} --seed {seed} --runs 1"}


RECORDS = [
    _rec("1", 0, 0, True, 200, -300.0, 3000.0),
    _rec("1", 0, 1, True, 180, -250.0, 3100.0),
    _rec("1", 1, 0, False, 40, -50200.0, cause="terrain"),
    _rec("1", 1, 1, True, 220, -400.0, 2800.0),
    _rec("3", 0, 0, True, 210, -350.0, 2900.0, victim="Victim #3"),
    _rec("3", 0, 1, False, 300, -500.0, 2500.0, cause="fuel", victim="Victim #2"),
    _rec("3", 1, 0, True, 190, -330.0, 3000.0, victim="Victim #3"),
]


def test_table1_numbers_recomputed_by_hand(tmp_path):
    md = tables.write_all(RECORDS, tmp_path)
    rows = {r["scenario"]: r for r in csv.DictReader(open(tmp_path / "table1.csv"))}
    s1 = rows["1"]
    assert int(s1["runs"]) == 4 and int(s1["successes"]) == 3
    assert float(s1["success_rate"]) == 0.75
    lo, hi = wilson(3, 4)
    assert float(s1["success_lo"]) == pytest.approx(lo) and float(s1["success_hi"]) == pytest.approx(hi)
    steps = [200, 180, 40, 220]
    mean = sum(steps) / 4
    sd = math.sqrt(sum((x - mean) ** 2 for x in steps) / 3)
    assert float(s1["mean_steps"]) == mean == 160.0
    assert float(s1["steps_ci"]) == pytest.approx(3.182446305 * sd / 2, rel=1e-6)
    assert float(s1["mean_reward"]) == pytest.approx((-300 - 250 - 50200 - 400) / 4)
    assert float(s1["mean_reward_with_landing"]) == pytest.approx((2700 + 2850 - 50200 + 2400) / 4)
    # The paper's figures beside ours, with the difference
    assert float(s1["paper_success_rate"]) == 0.968 and float(s1["success_diff_pp"]) == pytest.approx(75 - 96.8)
    assert float(s1["paper_steps"]) == 197.4 and float(s1["steps_diff"]) == pytest.approx(160 - 197.4)
    assert float(s1["paper_reward"]) == -385.8
    assert float(s1["reward_diff"]) == pytest.approx((-300 - 250 - 50200 - 400) / 4 + 385.8)
    assert float(rows["3"]["success_rate"]) == pytest.approx(2 / 3)
    # The paper's layout: scenario, success, steps, reward (headline: no landing bonus), ours with it
    header = md["table1"].splitlines()[0]
    assert header.index("Success rate") < header.index("Avg. num steps") < header.index(
        "Avg. total discounted reward") < header.index("with landing bonus")
    assert "| 1 | 4 | 75.0 % (" in md["table1"] and "| 96.8 % | -21.8 pp |" in md["table1"]
    assert (tmp_path / "report.md").read_text().count("## Table") == 5


def test_tables_2_to_4_per_graph_and_table_5_victims(tmp_path):
    tables.write_all(RECORDS, tmp_path)
    t2 = list(csv.DictReader(open(tmp_path / "table2.csv")))
    assert [(r["graph"], r["roadmap_seed"], r["runs"], r["successes"]) for r in t2] == [("1", "0", "2", "2"),
                                                                                        ("2", "1", "2", "1")]
    assert float(t2[0]["mean_steps"]) == 190.0 and float(t2[0]["paper_steps"]) == paper.BY_GRAPH["1"][1][1]
    assert float(t2[1]["paper_success_rate"]) == paper.BY_GRAPH["1"][2][0] / 100
    assert (tmp_path / "table3.md").read_text().endswith("No scenario 2 runs.\n")
    t5 = list(csv.DictReader(open(tmp_path / "table5.csv")))
    assert [(r["graph"], r["chosen Victim #2"], r["chosen Victim #3"]) for r in t5] == [("1", "1", "1"),
                                                                                        ("2", "0", "1")]
    assert float(t5[0]["victim3_rate"]) == 0.5 and float(t5[0]["paper_victim3_rate"]) == 0.93
    assert float(t5[0]["victim3_lo"]) == pytest.approx(wilson(1, 2)[0])


def test_failure_analysis_lists_causes_and_the_replay_of_each_failed_run(tmp_path):
    md = tables.write_all(RECORDS, tmp_path)
    counts = {r["scenario"]: r for r in csv.DictReader(open(tmp_path / "failures.csv"))}
    assert counts["1"]["failures"] == "1" and counts["1"]["terrain"] == "1" and counts["1"]["fuel"] == "0"
    assert counts["3"]["fuel"] == "1" and counts["3"]["runs"] == "3"
    failed = list(csv.DictReader(open(tmp_path / "failed_runs.csv")))
    assert [r["key"] for r in failed] == ["s1-g1-r0-1s-mass", "s3-g0-r1-1s-mass"]
    assert failed[0]["replay"] == "sm2p plan --scenario 1 --seed 0 --runs 1"
    assert "`sm2p plan --scenario 3 --seed 1 --runs 1`" in md["failures"]


def test_a_row_per_budget_and_region_when_several_ran(tmp_path):
    recs = [_rec("1", 0, s, s % 2 == 0, 100 + s, -10.0 * s, cause="step_limit", budget=b, region=g)
            for b in ("0.25s", "1s") for g in ("mass", "mean") for s in range(3)]
    rows = tables.table1(recs)
    assert [(r["budget"], r["region"], r["runs"], r["successes"]) for r in rows] == [
        ("0.25s", "mass", 3, 2), ("0.25s", "mean", 3, 2), ("1s", "mass", 3, 2), ("1s", "mean", 3, 2)]
    md = tables.results_md(rows, "scenario", "Scenario")
    assert md.splitlines()[0].startswith("| Scenario | budget | region | runs |")
    from companion.campaign import pictures

    paths = pictures.write_all(recs, tmp_path, world_for=None)
    assert {p.name for p in paths} == {"success_vs_budget.png", "steps.png", "failure_causes.png"}
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)


# ----- the store --------------------------------------------------------------------------------
def test_store_appends_whole_lines_skips_known_keys_and_cuts_a_torn_line(tmp_path, capsys):
    settings = Settings(guide="straight")
    with RunStore(tmp_path, settings) as store:
        assert store.append(RECORDS[0]) and store.append(RECORDS[1])
        assert not store.append(dict(RECORDS[0], steps=1))         # a key on disk is never appended again
    path = tmp_path / "runs.jsonl"
    good = path.read_bytes()
    with open(path, "ab") as fh:                                     # what a crash mid-write could leave
        fh.write(b'{"key": "s1-g9-r9-1s-mass", "steps"')
    with RunStore(tmp_path, settings) as store:
        assert store.done == {RECORDS[0]["key"], RECORDS[1]["key"]}
        assert "torn last line" in capsys.readouterr().err
        assert path.read_bytes() == good
        store.append(RECORDS[2])
    lines = path.read_text().splitlines()
    assert [json.loads(x)["key"] for x in lines] == [r["key"] for r in RECORDS[:3]]
    assert json.loads(lines[0])["steps"] == 200
    assert [r["key"] for r in read_runs(path)] == [r["key"] for r in RECORDS[:3]]


def test_store_refuses_another_configuration_and_a_second_writer(tmp_path):
    with RunStore(tmp_path, Settings(particles=500)):
        with pytest.raises(UserError, match="another campaign is writing"):
            RunStore(tmp_path, Settings(particles=500))
    with pytest.raises(UserError, match=r"another configuration \(particles: 500 there, 2000 here\)"):
        RunStore(tmp_path, Settings(particles=2000))


def test_keys_name_every_dimension_and_plans_cover_them_once(tmp_path):
    b = parse_budgets(None, "0.25,0.5,1", None)
    assert [x.label for x in b] == ["0.25s", "0.5s", "1s"]
    assert [x.label for x in parse_budgets(None, None, "50,200")] == ["50ep", "200ep"]
    plan = Plan(("1", "3"), 2, 3, 10, b, ("mass", "mean"), Settings(), tmp_path)
    keys = [s.key for s in plan.specs()]
    assert len(keys) == len(set(keys)) == 2 * 2 * 3 * 3 * 2
    assert keys[0] == "s1-g0-r10-0.25s-mass" and "s3-g1-r12-1s-mean" in keys
    assert {s.run_seed for s in plan.specs()} == {10, 11, 12}


@pytest.mark.parametrize("argv,needle", [
    (["campaign", "--scenarios", "1,4"], "--scenarios 1,4: '4' is not one of the paper's scenarios"),
    (["campaign", "--budget", "1", "--episodes", "50"], "use one of --budget, --budgets and --episodes"),
    (["campaign", "--budgets", "0.5,x"], "--budgets x: expected seconds per step"),
    (["campaign", "--episodes", "0"], "--episodes 0: must be positive"),
    (["campaign", "--region", "median"], "--region median: 'median' is not mass or mean"),
    (["campaign", "--terrain", "/nonexistent/t.obj"], "--terrain /nonexistent/t.obj: file not found"),
    (["campaign", "--guide", "straight", "--graphs", "3"], "--graphs 3: the straight-line guide has no roadmap"),
    (["campaign", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler: use either --workers"),
    (["campaign", "--via", "carrier-pigeon"], "argument --via"),
    (["campaign", "--pilot-deviation", "0.1"], "--pilot-deviation: only with --via mavlink"),
    (["campaign", "--via", "mavlink", "--pilot-delay", "1.5"], "--pilot-delay 1.5: a probability must be within [0, 1]"),
    (["campaign", "--deviation-model", "0.2"], "--deviation-model: only with --via mavlink"),
    (["campaign", "--via", "mavlink", "--deviation-model", "1"], "--deviation-model 1: a probability must be within [0, 1)"),
])
def test_user_errors_are_one_line_exit_2(capsys, tmp_path, argv, needle):
    try:
        code = main([*argv, "--out", str(tmp_path / "c")])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_another_configuration_in_the_same_folder_is_one_line_exit_2(capsys, tmp_path):
    RunStore(tmp_path, Settings(guide="straight", particles=300)).close()
    code = main(["campaign", "--guide", "straight", "--graphs", "1", "--particles", "200", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0] == (f"sm2p campaign: error: --out {tmp_path}: holds a campaign of another configuration "
                      f"(particles: 300 there, 200 here); use another --out")
    assert not (tmp_path / "runs.jsonl").exists() or os.path.getsize(tmp_path / "runs.jsonl") == 0


def test_a_folder_older_than_the_pilot_settings_resumes_with_the_default_pilot_only(tmp_path):
    """campaign.json written before the pilot keys existed: the same configuration with the pilot who
    always follows resumes, a deviating pilot is another configuration."""
    old = {k: v for k, v in Settings(via="mavlink").to_dict().items() if not k.startswith("pilot")}
    (tmp_path / "campaign.json").write_text(json.dumps({"schema": "sm2p.campaign/1", "settings": old}))
    RunStore(tmp_path, Settings(via="mavlink")).close()
    with pytest.raises(UserError, match=r"pilot_deviation: 0.0 there, 0.2 here"):
        RunStore(tmp_path, Settings(via="mavlink", pilot_deviation=0.2))
    with pytest.raises(UserError, match=r"deviation_model: 0.1 there, 0.2 here"):
        RunStore(tmp_path, Settings(via="mavlink", deviation_model=0.2))


def test_the_pilot_reaches_sm2p_fly_and_the_report(tmp_path):
    """The flight's command line, read back by `sm2p fly`'s own parser, carries the folder's pilot; the
    report says which pilot flew."""
    from companion.campaign.config import RunSpec
    from companion.campaign.flights import fly_command
    from companion.cli import build_parser

    settings = Settings(via="mavlink", pilot_deviation=0.2, pilot_delay=0.05)
    spec = RunSpec("s1-g0-r3-50ep-mass", "1", 0, 3, Budget("ep", 50.0), "mass", settings, str(tmp_path))
    cmd = fly_command(spec)
    args = build_parser().parse_args(cmd[cmd.index("fly"):])
    assert (args.pilot_deviation, args.pilot_delay, args.seed, args.episodes) == (0.2, 0.05, 3, 50)
    assert args.deviation_model == 0.1                                  # sm2p fly's default, by default
    plain = fly_command(RunSpec(spec.key, "1", 0, 3, Budget("ep", 50.0), "mass", Settings(via="mavlink"), str(tmp_path)))
    assert not any(a.startswith("--pilot") for a in plain)
    told = fly_command(RunSpec(spec.key, "1", 0, 3, Budget("ep", 50.0), "mass",
                               Settings(via="mavlink", pilot_deviation=0.2, deviation_model=0.2), str(tmp_path)))
    assert build_parser().parse_args(told[told.index("fly"):]).deviation_model == 0.2
    line = tables.settings_line(settings.to_dict())
    assert "another action w.p. 0.2, the previous advice w.p. 0.05; the companion expects another action w.p. 0.1" in line
    assert "the advice flown as given" in tables.settings_line(Settings().to_dict())


def test_bench_overheads_split_a_runs_time_by_hand():
    from companion.campaign.cli import run_overheads

    # worker w1: ready at 100; run a starts 101 (1 s dispatch), spends 10 s on the worker of which the closed
    # loop took 9 (planning 6), result received 0.5 s after; run b starts 0.2 s after a finished.
    # worker w2 finished loading at 104 and started run c at 104.3: its wait counts from its own
    # readiness, not from w1's (nor is it free before it was ready).
    recs = [{"key": "a", "worker": "w1", "started_at": 101.0, "finished_at": 111.0, "wall_time_s": 9.0,
             "planning_s": 6.0},
            {"key": "b", "worker": "w1", "started_at": 111.2, "finished_at": 115.2, "wall_time_s": 4.0,
             "planning_s": 3.5},
            {"key": "c", "worker": "w2", "started_at": 104.3, "finished_at": 110.3, "wall_time_s": 6.0,
             "planning_s": 2.0}]
    over = run_overheads(recs, {"a": 111.5, "b": 115.3, "c": 110.3}, ready_at={"w1": 100.0, "w2": 104.0})
    assert over == [pytest.approx((1.0 + 1.0 + 0.5, 3.0)), pytest.approx((0.2 + 0.0 + 0.1, 0.5)),
                    pytest.approx((0.3, 4.0))]


def test_the_terrain_file_binds_the_folder_by_its_content(tmp_path, real_terrain_path, capsys):
    import hashlib

    from companion.campaign.config import resolve_terrain

    path, sha = resolve_terrain(str(real_terrain_path))
    assert path == str(real_terrain_path.resolve())
    assert sha == hashlib.sha256(real_terrain_path.read_bytes()).hexdigest()
    RunStore(tmp_path, Settings(guide="straight", terrain=path, terrain_sha256=sha)).close()
    code = main(["campaign", "--guide", "straight", "--graphs", "1", "--out", str(tmp_path)])   # the embedded one
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert f"terrain: {path!r} there, None here" in err
