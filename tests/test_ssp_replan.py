"""Replanning on events (edges cut, victim announced, ceiling report) reusing what stays valid."""
import numpy as np
import pytest

from planners.ssp.heuristics import TravelTimeHeuristic
from planners.ssp.model import MissionGraph, MissionSpec, MissionSSP, MissionState, Victim
from planners.ssp.queries import best_action, policy_path
from planners.ssp.replan import MissionPlanner, _lift_values
from planners.ssp.ssipp import LabelledSSiPPSolver
from planners.ssp.sweep import FuelSweepSolver
from planners.ssp.synthetic import random_geometric_graph
from planners.ssp.value_iteration import ValueIterationSolver


def two_route_graph(a_altitude: float = 100.0) -> MissionGraph:
    """S=0 -> A=1 -> H=2 (6 km) or S -> B=3 -> C=4 -> H (12 km)."""
    positions = np.array([[0, 0, 100], [3000, 0, a_altitude], [6000, 0, 100], [0, 4000, 100], [4000, 4000, 100.0]])
    edges = np.array([[0, 1], [1, 2], [0, 3], [3, 4], [4, 2]])
    return MissionGraph(positions, edges, np.array([3000, 3000, 4000, 4000, 4000.0]))


def uses_edge(path, a, b):
    return any({u, v} == {a, b} for u, v in zip(path.vertices, path.vertices[1:]))


@pytest.mark.parametrize("solver", ["sweep", "ssipp"])
def test_cutting_the_current_move_replans_around_it(solver):
    graph = two_route_graph()
    spec = MissionSpec(hospital_vertex=2, full_tank_kg=60.0, fuel_level_kg=1.0)
    planner = MissionPlanner(graph, spec, solver=solver)
    start = planner.problem.start_state(0)
    before = planner.plan(start)
    move = best_action(before, start)
    assert move.kind == "move" and move.target_vertex == 1
    after = planner.remove_edges([[0, move.target_vertex]], start)  # the paper's variant
    assert after.complete and after.stats["edges_removed"] == 1
    path = policy_path(after, start)
    assert path.end == "goal" and not uses_edge(path, 0, 1) and path.vertices[1] == 3
    assert after.start_value > before.start_value
    reference = ValueIterationSolver().solve(planner.problem, start)
    assert after.start_value == pytest.approx(reference.start_value, abs=1e-2)


def test_a_no_fly_zone_cuts_a_set_of_edges():
    graph = random_geometric_graph(40, np.random.default_rng(3), extent_m=(10_000.0, 10_000.0), mean_degree=6)
    spec = MissionSpec(hospital_vertex=39, victims=(Victim("a", 10),), full_tank_kg=80.0, fuel_level_kg=2.0)
    planner = MissionPlanner(graph, spec)
    start = planner.problem.start_state(0)
    before = planner.plan(start)
    path = policy_path(before, start)
    zone_vertex = next(v for v in path.vertices[1:] if v not in (10, 39))  # a vertex the route flies through
    cut = graph.edges[(graph.edges == zone_vertex).any(axis=1)]
    after = planner.remove_edges(cut, start)
    assert after.stats["edges_removed"] == len(cut) > 1
    new_path = policy_path(after, start)
    assert zone_vertex not in new_path.vertices
    assert after.start_value >= before.start_value - 1e-9
    fresh = FuelSweepSolver().solve(MissionSSP(graph.without_edges(cut), spec), start)
    np.testing.assert_allclose(after.value, fresh.value)


def test_ssipp_reuses_its_values_after_a_cut_as_admissible_bounds():
    graph = random_geometric_graph(12, np.random.default_rng(8), extent_m=(6000.0, 6000.0), mean_degree=4)
    spec = MissionSpec(hospital_vertex=11, victims=(Victim("a", 4), Victim("b", 6)), full_tank_kg=60.0,
                       fuel_level_kg=2.0)
    problem = MissionSSP(graph, spec)
    start = problem.start_state(0)
    solver = LabelledSSiPPSolver(TravelTimeHeuristic, epsilon=1e-4)
    first = solver.solve(problem, start)
    path = policy_path(first, start)
    cut = [path.vertices[:2]]
    cut_problem = MissionSSP(graph.without_edges(cut), spec)
    exact = FuelSweepSolver().solve(cut_problem, start)
    solver.reset(cut_problem, initial_values=solver.memory.values)
    seeded = solver.memory.values
    assert np.all(seeded <= exact.value + 1e-6)  # still lower bounds: costs only rose
    assert np.count_nonzero(seeded > TravelTimeHeuristic(cut_problem).table() + 1e-6) > 0  # and more informed
    again = solver.solve(cut_problem, start)
    assert again.complete and again.start_value == pytest.approx(exact.start_value, abs=1e-2)


def scenario3_graph() -> MissionGraph:
    """S=0 -1-2-3- H=4 along the way home; a branch S-5-6 to the far victim at 6."""
    positions = np.array([[0, 0], [3000, 0], [6000, 0], [9000, 0], [12000, 0], [0, -3000], [0, -6000.0]])
    positions = np.column_stack([positions, np.full(7, 200.0)])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [0, 5], [5, 6]])
    return MissionGraph(positions, edges, np.full(6, 3000.0))


@pytest.mark.parametrize("solver", ["sweep", "ssipp"])
def test_victim_announced_mid_flight_is_preferred_when_it_is_on_the_way(solver):
    spec = MissionSpec(hospital_vertex=4, victims=(Victim("victim-2", 6),), full_tank_kg=100.0, fuel_level_kg=2.0)
    planner = MissionPlanner(scenario3_graph(), spec, solver=solver)
    start = planner.problem.start_state(0)
    plan = planner.plan(start)
    path = policy_path(plan, start)
    assert path.vertices[:3] == (0, 5, 6) and path.actions[2].victim_id == "victim-2"
    now = planner.problem.decode(path.states[1])  # one step later, at vertex 5
    replanned = planner.add_victim(Victim("victim-3", 3), now)
    assert planner.problem.n_victims == 2 and replanned.complete
    new_state = MissionState(vertex=now.vertex, fuel_kg=now.fuel_kg, ceiling_m=now.ceiling_m)
    new_path = policy_path(replanned, new_state)
    picks = [a.victim_id for a in new_path.actions if a.kind == "pick-up"]
    assert picks == ["victim-3"] and new_path.end == "goal"
    reference = ValueIterationSolver().solve(planner.problem, new_state)
    assert replanned.value[planner.problem.encode(new_state)] == pytest.approx(reference.start_value, abs=1e-2)


def test_victim_added_with_final_failures_reuses_the_old_values():
    spec = MissionSpec(hospital_vertex=4, victims=(Victim("victim-2", 6),), full_tank_kg=60.0, fuel_level_kg=2.0,
                       retry_failed_pickup=False)
    planner = MissionPlanner(scenario3_graph(), spec, solver="ssipp")
    start = planner.problem.start_state(0)
    planner.plan(start)
    old_values = planner._ssipp.memory.values.copy()
    old_problem = planner.problem
    planner.add_victim(Victim("victim-3", 3), start)
    exact = FuelSweepSolver().solve(planner.problem, start)
    known = ~np.isnan(old_values)
    # Old state (flags m) is the new state (flags m + newcomer attempted): the same sub-problem.
    level, ceiling, vertex, flags = old_problem.components(np.nonzero(known)[0])
    new_sids = np.ravel_multi_index((level, ceiling, vertex, flags | (1 << 2)), planner.problem.shape)
    lifted = _lift_values(old_problem, planner.problem, old_values)
    np.testing.assert_array_equal(lifted[new_sids], old_values[known])
    assert np.count_nonzero(~np.isnan(lifted)) == np.count_nonzero(known)
    solved = planner._ssipp.memory.solved  # the old problem's solved states are exact in the new one
    exact_old = FuelSweepSolver().solve(old_problem, start).value
    np.testing.assert_allclose(exact_old[known], exact.value[new_sids], atol=1e-6)
    assert solved.any()
    assert planner.policy.start_value == pytest.approx(exact.start_value, abs=1e-2)


def test_ceiling_report_is_a_lookup_for_the_sweep_and_changes_the_advice():
    spec = MissionSpec(hospital_vertex=2, full_tank_kg=60.0, fuel_level_kg=1.0, initial_ceiling_m=900)
    planner = MissionPlanner(two_route_graph(a_altitude=750.0), spec)
    start = planner.problem.start_state(0)
    planner.plan(start)
    assert planner.advise(start).target_vertex == 1  # A (750 m) is below the 900 m ceiling
    reported = planner.report_ceiling(700, start)
    assert reported.stats["reused"] and reported.complete
    lowered = MissionState(vertex=0, fuel_kg=60.0, ceiling_m=700)
    assert planner.advise(lowered).target_vertex == 3  # now A is in the cloud: go round
    assert reported.start == planner.problem.encode(lowered)


def test_ssipp_continues_after_a_ceiling_report():
    spec = MissionSpec(hospital_vertex=2, full_tank_kg=60.0, fuel_level_kg=1.0, initial_ceiling_m=900)
    planner = MissionPlanner(two_route_graph(a_altitude=750.0), spec, solver="ssipp")
    start = planner.problem.start_state(0)
    planner.plan(start)
    reported = planner.report_ceiling(600, start)
    exact = FuelSweepSolver().solve(planner.problem, MissionState(vertex=0, fuel_kg=60.0, ceiling_m=600))
    assert reported.complete and reported.start_value == pytest.approx(exact.start_value, abs=1e-2)
    assert best_action(reported, reported.start).target_vertex == 3


def test_replans_that_run_out_of_budget_are_flagged_incomplete():
    graph = random_geometric_graph(30, np.random.default_rng(1), extent_m=(8000.0, 8000.0), mean_degree=6)
    spec = MissionSpec(hospital_vertex=29, victims=(Victim("a", 5), Victim("b", 9)), full_tank_kg=100.0,
                       fuel_level_kg=1.0)
    planner = MissionPlanner(graph, spec, solver="ssipp")
    start = planner.problem.start_state(0)
    partial = planner.plan(start, budget_s=0.0)
    assert not partial.complete
    assert partial.action[partial.start] >= 0  # still the best action known so far
    cut = planner.remove_edges(graph.edges[:3], start, budget_s=0.0)
    assert not cut.complete


def test_solver_names():
    from planners.ssp.replan import MISSION_SOLVERS

    assert MISSION_SOLVERS == ("sweep", "ssipp", "ssipp-hroc")
    spec = MissionSpec(hospital_vertex=2, full_tank_kg=40.0, fuel_level_kg=1.0)
    with pytest.raises(ValueError, match="sweep, ssipp, ssipp-hroc"):
        MissionPlanner(two_route_graph(), spec, solver="lrtdp")
    with pytest.raises(ValueError, match="h-roc"):
        MissionPlanner(two_route_graph(), spec, solver="ssipp-hroc", heuristic="travel")
    problem = MissionSSP(two_route_graph(), spec)
    exact = FuelSweepSolver().solve(problem, problem.start_state(0))
    for name, heuristic in (("sweep", None), ("ssipp", "travel"), ("ssipp-hroc", "hroc")):
        planner = MissionPlanner(two_route_graph(), spec, solver=name)
        start = planner.problem.start_state(0)
        policy = planner.plan(start)
        assert planner.solver_name == name and planner.heuristic_name == heuristic
        assert policy.solver == ("sweep" if name == "sweep" else "ssipp")
        if heuristic:
            assert policy.stats["heuristic"] == heuristic
        assert policy.complete and policy.start_value == pytest.approx(exact.value[planner.problem.encode(start)],
                                                                       abs=1e-2)


@pytest.mark.parametrize("solver", ["sweep", "ssipp"])
def test_restoring_a_zones_edges_gives_back_the_original_plan(solver):
    graph = random_geometric_graph(20, np.random.default_rng(2), extent_m=(8000.0, 8000.0), mean_degree=5)
    spec = MissionSpec(hospital_vertex=19, victims=(Victim("a", 7),), full_tank_kg=60.0, fuel_level_kg=2.0)
    planner = MissionPlanner(graph, spec, solver=solver)
    start = planner.problem.start_state(0)
    original = planner.plan(start)
    first = policy_path(original, start).vertices[1]
    cut = graph.edges[(graph.edges == first).any(axis=1)]
    planner.remove_edges(cut, start)
    assert planner.graph.n_edges == graph.n_edges - len(cut)
    restored = planner.restore_edges(np.concatenate([cut, [[0, 19]]]), start)  # [0, 19] is no roadmap edge
    assert restored.stats["edges_restored"] == len(cut) and restored.complete
    np.testing.assert_array_equal(planner.graph.edges, graph.edges)
    np.testing.assert_array_equal(planner.graph.lengths, graph.lengths)
    assert restored.start_value == pytest.approx(original.start_value, abs=1e-2)
    assert policy_path(restored, start).vertices == policy_path(original, start).vertices
    if solver == "sweep":
        np.testing.assert_array_equal(restored.value, original.value)


@pytest.mark.parametrize("solver", ["sweep", "ssipp"])
def test_a_new_hospital_replans_for_it(solver):
    spec = MissionSpec(hospital_vertex=2, full_tank_kg=60.0, fuel_level_kg=1.0)
    planner = MissionPlanner(two_route_graph(), spec, solver=solver)
    start = planner.problem.start_state(0)
    planner.plan(start)
    with pytest.raises(Exception, match="hospital_vertex 9"):
        planner.set_hospital(9, start)
    assert planner.spec.hospital_vertex == 2  # unchanged by the refused event
    moved = planner.set_hospital(4, start)
    assert planner.spec.hospital_vertex == 4 and moved.complete
    exact = FuelSweepSolver().solve(MissionSSP(two_route_graph(), MissionSpec(hospital_vertex=4, full_tank_kg=60.0,
                                                                              fuel_level_kg=1.0)), start)
    assert moved.start_value == pytest.approx(exact.start_value, abs=1e-2)
    assert policy_path(moved, start).vertices == (0, 3, 4)


def _applicable(problem, sid):
    from planners.ssp.explicit import buffers, expand_state

    act, cost, ostart, osid, oprob = buffers(problem.max_actions)
    n = expand_state(problem.kernel_model(), sid, act, cost, ostart, osid, oprob)
    return set(act[:n].tolist())


def test_the_ssipp_table_has_no_holes_and_agrees_with_the_sweep_where_ssipp_solved():
    from planners.ssp.queries import vertex_actions

    graph = random_geometric_graph(12, np.random.default_rng(8), extent_m=(6000.0, 6000.0), mean_degree=4)
    spec = MissionSpec(hospital_vertex=11, victims=(Victim("a", 4), Victim("b", 6)), full_tank_kg=40.0,
                       fuel_level_kg=2.0)
    sweep = MissionPlanner(graph, spec)
    ssipp = MissionPlanner(graph, spec, solver="ssipp", epsilon=1e-6)
    start = sweep.problem.start_state(0)
    exact, approx = sweep.plan(start), ssipp.plan(start)
    assert approx.complete and approx.start_value == pytest.approx(exact.start_value, abs=1e-3)
    problem = ssipp.problem
    solved = ssipp._ssipp.memory.solved
    compared = filled = 0
    for level in range(problem.n_levels):
        for cidx in range(problem.n_ceilings):
            for flags in range(problem.n_flags):
                acts, values = vertex_actions(ssipp, level, cidx, flags)
                ref_acts, ref_values = vertex_actions(exact, level, cidx, flags)
                sids = np.ravel_multi_index((np.full(problem.n_vertices, level), np.full(problem.n_vertices, cidx),
                                             np.arange(problem.n_vertices), np.full(problem.n_vertices, flags)),
                                            problem.shape)
                goal = problem.goal[:, flags]
                assert np.all(acts[goal] == -1) and np.all(values[goal] == 0.0)
                for k in np.flatnonzero(~goal):
                    assert acts[k] in _applicable(problem, int(sids[k]))  # a real action or give-up
                on = solved[sids] & ~goal
                np.testing.assert_array_equal(acts[on], ref_acts[on])
                compared += int(on.sum())
                holes = (approx.action[sids] < 0) & ~goal
                filled += int(holes.sum())
                # Greedy w.r.t. lower bounds: a lower bound on V* too.
                assert np.all(values[holes] <= ref_values[holes] + 1e-6)
                assert np.all(np.isfinite(values))
    assert compared > 20 and filled > 100
    # The table is read from the policy, not the planner's live memory.
    np.testing.assert_array_equal(approx.table_values, approx.value)


def test_the_hroc_table_has_no_holes_where_hroc_was_never_evaluated():
    from planners.ssp.queries import vertex_actions

    spec = MissionSpec(hospital_vertex=4, victims=(Victim("victim-2", 6),), full_tank_kg=40.0, fuel_level_kg=2.0)
    planner = MissionPlanner(scenario3_graph(), spec, solver="ssipp-hroc")
    start = planner.problem.start_state(0)
    policy = planner.plan(start)
    assert policy.complete and np.isnan(policy.value).any()  # h-roc is lazy: most states have no value
    assert not np.isnan(policy.table_values).any()
    exact = FuelSweepSolver().solve(planner.problem, start)
    assert np.all(policy.table_values <= exact.value + 1e-6)  # still lower bounds
    problem = planner.problem
    for flags in range(problem.n_flags):
        acts, _ = vertex_actions(policy, 10, 3, flags)
        assert np.all((acts >= 0) | problem.goal[:, flags])
