"""The "hypothesis" leaf value: the return of acting as if a sample of the leaf's belief were true.

At a leaf, a hypothesis h is drawn from the belief of the leaf node (a particle stored at its
parent, advanced by the leaf's action and kept only if it gives the leaf's observation), and the
episode's own state s is rolled out under the MDP's greedy policy *for h*: a = argmax Q*(h, .),
both s and h stepped with a, the rewards of s counted. That policy does not look at s, so its
return estimates the value of a real (belief-only) policy, which grows as the belief sharpens
(RockSample: a rock is sampled because h says it is good, and pays -10 when s disagrees, unless a
check in the tree above made the two agree); on RockSample it is a lower bound on the leaf's value.
A rollout stops when h ends (Tag: h's opponent tagged), so there it is not a strict bound. Its bias
is the converse of V*'s: it credits no sensing after the leaf, so sensing at once pays too well. The MDP's V*(s)
itself (the "mdp" leaf value) credits every leaf with knowing the hidden state, so checking never
pays below the tree; this is the posterior-sampling counterpart of DESPOT's belief-mode default
policy. Without a usable hypothesis (no stored particle gives the observation), h = s.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit


@njit(cache=True)
def fill_samples(nd, st, lengths, sample_states, sample_count):
    """Store the states of new episodes at their nodes while a node has free slots."""
    slots = sample_states.shape[1]
    for m in range(lengths.shape[0]):
        for j in range(lengths[m]):
            node = nd[m, j]
            k = sample_count[node]
            if k < slots:
                sample_states[node, k] = st[m, j]
                sample_count[node] = k + 1


def draw_hypotheses(problem: Any, tree: Any, parents: np.ndarray, actions: np.ndarray, leaves: np.ndarray,
                    own: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One hypothesis per leaf: (states [L, d], found [L]); `own` where none matched."""
    count, slots, d = parents.shape[0], tree.particle_slots, tree.state_dim
    candidates = tree.sample_states[parents].reshape(count * slots, d)
    nxt, obs, _, terminal = problem.step(candidates, np.repeat(actions, slots), rng)
    wanted = np.repeat(tree.obs_rep[leaves], slots, axis=0)
    usable = (np.arange(slots)[None, :] < tree.sample_count[parents][:, None]).reshape(-1)
    ok = (usable & ~terminal & np.all(obs == wanted, axis=1)).reshape(count, slots)
    keys = np.where(ok, rng.random((count, slots)), -1.0)  # a random matching slot per leaf
    pick = np.argmax(keys, axis=1)
    found = ok[np.arange(count), pick]
    chosen = nxt.reshape(count, slots, d)[np.arange(count), pick]
    return np.where(found[:, None], chosen, own), found


@njit(cache=True)
def _sample_next(pair, u, ptr, nxt, prob):
    total = 0.0
    last = ptr[pair + 1] - 1
    for e in range(ptr[pair], last):
        total += prob[e]
        if u < total:
            return nxt[e]
    return nxt[last]


@njit(cache=True)
def _rollouts(s_index, h_index, max_steps, u, ptr, nxt, prob, reward, greedy, num_actions, discount):
    """Both chains on the learnt model, over state indices (-1 = terminal)."""
    n = s_index.shape[0]
    values = np.zeros(n)
    steps = 0
    for i in range(n):
        s, h, w = s_index[i], h_index[i], 1.0
        for t in range(max_steps[i]):
            if s < 0 or h < 0:
                break
            a = greedy[h]
            pair_s, pair_h = s * num_actions + a, h * num_actions + a
            values[i] += w * reward[pair_s]
            s = _sample_next(pair_s, u[i, 2 * t], ptr, nxt, prob)
            h = _sample_next(pair_h, u[i, 2 * t + 1], ptr, nxt, prob)
            steps += 2  # s and h: both are model steps
            w *= discount
    return values, steps


def hypothesis_rollouts(problem: Any, mdp: Any, greedy: np.ndarray, states: np.ndarray, hypotheses: np.ndarray,
                        max_steps: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """Discounted return of s under the greedy MDP policy of h (`greedy[state_index(h)]`), per row,
    for at most max_steps[i] steps; a rollout also stops when h ends (its policy has no action).
    Runs compiled on the MDP's learnt model (`mdp.model`): exact where the problem is
    deterministic, its Monte-Carlo estimate where it is not."""
    max_steps = np.ascontiguousarray(np.broadcast_to(np.asarray(max_steps, dtype=np.int64), (states.shape[0],)))
    width = int(max_steps.max()) if states.shape[0] else 0
    m = mdp.model
    values, steps = _rollouts(np.asarray(problem.state_index(states), dtype=np.int64),
                              np.asarray(problem.state_index(hypotheses), dtype=np.int64), max_steps,
                              rng.random((states.shape[0], 2 * width)), m.ptr, m.nxt, m.prob, m.reward,
                              greedy, problem.num_actions, float(problem.discount))
    return values, int(steps)
