"""Compiled observation grouping for continuous observations (the hot part of every ABT step).

One lockstep depth of a batch asks, for each episode, "which child of (node, action) does this
observation join?". In Python that was a dict probe, a small numpy distance and an argmin per row
(~15 us a row, ~60 % of ABT's time on the helicopter problem); here it is one compiled pass over
the batch.

Structures (all flat arrays owned by `GridObservationIndex`, node-indexed ones sized like the tree):
- sibling lists: kid_head[node, action] -> newest child, kid_next[child] -> next older sibling,
  kid_count[node, action];
- a hash grid of cell size = threshold over the normalised observation z: an open-addressing table
  (linear probing, power-of-two capacity, load <= 1/2) keyed by (parent, action, cell), whose
  value h_head[slot] heads a list of the children in that cell (cell_next[child]). A slot, once
  used, is never emptied (compaction rebuilds the table), so h_head < 0 marks a free slot.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

# The node-indexed tree arrays a new child is written into (BeliefTree's obs_rep, parent,
# parent_action and depth).
TreeNodes = namedtuple("TreeNodes", "obs_rep parent action depth")
# The index's arrays (sibling lists, then the hash grid), owned by GridObservationIndex.
GridArrays = namedtuple("GridArrays", "kid_head kid_count kid_next cell_next h_parent h_action h_cell h_head")

_FNV_OFFSET = np.int64(-3750763034362895579)  # 14695981039346656037 as a signed 64-bit integer
_FNV_PRIME = np.int64(1099511628211)


@njit(cache=True)
def _hash(parent, action, cell):
    # FNV-1a over the key's integers; int64 multiplication wraps, which is what a hash wants.
    h = _FNV_OFFSET
    h = (h ^ parent) * _FNV_PRIME
    h = (h ^ action) * _FNV_PRIME
    for j in range(cell.shape[0]):
        h = (h ^ cell[j]) * _FNV_PRIME
    return h ^ (h >> 29)


@njit(cache=True)
def _probe(parent, action, cell, h_parent, h_action, h_cell, h_head):
    """(slot, found): the key's slot, or the free slot where it would go."""
    mask = h_head.shape[0] - 1
    i = _hash(parent, action, cell) & mask
    k = cell.shape[0]
    while True:
        if h_head[i] < 0:
            return i, False
        if h_parent[i] == parent and h_action[i] == action:
            same = True
            for j in range(k):
                if h_cell[i, j] != cell[j]:
                    same = False
                    break
            if same:
                return i, True
        i = (i + 1) & mask


@njit(cache=True)
def _nearest_in_list(first, next_of, obs_rep, z, best, best_d2):
    """Walk a child list from `first`; returns the nearest (child, squared distance) so far."""
    c = first
    k = z.shape[0]
    while c >= 0:
        d2 = 0.0
        for j in range(k):
            diff = obs_rep[c, j] - z[j]
            d2 += diff * diff
        if d2 < best_d2:
            best_d2 = d2
            best = c
        c = next_of[c]
    return best, best_d2


@njit(cache=True)
def _insert_in_grid(child, parent, action, cell, h_parent, h_action, h_cell, h_head, cell_next):
    """Put `child` in its cell's list; returns 1 when the cell's slot was new."""
    slot, found = _probe(parent, action, cell, h_parent, h_action, h_cell, h_head)
    if not found:
        h_parent[slot] = parent
        h_action[slot] = action
        h_cell[slot] = cell
    cell_next[child] = h_head[slot]
    h_head[slot] = child
    return 0 if found else 1


@njit(cache=True)
def _cell_of(zi, inv_threshold, cell, frac):
    for j in range(zi.shape[0]):
        s = zi[j] * inv_threshold
        f = np.floor(s)
        cell[j] = np.int64(f)
        frac[j] = s - f


@njit(cache=True)
def grid_find_or_add(parents, actions, z, threshold, offsets, linear_max, add, nodes, size, grid):
    """Child of (parents[i], actions[i]) for each normalised observation z[i]; -1 when none is within
    `threshold` and `add` is False, else a new child (written into the TreeNodes `nodes` at `size`...).

    Rule (as sequential inserts would give): with at most `linear_max` children, the nearest of
    them; otherwise the nearest in the own cell, and only if that is farther than the threshold the
    nearest in the neighbouring cells whose box lies within the threshold. The caller guarantees
    room for len(parents) new nodes and hash slots. Returns (children, new size, slots used).
    """
    obs_rep, tree_parent, tree_action, tree_depth = nodes
    kid_head, kid_count, kid_next, cell_next, h_parent, h_action, h_cell, h_head = grid
    m, k = z.shape
    out = np.empty(m, dtype=np.int64)
    cell = np.empty(k, dtype=np.int64)
    near = np.empty(k, dtype=np.int64)
    frac = np.empty(k)
    t2 = threshold * threshold
    inv = 1.0 / threshold
    slots_used = 0
    for i in range(m):
        p = parents[i]
        a = actions[i]
        zi = z[i]
        _cell_of(zi, inv, cell, frac)
        child = -1
        count = kid_count[p, a]
        if count > 0:
            if count <= linear_max:
                best, d2 = _nearest_in_list(kid_head[p, a], kid_next, obs_rep, zi, -1, np.inf)
                if d2 <= t2:
                    child = best
            else:
                slot, found = _probe(p, a, cell, h_parent, h_action, h_cell, h_head)
                if found:
                    best, d2 = _nearest_in_list(h_head[slot], cell_next, obs_rep, zi, -1, np.inf)
                    if d2 <= t2:
                        child = best
                if child < 0:
                    best, d2 = -1, np.inf
                    for r in range(offsets.shape[0]):
                        gap2 = 0.0  # squared distance from z to the neighbour's box, in cell units
                        for j in range(k):
                            o = offsets[r, j]
                            g = frac[j] if o < 0 else (1.0 - frac[j] if o > 0 else 0.0)
                            gap2 += g * g
                        if gap2 > 1.0:
                            continue
                        for j in range(k):
                            near[j] = cell[j] + offsets[r, j]
                        slot, found = _probe(p, a, near, h_parent, h_action, h_cell, h_head)
                        if found:
                            best, d2 = _nearest_in_list(h_head[slot], cell_next, obs_rep, zi, best, d2)
                    if d2 <= t2:
                        child = best
        if child < 0 and add:
            child = size
            size += 1
            tree_parent[child] = p
            tree_action[child] = a
            tree_depth[child] = tree_depth[p] + 1
            obs_rep[child] = zi
            kid_next[child] = kid_head[p, a]
            kid_head[p, a] = child
            kid_count[p, a] += 1
            slots_used += _insert_in_grid(child, p, a, cell, h_parent, h_action, h_cell, h_head, cell_next)
        out[i] = child
    return out, size, slots_used


@njit(cache=True)
def grid_rebuild(size, threshold, nodes, grid):
    """Index every node of a (compacted) tree in id order; returns the slots used."""
    obs_rep, tree_parent, tree_action, _ = nodes
    kid_head, kid_count, kid_next, cell_next, h_parent, h_action, h_cell, h_head = grid
    k = obs_rep.shape[1]
    cell = np.empty(k, dtype=np.int64)
    frac = np.empty(k)
    inv = 1.0 / threshold
    slots_used = 0
    for child in range(size):
        p = tree_parent[child]
        if p < 0:
            continue
        a = tree_action[child]
        _cell_of(obs_rep[child], inv, cell, frac)
        kid_next[child] = kid_head[p, a]
        kid_head[p, a] = child
        kid_count[p, a] += 1
        slots_used += _insert_in_grid(child, p, a, cell, h_parent, h_action, h_cell, h_head, cell_next)
    return slots_used
