"""`sm2p bench companion` warms the companion up with a one-step lockstep flight of the same world before
its timed real-time flight (on a cold compiled-code cache the companion used to prepare while the
SITL flew, and a 40-step bench measured no advice at all). The two flights are faked here: what is
checked is which flights the bench starts, in which order, with which world."""
import json
import subprocess
from argparse import Namespace
from pathlib import Path

import companion.bench as bench


def _args(**kw):
    base = dict(scenario="2", speedup=5.0, budget=0.4, steps=3, terrain="/data/t.obj", flood_at=20,
                flood_rate=0.0, flood_seconds=10.0)
    base.update(kw)
    return Namespace(**base)


def _fake_flights(monkeypatch, warm_up_code=3, warm_up_stderr=""):
    started: list[tuple[str, list[str]]] = []

    real_run = subprocess.run

    def fake_run(cmd, *a, **kw):
        if "companion.cli" not in cmd:   # anything else (the machine's description) runs for real
            return real_run(cmd, *a, **kw)
        started.append(("warm-up", cmd))
        return subprocess.CompletedProcess(cmd, warm_up_code, "", warm_up_stderr)

    def fake_fly(cmd, args):
        started.append(("timed", cmd))
        out = Path(cmd[cmd.index("--out-dir") + 1])
        (out / "bench.tlog").write_bytes(b"")
        (out / "bench.json").write_text(json.dumps({"steps": 3, "pilot": {"with_advice": 3}}))
        (out / "bench-companion.json").write_text(json.dumps({"decision_ms": {}}))
        line = {"companion": {"mean_episodes_per_step": 100.0, "mean_belief_update_ms": 1.0}}
        return 3, json.dumps(line) + "\n", "", {}

    monkeypatch.setattr(bench.subprocess, "run", fake_run)
    monkeypatch.setattr(bench, "_fly_with_flood", fake_fly)
    return started


def _flag(cmd, name):
    return cmd[cmd.index(name) + 1] if name in cmd else None


def test_the_warm_up_flight_comes_first_in_lockstep_on_the_same_world(monkeypatch, capsys):
    started = _fake_flights(monkeypatch)
    assert bench.main_bench(_args()) == 0
    assert [kind for kind, _ in started] == ["warm-up", "timed"]
    warm, timed = started[0][1], started[1][1]
    assert "fly" in warm and "--realtime" not in warm and _flag(warm, "--max-steps") == "1"
    assert _flag(timed, "--realtime") == "5" and _flag(timed, "--max-steps") == "3"
    for cmd in (warm, timed):
        assert _flag(cmd, "--scenario") == "2" and _flag(cmd, "--terrain") == "/data/t.obj"
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["warm_up_s"] >= 0 and line["terrain"] == "/data/t.obj" and line["advised_steps"] == 3


def test_without_a_terrain_flag_neither_flight_gets_one(monkeypatch):
    started = _fake_flights(monkeypatch)
    assert bench.main_bench(_args(terrain=None)) == 0
    assert all("--terrain" not in cmd for _, cmd in started)


def test_a_failed_warm_up_stops_the_bench_with_its_exit_code(monkeypatch, capsys):
    started = _fake_flights(monkeypatch, warm_up_code=2, warm_up_stderr="sm2p fly: error: /data/t.obj: terrain file not found\n")
    assert bench.main_bench(_args()) == 2
    assert [kind for kind, _ in started] == ["warm-up"]
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["sm2p fly: error: /data/t.obj: terrain file not found"]
    started.clear()
    _fake_flights(monkeypatch, warm_up_code=1, warm_up_stderr="Traceback ...\n")
    assert bench.main_bench(_args()) == 1
