"""Roadmaps on demand: `$SM2P_CACHE_DIR/roadmaps/<key>.npz`, built when missing.

The key covers everything the graph depends on: the world's free space (terrain content hash,
obstacles hash), the mission's sites (start, hospital, victims: names and positions), every build
parameter (`RoadmapConfig`, the seed among them), the file format, the spanner's algorithm version
and OMPL's version. Same key, same graph: a build is deterministic for a seed as long as it ends by
exhausting its sample stream, not by its time budget (the meta records `stop`). Writes are atomic; an
entry that cannot be read is rebuilt with a warning, never trusted.
"""
from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from planners.roadmap.config import RoadmapConfig
from planners.roadmap.roadmap import FORMAT, Roadmap, build_roadmap, site_points
from planners.roadmap.space import FreeSpace
from scenarios.cache import cache_dir
from scenarios.errors import UserError

# Bump when the spanner or the roadmap's construction changes what a seed builds.
ALGORITHM_VERSION = 1
# Graphs built on demand must be a function of the seed, not of the machine's speed: the budget is
# far beyond what a build needs to exhaust its sample stream (25-40 s on a loaded 2-core machine; a
# 60 s budget cut seeds 1 and 2 short there, at about 360 vertices instead of 520).
ON_DEMAND = RoadmapConfig(seconds=900.0)


@dataclass(frozen=True)
class RoadmapChoice:
    """The roadmap a run uses, and where it came from (what each run reports)."""

    roadmap: Roadmap
    label: str            # "cache:<key>" or the file's path
    seed: int | None      # the roadmap seed (None: a file built elsewhere, its own seed in its config)
    built_s: float        # seconds spent building it in this process (0: cache hit or file)


def _ompl_version() -> str:
    try:
        from importlib.metadata import version

        return version("ompl")
    except Exception:  # not installed as a distribution: the key still covers everything else
        return "unknown"


def roadmap_key(world, config: RoadmapConfig) -> str:
    space = FreeSpace.for_world(world, config.ceiling_m, config.clearance_m, config.motion_step_m)
    names, points = site_points(world, space, config.site_agl_m)
    blob = {"format": FORMAT, "algorithm": ALGORITHM_VERSION, "ompl": _ompl_version(),
            "fingerprint": space.fingerprint(), "config": config.as_dict(),
            "sites": [[n, [round(float(x), 3) for x in p]] for n, p in zip(names, points)]}
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:24]


def cache_path(key: str) -> Path:
    return cache_dir() / "roadmaps" / f"{key}.npz"


def _expected_fingerprint(world, config: RoadmapConfig) -> dict:
    return FreeSpace.for_world(world, config.ceiling_m, config.clearance_m, config.motion_step_m).fingerprint()


def cached_roadmap(world, seed: int = 0, config: RoadmapConfig | None = None, progress: bool | None = None,
                   warn=None) -> RoadmapChoice:
    """The roadmap of `world` for `seed`: from the cache, else built (and cached)."""
    config = replace(config or ON_DEMAND, seed=int(seed))
    warn = warn or (lambda text: print(text, file=sys.stderr, flush=True))
    key = roadmap_key(world, config)
    path = cache_path(key)
    if path.exists():
        try:
            return RoadmapChoice(Roadmap.load(path, expect=_expected_fingerprint(world, config)), f"cache:{key}",
                                 int(seed), 0.0)
        except (UserError, KeyError, ValueError) as exc:
            warn(f"sm2p: roadmap cache entry {path} is unreadable ({exc}); rebuilding it")
    t0 = time.perf_counter()
    roadmap = _build_with_progress(world, config, progress)
    if "time" in str(roadmap.meta.get("stop", "")):
        warn(f"sm2p: the roadmap of seed {seed} stopped at its time budget ({config.seconds:g} s, "
             f"{roadmap.meta.get('stop')}): another machine may build another graph for this seed")
    roadmap.save(path)
    return RoadmapChoice(roadmap, f"cache:{key}", int(seed), time.perf_counter() - t0)


def _build_with_progress(world, config: RoadmapConfig, progress: bool | None) -> Roadmap:
    """Build, showing a progress bar of the elapsed build time on a terminal (tqdm)."""
    show = sys.stderr.isatty() if progress is None else progress
    if not show:
        return build_roadmap(world, config)
    import threading

    from tqdm import tqdm

    done = threading.Event()
    bar = tqdm(total=round(config.seconds), desc=f"roadmap seed {config.seed}", unit="s", file=sys.stderr,
               bar_format="{desc}: building {n_fmt}/{total_fmt} s budget |{bar}| {elapsed}")

    def tick() -> None:
        while not done.wait(1.0):
            if bar.n < bar.total:
                bar.update(1)

    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    try:
        return build_roadmap(world, config)
    finally:
        done.set()
        ticker.join()
        bar.close()


def roadmap_choice(world, *, roadmap_file: str | None = None, seed: int = 0, flag: str = "--roadmap",
                   progress: bool | None = None) -> RoadmapChoice:
    """What a command flies with: the file given (checked to be this world's), else the cached or
    built graph for `seed`."""
    if roadmap_file is not None:
        if not Path(roadmap_file).is_file():
            raise UserError(f"{flag} {roadmap_file}: file not found")
        return RoadmapChoice(load_roadmap_file(world, roadmap_file, flag), str(roadmap_file), None, 0.0)
    return cached_roadmap(world, seed, progress=progress)


def load_roadmap_file(world, path, flag: str = "--roadmap") -> Roadmap:
    """A saved roadmap (`sm2p roadmap build`), checked to be of this world's free space; UserError
    naming `flag` when the file is not one, or was built for another world."""
    try:
        peek = Roadmap.load(path)
        return Roadmap.load(path, expect=_expected_fingerprint(world, peek.config))
    except UserError as exc:
        raise UserError(f"{flag} {exc}") from None
