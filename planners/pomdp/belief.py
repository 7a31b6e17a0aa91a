"""A generic SIR particle belief over the batched generative interface.

Split as in the paper's parallel scheme: `propagate` (draw s' ~ T(s, a, .) for every particle,
which can run while the action executes) and `reweight` (weights by Z(o | s', a) once the
observation is in, then systematic resampling). Needs the problem's `observation_likelihood`.

Resampling every step (the classic SIR, `resample_below=1`) makes copies of copies: with a hidden
part that never changes (RockSample's rocks) the distinct particles drift away step by step until
a few stand for the whole belief. With `resample_below` < 1 the weights are carried between steps
and the particles are resampled only when the effective sample size falls below that fraction.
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
    weights: np.ndarray | None = None  # float64 [N], relative; None = equal weights

    def normalised_weights(self) -> np.ndarray:
        n = self.states.shape[0]
        return np.full(n, 1.0 / n) if self.weights is None else self.weights / self.weights.sum()

    def draw(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """n equally weighted (states, terminal) rows: the particles themselves when their weights
        are equal and n is their number, else a systematic resample."""
        if self.weights is None and n == self.states.shape[0]:
            return self.states, self.terminal
        pick = systematic_resample(self.normalised_weights(), rng, n)
        return self.states[pick], self.terminal[pick]


def effective_sample_size(weights: np.ndarray) -> float:
    """Kish's 1 / sum(w^2) of the normalised weights."""
    w = weights / weights.sum()
    return float(1.0 / np.dot(w, w))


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
    """num_particles   the belief's size after a resample
    resample_below  resample when the effective sample size is below this fraction of the
                    particles; 1 (default) resamples after every observation"""

    def __init__(self, problem: Any, num_particles: int, resample_below: float = 1.0) -> None:
        if not callable(getattr(problem, "observation_likelihood", None)):
            raise ValueError("SIRUpdater needs problem.observation_likelihood")
        if not 0.0 <= resample_below <= 1.0:
            raise ValueError(f"resample_below must be in [0, 1], not {resample_below}")
        self.problem = problem
        self.num_particles = num_particles
        self.resample_below = resample_below

    def initial(self, rng: np.random.Generator) -> ParticleBelief:
        states = self.problem.sample_initial_states(self.num_particles, rng)
        return ParticleBelief(states, np.zeros(states.shape[0], bool))

    def propagate(self, belief: ParticleBelief, action: int, rng: np.random.Generator) -> ParticleBelief:
        live = ~belief.terminal
        states = belief.states[live] if belief.terminal.any() else belief.states
        if states.shape[0] == 0:
            return ParticleBelief(states, np.zeros(0, bool), deprived=True)
        weights = None if belief.weights is None else belief.weights[live]
        nxt, _, _, term = self.problem.step(states, np.full(states.shape[0], action, dtype=np.int64), rng)
        return ParticleBelief(nxt, term, weights=weights)

    def reweight(self, predicted: ParticleBelief, action: int, observation: np.ndarray,
                 rng: np.random.Generator) -> ParticleBelief:
        n = predicted.states.shape[0]
        if n == 0:
            return ParticleBelief(predicted.states, predicted.terminal, deprived=True)
        actions = np.full(n, action, dtype=np.int64)
        weights = np.asarray(self.problem.observation_likelihood(predicted.states, actions, observation), float)
        if predicted.weights is not None:
            weights = weights * predicted.weights
        total = weights.sum()
        if not total > 0 or not np.isfinite(total):
            return ParticleBelief(predicted.states, predicted.terminal, deprived=True)
        if self.resample_below < 1.0 and effective_sample_size(weights) >= self.resample_below * n:
            return ParticleBelief(predicted.states, predicted.terminal, weights=weights / total)
        pick = systematic_resample(weights, rng, self.num_particles)
        return ParticleBelief(predicted.states[pick], predicted.terminal[pick])

    def update(self, belief: ParticleBelief, action: int, observation: np.ndarray,
               rng: np.random.Generator) -> ParticleBelief:
        return self.reweight(self.propagate(belief, action, rng), action, observation, rng)
