"""scenarios.atomic: a reader sees the old file or the whole new one, never a part, and no temporary
file is left behind either way."""
from __future__ import annotations

import os
import stat

import pytest

from scenarios.atomic import atomic_write, ordinary_file_mode


def test_a_clean_write_replaces_the_file_and_leaves_nothing_else(tmp_path):
    path = tmp_path / "out.json"
    path.write_text("old")
    with atomic_write(path, "w", sync=True) as fh:
        fh.write("new ")
        assert path.read_text() == "old"        # not visible until the block ends
        fh.write("text")
    assert path.read_text() == "new text"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_an_error_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "cache.npz"
    path.write_bytes(b"old bytes")
    with pytest.raises(RuntimeError):
        with atomic_write(path, "wb") as fh:
            fh.write(b"half")
            raise RuntimeError("interrupted")
    assert path.read_bytes() == b"old bytes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache.npz"]


def test_permissions_and_parents(tmp_path):
    path = tmp_path / "a" / "b" / "map.png"
    with atomic_write(path, "wb", make_parents=True, permissions=0o644) as fh:
        fh.write(b"\x89PNG")
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o644 and path.read_bytes() == b"\x89PNG"
    old = os.umask(0o027)
    try:
        assert ordinary_file_mode() == 0o640
        with atomic_write(tmp_path / "plain", "w", permissions=ordinary_file_mode()) as fh:
            fh.write("x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "plain").st_mode) == 0o640
    with atomic_write(tmp_path / "private", "w") as fh:   # mkstemp's own mode when none is asked for
        fh.write("x")
    assert stat.S_IMODE(os.stat(tmp_path / "private").st_mode) == 0o600
    # An append cannot be atomic: refused before any temporary file exists.
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(ValueError, match="mode must be 'w' or 'wb'"):
        atomic_write(tmp_path / "x", "a").__enter__()
    assert sorted(p.name for p in tmp_path.iterdir()) == before
