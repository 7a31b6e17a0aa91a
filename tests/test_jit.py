"""numba in one place (scenarios/jit.py): a cache keyed by the kernels' sources (a stale kernel cannot
be loaded), the tests' own cache, and fast-math flags under which ±inf is defined."""
from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

import scenarios.jit as jit

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def tree(tmp_path):
    """A copy of the project's Python sources."""
    for pkg in jit.PACKAGES:
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.nb*", "data"))
    return tmp_path


def _edit(path: Path, text: str) -> None:
    path.write_text(path.read_text() + text)


def test_the_cache_key_follows_every_source_a_kernel_depends_on(tree):
    base = jit.cache_key(tree)
    assert base == jit.cache_key(tree)                                  # deterministic
    sources = {p.relative_to(tree).as_posix() for p in jit.kernel_sources(tree)}
    # The kernel modules, what they inline (noisy_eq2_step, the grid kernels), the constants they bake
    # in (jit.py's flags). The steering and model parameters are record arguments (config.STEERING_DTYPE,
    # kernels.STEP_PARAMS_DTYPE): their layout is part of numba's signature, not of the key.
    assert {"scenarios/helicopter.py", "planners/belief.py", "planners/heli/steering.py", "planners/abt/grid_kernels.py",
            "planners/heli/kernels.py", "planners/heli/descent.py", "scenarios/jit.py"} <= sources
    keys = {}
    for rel in ("scenarios/helicopter.py", "planners/abt/grid_kernels.py", "planners/heli/steering.py",
                "scenarios/jit.py"):
        path = tree / rel
        old = path.read_text()
        _edit(path, "\nX_EDITED = 1\n")
        keys[rel] = jit.cache_key(tree)
        path.write_text(old)
    assert base not in keys.values() and len(set(keys.values())) == len(keys)
    assert jit.cache_key(tree) == base                                  # the same sources: the same key
    # A module no kernel depends on (the dispatcher) does not invalidate the compiled code.
    assert "companion/cli.py" not in sources
    _edit(tree / "companion" / "cli.py", "\n# an edit\n")
    assert jit.cache_key(tree) == base


def test_the_cache_directory_is_keyed_and_a_users_choice_is_kept(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["SM2P_CACHE_DIR"] = str(tmp_path)
    code = "import numba.core.config as c, scenarios.jit as j; print(j.CACHE_DIR); print(c.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == [str(tmp_path / "numba" / jit.cache_key())] * 2
    # numba imported before the project: its setting is corrected all the same.
    code = "import numba; import planners; print(numba.core.config.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == [str(tmp_path / "numba" / jit.cache_key())]
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", "import scenarios.jit as j; print(j.CACHE_DIR)"], cwd=REPO,
                         env=env, capture_output=True, text=True, check=True).stdout.split()
    assert out == [str(tmp_path / "mine")]


def test_the_tests_compile_into_a_cache_of_their_own_run():
    import numba.core.config

    from planners.heli.steering import wrap

    cache = Path(os.environ["NUMBA_CACHE_DIR"])
    assert cache.name.startswith("sm2p-test-numba-") and cache.parent == Path(tempfile.gettempdir())
    assert numba.core.config.CACHE_DIR == str(cache) == jit.CACHE_DIR
    assert wrap(4.0) == pytest.approx(4.0 - 2.0 * np.pi)
    assert any(cache.rglob("steering*.nbi"))                    # written here, not beside the sources


KERNEL_MODULES = ("scenarios.helicopter", "scenarios.terrain", "scenarios.collision", "scenarios.no_fly",
                  "scenarios.obstacles", "scenarios.lz_locator", "planners.belief", "planners.heli.steering",
                  "planners.heli.guide", "planners.heli.kernels", "planners.heli.descent", "planners.heli.abt_backup",
                  "planners.abt.kernels", "planners.abt.grid_kernels", "planners.abt.tree")


def test_no_kernel_assumes_there_is_no_inf_or_nan():
    from numba.core.registry import CPUDispatcher

    checked = 0
    for name in KERNEL_MODULES:
        module = importlib.import_module(name)
        for attr, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == name:
                fastmath = value.targetoptions.get("fastmath", False)
                assert fastmath is not True, f"{name}.{attr}: fastmath=True (nnan, ninf)"
                if fastmath:
                    assert not {"nnan", "ninf", "fast"} & set(fastmath), f"{name}.{attr}: {fastmath}"
                checked += 1
    assert checked > 20


def test_kernels_computing_with_infinities_match_plain_numpy(world1):
    from planners.heli import kernels as K
    from planners.heli.problem import HeliPOMDP
    from planners.heli.straight_line import StraightLineGuide
    from scenarios.no_fly import zone_clearance
    from scenarios.obstacles import obstacle_clearance

    rng = np.random.default_rng(4)
    s0 = world1.start_state
    pts = np.column_stack([s0[0] + rng.normal(0, 2000, 400), s0[1] + rng.normal(0, 2000, 400),
                           rng.uniform(0, 1500, 400)])
    # An empty zone set and an empty obstacle set: nothing is near, everything is +inf away.
    zc = zone_clearance(pts, np.zeros((0, 5)), np.zeros((0, 2)), np.zeros(1, np.int64), np.zeros((0, 2)),
                        np.zeros((0, 4)), 50.0)
    oc = obstacle_clearance(pts, np.zeros((0, 9)), np.zeros(2), 100.0, 0, 0, np.zeros(1, np.int64),
                            np.zeros(0, np.int64), 50.0)
    assert np.array_equal(zc, np.full(400, np.inf)) and np.array_equal(oc, np.full(400, np.inf))
    # One circle: the clearance is the plain distance to the prism (numpy), the running minimum
    # starting from +inf.
    circle = np.array([[s0[0], s0[1], 300.0, -1e3, 1e5]])
    zc = zone_clearance(pts, circle, np.zeros((0, 2)), np.zeros(1, np.int64), np.zeros((0, 2)), np.zeros((0, 4)),
                        50.0)
    ref = np.hypot(pts[:, 0] - s0[0], pts[:, 1] - s0[1]) - 300.0
    assert np.allclose(zc, ref, rtol=1e-12, atol=1e-9)
    # The guide's value-to-go without a descent limit (final_top_m = inf: (h - top) is -inf).
    guide = StraightLineGuide.plan(world1, s0, [0], room=1)
    problem = HeliPOMDP(world1, guide.table(guide.mission_action(s0[None, :])), rollout_seed=0)
    Q, G = problem._Q.copy(), problem._G
    Q["final_top"] = np.inf
    sites, targets, _, ctg = G
    yaws = np.linspace(-3.1, 3.1, 50)
    turn = Q["turn_step"]
    assert turn == pytest.approx(np.radians(world1.model.vehicle.turn_rate_deg) * world1.model.vehicle.dt_s)
    for (n, e, h), yaw in zip(pts[:50], yaws):
        i = int(np.argmin(np.hypot(sites[:, 0] - n, sites[:, 1] - e)))
        steps = ctg[i] + max(np.hypot(sites[i, 0] - n, sites[i, 1] - e) / (Q["cruise"] * Q["dt"]),
                             max(sites[i, 2] - h, 0.0) / (Q["climb"] * Q["dt"]))
        bearing = np.arctan2(targets[i, 1] - e, targets[i, 0] - n)
        err = abs((bearing - yaw + np.pi) % (2 * np.pi) - np.pi)
        steps += max(err - turn, 0.0) / turn
        g = Q["gamma"] ** steps
        ref = Q["step"] * (1.0 - g) / (1.0 - Q["gamma"]) + g * Q["final_reward"]
        assert K.value_to_go(n, e, h, yaw, Q, G) == pytest.approx(ref, rel=1e-9)


def test_a_finished_warm_up_is_marked_per_checkout(tmp_path, monkeypatch):
    """`sm2p fly` compiles in a child process unless a warm-up of this checkout finished in the cache in use."""
    monkeypatch.setattr(jit, "CACHE_DIR", str(tmp_path / "cache"))
    assert not jit.kernels_warm()
    jit.mark_kernels_warm()
    assert jit.kernels_warm()
    monkeypatch.setattr(jit, "ROOT", tmp_path / "another-clone")   # same sources elsewhere: numba recompiles
    assert not jit.kernels_warm()


def test_a_parameter_records_layout_is_part_of_the_compiled_signature():
    """README, "Layout": kernels read numpy records, and numba types a record by its fields and
    offsets, so a kernel compiled for one layout is never run on another (nor loaded from the cache)."""
    import numba

    from planners.heli.config import STEERING_DTYPE
    from planners.heli.kernels import STEP_PARAMS_DTYPE

    for dtype in (STEERING_DTYPE, STEP_PARAMS_DTYPE):
        names = list(dtype.names)
        swapped = np.dtype([(n, np.float64) for n in [names[1], names[0], *names[2:]]])
        assert numba.typeof(np.zeros(1, dtype)[0]) != numba.typeof(np.zeros(1, swapped)[0])
        assert numba.typeof(np.zeros(1, dtype)[0]) == numba.typeof(np.zeros(1, dtype)[0])
