"""ABT with a max-backup (Bellman) estimate of the belief values inside the tree.

Why: ABT's Q-hat(b, a) is the mean return of the episodes through (b, a) (Kurniawati & Yadav 2013).
Every episode ends by trying an untried action at some node, so a mean backup credits every
exploratory action to all the ancestors. In the helicopter problems an exploratory `descend` a few
metres above the ground, or a `land` away from the zone, returns -50,000: near the ground about one
expansion in six is such a sample, and the mean Q-hat of "go lower" at the root is dragged down by
thousands -- the planner learns to hover (measured: landings took 80-250 steps instead of 40-60).

Here the return credited to (b_l, a_l) is r_l + gamma * V-hat(b_{l+1}) with V-hat(b) the best tried
action's Q-hat at b (the episode's own sample at the leaf), i.e. the Bellman backup the tree is meant
to estimate (MaxUCT, Keller & Helmert 2013). Each credited return is stored in the episode entry's
`ret` exactly as ABT's mean backup does, so the model-change repair (which subtracts the stored
contributions and re-credits the re-simulated episodes) stays exact. Nothing else of ABT changes.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from planners.abt import ABTPlanner


@njit(cache=True)
def backup_max_returns(starts, lengths, node, action, reward, ret, leaf_values, q_sum, q_count, discount):
    num_actions = q_sum.shape[1]
    for h in range(starts.shape[0]):
        first = starts[h]
        last = first + lengths[h] - 1
        g = leaf_values[h]
        ret[last] = g
        for e in range(last - 1, first - 1, -1):
            below = node[e + 1]
            if e + 1 < last:  # an inner belief of the episode: its best tried action's estimate
                best = -np.inf
                for a in range(num_actions):
                    c = q_count[below, a]
                    if c > 0:
                        q = q_sum[below, a] / c
                        if q > best:
                            best = q
                if best > -np.inf:
                    g = best
            g = reward[e] + discount * g
            ret[e] = g
            q_sum[node[e], action[e]] += g
            q_count[node[e], action[e]] += 1


class MaxBackupABTPlanner(ABTPlanner):
    """ABTPlanner whose episodes credit Bellman (max) backups instead of their sampled returns."""

    def _store_and_backup(self, st, nd, ac, rw, te, lengths, leaf_values) -> np.ndarray:
        store, tree = self.store, self.tree
        ids = store.append_scratch(st, nd, ac, rw, te, lengths)
        backup_max_returns(store.ep_start[ids], store.ep_length[ids], store.node, store.action, store.reward,
                           store.ret, leaf_values, tree.q_sum, tree.q_count, self.problem.discount)
        return ids
