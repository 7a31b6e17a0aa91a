"""Belief-tree nodes in flat, growable arrays (node id = row).

A belief node holds per-action statistics: `q_sum[n, a]` (sum of the discounted returns credited to
taking a at n) and `q_count[n, a]` (how many episode entries did). Q-hat(b, a) = q_sum / q_count,
the Monte-Carlo estimate of ABT (Kurniawati & Yadav 2013), which is what makes history correction
exact: an episode's contribution can be removed and re-added. Children are found through an
observation index (see observation_index.py); a node records its parent, the action and the
representative observation of its edge so that the index can be rebuilt after compaction.
Parents always have smaller ids than their children.
"""
from __future__ import annotations

import numpy as np
from numba import njit


class BeliefTree:
    def __init__(self, num_actions: int, observation_dim: int, capacity: int = 1024,
                 particle_slots: int = 0, state_dim: int = 0, with_legal: bool = False) -> None:
        self.num_actions = num_actions
        self.observation_dim = observation_dim
        # Optional per-node sample of the node's particles: the first `particle_slots` states of
        # episodes through the node. UCB's choices depend on the tree only, never on the hidden
        # state, so these are independent draws from the node's belief (used by the "hypothesis"
        # leaf value). 0 = not kept.
        self.particle_slots = particle_slots
        self.state_dim = state_dim
        # Optional legal[node, a]: the actions the problem allows at the node (`legal_actions`),
        # set when the node is created; all legal until then.
        self.with_legal = with_legal
        self.size = 0
        self._alloc(capacity)
        self.root = self.add_node(-1, -1, np.zeros(observation_dim))

    def _alloc(self, capacity: int) -> None:
        a, k = self.num_actions, self.observation_dim
        self.q_sum = np.zeros((capacity, a))
        self.q_count = np.zeros((capacity, a), dtype=np.int64)
        self.pending = np.zeros((capacity, a), dtype=np.int64)  # scratch of the UCB kernel, kept 0
        self.parent = np.full(capacity, -1, dtype=np.int64)
        self.parent_action = np.full(capacity, -1, dtype=np.int64)
        self.depth = np.zeros(capacity, dtype=np.int64)
        self.obs_rep = np.zeros((capacity, k))
        # For the "max" estimator: particles (live entries) at the node, how many are terminal,
        # the sum of the leaf values of episodes ending there, and the node's cached value V(b).
        self.n_particles = np.zeros(capacity, dtype=np.int64)
        self.n_terminal = np.zeros(capacity, dtype=np.int64)
        self.leaf_sum = np.zeros(capacity)
        self.value = np.zeros(capacity)
        self.sample_states = np.zeros((capacity if self.particle_slots else 0, self.particle_slots, self.state_dim))
        self.sample_count = np.zeros(capacity if self.particle_slots else 0, dtype=np.int64)
        self.legal = np.ones((capacity if self.with_legal else 0, self.num_actions), dtype=np.bool_)
        self.capacity = capacity

    def _arrays(self):
        arrays = (self.q_sum, self.q_count, self.parent, self.parent_action, self.depth, self.obs_rep,
                  self.n_particles, self.n_terminal, self.leaf_sum, self.value)
        arrays += (self.sample_states, self.sample_count) if self.particle_slots else ()
        return arrays + ((self.legal,) if self.with_legal else ())

    def _grow(self, needed: int) -> None:
        capacity = self.capacity
        while capacity < needed:
            capacity *= 2
        old = self._arrays()
        n = self.size
        self._alloc(capacity)
        for new, prev in zip(self._arrays(), old):
            new[:n] = prev[:n]

    def reserve(self, needed: int) -> None:
        """Capacity for at least `needed` nodes (compiled code writes nodes in place)."""
        if needed > self.capacity:
            self._grow(needed)

    def add_node(self, parent: int, action: int, obs_rep: np.ndarray) -> int:
        n = self.size
        if n >= self.capacity:
            self._grow(n + 1)
        self.parent[n] = parent
        self.parent_action[n] = action
        self.depth[n] = self.depth[parent] + 1 if parent >= 0 else 0
        self.obs_rep[n] = obs_rep
        self.size = n + 1
        return n

    def q_values(self, node: int) -> tuple[np.ndarray, np.ndarray]:
        """(Q-hat [A] with NaN for untried actions, visit counts [A]) of one node."""
        counts = self.q_count[node].copy()
        with np.errstate(invalid="ignore", divide="ignore"):
            q = np.where(counts > 0, self.q_sum[node] / np.maximum(counts, 1), np.nan)
        return q, counts

    def subtree_mask(self, top: int) -> np.ndarray:
        """bool [size]: True for `top` and all its descendants."""
        return _subtree_mask(self.parent[: self.size], top)

    def compact(self, keep: np.ndarray) -> np.ndarray:
        """Keep the nodes where `keep` is True (a parent-closed set); returns old->new id map (-1 gone)."""
        remap = np.full(self.size, -1, dtype=np.int64)
        kept = np.flatnonzero(keep)
        remap[kept] = np.arange(kept.shape[0])
        n = kept.shape[0]
        parent = self.parent[kept]
        new_parent = np.where(parent >= 0, remap[np.maximum(parent, 0)], -1)
        arrays = [a[kept] for a in self._arrays()]
        self._alloc(max(1024, 2 * n))
        for new, kept_values in zip(self._arrays(), arrays):
            new[:n] = kept_values
        self.parent[:n] = new_parent
        self.size = n
        self.root = int(remap[self.root])
        return remap


@njit(cache=True)
def _subtree_mask(parent, top):
    n = parent.shape[0]
    mask = np.zeros(n, dtype=np.bool_)
    mask[top] = True
    for node in range(top + 1, n):  # parents precede children, so one forward pass suffices
        p = parent[node]
        if p >= 0 and mask[p]:
            mask[node] = True
    return mask
