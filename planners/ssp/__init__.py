"""Mission planner: the SSP of SPEC section 6 over an abstract roadmap, and its solvers.

Input: a `MissionGraph` (vertex positions, undirected edges with lengths) and a `MissionSpec`
(hospital, victims, tank, fuel discretisation, ceilings, the paper's probabilities and costs).
Solvers share `solve(problem, start, budget_s) -> Policy`: `FuelSweepSolver` (exact, the default
on-line solver), `LabelledSSiPPSolver` (the paper's solver, any admissible heuristic) and
`ValueIterationSolver` (reference for tests). `MissionPlanner` replans on events (solver names in
`MISSION_SOLVERS`); `MissionWorker` runs it in a thread beside the decision loop and publishes
versioned `PolicySnapshot`s; `best_action`, `policy_path` and `vertex_actions` (the rollout table
over every vertex) read a policy; `mission_benchmark` measures all of it on a roadmap.
"""
from planners.ssp.benchmark import mission_benchmark
from planners.ssp.heuristics import Heuristic, MaxHeuristic, TravelTimeHeuristic, ZeroHeuristic
from planners.ssp.hroc import HRocHeuristic
from planners.ssp.model import MissionGraph, MissionSpec, MissionSSP, MissionState, Victim
from planners.ssp.policy import MissionSolver, Policy
from planners.ssp.queries import (MissionAction, PolicyPath, best_action, describe_action, policy_path,
                                  table_indices, vertex_actions)
from planners.ssp.replan import HEURISTICS, MISSION_SOLVERS, MissionPlanner, heuristic_factory
from planners.ssp.ssipp import LabelledSSiPPSolver
from planners.ssp.sweep import FuelSweepSolver
from planners.ssp.value_iteration import ValueIterationSolver
from planners.ssp.worker import MissionWorker, MissionWorkerError, PolicySnapshot

__all__ = [
    "FuelSweepSolver", "HEURISTICS", "HRocHeuristic", "Heuristic", "LabelledSSiPPSolver", "MISSION_SOLVERS",
    "MaxHeuristic", "MissionAction", "MissionGraph", "MissionPlanner", "MissionSSP", "MissionSolver",
    "MissionSpec", "MissionState", "MissionWorker", "MissionWorkerError", "Policy", "PolicyPath",
    "PolicySnapshot", "TravelTimeHeuristic", "ValueIterationSolver", "Victim", "ZeroHeuristic", "best_action",
    "describe_action", "heuristic_factory", "mission_benchmark", "policy_path", "table_indices",
    "vertex_actions",
]
