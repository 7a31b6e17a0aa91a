"""`sm2p bench abt` prints one JSON line with the comparison fields; sections can be added."""
import json
import os
import platform

import pytest

pytest.importorskip("pomdp_py")

from companion.cli import main  # noqa: E402
from planners.benchmarks.abt_bench import AbtBenchOptions, run_abt_bench  # noqa: E402


@pytest.mark.slow          # over 10 s even with its kernels compiled: the heli section grows three 3 s trees
def test_bench_abt_prints_one_json_line(capsys):
    code = main(["bench", "abt", "--runs", "1", "--seconds-per-step", "0.02", "--max-steps", "2"])
    assert code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    out = json.loads(lines[0])
    for key in ("abt_sims_per_s", "pomcp_sims_per_s", "sims_ratio", "abt_return", "pomcp_return", "load_1min"):
        assert key in out, key
    assert out["machine"]["cores"] == os.cpu_count() and out["machine"]["python"] == platform.python_version()
    assert out["abt_sims_per_s"] > 0 and out["pomcp_sims_per_s"] > 0


def test_bench_sections_merge():
    out = run_abt_bench(AbtBenchOptions(runs=1, seconds_per_step=0.01, max_steps=1),
                        extra_sections=[lambda options: {"heli_steps_per_s": 1.0, "runs_seen": options.runs}])
    assert out["heli_steps_per_s"] == 1.0 and out["runs_seen"] == 1 and "sims_ratio" in out


def test_bench_rejects_bad_flags(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "abt", "--runs", "0"])
    assert exc.value.code == 2
    assert "--runs" in capsys.readouterr().err
