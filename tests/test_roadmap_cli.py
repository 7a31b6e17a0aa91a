"""`sm2p roadmap build|check` end to end on the embedded terrain (small budgets)."""
from __future__ import annotations

import json

import pytest

from companion.cli import main


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("roadmap") / "g.npz"
    code = main(["roadmap", "build", "--scenario", "1", "--seed", "3", "--dense-milestones", "1500",
                 "--seconds", "60", "--out", str(out)])
    return code, out


def test_build_writes_a_file_and_reports_it(built, capsys):
    code, out = built
    assert code == 0 and out.exists()


def test_check_prints_one_json_line_and_its_exit_code_follows_the_properties(built, capsys):
    _, out = built
    capsys.readouterr()
    code = main(["roadmap", "check", str(out)])
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    result = json.loads(lines[0])
    for key in ("vertices", "edges", "edge_collisions", "coverage", "connected", "stretch_p95"):
        assert key in result
    assert result["edge_collisions"] == 0 and result["connected"]
    assert code == (0 if result["ok"] else 1)
    assert result["failed"] == [] or code == 1


@pytest.mark.real_terrain
def test_check_against_another_terrain_is_a_one_line_error(built, capsys, tmp_path):
    from test_roadmap_support import REAL_TERRAIN

    _, out = built
    if not REAL_TERRAIN.exists():
        pytest.skip("needs a second terrain: the real one")
    capsys.readouterr()
    code = main(["roadmap", "check", str(out), "--terrain", str(REAL_TERRAIN)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "built for other terrain" in err[0]


def test_build_flags_are_checked(tmp_path, capsys):
    assert main(["roadmap", "build", "--out", str(tmp_path / "g.txt")]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["roadmap", "build", "--out", str(tmp_path / "missing" / "g.npz")]) == 2
    assert main(["roadmap", "check", str(tmp_path / "none.npz")]) == 2
    assert "no such roadmap file" in capsys.readouterr().err
