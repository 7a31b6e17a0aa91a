"""Maps (belief node, action, observation) to the child belief node.

Discrete observations match exactly (dict on the row). Continuous observations are normalised,
z = o / scale, and grouped by distance: an observation joins the nearest existing child whose
representative (the first observation that created it) lies within `threshold`, else it opens a
new child. The lookup is a hash grid of cell size = threshold: the own cell is checked first, and
only when it holds no match the neighbouring cells whose box lies within `threshold` of z (at most
3^k - 1, usually a few). Cost per lookup is independent of the number of children.
"""
from __future__ import annotations

import itertools

import numpy as np

from planners.abt.grid_kernels import GridArrays, TreeNodes, grid_find_or_add, grid_rebuild
from planners.abt.tree import BeliefTree


class DiscreteObservationIndex:
    def __init__(self, observation_dim: int) -> None:
        self._single = observation_dim == 1
        self._children: dict[tuple, int] = {}

    def normalise(self, observations: np.ndarray) -> np.ndarray:
        return observations

    def _keys(self, observations: np.ndarray) -> list:
        if self._single:
            return observations[:, 0].tolist()
        return [tuple(row) for row in observations.tolist()]

    def find(self, tree: BeliefTree, parent: int, action: int, observation: np.ndarray) -> int:
        key = self._keys(np.asarray(observation, dtype=np.float64).reshape(1, -1))[0]
        return self._children.get((parent, action, key), -1)

    def matches(self, observations: np.ndarray, observation: np.ndarray) -> np.ndarray:
        """bool [N]: which rows would be grouped with `observation`."""
        return np.all(observations == np.asarray(observation).reshape(1, -1), axis=1)

    def find_or_add(self, tree: BeliefTree, parents: np.ndarray, actions: np.ndarray,
                    observations: np.ndarray) -> np.ndarray:
        children = self._children
        out = np.empty(parents.shape[0], dtype=np.int64)
        keys = self._keys(observations)
        for i, (p, a, key) in enumerate(zip(parents.tolist(), actions.tolist(), keys)):
            child = children.get((p, a, key))
            if child is None:
                child = tree.add_node(p, a, observations[i])
                children[(p, a, key)] = child
            out[i] = child
        return out

    def rebuild(self, tree: BeliefTree) -> None:
        self._children = {}
        n = tree.size
        reps = tree.obs_rep[:n]
        keys = self._keys(reps)
        for node, (p, a, key) in enumerate(zip(tree.parent[:n].tolist(), tree.parent_action[:n].tolist(), keys)):
            if p >= 0:
                self._children[(p, a, key)] = node


# Up to this many children of one (parent, action) are compared directly (cheaper than visiting
# up to 3^k - 1 neighbour cells); the grid serves the pairs with more.
LINEAR_LOOKUP_MAX = 32


class GridObservationIndex:
    """Distance grouping of continuous observations; the lookups are compiled (grid_kernels.py)."""

    def __init__(self, scale: np.ndarray, threshold: float) -> None:
        if threshold <= 0:
            raise ValueError("observation threshold must be > 0")
        self.scale = np.asarray(scale, dtype=np.float64)
        self.threshold = float(threshold)
        k = self.scale.shape[0]
        offsets = np.array(list(itertools.product((-1, 0, 1), repeat=k)), dtype=np.int64)
        self.offsets = np.ascontiguousarray(offsets[np.any(offsets != 0, axis=1)])
        self._node_capacity = 0
        self._num_actions = 0
        self._slots_used = 0
        self._alloc_table(1024, k)

    # ----- storage ---------------------------------------------------------------------------
    def _alloc_table(self, capacity: int, k: int) -> None:
        self.h_parent = np.zeros(capacity, dtype=np.int64)
        self.h_action = np.zeros(capacity, dtype=np.int64)
        self.h_cell = np.zeros((capacity, k), dtype=np.int64)
        self.h_head = np.full(capacity, -1, dtype=np.int64)
        self._slots_used = 0

    def _alloc_nodes(self, capacity: int, num_actions: int) -> None:
        self.kid_head = np.full((capacity, num_actions), -1, dtype=np.int64)
        self.kid_count = np.zeros((capacity, num_actions), dtype=np.int64)
        self.kid_next = np.full(capacity, -1, dtype=np.int64)
        self.cell_next = np.full(capacity, -1, dtype=np.int64)
        self._node_capacity, self._num_actions = capacity, num_actions

    def reserve(self, tree: BeliefTree, new_nodes: int) -> None:
        """Room for `new_nodes` more nodes in the tree and the index, hash load kept <= 1/2."""
        if tree.size + new_nodes > tree.capacity:
            tree.reserve(tree.size + new_nodes)
        if self._node_capacity == 0:
            self._alloc_nodes(tree.capacity, tree.num_actions)
        elif tree.capacity > self._node_capacity:
            n = self._node_capacity
            old = (self.kid_head, self.kid_count, self.kid_next, self.cell_next)
            self._alloc_nodes(tree.capacity, tree.num_actions)
            for new, prev in zip((self.kid_head, self.kid_count, self.kid_next, self.cell_next), old):
                new[:n] = prev[:n]
        if 2 * (self._slots_used + new_nodes) > self.h_head.shape[0]:
            capacity = self.h_head.shape[0]
            while 2 * (self._slots_used + new_nodes) > capacity:
                capacity *= 2
            self._reindex(tree, capacity)

    def _reindex(self, tree: BeliefTree, table_capacity: int) -> None:
        self._alloc_table(table_capacity, self.scale.shape[0])
        self._alloc_nodes(tree.capacity, tree.num_actions)
        self._slots_used = grid_rebuild(tree.size, self.threshold, tree_nodes(tree), self.kernel_arrays())

    # ----- queries ---------------------------------------------------------------------------
    def note_slots_used(self, slots: int) -> None:
        """Compiled code that inserted through `grid_find_or_add` reports the slots it used."""
        self._slots_used += int(slots)

    def kernel_arrays(self) -> GridArrays:
        """The index's arrays as `grid_find_or_add` takes them (valid until the next `reserve`)."""
        return GridArrays(self.kid_head, self.kid_count, self.kid_next, self.cell_next,
                          self.h_parent, self.h_action, self.h_cell, self.h_head)

    def normalise(self, observations: np.ndarray) -> np.ndarray:
        return observations / self.scale

    def matches(self, observations: np.ndarray, observation: np.ndarray) -> np.ndarray:
        z = self.normalise(observations)
        z0 = self.normalise(np.asarray(observation, dtype=np.float64).reshape(1, -1))
        return np.sum((z - z0) ** 2, axis=1) <= self.threshold ** 2

    def _run(self, tree: BeliefTree, parents, actions, z, add: bool) -> np.ndarray:
        self.reserve(tree, parents.shape[0] if add else 0)
        children, size, slots = grid_find_or_add(
            np.ascontiguousarray(parents, dtype=np.int64), np.ascontiguousarray(actions, dtype=np.int64),
            np.ascontiguousarray(z, dtype=np.float64), self.threshold, self.offsets, LINEAR_LOOKUP_MAX, add,
            tree_nodes(tree), tree.size, self.kernel_arrays())
        tree.size = int(size)
        self._slots_used += int(slots)
        return children

    def find(self, tree: BeliefTree, parent: int, action: int, observation: np.ndarray) -> int:
        z = self.normalise(np.asarray(observation, dtype=np.float64).reshape(1, -1))
        return int(self._run(tree, np.array([parent]), np.array([action]), z, add=False)[0])

    def find_or_add(self, tree: BeliefTree, parents: np.ndarray, actions: np.ndarray,
                    observations: np.ndarray) -> np.ndarray:
        return self._run(tree, parents, actions, self.normalise(observations), add=True)

    def children_of(self, parent: int, action: int) -> np.ndarray:
        """Ids of the children of (parent, action), newest first."""
        if self._node_capacity == 0 or self.kid_count[parent, action] == 0:
            return np.zeros(0, dtype=np.int64)
        out, c = [], int(self.kid_head[parent, action])
        while c >= 0:
            out.append(c)
            c = int(self.kid_next[c])
        return np.array(out, dtype=np.int64)

    def rebuild(self, tree: BeliefTree) -> None:
        capacity = 1024
        while capacity < 2 * tree.size:
            capacity *= 2
        self._reindex(tree, capacity)


def tree_nodes(tree: BeliefTree) -> TreeNodes:
    """The tree's node-indexed arrays as the grid kernels take them (valid until the next reserve)."""
    return TreeNodes(tree.obs_rep, tree.parent, tree.parent_action, tree.depth)
