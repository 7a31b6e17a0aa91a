"""ABT on the helicopter problems: max-backup, the parallel step, tree reuse, model repair."""
from __future__ import annotations

import numpy as np
import pytest

from planners.abt import Budget
from planners.belief import BeliefConfig, SIRBelief
from planners.heli.abt_backup import MaxBackupABTPlanner, backup_max_returns
from planners.heli.online import OnlineConfig, OnlinePlanner, default_abt_config
from planners.heli.problem import HeliPOMDP, ZoneChange
from planners.heli.straight_line import StraightLineGuide
from scenarios.helicopter import make_state
from scenarios.no_fly import NoFlyZone
from scenarios.world import load_world


def test_max_backup_credits_the_best_child_value():
    # One episode root(0) -a=1-> node 1 -a=0-> node 2 (leaf, value 5); node 1 already knows
    # action 2 is worth 100 (one earlier sample): the root is credited r + g * 100, not r + g * (r' + g * 5).
    q_sum = np.zeros((3, 3))
    q_count = np.zeros((3, 3), dtype=np.int64)
    q_sum[1, 2], q_count[1, 2] = 100.0, 1
    node = np.array([0, 1, 2])
    action = np.array([1, 0, -1])
    reward = np.array([-1.0, -2.0, 0.0])
    ret = np.zeros(3)
    backup_max_returns(np.array([0]), np.array([3]), node, action, reward, ret, np.array([5.0]), q_sum, q_count, 0.5)
    assert ret[1] == pytest.approx(-2.0 + 0.5 * 5.0)        # the leaf's own sample
    assert ret[0] == pytest.approx(-1.0 + 0.5 * 100.0)      # the best tried action at node 1
    assert q_count[0, 1] == 1 and q_sum[0, 1] == pytest.approx(ret[0])


@pytest.fixture(scope="module")
def setup():
    world = load_world("1")
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    return world, guide


def make_planner(world, guide, seed=0, config=None):
    action = guide.mission_action(world.start_state[None, :])
    problem = HeliPOMDP(world, guide.table(action), rollout_seed=seed)
    belief = SIRBelief.around(world.model, world.start_state, BeliefConfig(num_particles=1000),
                              rng=np.random.default_rng(seed + 1))
    return OnlinePlanner(problem, belief, config or OnlineConfig(), rng=np.random.default_rng(seed + 2))


def test_parallel_step_keeps_the_planned_branch(setup):
    world, guide = setup
    planner = make_planner(world, guide)
    a = planner.plan(Budget(episodes=256))
    truth = world.model.step(world.start_state[None, :], int(planner.problem.action_ids[a]), np.random.default_rng(5))
    planner.begin(a, Budget(episodes=512))
    obs = world.model.observe(truth, np.random.default_rng(6))[0]
    timing = planner.end(obs)
    assert timing.episodes >= 512 and timing.propagate_ms > 0
    # (how long the update took is a benchmark's figure, not a test's: alone, this test compiles it)
    assert timing.belief_info is not None and timing.update_ms > 0
    q, counts = planner.abt.action_values()
    assert counts.sum() > 100  # the episodes sampled below `a` while it executed are the new root's
    assert np.linalg.norm(planner.belief.mean()[:2] - truth[0, :2]) < 30.0


def test_a_root_the_observation_left_thin_is_planned_again_before_the_advice(setup):
    """The pilot flew another action than the one executing (a left turn instead of accelerating:
    20 degrees off): the observation falls where few of the step's 512 episodes went, and the new root
    is given a quarter of the step's budget (128 episodes) before the advice; an observation of the
    executing action finds its branch and gets none; with the fraction 0, the thin root stays thin."""
    world, guide = setup
    turn_left, accelerate = 4, 0                     # Action.TURN_LEFT, Action.ACCELERATE

    def step(flown, fraction):
        planner = make_planner(world, guide, config=OnlineConfig(thin_root_fraction=fraction))
        planner.plan(Budget(episodes=128))
        a = planner.problem.action_index(accelerate)
        truth = world.model.step(world.start_state[None, :], flown, np.random.default_rng(5))
        planner.begin(a, Budget(episodes=512))
        timing = planner.end(world.model.observe(truth, np.random.default_rng(6))[0])
        planner.top_up_thin_root()
        return timing, int(planner.abt.action_values()[1].sum())

    expected, visits = step(accelerate, 0.25)
    assert expected.root_visits >= 128 and expected.top_up_episodes == 0 and visits == expected.root_visits
    surprise, visits = step(turn_left, 0.25)
    assert surprise.root_visits < 128 and surprise.top_up_episodes == 128
    assert visits == surprise.root_visits + 128 and surprise.episodes == 512
    thin, visits = step(turn_left, 0.0)
    assert thin.top_up_episodes == 0 and visits == thin.root_visits < 128


def test_same_seeds_same_decisions(setup):
    world, guide = setup
    picks = []
    for seed in (3, 3, 4):
        planner = make_planner(world, guide, seed=seed)
        a = planner.plan(Budget(episodes=128))
        planner.begin(a, Budget(episodes=128))
        planner.end(world.model.observe(world.start_state[None, :], np.random.default_rng(1))[0])
        picks.append((a, planner.best_action(), planner.abt.action_values()[1].tolist(),
                      planner.belief.mean().tolist()))
    assert picks[0] == picks[1]
    assert picks[2] != picks[0]          # the seeds decide: another seed, another tree and belief


def test_zone_change_repairs_episodes_through_the_zone():
    world = load_world("1")
    guide = StraightLineGuide.plan(world, world.start_state, [0], room=1)
    s = make_state(-3000.0, -5000.0, 400.0, np.radians(100.0), 60.0, 90.0, 800.0)
    problem = HeliPOMDP(world, guide.table(guide.mission_action(s[None, :])), local_centre=(s[0], s[1]))
    rng = np.random.default_rng(0)
    particles = np.repeat(s[None, :], 500, axis=0)
    particles[:, :2] += rng.normal(0, 10, (500, 2))
    abt = MaxBackupABTPlanner(problem, default_abt_config(), rng=rng, root_particles=particles)
    abt.improve(Budget(episodes=1500))
    # A zone on the way: centred on stored states 2-3 steps ahead.
    store = abt.store
    live = np.flatnonzero(store.live[: store.size])
    ahead = store.state[live][np.hypot(store.state[live, 0] - s[0], store.state[live, 1] - s[1]) > 500.0]
    centre = ahead[:, :2].mean(axis=0)
    zone = NoFlyZone("repair test", centre=(float(centre[0]), float(centre[1])), radius=150.0)
    change = ZoneChange((zone,))
    touched = problem.is_state_affected(store.state[live], change)
    assert touched.any()
    world.zones.add(zone, active=True)
    problem.refresh_zones()
    report = abt.apply_change(change)
    assert report.episodes_affected > 0 and not report.rebuilt
    live = np.flatnonzero(store.live[: store.size])
    inside = problem.is_state_affected(store.state[live], change) & ~store.terminal[live]
    assert not inside.any()  # no episode goes on through the zone: they end there (collision) or avoid it


def test_the_online_planner_needs_a_seeded_generator(setup):
    world, guide = setup
    action = guide.mission_action(world.start_state[None, :])
    problem = HeliPOMDP(world, guide.table(action), rollout_seed=0)
    belief = SIRBelief.around(world.model, world.start_state, BeliefConfig(num_particles=50),
                              rng=np.random.default_rng(0))
    with pytest.raises(TypeError, match="seeded"):
        OnlinePlanner(problem, belief, OnlineConfig())


def test_in_the_landing_problem_the_controllers_manoeuvre_is_kept_within_the_margin(setup):
    """At rest 40 m short of the zone and facing it, the controller creeps (an altitude action).
    With the landing margin at 0 the planner takes ABT's argmax Q-hat; with an unbounded margin the
    controller's manoeuvre whatever ABT found; the default (5 %) applies to the landing problem only."""
    world, guide = setup
    tn, te, _ = guide.leg.points[-1]
    ground = float(world.terrain.surface(tn, te))
    start = make_state(tn - 40.0, te, ground + 70.0, 0.0, 0.0, 80.0, 800.0)
    act = guide.mission_action(start[None, :])
    assert act.kind == "pickup"

    def planner_with(margin):
        problem = HeliPOMDP(world, guide.table(act), landing_zone_id=guide.leg.zone_id, rollout_seed=3)
        belief = SIRBelief.around(world.model, start, BeliefConfig(num_particles=500), rng=np.random.default_rng(4))
        cfg = OnlineConfig(landing_prefer_controller_margin=margin)
        return OnlinePlanner(problem, belief, cfg, rng=np.random.default_rng(5))

    assert OnlineConfig().landing_prefer_controller_margin == 0.05 and OnlineConfig().prefer_controller_margin == 0.0
    free, tied = planner_with(0.0), planner_with(1e9)
    a_free, a_tied = free.plan(Budget(episodes=600)), tied.plan(Budget(episodes=600))
    controller = free.problem.action_index(int(free.problem.controller_actions(free.belief.mean()[None, :])[0]))
    q, counts = free.abt.action_values()
    assert a_free in (int(np.argmax(np.where(counts > 0, q, -np.inf))), free.problem.land_index)
    assert a_tied in (controller, tied.problem.land_index)
    assert a_tied != free.problem.land_index  # 40 m short of the zone: not over it
    assert a_free != a_tied  # (these seeds: ABT's argmax is a turn, the controller creeps)


def test_a_worker_that_cannot_start_leaves_the_planner_as_before_begin(setup, monkeypatch):
    """begin() makes its two workers before giving either a job: when the second cannot start (here:
    Thread.start raises, as at the thread limit), begin() raises, the first worker stays parked
    without propagating the belief, and the planner can begin again."""
    import threading

    world, guide = setup
    planner = make_planner(world, guide)
    a = planner.plan(Budget(episodes=64))
    before = planner.belief.particles.copy()
    real_start, calls = threading.Thread.start, []

    def start(self):
        calls.append(self.name)
        if len(calls) == 2:
            raise RuntimeError("can't start new thread")
        return real_start(self)
    monkeypatch.setattr(threading.Thread, "start", start)
    with pytest.raises(RuntimeError, match="can't start new thread"):
        planner.begin(a, Budget(episodes=64))
    monkeypatch.setattr(threading.Thread, "start", real_start)
    assert calls == ["belief-propagate", "abt-improve"]
    assert np.array_equal(planner.belief.particles, before) and planner.steps_propagated == 0
    planner.begin(a, Budget(episodes=64))            # not "begin() called twice"
    timing = planner.end(world.model.observe(world.start_state[None, :], np.random.default_rng(6))[0])
    assert timing.episodes >= 64 and planner.steps_propagated == 1


def _step(planner, world, action, budget=Budget(episodes=32)):
    planner.begin(action, budget)
    return planner.end(world.model.observe(world.start_state[None, :], np.random.default_rng(6))[0])


def test_the_workers_stay_parked_between_steps_and_end_with_close(setup):
    """Two steps run on the same two threads (one for the belief, one for the policy); close() ends them."""
    import threading

    world, guide = setup
    seen: list[tuple[str, int]] = []
    planner = make_planner(world, guide, config=OnlineConfig(
        worker_hook=lambda thread: seen.append((thread, threading.get_ident()))))
    a = planner.plan(Budget(episodes=64))
    _step(planner, world, a)
    _step(planner, world, planner.best_action())
    assert sorted(t for t, _ in seen) == ["belief", "belief", "policy", "policy"]
    idents = {t: {i for tt, i in seen if tt == t} for t in ("belief", "policy")}
    assert len(idents["belief"]) == 1 and len(idents["policy"]) == 1   # the same thread both steps
    assert idents["belief"] != idents["policy"]
    threads = [t for t in threading.enumerate() if t.ident in idents["belief"] | idents["policy"]]
    assert sorted(t.name for t in threads) == ["abt-improve", "belief-propagate"]
    planner.close()
    assert not any(t.is_alive() for t in threads)
    _step(planner, world, planner.best_action())      # after close() a step makes new workers
    planner.close()


def _holding_the_first(worker: str, release, seen: list):
    """A worker hook that holds `worker`'s first job until `release` is set (later ones pass); the
    thread of each of its jobs is appended to `seen`."""
    import threading

    def hook(thread):
        if thread == worker:
            seen.append(threading.get_ident())
            if len(seen) == 1:
                release.wait(30)
    return hook


def test_a_hung_worker_is_abandoned_and_replaced(setup):
    """A policy job that does not return in time is reported (WorkerHung), its thread kept in
    hung_threads; the next step runs on a new thread, and the abandoned one exits once its job returns."""
    import threading

    from planners.heli.online import PlannerThreadError

    world, guide = setup
    release, idents = threading.Event(), []
    planner = make_planner(world, guide, config=OnlineConfig(worker_hook=_holding_the_first("policy", release, idents),
                                                             worker_hang_s=0.3))
    a = planner.plan(Budget(episodes=64))
    with pytest.raises(PlannerThreadError, match="policy thread: WorkerHung"):
        _step(planner, world, a)
    assert [t.ident for t in planner.hung_threads] == idents[:1] and planner.hung_threads[0].is_alive()
    _step(planner, world, a)
    assert len(idents) == 2 and idents[1] != idents[0]
    release.set()
    planner.hung_threads[0].join(5)
    assert not planner.hung_threads[0].is_alive()
    planner.close()


def test_a_planner_dropped_without_close_lets_its_workers_go(setup):
    import gc
    import threading

    world, guide = setup
    idents = []
    planner = make_planner(world, guide, config=OnlineConfig(worker_hook=lambda t: idents.append(threading.get_ident())))
    _step(planner, world, planner.plan(Budget(episodes=64)))
    threads = [t for t in threading.enumerate() if t.ident in idents]
    assert len(threads) == 2 and all(t.is_alive() for t in threads)
    del planner
    gc.collect()
    for t in threads:
        t.join(5)
    assert not any(t.is_alive() for t in threads)


def test_a_step_worker_runs_one_job_at_a_time():
    import threading

    from planners.heli.step_workers import StepWorker

    gate, out = threading.Event(), []
    w = StepWorker("test-worker")
    w.submit(lambda: (gate.wait(5), out.append(1)))
    assert w.busy and not w.wait(0.05)
    with pytest.raises(RuntimeError, match="already running"):
        w.submit(out.append, 2)
    gate.set()
    assert w.wait(5) and out == [1] and not w.busy
    w.submit(out.append, 3)
    assert w.wait(5) and out == [1, 3]
    w.quit()
    w.thread.join(5)
    assert not w.thread.is_alive()
    with pytest.raises(RuntimeError):
        w.submit(out.append, 4)


def test_a_hung_belief_job_that_wakes_later_leaves_the_filter_alone(setup):
    """The belief job of an abandoned step, released after the planner went on, returns without
    propagating the filter the later steps use (its step's stop signal is set)."""
    import threading

    from planners.heli.online import PlannerThreadError

    world, guide = setup
    release = threading.Event()
    planner = make_planner(world, guide, config=OnlineConfig(worker_hook=_holding_the_first("belief", release, []),
                                                             worker_hang_s=0.3))
    a = planner.plan(Budget(episodes=64))
    with pytest.raises(PlannerThreadError, match="belief thread: WorkerHung"):
        _step(planner, world, a)
    _step(planner, world, a)
    after = planner.belief.particles.copy()
    release.set()
    planner.hung_threads[0].join(5)
    assert not planner.hung_threads[0].is_alive()
    assert np.array_equal(planner.belief.particles, after)
    planner.close()


def test_a_worker_whose_thread_died_is_replaced_not_waited_for(setup):
    import time

    world, guide = setup
    planner = make_planner(world, guide, config=OnlineConfig(worker_hang_s=30.0))
    a = planner.plan(Budget(episodes=64))
    _step(planner, world, a)
    dead = planner._workers[1]
    dead.quit()
    dead.thread.join(5)
    assert not dead.thread.is_alive()
    t0 = time.monotonic()
    _step(planner, world, planner.best_action())
    assert time.monotonic() - t0 < 10.0 and planner._workers[1] is not dead and not planner.hung_threads
    planner.close()
