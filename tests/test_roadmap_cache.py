"""Roadmaps on demand: the cache key, reuse, a corrupt entry rebuilt, a foreign file refused."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planners.roadmap import cache
from planners.roadmap.cache import cached_roadmap, roadmap_choice, roadmap_key
from scenarios.errors import UserError
from test_roadmap_support import SMALL_CONFIG, ridge_terrain, ridge_world

pytestmark = pytest.mark.slow   # two small roadmap builds (about 10 s each)


@pytest.fixture()
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SM2P_CACHE_DIR", str(tmp_path))
    return tmp_path


def test_a_cached_roadmap_is_reused_and_a_corrupt_entry_rebuilt(private_cache):
    world = ridge_world()
    first = cached_roadmap(world, seed=0, config=SMALL_CONFIG, progress=False)
    assert first.built_s > 0 and first.label.startswith("cache:")
    path = cache.cache_path(first.label.split(":", 1)[1])
    assert path.exists() and path.parent == private_cache / "roadmaps"
    again = cached_roadmap(world, seed=0, config=SMALL_CONFIG, progress=False)
    assert again.built_s == 0.0 and again.label == first.label
    assert np.array_equal(again.roadmap.positions, first.roadmap.positions)
    assert np.array_equal(again.roadmap.edges, first.roadmap.edges)
    # A corrupt entry is not trusted: rebuilt (the same graph: the build is deterministic), with a warning.
    path.write_bytes(b"not an npz")
    warnings: list[str] = []
    rebuilt = cached_roadmap(world, seed=0, config=SMALL_CONFIG, progress=False, warn=warnings.append)
    assert rebuilt.built_s > 0 and len(warnings) == 1 and str(path) in warnings[0]
    assert np.array_equal(rebuilt.roadmap.positions, first.roadmap.positions)


def test_the_key_covers_seed_sites_terrain_and_parameters():
    world = ridge_world()
    key = roadmap_key(world, SMALL_CONFIG)
    assert key == roadmap_key(ridge_world(), SMALL_CONFIG)                          # deterministic
    assert key != roadmap_key(world, dataclasses.replace(SMALL_CONFIG, seed=1))      # another graph
    assert key != roadmap_key(world, dataclasses.replace(SMALL_CONFIG, stretch=1.5))
    assert key != roadmap_key(ridge_world(ridge_terrain(pass_height=400.0)), SMALL_CONFIG)
    moved = dataclasses.replace(world, victims=world.victims[:1])
    assert key != roadmap_key(moved, SMALL_CONFIG)


def test_another_seed_gives_another_graph(private_cache):
    world = ridge_world()
    a = cached_roadmap(world, seed=0, config=SMALL_CONFIG, progress=False)
    b = cached_roadmap(world, seed=1, config=SMALL_CONFIG, progress=False)
    assert a.label != b.label
    assert a.roadmap.n_vertices != b.roadmap.n_vertices or not np.allclose(a.roadmap.positions, b.roadmap.positions)


def test_a_roadmap_file_of_another_world_is_refused(private_cache, tmp_path):
    world = ridge_world()
    built = cached_roadmap(world, seed=0, config=SMALL_CONFIG, progress=False)
    path = built.roadmap.save(tmp_path / "g.npz")
    assert roadmap_choice(world, roadmap_file=str(path)).roadmap.n_vertices == built.roadmap.n_vertices
    other = ridge_world(ridge_terrain(pass_height=420.0))
    with pytest.raises(UserError, match=r"^--roadmap .*built for other terrain"):
        roadmap_choice(other, roadmap_file=str(path))
    with pytest.raises(UserError, match=r"^--roadmap .*file not found"):
        roadmap_choice(world, roadmap_file=str(tmp_path / "missing.npz"))
