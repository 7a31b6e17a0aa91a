"""Compiled inner loops of ABT: batched UCB1 selection and return backup over episode segments."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def ucb_select(nodes, q_sum, q_count, pending, exploration, tiebreak):
    """Choose one action per episode at its node; returns (actions, expanded).

    ABT's rule: a node with an untried action takes one of those (chosen by `tiebreak` in [0,1)
    among the least-pending ones) and the episode ends there after the step ("expanded").
    Otherwise UCB1 over the tried actions. Episodes of one batch that meet at the same node see
    each other's choice as an extra visit (`pending`), so a batch spreads like sequential
    episodes would; `pending` is restored to zero before returning.
    """
    return _select(nodes, q_sum, q_count, pending, np.zeros((0, 0), np.bool_), exploration, tiebreak)


@njit(cache=True)
def ucb_select_legal(nodes, q_sum, q_count, pending, legal, exploration, tiebreak):
    """`ucb_select` over the legal actions of each node only (legal[node, a]); a node without a
    legal action takes action 0."""
    return _select(nodes, q_sum, q_count, pending, legal, exploration, tiebreak)


@njit(cache=True, inline="always")
def _allowed(legal, n, a):
    """Every action when `legal` is empty (no legality), else legal[n, a]."""
    return legal.shape[0] == 0 or legal[n, a]


@njit(cache=True)
def _select(nodes, q_sum, q_count, pending, legal, exploration, tiebreak):
    m = nodes.shape[0]
    actions = np.empty(m, dtype=np.int64)
    expanded = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        n = nodes[i]
        chosen, untried = _untried_pick(n, q_count, pending, legal, tiebreak[i])
        if untried:
            expanded[i] = True
        else:
            chosen = _ucb_best(n, q_sum, q_count, pending, legal, exploration)
        actions[i] = chosen
        pending[n, chosen] += 1
    for i in range(m):
        pending[nodes[i], actions[i]] = 0
    return actions, expanded


@njit(cache=True, inline="always")
def _untried_pick(n, q_count, pending, legal, tiebreak):
    """(action, True): the `tiebreak`-th of the node's untried allowed actions with the fewest
    pending episodes; (0, False) when every allowed action has been tried."""
    num_actions = q_count.shape[1]
    least = 1 << 62
    n_least = 0
    for a in range(num_actions):
        if _allowed(legal, n, a) and q_count[n, a] == 0:
            p = pending[n, a]
            if p < least:
                least = p
                n_least = 1
            elif p == least:
                n_least += 1
    if n_least == 0:
        return 0, False
    pick = int(tiebreak * n_least)
    for a in range(num_actions):
        if _allowed(legal, n, a) and q_count[n, a] == 0 and pending[n, a] == least:
            if pick == 0:
                return a, True
            pick -= 1
    return 0, True


@njit(cache=True, inline="always")
def _ucb_best(n, q_sum, q_count, pending, legal, exploration):
    """UCB1 over the node's allowed actions, in-flight episodes counted as visits (0 when none)."""
    num_actions = q_count.shape[1]
    total = 0
    for a in range(num_actions):
        if _allowed(legal, n, a):
            total += q_count[n, a] + pending[n, a]
    log_total = np.log(max(total, 1))
    best = -np.inf
    chosen = 0
    for a in range(num_actions):
        if _allowed(legal, n, a):
            c = q_count[n, a]
            value = q_sum[n, a] / c + exploration * np.sqrt(log_total / (c + pending[n, a]))
            if value > best:
                best = value
                chosen = a
    return chosen


@njit(cache=True)
def backup_returns(starts, lengths, node, action, reward, ret, leaf_values, q_sum, q_count, discount, sign):
    """Credit each episode's discounted returns to its (node, action) pairs.

    sign=+1: set `ret` from the rewards and the leaf value and add it (count +1).
    sign=-1: remove the stored `ret` contributions (count -1), leaving `ret` untouched.
    """
    for h in range(starts.shape[0]):
        first = starts[h]
        last = first + lengths[h] - 1
        if sign > 0:
            g = leaf_values[h]
            ret[last] = g
            for e in range(last - 1, first - 1, -1):
                g = reward[e] + discount * g
                ret[e] = g
                q_sum[node[e], action[e]] += g
                q_count[node[e], action[e]] += 1
        else:
            for e in range(last - 1, first - 1, -1):
                q_sum[node[e], action[e]] -= ret[e]
                q_count[node[e], action[e]] -= 1


@njit(cache=True)
def _node_value(c, q_sum, q_count, n_particles, n_terminal, leaf_sum, robust):
    """V(b) = Q-hat of b's best tried action, scaled by the share of non-terminal particles
    (terminal ones are worth 0 and take no action); with no tried action, the mean leaf value.
    "Best" is the highest Q-hat, or with `robust` the most visited action (ties: higher Q-hat),
    which UCB makes the best one in the limit without the upward bias of a max over few samples."""
    if n_particles[c] <= 0:
        return 0.0
    best = -np.inf
    most = 0
    for a in range(q_sum.shape[1]):
        n = q_count[c, a]
        if n > 0:
            q = q_sum[c, a] / n
            if robust:
                if n > most or (n == most and q > best):
                    most = n
                    best = q
            elif q > best:
                best = q
    if best > -np.inf:
        return best * (n_particles[c] - n_terminal[c]) / n_particles[c]
    return leaf_sum[c] / n_particles[c]


@njit(cache=True)
def backup_max(starts, lengths, node, action, reward, terminal, ret, leaf_values, q_sum, q_count,
               n_particles, n_terminal, leaf_sum, value, discount, sign, robust):
    """The "max" estimator (TAPIR): Q-hat(b, a) = mean over the entries at b taking a of
    r + gamma * V(child), with V the node value of `_node_value`. q_sum[b, a] holds the numerator,
    kept up to date by walking each added (sign=+1) or removed (sign=-1) episode bottom-up and
    passing the change of each node's n * V to its parent edge. Exactly reversible, so history
    correction can remove an episode and add its corrected version.
    """
    for h in range(starts.shape[0]):
        first = starts[h]
        last = first + lengths[h] - 1
        if sign > 0:
            ret[last] = leaf_values[h]
        for e in range(first, last + 1):
            c = node[e]
            n_particles[c] += sign
            if terminal[e]:
                n_terminal[c] += sign
        for e in range(first, last):
            q_sum[node[e], action[e]] += sign * reward[e]
            q_count[node[e], action[e]] += sign
        if not terminal[last]:
            leaf_sum[node[last]] += sign * ret[last]
        for e in range(last, first - 1, -1):
            c = node[e]
            v = _node_value(c, q_sum, q_count, n_particles, n_terminal, leaf_sum, robust)
            if e > first:
                old_n = n_particles[c] - sign
                q_sum[node[e - 1], action[e - 1]] += discount * (n_particles[c] * v - old_n * value[c])
            value[c] = v


@njit(cache=True)
def record_step(t, active, actions, rewards, next_states, children, terminal, expanded, st, nd, ac, rw, te,
                lengths, depth_cap):
    """Write one lockstep depth of a batch into its scratch arrays; returns which episodes stop
    (terminal, expanded an untried action, or at the depth cap)."""
    n = active.shape[0]
    stop = np.empty(n, dtype=np.bool_)
    for i in range(n):
        m = active[i]
        ac[m, t] = actions[i]
        rw[m, t] = rewards[i]
        st[m, t + 1] = next_states[i]
        nd[m, t + 1] = children[i]
        te[m, t + 1] = terminal[i]
        lengths[m] += 1
        stop[i] = terminal[i] or expanded[i] or t + 1 >= depth_cap
    return stop


@njit(cache=True)
def write_episodes(st, nd, ac, rw, te, lengths, e0, h0, state, node, action, reward, ret, term, live, episode,
                   ep_start, ep_length, ep_alive):
    """Append the batch's episodes (scratch rows, `lengths` entries each) to the store arrays at
    entry e0 / episode id h0, contiguously; returns the number of entries written."""
    e = e0
    for m in range(lengths.shape[0]):
        h = h0 + m
        ep_start[h] = e
        ep_length[h] = lengths[m]
        ep_alive[h] = True
        for j in range(lengths[m]):
            state[e] = st[m, j]
            node[e] = nd[m, j]
            action[e] = ac[m, j]
            reward[e] = rw[m, j]
            ret[e] = 0.0
            term[e] = te[m, j]
            live[e] = True
            episode[e] = h
            e += 1
    return e - e0
