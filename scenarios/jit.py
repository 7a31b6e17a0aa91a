"""numba's settings, in one place, before anything compiles (imported first by `scenarios` and
`planners`, the packages that hold `@njit(cache=True)` kernels).

The compiled-code cache is keyed by the sources. numba's own cache checks only the source file of the
kernel it compiles: a kernel that inlines a function from another module (`noisy_eq2_step` of
scenarios/helicopter.py inside planners/belief.py and planners/heli/kernels.py) or bakes in another
module's constants kept its stale machine code when that other module changed, so the SITL and the
belief could fly different models. (The steering and model parameters are record arguments now,
whose layout is part of the compiled signature.)
Here NUMBA_CACHE_DIR is set -- unless the user has set it -- to `<cache>/numba/<key>`, where `<cache>`
is `$SM2P_CACHE_DIR` (else `~/.cache/sm2p`) and `<key>` a hash of numba's and Python's versions and of
the source of every project module that uses numba together with every project module those import,
transitively. Any edit of one of them is another directory: everything is compiled afresh, nothing
stale can be loaded. (Old directories are left for the user to delete; each is a few MB.)

FASTMATH is the kernels' fast-math flag set: fastmath=True includes `nnan` and `ninf`, under which
a computation with an infinity is undefined, and several kernels use ±inf on purpose (a guide without
a descent limit, an empty obstacle or zone set, the running minimum of a clearance).
"""
from __future__ import annotations

import hashlib
import os
import re
import sys
from importlib import metadata
from pathlib import Path

# LLVM fast-math flags without nnan/ninf: no signed zeros, reciprocal, contraction, approximate
# functions, reassociation. (A plain set: numba's option parser does not take a frozenset.)
FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("scenarios", "planners", "companion", "sim_bridge")
_USES_NUMBA = re.compile(r"^\s*(?:from\s+numba[\s.]|import\s+numba\b)", re.M)
_IMPORTS = re.compile(r"^\s*(?:from|import)\s+((?:%s)(?:\.\w+)*)" % "|".join(PACKAGES), re.M)


def _module_file(root: Path, name: str) -> Path | None:
    base = root.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def kernel_sources(root: Path = ROOT) -> list[Path]:
    """Every project module that uses numba, and every project module those import (transitively)."""
    texts = {p: p.read_text(encoding="utf-8", errors="replace")
             for pkg in PACKAGES if (root / pkg).is_dir() for p in sorted((root / pkg).rglob("*.py"))}
    todo = [p for p, text in texts.items() if _USES_NUMBA.search(text)]
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for name in _IMPORTS.findall(texts[path]):
            parts = name.split(".")
            # `from planners.heli import config` names a module one level down: take both.
            for k in range(1, len(parts) + 1):
                found = _module_file(root, ".".join(parts[:k]))
                if found is not None and found in texts and found not in seen:
                    todo.append(found)
    return sorted(seen)


def cache_key(root: Path = ROOT) -> str:
    h = hashlib.sha256()
    try:
        numba_version = metadata.version("numba")
    except metadata.PackageNotFoundError:
        numba_version = "none"
    h.update(f"numba {numba_version} python {sys.version}\n".encode())
    for path in kernel_sources(root):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def keyed_cache_dir(root: Path = ROOT) -> Path:
    base = os.environ.get("SM2P_CACHE_DIR")
    return (Path(base) if base else Path.home() / ".cache" / "sm2p") / "numba" / cache_key(root)


def configure() -> str:
    """Set NUMBA_CACHE_DIR (unless the user did) before numba reads it; the directory in use."""
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    if not chosen:
        chosen = str(keyed_cache_dir())
        os.environ["NUMBA_CACHE_DIR"] = chosen
    numba_config = sys.modules.get("numba.core.config")
    if numba_config is not None and getattr(numba_config, "CACHE_DIR", None) != chosen:
        numba_config.CACHE_DIR = chosen    # numba was imported first: it read its settings already
    return chosen


CACHE_DIR = configure()


def _warm_marker() -> Path:
    # Per checkout: numba's index also checks each source file's time stamp, so a second checkout of the
    # same sources shares the directory but recompiles.
    return Path(CACHE_DIR) / f".sm2p-warm-{hashlib.sha256(str(ROOT).encode()).hexdigest()[:12]}"


def mark_kernels_warm() -> None:
    """A warm-up of the planner finished in this cache directory (its kernels are compiled and saved)."""
    try:
        _warm_marker().parent.mkdir(parents=True, exist_ok=True)
        _warm_marker().touch()
    except OSError:
        pass      # a read-only cache: the next start compiles in a child again, which is only slower


def kernels_warm() -> bool:
    """Has a warm-up of this checkout's kernels finished in the cache directory in use? (A hint for how
    to warm up, never for correctness: numba itself decides what it can load.)"""
    return _warm_marker().is_file()
