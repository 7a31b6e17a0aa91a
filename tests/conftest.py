"""Shared fixtures. The real terrain lives beside the repository in ../shared and is never copied in:
tests that need it skip cleanly when it is absent."""
from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

# numba's compiled code for this run only, set before anything imports numba or a kernel module
# (scenarios/jit.py respects a NUMBA_CACHE_DIR already set): a kernel compiled before the run --
# perhaps from other sources -- can never be loaded. Subprocesses (`sm2p fly`, the SITL) share it.
NUMBA_CACHE = tempfile.mkdtemp(prefix="sm2p-test-numba-")
os.environ["NUMBA_CACHE_DIR"] = NUMBA_CACHE
atexit.register(shutil.rmtree, NUMBA_CACHE, True)

REPO = Path(__file__).resolve().parents[1]
COMPILED_AT_COLLECTION = pytest.StashKey[list]()
REAL_TERRAIN = REPO.parent / "shared" / "data" / "corsica_terrain" / "corsica_lonlat.obj"


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    """Every test run gets its own cache directory unless the caller chose one, so a stale cache from
    another run can never make a test pass."""
    if "SM2P_CACHE_DIR" not in os.environ:
        os.environ["SM2P_CACHE_DIR"] = str(tmp_path_factory.mktemp("sm2p-cache"))
    yield


def pytest_configure(config):
    config.addinivalue_line("markers", "first_in_run: runs before every other test of the run")


def pytest_collection_modifyitems(config, items):
    """Every test that reads ../shared (through the `real_terrain_path` fixture) is `real_terrain`.
    Tests marked `first_in_run` run first: the cold-cache boot test compiles the planner's kernels into
    the run's numba cache while it is still empty, and the rest of the suite loads them."""
    for item in items:
        if "real_terrain_path" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.real_terrain)
    items.sort(key=lambda item: item.get_closest_marker("first_in_run") is None)    # a stable sort


def pytest_collection_finish(session):
    # What collection compiled (it must compile nothing: the cold-cache boot test, first in the run,
    # compiles into this cache for the whole suite and asserts that it was empty).
    session.config.stash[COMPILED_AT_COLLECTION] = sorted(p.name for p in Path(NUMBA_CACHE).rglob("*.nbi"))


@pytest.fixture
def compiled_at_collection(request) -> list[str]:
    """numba index files in the run's cache when collection finished."""
    return request.config.stash[COMPILED_AT_COLLECTION]


@pytest.fixture(scope="session")
def real_terrain_path() -> Path:
    if not REAL_TERRAIN.exists():
        pytest.skip(f"real terrain not present at {REAL_TERRAIN}")
    return REAL_TERRAIN


@pytest.fixture(scope="session")
def world1():
    from scenarios.world import load_world

    return load_world("1")
