"""The standard problems of `sm2p bench pomdp`: how to build each, how ABT and POMCP are set up on
it, and the published figures it is compared with (all at discount 0.95, 1 s a step)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from planners.abt import ABTConfig


@dataclass(frozen=True)
class PublishedFigure:
    planner: str
    value: float
    source: str
    approximate: bool = False  # "about": the figure as the issue quotes it, rounded


# ABT's settings, chosen by measurement on the same start states (README, "POMDP benchmarks"):
# RockSample: the "mdp" leaf value (with the problem's legal actions) over the "hypothesis" one,
# whose lower bound credits no later sensing and so senses everything first (+1.9, better on 9 of
# 10 paired runs at 1 s a step); the "mean" estimator ("max" kept checking, 29-58 steps an episode). Tag:
# the "hypothesis" leaf (4 a leaf) over "mdp", UCB 10 over 4. Episodes a batch (episodes descend
# together, Python's cost paid once a depth): 128 on RockSample(7,8) and 64 on Tag, 2.5 and 1.4 times
# the episodes a second of 32 and neutral on the return within 50 runs (README, "Results on a quiet
# machine"); RockSample(11,11) keeps 32 (128 measured neutral there: README), and plans from ABT's own
# filter of 32,768 particles (16 a rock mask at the start; the tree's own belief kept a handful of masks
# and sampled rocks it had never checked as if they were good) with UCB 2 (README, "RockSample(11,11)
# with ABT's own belief"). POMCP keeps the UCB constant and depth of `sm2p bench abt` on RockSample.
@dataclass(frozen=True)
class ProblemSpec:
    name: str                 # the --problem value
    title: str
    make: Callable[[], Any]
    abt: ABTConfig
    exploration: float        # POMCP's UCB constant
    max_depth: int            # POMCP's simulation depth
    particles: int            # initial belief size, both planners
    target: float             # the target for ABT's mean discounted return
    published: tuple[PublishedFigure, ...]


def _rocksample_7_8():
    from planners.benchmarks.rocksample import RockSample

    return RockSample()


def _rocksample_11_11():
    from planners.benchmarks.rocksample import rocksample_11_11

    return rocksample_11_11()


def _tag():
    from planners.benchmarks.tag import Tag

    return Tag()


# The figures as issue 14 quotes them (values only: the papers' intervals are not restated here).
SILVER = "Silver & Veness, NIPS 2010 (POMCP)"
YE = "Ye, Somani, Hsu & Lee, JAIR 2017 (DESPOT)"

PROBLEMS: dict[str, ProblemSpec] = {
    "rocksample-7-8": ProblemSpec(
        "rocksample-7-8", "RockSample(7,8)", _rocksample_7_8,
        ABTConfig(exploration=4.0, max_depth=60, leaf_value="mdp", episodes_per_batch=128),
        exploration=4.0, max_depth=60, particles=1000, target=21.0,
        published=(PublishedFigure("POMCP", 20.71, SILVER), PublishedFigure("R-DESPOT", 20.9, YE, True),
                   PublishedFigure("SARSOP (offline)", 21.39, YE))),
    "rocksample-11-11": ProblemSpec(
        "rocksample-11-11", "RockSample(11,11)", _rocksample_11_11,
        ABTConfig(exploration=2.0, max_depth=80, leaf_value="mdp", belief_particles=32_768),
        exploration=4.0, max_depth=80, particles=1000, target=21.0,
        published=(PublishedFigure("POMCP", 20.01, SILVER), PublishedFigure("R-DESPOT", 21.8, YE, True))),
    "tag": ProblemSpec(
        "tag", "Tag", _tag,
        ABTConfig(exploration=10.0, max_depth=60, leaf_value="hypothesis", rollouts_per_leaf=4, episodes_per_batch=64),
        exploration=10.0, max_depth=60, particles=1000, target=-6.5,
        published=(PublishedFigure("POMCP", -7.1, YE, True), PublishedFigure("R-DESPOT", -6.3, YE, True))),
}
