"""ABT settings. Every number has a reason; none is problem-specific except `exploration`."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class ABTConfig:
    # UCB1 constant c in Q + c*sqrt(ln N(b) / N(b,a)); in reward units, so scale it with the
    # problem's return range (Tiger/RockSample: ~10-100, helicopter: ~1e4).
    exploration: float = 1.0
    # Episodes stop at this depth below the current root (tree part plus rollout part).
    max_depth: int = 100
    # Q-hat estimator, all exactly reversible for history correction. "mean" (Kurniawati & Yadav
    # 2013): the Monte-Carlo average of the episodes' discounted returns; robust to noisy leaf
    # values (RockSample: 18-19 at 0.3 s a step, where "max" loops on checks). "max" (TAPIR):
    # Q(b,a) = mean of r + gamma * V(child), V = the child's best Q-hat, so exploration below does
    # not drag Q down (Tiger: reaches the exact optimum where "mean" needs far more episodes),
    # but a max over few noisy samples is biased upwards.
    # "robust": as "max" but V(child) is the Q-hat of the child's most visited action.
    backup: Literal["max", "robust", "mean"] = "mean"
    # Leaf value: "auto" = rollout if the problem has `rollout_policy`, else heuristic if it has
    # `heuristic_value`, else 0. "mdp": V* of the fully observed MDP (planners/abt/mdp.py, TAPIR's
    # exactMdp), for problems that enumerate their states.
    # "hypothesis": the return of the MDP's greedy policy for a sample of the leaf's belief
    # (planners/abt/hypothesis.py), a lower bound that values information; its belief sample
    # comes from `hypothesis_slots` states kept per node.
    leaf_value: Literal["auto", "rollout", "heuristic", "mdp", "hypothesis", "zero"] = "auto"
    hypothesis_slots: int = 8
    # The hypothesis leaf is a lower bound that credits no later sensing, so it pays to sense
    # everything at once; V* (the "mdp" value) credits knowing everything for free, so sensing
    # never pays. With "hypothesis", the leaf value is w * hypothesis + (1 - w) * V*.
    hypothesis_weight: float = 1.0
    # Rollout copies per leaf: >1 lowers the variance of one leaf estimate at K times the steps.
    rollouts_per_leaf: int = 1
    # Episodes sampled in lockstep: one batched model call per depth serves all of them, and their
    # leaves are rolled out together. UCB sees the in-flight episodes as extra visits (a "virtual
    # visit"), which keeps them apart; 1 gives strictly sequential ABT. Larger batches raise
    # throughput (RockSample: ~4k episodes/s at 1, ~40k at 32) but update the statistics less
    # often: with only ~1000 episodes a step prefer 8-16.
    episodes_per_batch: int = 32
    # Continuous observations: radius of an observation group in normalised units
    # (o / problem.observation_scale). None = problem.observation_threshold, else 1.0.
    observation_threshold: float | None = None
    # The root belief. 0: the states of the episodes that passed through the new root, topped up
    # to `min_root_particles` from the parent's (TAPIR's way; cheap, but every step keeps a subset
    # of the last step's distinct states, so a hidden part that never changes, RockSample's rocks,
    # ends up decided by a handful of them). N > 0: the planner's own particle filter of N states
    # (planners.pomdp.belief.SIRUpdater over the model and `observation_likelihood`), resampled
    # (to N) only when its effective sample size is below `belief_resample_below` times its
    # number of live particles; the root's start states are N draws from it. Then the initial
    # belief is N states, not `num_initial_particles`.
    belief_particles: int = 0
    belief_resample_below: float = 0.5
    # After `update`, a root with fewer particles is replenished from the parent's particles.
    min_root_particles: int = 100
    replenish_batch: int = 1000
    replenish_max_attempts: int = 10
    # `apply_change` rebuilds instead of repairing when more than this fraction of episodes is hit.
    rebuild_fraction: float = 0.9
    # Entries/nodes are compacted when less than this fraction of the stored ones is still live.
    compact_live_fraction: float = 0.5

    def __post_init__(self) -> None:
        if self.exploration < 0:
            raise ValueError("exploration must be >= 0")
        if self.max_depth < 1 or self.episodes_per_batch < 1 or self.rollouts_per_leaf < 1:
            raise ValueError("max_depth, episodes_per_batch and rollouts_per_leaf must be >= 1")
        if self.belief_particles < 0 or not 0.0 <= self.belief_resample_below <= 1.0:
            raise ValueError("belief_particles must be >= 0 and belief_resample_below in [0, 1]")
        if self.replenish_max_attempts < 0 or self.replenish_batch < 1:
            raise ValueError("replenish_batch must be >= 1 and replenish_max_attempts >= 0")


@dataclass(frozen=True)
class Budget:
    """How long one `improve` call may plan: stops at whichever limit is reached first."""

    seconds: float | None = None
    episodes: int | None = None

    def __post_init__(self) -> None:
        if self.seconds is None and self.episodes is None:
            raise ValueError("a Budget needs seconds or episodes")
