"""The mission planner as a worker beside the decision loop: versioned snapshots, the step in flight,
events in order, synchronous = threaded, errors kept, close()."""
import threading

import numpy as np
import pytest

from planners.ssp.model import MissionSpec, MissionSSP, MissionState, Victim
from planners.ssp.queries import policy_path, vertex_actions
from planners.ssp.replan import MissionPlanner
from planners.ssp.sweep import FuelSweepSolver
from planners.ssp.synthetic import random_geometric_graph
from planners.ssp.worker import MissionWorker, MissionWorkerError, PolicySnapshot
from scenarios.errors import UserError

WAIT = 120.0  # generous: a cold numba cache compiles the kernels in the worker's first replan


def small_mission():
    graph = random_geometric_graph(14, np.random.default_rng(5), extent_m=(7000.0, 7000.0), mean_degree=4)
    spec = MissionSpec(hospital_vertex=13, victims=(Victim("a", 4),), full_tank_kg=60.0, fuel_level_kg=2.0)
    return graph, spec


def first_move(policy, state):
    path = policy_path(policy, state)
    return next((a, b) for a, b in zip(path.vertices, path.vertices[1:]) if a != b)


def events(graph, spec):
    """An event sequence touching every event kind: (worker method, args)."""
    start = MissionSSP(graph, spec).start_state(0)
    policy = FuelSweepSolver().solve(MissionSSP(graph, spec), start)
    u, v = first_move(policy, start)
    cut = graph.edges[(graph.edges == v).any(axis=1)]
    later = MissionState(vertex=0, fuel_kg=50.0, ceiling_m=900.0)
    return [
        ("remove_edges", (cut, start)),
        ("report_ceiling", (700.0, start)),
        ("add_victim", (Victim("b", 9), later)),
        ("restore_edges", (cut, later)),
        ("report_unflyable", (u, v, later)),
        ("set_hospital", (12, later)),
    ]


def run_events(solver, synchronous, wait_each=True):
    graph, spec = small_mission()
    planner = MissionPlanner(graph, spec, solver=solver)
    worker = MissionWorker(planner, planner.problem.start_state(0), synchronous=synchronous, budget_s=float("inf"))
    snaps = [worker.wait(1, WAIT)]
    for name, args in events(graph, spec):
        version = getattr(worker, name)(*args)
        if wait_each:
            snaps.append(worker.wait(version, WAIT))
    if not wait_each:
        snaps.append(worker.wait(version, WAIT))
    worker.close()
    return worker, snaps


@pytest.mark.parametrize("synchronous", [True, False])
def test_versions_increase_by_one_per_event(synchronous):
    worker, snaps = run_events("sweep", synchronous)
    assert [s.version for s in snaps] == list(range(1, 8))
    assert [s.event for s in snaps] == ["plan", "remove_edges", "report_ceiling", "add_victim", "restore_edges",
                                        "report_unflyable", "set_hospital"]
    assert all(isinstance(s, PolicySnapshot) and s.complete and s.replan_s >= 0 for s in snaps)
    assert snaps[1].edges_removed > 1 and snaps[4].edges_restored == snaps[1].edges_removed
    assert snaps[5].edges_removed == 1 and worker.unflyable_reports == 1
    assert snaps[3].problem.n_victims == 2 and snaps[6].problem.spec.hospital_vertex == 12
    assert worker.events_processed == 7 and worker.error is None


def test_events_submitted_during_a_replan_run_in_order_after_it():
    _, snaps = run_events("sweep", synchronous=False, wait_each=False)
    final = snaps[-1]
    assert final.version == 7 and final.event == "set_hospital"
    _, reference = run_events("sweep", synchronous=True)
    np.testing.assert_array_equal(final.policy.value, reference[-1].policy.value)
    np.testing.assert_array_equal(final.policy.action, reference[-1].policy.action)


@pytest.mark.parametrize("solver", ["sweep", "ssipp"])
def test_synchronous_and_threaded_give_the_same_snapshots_bit_for_bit(solver):
    _, threaded = run_events(solver, synchronous=False)
    _, synchronous = run_events(solver, synchronous=True)
    for a, b in zip(threaded, synchronous):
        assert (a.version, a.event, a.edges_removed, a.edges_restored) == (b.version, b.event, b.edges_removed,
                                                                           b.edges_restored)
        np.testing.assert_array_equal(a.policy.value, b.policy.value)
        np.testing.assert_array_equal(a.policy.action, b.policy.action)
        np.testing.assert_array_equal(a.problem.edge_source, b.problem.edge_source)
    # ... and both are right: the last one against an independent exact solve of the final problem.
    final = synchronous[-1]
    graph, spec = small_mission()
    u, v, _ = dict(events(graph, spec))["report_unflyable"]
    exact_spec = MissionSpec(hospital_vertex=12, victims=(Victim("a", 4), Victim("b", 9)), full_tank_kg=60.0,
                             fuel_level_kg=2.0)
    exact_problem = MissionSSP(graph.without_edges([[u, v]]), exact_spec)
    later = MissionState(vertex=0, fuel_kg=50.0, ceiling_m=900.0)
    exact = FuelSweepSolver().solve(exact_problem, later)
    assert final.problem.n_states == exact_problem.n_states and final.complete
    assert final.policy.start == exact.start
    assert final.policy.start_value == pytest.approx(exact.start_value, abs=1e-2)


def test_the_step_in_flight_keeps_its_snapshot_and_the_next_step_gets_the_replan():
    graph, spec = small_mission()
    planner = MissionPlanner(graph, spec)
    start = planner.problem.start_state(0)
    entered, release = threading.Event(), threading.Event()
    real_remove = planner.remove_edges

    def slow_remove(*args, **kwargs):  # a replan that takes as long as the test wants
        entered.set()
        assert release.wait(WAIT)
        return real_remove(*args, **kwargs)

    planner.remove_edges = slow_remove
    with MissionWorker(planner, start) as worker:
        held = worker.wait(1, WAIT)  # the step starts with version 1
        key = held.table_indices(start)
        table_before = held.vertex_actions(*key)
        value_copy, action_copy = held.policy.value.copy(), held.policy.action.copy()
        cut = [first_move(held.policy, start)]
        version = worker.remove_edges(cut, start)
        assert version == 2 and entered.wait(WAIT)  # the replan is running
        assert worker.latest() is held  # the loop never waits: it still reads version 1
        np.testing.assert_array_equal(held.vertex_actions(*key)[0], table_before[0])
        release.set()
        newer = worker.wait(2, WAIT)
        assert worker.latest() is newer and newer.version == 2 and newer.edges_removed == 1
    # The held snapshot is untouched and cannot be written to.
    np.testing.assert_array_equal(held.policy.value, value_copy)
    np.testing.assert_array_equal(held.policy.action, action_copy)
    np.testing.assert_array_equal(held.vertex_actions(*key)[0], table_before[0])
    with pytest.raises(ValueError):
        held.policy.action[0] = 3
    # The next step's policy is what a synchronous planner gives for the same events.
    reference = MissionPlanner(graph, spec)
    reference.plan(start)
    expected = reference.remove_edges(cut, start)
    np.testing.assert_array_equal(newer.policy.value, expected.value)
    np.testing.assert_array_equal(newer.policy.action, expected.action)
    assert not np.array_equal(newer.policy.action, held.policy.action)


@pytest.mark.parametrize("synchronous", [True, False])
def test_report_unflyable_removes_exactly_that_edge(synchronous):
    graph, spec = small_mission()
    planner = MissionPlanner(graph, spec)
    start = planner.problem.start_state(0)
    with MissionWorker(planner, start, synchronous=synchronous) as worker:
        before = worker.wait(1, WAIT)
        u, v = first_move(before.policy, start)  # the edge the policy flies first
        after = worker.wait(worker.report_unflyable(v, u, start), WAIT)
        assert after.event == "report_unflyable" and after.edges_removed == 1
        assert after.n_edges == before.n_edges - 1 == graph.n_edges - 1
        assert after.problem.graph.edge_indices([[u, v]])[0] == -1
        kept = {tuple(e) for e in np.sort(after.problem.graph.edges, axis=1).tolist()}
        assert kept == {tuple(e) for e in np.sort(graph.edges, axis=1).tolist()} - {tuple(sorted((u, v)))}
        assert worker.unflyable_reports == 1 and after.unflyable == (tuple(sorted((u, v))),)
        # No state's action moves along u-v any more (the old policy did, from the start).
        problem, action = after.problem, after.policy.action
        vertex = problem.components(np.arange(problem.n_states))[2]
        moves = (action >= 0) & (action < problem.n_moves)
        pairs = {tuple(sorted(p)) for p in zip(vertex[moves].tolist(),
                                               problem.edge_target[action[moves]].tolist())}
        assert tuple(sorted((u, v))) not in pairs
        np.testing.assert_array_equal(problem.edge_source[action[moves]], vertex[moves])
        # Lifting a zone that cut it does not bring an unflyable edge back.
        lifted = worker.wait(worker.restore_edges([[u, v]], start), WAIT)
        assert lifted.edges_restored == 0 and lifted.n_edges == graph.n_edges - 1


def test_a_failure_in_the_worker_is_kept_and_reported():
    graph, spec = small_mission()
    planner = MissionPlanner(graph, spec)
    start = planner.problem.start_state(0)

    def broken(*args, **kwargs):
        raise RuntimeError("injected failure")

    planner.report_ceiling = broken
    worker = MissionWorker(planner, start)
    good = worker.wait(1, WAIT)
    bad = worker.report_ceiling(700.0, start)
    queued = worker.remove_edges(graph.edges[:1], start)
    with pytest.raises(MissionWorkerError, match="report_ceiling"):
        worker.wait(queued, WAIT)
    assert worker.latest() is good  # the last good snapshot
    assert isinstance(worker.error, RuntimeError) and worker.failed_event == (bad, "report_ceiling")
    with pytest.raises(MissionWorkerError, match="injected failure") as raised:
        worker.check()
    assert raised.value.event == "report_ceiling" and raised.value.version == 2
    assert isinstance(raised.value.__cause__, RuntimeError)
    assert worker.dropped == 1
    with pytest.raises(MissionWorkerError):
        worker.add_victim(Victim("b", 9), start)
    worker.close()


@pytest.mark.parametrize("synchronous", [True, False])
def test_a_bad_event_is_an_error_of_that_event(synchronous):
    graph, spec = small_mission()
    planner = MissionPlanner(graph, spec)
    start = planner.problem.start_state(0)
    with MissionWorker(planner, start, synchronous=synchronous) as worker:
        worker.wait(1, WAIT)
        version = worker.add_victim(Victim("nowhere", 999), start)  # not a roadmap vertex
        with pytest.raises(MissionWorkerError, match="add_victim"):
            worker.wait(version, WAIT)
        assert isinstance(worker.error, UserError)
        assert worker.latest().version == 1
        # The planner was not half-updated by the failed event.
        assert planner.spec.victim_ids == ("a",) and planner.problem.n_victims == 1


def test_close_stops_the_thread_and_is_idempotent():
    graph, spec = small_mission()
    planner = MissionPlanner(graph, spec)
    start = planner.problem.start_state(0)
    worker = MissionWorker(planner, start)
    worker.wait(1, WAIT)
    thread = worker._thread
    assert thread.is_alive() and thread.daemon
    worker.close(timeout=WAIT)
    assert not thread.is_alive() and worker.closed
    worker.close()  # again: nothing happens
    with pytest.raises(MissionWorkerError, match="closed"):
        worker.report_ceiling(700.0, start)
    assert worker.latest().version == 1 and worker.error is None
    with pytest.raises(ValueError):
        worker.wait(5, 0.1)  # never submitted


def test_wait_times_out_and_latest_is_none_before_the_first_plan():
    graph, spec = small_mission()
    planner = MissionPlanner(graph, spec)
    start = planner.problem.start_state(0)
    gate = threading.Event()
    real_plan = planner.plan
    planner.plan = lambda *a, **k: (gate.wait(WAIT), real_plan(*a, **k))[1]
    worker = MissionWorker(planner, start)
    try:
        assert worker.latest() is None
        with pytest.raises(TimeoutError):
            worker.wait(1, 0.05)
    finally:
        gate.set()
    assert worker.wait(1, WAIT).version == 1
    worker.close()


def test_the_snapshot_table_is_the_policy_over_every_vertex():
    graph, spec = small_mission()
    planner = MissionPlanner(graph, spec)
    start = planner.problem.start_state(0)
    with MissionWorker(planner, start, synchronous=True) as worker:
        snap = worker.latest()
        problem = snap.problem
        level, cidx, flags = snap.table_indices(MissionState(3, 40.0, 800.0, attempted={"a"}))
        assert (level, cidx, flags) == (20, 2, 0b10)
        actions, values = snap.vertex_actions(level, cidx, flags)
        assert np.array_equal(actions, vertex_actions(planner, level, cidx, flags)[0])
        v = np.arange(problem.n_vertices)
        sids = np.ravel_multi_index((np.full_like(v, level), np.full_like(v, cidx), v, np.full_like(v, flags)),
                                    problem.shape)
        np.testing.assert_array_equal(actions, snap.policy.action[sids])
        np.testing.assert_array_equal(values, snap.policy.value[sids])
        assert actions.dtype == np.int64 and values.dtype == np.float64


def test_the_step_overhead_benchmark_reports_its_keys():
    from planners.ssp.benchmark import step_overhead_benchmark

    graph, spec = small_mission()
    start = MissionSSP(graph, spec).start_state(0)
    result = step_overhead_benchmark(graph, spec, start, graph.edges[:3], repeats=3)
    assert set(result) >= {"replan_step_overhead_ms", "replan_step_base_ms", "replan_step_contention_ms",
                           "worker_replan_s"}
    assert result["replan_step_base_ms"] > 0 and result["worker_replan_s"] > 0
    assert all(np.isfinite(v) for v in result.values() if isinstance(v, float))
