"""`sm2p bench world`: the world model's hot paths, one JSON line.

Times are the best of several repeats (these machines are noisy; the best is the cost, the rest is
interference). Landing zones are built from scratch in a private cache directory, then loaded again.
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from scenarios.no_fly import NoFlyZone
from scenarios.machine import load_1min, machine_info

REAL_TERRAIN = Path(__file__).resolve().parents[2] / "shared" / "data" / "corsica_terrain" / "corsica_lonlat.obj"


def default_bench_terrain() -> str | None:
    """The real Cap Corse mesh when it lies beside the repository, else None (the embedded terrain)."""
    env = os.environ.get("SM2P_TERRAIN")
    if env:
        return env
    return str(REAL_TERRAIN) if REAL_TERRAIN.exists() else None


def _best_ms(fn, repeats: int = 30) -> float:
    fn()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def world_benchmark(terrain: str | None, particles: int = 10_000, seed: int = 0) -> dict:
    from scenarios.landing_zones import landing_zone_benchmark
    from scenarios.world import load_world

    t0 = time.perf_counter()
    world = load_world("1", terrain=terrain)
    load_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    # A belief-like cloud around the first obstacle, with a no-fly zone near it so all three checks work.
    ob = world.obstacles.obstacles[0].aabb()
    centre = np.array([(ob[0] + ob[1]) / 2, (ob[2] + ob[3]) / 2])
    world.zones.add(NoFlyZone("bench zone", centre=(float(centre[0]) + 300.0, float(centre[1])), radius=250.0))
    states = np.tile(world.start_state, (particles, 1))
    states[:, 0] = centre[0] + rng.normal(0, 300, particles)
    states[:, 1] = centre[1] + rng.normal(0, 300, particles)
    states[:, 2] = world.terrain.surface(states[:, 0], states[:, 1]) + rng.uniform(0, 120, particles)
    states[:, 4] = rng.uniform(0, 60, particles)
    collide_ms = _best_ms(lambda: world.collision.check_batch(states))
    out = np.empty_like(states)
    step_rng = np.random.default_rng(seed + 1)
    actions = rng.integers(0, 6, particles)
    step_ms = _best_ms(lambda: world.model.step(states, actions, step_rng, out))
    with tempfile.TemporaryDirectory() as tmp:
        lz = landing_zone_benchmark(world.terrain.mesh(), tmp)
    return {"bench": "world", "terrain": world.terrain.source, "world_load_s": round(load_s, 3),
            "particles": particles, "collide_10k_ms": round(collide_ms, 4), "step_10k_ms": round(step_ms, 4),
            "lz_build_s": lz["lz_build_s"], "lz_cached_s": lz["lz_cached_s"], "lz_count": lz["lz_count"],
            "lz_cache_hit": lz["lz_cache_hit"],
            "load_1min": load_1min(), "machine": machine_info()}


def run(args) -> int:
    terrain = args.terrain or default_bench_terrain()
    print(json.dumps(world_benchmark(terrain, particles=args.particles)))
    return 0


def register_bench(bench) -> None:
    p = bench.add_parser("world", help="collision, model step and landing-zone timings (one JSON line)")
    p.add_argument("--terrain", help="terrain file (default: the real mesh beside the repo, else embedded)")
    p.add_argument("--particles", type=int, default=10_000, help="batch size (default 10000)")
    p.set_defaults(func=run)
