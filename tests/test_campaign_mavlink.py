"""`sm2p campaign --via mavlink`: each run is `sm2p fly` (the SITL and the companion as processes over
loopback UDP), on a local cluster, each on the port the kernel gave its companion (two flown at the same
time, from two threads, keep to their own ports); the
flights' tlogs stay for `sm2p replay`, whose command the failure analysis gives; the tracks come from
the SITL's outcome file, agree with its tlog and start where the scenario starts."""
from __future__ import annotations

import json
import math
import shlex
from pathlib import Path

import pytest

from companion.campaign import flights
from companion.campaign.config import Budget, RunSpec, Settings, run_key
from companion.cli import main


@pytest.mark.slow
def test_mavlink_campaign_flies_runs_as_sm2p_fly_on_ports_that_never_collide(tmp_path, capsys, world1):
    out = tmp_path / "c"
    code = main(["campaign", "--via", "mavlink", "--scenarios", "1", "--graphs", "1", "--runs", "2",
                 "--episodes", "30", "--guide", "straight", "--particles", "300", "--max-steps", "12",
                 "--workers", "2", "--out", str(out), "--no-progress"])
    captured = capsys.readouterr()
    assert code == 0, captured.err[-3000:]
    recs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert sorted(r["key"] for r in recs) == ["s1-g0-r0-30ep-mass", "s1-g0-r1-30ep-mass"]
    a, b = recs
    # One run to each worker (never more runs in flight than the cluster has threads, so the second goes
    # to the free worker, not behind the first), on two companion ports the kernel handed out.
    assert a["worker"] != b["worker"]
    assert isinstance(a["port"], int) and isinstance(b["port"], int) and a["port"] != b["port"]
    start_n, start_e = float(world1.start_state[0]), float(world1.start_state[1])
    for r in recs:
        assert r["via"] == "mavlink" and r["guide"] == "straight" and 1 <= r["steps"] <= 12
        assert r["cause"] in ("terrain", "obstacle", "no_fly_zone", "landing_failed", "fuel", "step_limit", "goal")
        d = out / "flights" / r["key"]
        assert (d / f"{r['key']}.tlog").stat().st_size > 0 and (d / f"{r['key']}-companion.tlog").stat().st_size > 0
        assert json.loads((d / f"{r['key']}.json").read_text())["steps"] == r["steps"]
        assert not list(d.glob("*-report.html"))          # campaign flights skip the page (--no-report)
        # the track: one point a step, the SITL's truth (its outcome file), starting at the scenario's start;
        # the same points as the tlog's SIM_STATE (read independently, lat/lon back to metres)
        assert abs(len(r["track"]) - r["steps"]) <= 1
        assert math.hypot(r["track"][0][0] - start_n, r["track"][0][1] - start_e) < 1.0
        from_tlog = flights.tlog_track(d / f"{r['key']}.tlog", "1")
        assert len(from_tlog) == len(r["track"])
        assert max(math.hypot(p[0] - q[0], p[1] - q[1]) for p, q in zip(from_tlog, r["track"])) < 1.0
        argv = shlex.split(r["replay"])
        assert argv[:2] == ["sm2p", "replay"] and Path(argv[2]) == d / f"{r['key']}-companion.tlog"
        assert argv[argv.index("--seed") + 1] == str(r["run_seed"])
    failures = (out / "failures.md").read_text()
    for r in recs:
        if not r["success"]:
            assert r["replay"] in failures
    assert (out / "tracks_s1.png").read_bytes()[:4] == b"\x89PNG"
    assert "| 1 | 2 |" in captured.out


@pytest.mark.slow
def test_two_mavlink_flights_at_the_same_time_keep_to_their_own_ports(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    settings = Settings(via="mavlink", guide="straight", particles=300, max_steps=150)   # long enough to overlap
    budget = Budget("ep", 30.0)
    specs = [RunSpec(run_key("1", 0, seed, budget, "mass"), "1", 0, seed, budget, "mass", settings, str(tmp_path))
             for seed in (0, 1)]
    with ThreadPoolExecutor(2) as pool:
        a, b = pool.map(flights.fly, specs)
    # The two companions held their ports at the same time: each companion's tlog spans its link's life
    # (its first BOOT heartbeat, sent once the port is bound, to its last record; the records' own time
    # stamps), and the two spans intersect.
    spans = [_tlog_span(tmp_path / "flights" / r["key"] / f"{r['key']}-companion.tlog") for r in (a, b)]
    assert spans[0][0] < spans[1][1] and spans[1][0] < spans[0][1], spans
    assert isinstance(a["port"], int) and isinstance(b["port"], int) and a["port"] != b["port"]
    for r, seed in ((a, 0), (b, 1)):
        assert r["run_seed"] == seed and 1 <= r["steps"] <= 150
        # each SITL's tlog holds its own flight only: as many SIM_STATE steps as that run flew
        d = tmp_path / "flights" / r["key"]
        assert len(flights.tlog_track(d / f"{r['key']}.tlog", "1")) == len(r["track"])


def _tlog_span(path: Path) -> tuple[float, float]:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path))
    first = last = None
    while (msg := log.recv_match()) is not None:
        first = msg._timestamp if first is None else first
        last = msg._timestamp
    return first, last
