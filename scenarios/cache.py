"""The on-disk cache for derived data (landing zones, the embedded terrain raster, roadmaps' helpers).

`$SM2P_CACHE_DIR`, else `~/.cache/sm2p`. Writes are atomic (temp file + os.replace) so an interrupted
run never leaves a half-written entry; a corrupted entry is treated as a miss and rebuilt.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from scenarios.atomic import atomic_write


def cache_root() -> Path:
    """`$SM2P_CACHE_DIR`, else `~/.cache/sm2p`, not created (a writer creates what it writes into)."""
    root = os.environ.get("SM2P_CACHE_DIR")
    return Path(root) if root else Path.home() / ".cache" / "sm2p"


def cache_dir() -> Path:
    """`cache_root()`, created."""
    path = cache_root()
    path.mkdir(parents=True, exist_ok=True)
    return path


def save_npz_atomic(path: Path, **arrays: np.ndarray) -> None:
    """Write `arrays` to `path` as .npz through a temporary file in the same directory, synced, then
    moved into place: a reader sees the old file or the whole new one. OSError propagates."""
    with atomic_write(path, "wb", sync=True, make_parents=True) as fh:
        np.savez(fh, **arrays)  # a file object, so numpy does not append ".npz" to the temporary name


def load_npz(path: Path) -> dict[str, np.ndarray] | None:
    """The arrays of a cache entry, or None when it is missing or unreadable (then rebuild it)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception:  # any corruption is a cache miss, never a crash
        return None
