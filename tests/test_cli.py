"""The `sm2p` entry point: every subcommand has --help; user errors are one line and exit code 2."""
import subprocess
import sys

import pytest

from companion.cli import build_parser, main


def _subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sorted(sub.choices)


def test_every_subcommand_has_help(capsys):
    names = _subcommands()
    assert {"fly", "bench"} <= set(names)
    for name in names:
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        assert "usage: sm2p" in capsys.readouterr().out


@pytest.mark.parametrize("argv,needle", [
    (["no-such-command"], "invalid choice"),
    (["fly", "--scenario", "/nonexistent/s.toml"], "/nonexistent/s.toml: scenario file not found"),
    (["fly", "--terrain", "/nonexistent/t.obj"], "/nonexistent/t.obj: terrain file not found"),
    (["fly", "--budget", "many"], "argument --budget"),
    (["companion", "--connect", "tcp:host"], "--connect tcp:host"),
])
def test_user_errors_are_one_line_exit_2(capsys, argv, needle):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err


def test_console_script_runs_as_a_process():
    out = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--scenario", "/nonexistent.toml"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "scenario file not found" in out.stderr


@pytest.mark.slow
@pytest.mark.real_terrain  # the bench reads the real mesh when it lies beside the repository
def test_bench_world_prints_one_json_line(capsys):
    import json

    code = main(["bench", "world", "--particles", "2000"])
    assert code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    row = json.loads(lines[0])
    for key in ("collide_10k_ms", "step_10k_ms", "lz_build_s", "lz_cached_s"):
        assert row[key] > 0
    # The count against an uncached build of the same terrain; the cache timing itself is a benchmark figure.
    from scenarios.bench_world import default_bench_terrain
    from scenarios.landing_zones import landing_zones
    from scenarios.world import load_world

    mesh = load_world("1", terrain=default_bench_terrain()).terrain.mesh()
    assert row["lz_count"] == len(landing_zones(mesh, use_cache=False)) > 0
    assert row["lz_cache_hit"] is True


def test_output_paths_are_checked_with_one_line_naming_the_flag(tmp_path):
    import os

    from scenarios.cli_types import output_dir, output_file
    from scenarios.errors import UserError

    made = output_dir("--out-dir", tmp_path / "a" / "b")
    assert made.is_dir() and made == tmp_path / "a" / "b"
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError, match=r"^--out-dir .*/file/sub: cannot create \("):
        output_dir("--out-dir", tmp_path / "file" / "sub")
    assert output_file("--out", tmp_path / "plan.jsonl") == tmp_path / "plan.jsonl"
    with pytest.raises(UserError, match=r"^--out .*/missing/x.png: directory .*/missing does not exist$"):
        output_file("--out", tmp_path / "missing" / "x.png")
    with pytest.raises(UserError, match=r"^--out .*/a: is a directory$"):
        output_file("--out", tmp_path / "a")
    if os.geteuid() != 0:   # root writes anywhere: the permission checks cannot fail for it
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(UserError, match="not writable"):
            output_dir("--out", locked)
        with pytest.raises(UserError, match="is not writable"):
            output_file("--out", locked / "x.png")
