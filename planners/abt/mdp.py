"""The fully observed MDP of a POMDP with an enumerable state space, solved by value iteration.

ABT's "mdp" leaf value (TAPIR's `exactMdp()` heuristic): V*(s) of the underlying MDP, an upper
bound on the POMDP value of any belief over s. The solver needs only two problem hooks that
describe the state space, not a heuristic: `enumerate_states()` (float64 [S, d], row i has index
i) and `state_index(states)` (int64 [N], -1 for terminal states). The transition model is learnt
from the generative `step`: every (s, a) pair is sampled `probe_samples` times; a pair that showed
more than one outcome is stochastic and is sampled again `stochastic_samples` times, whose
empirical distribution is used. Deterministic pairs (all of RockSample) are then exact; a
stochastic pair's probabilities are Monte-Carlo estimates (Tag: 1024 samples, sd <= 0.016).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from planners.pomdp.problem import has_hook


@dataclass(frozen=True)
class MDPOptions:
    probe_samples: int = 32           # a branch of probability p is missed with (1 - p)^32
    stochastic_samples: int = 1024
    tolerance: float = 1e-6           # stop when no state value changes by more than this
    max_iterations: int = 10_000
    chunk_pairs: int = 1 << 20        # (s, a) pairs sampled at once: bounds the memory of a pass


@dataclass(frozen=True)
class TransitionModel:
    """The learnt model over pairs p = s * A + a: next states nxt[ptr[p]:ptr[p+1]] (-1 terminal)
    with probabilities prob[...], and the mean reward of the pair. A compiled rollout can run on
    it over state indices without calling the problem (planners/abt/hypothesis.py does)."""

    ptr: np.ndarray         # int64 [S * A + 1]
    nxt: np.ndarray         # int64 [nnz]
    prob: np.ndarray        # float64 [nnz]
    reward: np.ndarray      # float64 [S * A]


@dataclass(frozen=True)
class MDPSolution:
    values: np.ndarray      # V*[S]
    q: np.ndarray           # Q*[S, A]
    iterations: int
    residual: float
    stochastic_pairs: int
    seconds: float
    model: TransitionModel

    def value_of(self, problem: Any, states: np.ndarray) -> np.ndarray:
        """V*(s) for each row of `states` (0 for terminal states)."""
        index = np.asarray(problem.state_index(states), dtype=np.int64)
        return np.where(index >= 0, self.values[np.maximum(index, 0)], 0.0)

    def greedy_actions(self, problem: Any, states: np.ndarray) -> np.ndarray:
        """argmax_a Q*(s, a) for each row (0 for terminal states)."""
        index = np.asarray(problem.state_index(states), dtype=np.int64)
        return np.where(index >= 0, np.argmax(self.q[np.maximum(index, 0)], axis=1), 0)


def supports_mdp(problem: Any) -> bool:
    return has_hook(problem, "enumerate_states") and has_hook(problem, "state_index")


@njit(cache=True)
def _compress(next_index, rewards, varied_out):
    """Per pair (row), the distinct next states with their frequencies; rows [P, K]."""
    p, k = next_index.shape
    ptr = np.zeros(p + 1, dtype=np.int64)
    out_next = np.empty(p * k, dtype=np.int64)
    out_prob = np.empty(p * k)
    mean_reward = np.empty(p)
    n = 0
    for i in range(p):
        row = np.sort(next_index[i])
        start = n
        for j in range(k):
            if j == 0 or row[j] != row[j - 1]:
                out_next[n] = row[j]
                out_prob[n] = 0.0
                n += 1
            out_prob[n - 1] += 1.0 / k
        varied_out[i] = n - start > 1
        ptr[i + 1] = n
        mean_reward[i] = rewards[i].mean()
    return ptr, out_next[:n].copy(), out_prob[:n].copy(), mean_reward


def _sample_pairs(problem: Any, states: np.ndarray, pairs: np.ndarray, samples: int,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """next-state indices and rewards [len(pairs), samples] of the pairs s * A + a."""
    a_count = problem.num_actions
    s, a = pairs // a_count, pairs % a_count
    rows = np.repeat(states[s], samples, axis=0)
    actions = np.repeat(a, samples)
    nxt, _, rewards, terminal = problem.step(rows, actions, rng)
    index = np.where(terminal, -1, np.asarray(problem.state_index(nxt), dtype=np.int64))
    return index.reshape(-1, samples), np.asarray(rewards, dtype=np.float64).reshape(-1, samples)


def _learn_model(problem: Any, options: MDPOptions, rng: np.random.Generator):
    """CSR transition model over pairs (ptr, next, prob, mean reward) and the stochastic count."""
    states = np.ascontiguousarray(problem.enumerate_states(), dtype=np.float64)
    num_pairs = states.shape[0] * problem.num_actions
    pieces, varied_total = [], 0
    chunk = max(1, options.chunk_pairs // options.probe_samples)
    for lo in range(0, num_pairs, chunk):
        pairs = np.arange(lo, min(num_pairs, lo + chunk))
        nxt, rew = _sample_pairs(problem, states, pairs, options.probe_samples, rng)
        varied = np.zeros(pairs.shape[0], dtype=np.bool_)
        ptr, out_next, out_prob, mean_reward = _compress(nxt, rew, varied)
        if varied.any():  # re-estimate the stochastic pairs from many more samples
            again = pairs[varied]
            nxt2, rew2 = _sample_pairs(problem, states, again, options.stochastic_samples, rng)
            ptr2, next2, prob2, reward2 = _compress(nxt2, rew2, np.zeros(again.shape[0], dtype=np.bool_))
            ptr, out_next, out_prob, mean_reward = _splice(ptr, out_next, out_prob, mean_reward, varied,
                                                           ptr2, next2, prob2, reward2)
            varied_total += int(varied.sum())
        pieces.append((ptr, out_next, out_prob, mean_reward))
    return _concatenate(pieces), varied_total


def _splice(ptr, nxt, prob, reward, replace, ptr2, nxt2, prob2, reward2):
    """Replace the rows where `replace` is True by the rows of the second model, in order."""
    counts = np.diff(ptr)
    counts2 = np.diff(ptr2)
    new_counts = counts.copy()
    new_counts[replace] = counts2
    new_ptr = np.concatenate(([0], np.cumsum(new_counts)))
    new_next = np.empty(new_ptr[-1], dtype=np.int64)
    new_prob = np.empty(new_ptr[-1])
    keep_rows = np.flatnonzero(~replace)
    for rows, src_ptr, src_next, src_prob, order in ((keep_rows, ptr, nxt, prob, keep_rows),
                                                     (np.flatnonzero(replace), ptr2, nxt2, prob2,
                                                      np.arange(int(replace.sum())))):
        lengths = new_counts[rows]
        dst = np.repeat(new_ptr[rows], lengths) + _ramp(lengths)
        src = np.repeat(src_ptr[order], lengths) + _ramp(lengths)
        new_next[dst], new_prob[dst] = src_next[src], src_prob[src]
    new_reward = reward.copy()
    new_reward[replace] = reward2
    return new_ptr, new_next, new_prob, new_reward


def _ramp(lengths: np.ndarray) -> np.ndarray:
    """0..len-1 for each length, concatenated."""
    total = int(lengths.sum())
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
    return np.arange(total) - starts


def _concatenate(pieces):
    ptrs, nexts, probs, rewards, offset = [np.zeros(1, np.int64)], [], [], [], 0
    for ptr, nxt, prob, reward in pieces:
        ptrs.append(ptr[1:] + offset)
        offset += int(ptr[-1])
        nexts.append(nxt)
        probs.append(prob)
        rewards.append(reward)
    return np.concatenate(ptrs), np.concatenate(nexts), np.concatenate(probs), np.concatenate(rewards)


@njit(cache=True)
def _value_iteration(ptr, nxt, prob, reward, num_states, num_actions, discount, tolerance, max_iterations):
    """Gauss-Seidel value iteration (in place: converges faster than Jacobi); returns V, Q, its, residual."""
    v = np.zeros(num_states)
    q = np.zeros((num_states, num_actions))
    residual = np.inf
    it = 0
    while it < max_iterations and residual > tolerance:
        residual = 0.0
        for s in range(num_states):
            best = -np.inf
            for a in range(num_actions):
                pair = s * num_actions + a
                total = reward[pair]
                for e in range(ptr[pair], ptr[pair + 1]):
                    if nxt[e] >= 0:
                        total += discount * prob[e] * v[nxt[e]]
                q[s, a] = total
                if total > best:
                    best = total
            change = abs(best - v[s])
            if change > residual:
                residual = change
            v[s] = best
        it += 1
    return v, q, it, residual


def solve_mdp(problem: Any, rng: np.random.Generator, options: MDPOptions | None = None) -> MDPSolution:
    if not supports_mdp(problem):
        raise ValueError("the MDP solver needs problem.enumerate_states and problem.state_index")
    options = options or MDPOptions()
    t0 = time.perf_counter()
    (ptr, nxt, prob, reward), stochastic = _learn_model(problem, options, rng)
    num_states = int(np.asarray(problem.enumerate_states()).shape[0])
    v, q, iterations, residual = _value_iteration(ptr, nxt, prob, reward, num_states, problem.num_actions,
                                                  float(problem.discount), options.tolerance,
                                                  options.max_iterations)
    return MDPSolution(v, q, int(iterations), float(residual), stochastic, time.perf_counter() - t0,
                       TransitionModel(ptr, nxt, prob, reward))


_CACHE: dict = {}


def cached_mdp(problem: Any) -> MDPSolution:
    """One solution per problem and process (planners of successive episodes share it); seeded
    so that a run does not depend on which planner asked first."""
    try:
        key = hash(problem)
    except TypeError:
        key = id(problem)
    solution = _CACHE.get(key)
    if solution is None or _CACHE.get(("problem", key)) != problem:
        solution = solve_mdp(problem, np.random.default_rng(20260101))
        _CACHE[key], _CACHE[("problem", key)] = solution, problem
    return solution
