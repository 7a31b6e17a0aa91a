"""A generic SIR particle belief over the batched generative interface.

Split as in the paper's parallel scheme: `propagate` (draw s' ~ T(s, a, .) for every particle,
which can run while the action executes) and `reweight` (weights by Z(o | s', a) once the
observation is in, then systematic resampling). Needs the problem's `observation_likelihood`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class ParticleBelief:
    states: np.ndarray      # float64 [N, state_dim]
    terminal: np.ndarray    # bool [N]
    deprived: bool = False  # the last observation had zero likelihood under every particle


def systematic_resample(weights: np.ndarray, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Indices of `n` draws (default: as many as weights) with low variance, one uniform offset: the
    same indices as filterpy's systematic resampler for the same offset."""
    n = weights.shape[0] if n is None else n
    return systematic_indices(weights, (rng.random() + np.arange(n)) / n)


def systematic_indices(weights: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Index j of each position: the first j with cumsum(weights)[j] > position (filterpy's rule),
    clipped to the last particle when rounding leaves the total sum a hair below 1."""
    cumulative = np.cumsum(weights)
    cumulative /= cumulative[-1]
    return np.minimum(np.searchsorted(cumulative, positions, side="right"), weights.shape[0] - 1)


class SIRUpdater:
    def __init__(self, problem: Any, num_particles: int) -> None:
        if not callable(getattr(problem, "observation_likelihood", None)):
            raise ValueError("SIRUpdater needs problem.observation_likelihood")
        self.problem = problem
        self.num_particles = num_particles

    def initial(self, rng: np.random.Generator) -> ParticleBelief:
        states = self.problem.sample_initial_states(self.num_particles, rng)
        return ParticleBelief(states, np.zeros(states.shape[0], bool))

    def propagate(self, belief: ParticleBelief, action: int, rng: np.random.Generator) -> ParticleBelief:
        live = belief.states[~belief.terminal] if belief.terminal.any() else belief.states
        if live.shape[0] == 0:
            return ParticleBelief(live, np.zeros(0, bool), deprived=True)
        nxt, _, _, term = self.problem.step(live, np.full(live.shape[0], action, dtype=np.int64), rng)
        return ParticleBelief(nxt, term)

    def reweight(self, predicted: ParticleBelief, action: int, observation: np.ndarray,
                 rng: np.random.Generator) -> ParticleBelief:
        n = predicted.states.shape[0]
        if n == 0:
            return ParticleBelief(predicted.states, predicted.terminal, deprived=True)
        actions = np.full(n, action, dtype=np.int64)
        weights = np.asarray(self.problem.observation_likelihood(predicted.states, actions, observation), float)
        total = weights.sum()
        if not total > 0 or not np.isfinite(total):
            return ParticleBelief(predicted.states, predicted.terminal, deprived=True)
        pick = systematic_resample(weights, rng, self.num_particles)
        return ParticleBelief(predicted.states[pick], predicted.terminal[pick])

    def update(self, belief: ParticleBelief, action: int, observation: np.ndarray,
               rng: np.random.Generator) -> ParticleBelief:
        return self.reweight(self.propagate(belief, action, rng), action, observation, rng)
