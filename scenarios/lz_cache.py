"""On-disk cache of computed landing zones: one .npz per (terrain content, parameters, algorithm version).

The file holds only plain arrays (no pickles): the triangle indices of every zone (CSR), the scalar
results, and the outlines as WKB bytes so loading needs no polygon union. Anything wrong with a file
(truncated, bad zip CRC, missing or inconsistent arrays, another key) makes `read_zone_arrays` return
None, and the caller rebuilds and overwrites it. Writes are `scenarios.cache.save_npz_atomic`'s, so a
reader never sees half a file; the cache root is `scenarios.cache.cache_dir()`.
"""
from __future__ import annotations

import warnings
import zipfile
from pathlib import Path

import numpy as np

from scenarios.cache import save_npz_atomic

SUBDIR = "landing_zones"

# Arrays a valid file must hold, with their dtype kind and number of dimensions.
SCHEMA = {
    "key": ("U", 0),
    "tri_start": ("i", 1),
    "tri_ids": ("i", 1),
    "wkb_start": ("i", 1),
    "wkb": ("u", 1),
    "area_m2": ("f", 1),
    "centre_en": ("f", 2),
    "touchdown_en": ("f", 2),
    "radius_m": ("f", 1),
    "mean_elevation_m": ("f", 1),
    "touchdown_elevation_m": ("f", 1),
}


def cache_path(cache_dir: Path, key: str) -> Path:
    return Path(cache_dir) / SUBDIR / f"{key}.npz"


def read_zone_arrays(path: Path, key: str, n_faces: int) -> dict[str, np.ndarray] | None:
    """The arrays of a valid cache file for `key`, or None when it is absent or unusable."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in SCHEMA}  # reading every member checks its CRC
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        warnings.warn(f"{path}: unreadable landing-zone cache ({exc.__class__.__name__}); rebuilding",
                      RuntimeWarning, stacklevel=3)
        return None
    problem = _inconsistency(arrays, key, n_faces)
    if problem:
        warnings.warn(f"{path}: invalid landing-zone cache ({problem}); rebuilding", RuntimeWarning, stacklevel=3)
        return None
    return arrays


def _inconsistency(a: dict[str, np.ndarray], key: str, n_faces: int) -> str | None:
    for name, (kind, ndim) in SCHEMA.items():
        if a[name].dtype.kind != kind or a[name].ndim != ndim:
            return f"{name} has dtype {a[name].dtype} and {a[name].ndim} dims"
    if str(a["key"]) != key:
        return "key mismatch"
    k = len(a["radius_m"])
    for name in ("area_m2", "mean_elevation_m", "touchdown_elevation_m"):
        if len(a[name]) != k:
            return f"{name} length"
    for name in ("centre_en", "touchdown_en"):
        if a[name].shape != (k, 2):
            return f"{name} shape"
    for start, data in (("tri_start", "tri_ids"), ("wkb_start", "wkb")):
        s = a[start]
        if len(s) != k + 1 or s[0] != 0 or s[-1] != len(a[data]) or np.any(np.diff(s) <= 0):
            return f"{start} offsets"
    ids = a["tri_ids"]
    if len(ids) and (ids.min() < 0 or ids.max() >= n_faces):
        return "triangle index out of range"
    for name in ("area_m2", "centre_en", "touchdown_en", "radius_m", "mean_elevation_m"):
        if not np.all(np.isfinite(a[name])):
            return f"non-finite {name}"
    return None


def write_zone_arrays(path: Path, arrays: dict[str, np.ndarray]) -> bool:
    """Atomically write the cache file; a read-only or full disk only costs a warning (returns False)."""
    missing = set(SCHEMA) - set(arrays)
    if missing:
        raise ValueError(f"cache arrays missing {sorted(missing)}")
    try:
        save_npz_atomic(path, **arrays)
        return True
    except OSError as exc:
        warnings.warn(f"{path}: cannot write landing-zone cache ({exc}); continuing without it",
                      RuntimeWarning, stacklevel=3)
        return False
