"""ABT, the Adaptive Belief Tree (Kurniawati & Yadav 2013; TAPIR), over the batched generative
interface of `planners.pomdp`.

The planner owns a belief tree (tree.py), the episodes that built it (episodes.py) and an
observation index (observation_index.py). `improve` samples episodes from the root belief with
UCB1 and a leaf rollout/heuristic; `best_action` is argmax Q-hat at the root; `update(a, o)` makes
the matching child the root and keeps its episodes; `apply_change` repairs the episodes a model
change touches (repair.py) instead of discarding the tree.

Invariant: every live episode starts at the current root (update() cuts the older prefixes), so
an entry's position in its episode is its depth below the root.
"""
from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np

from planners.abt.config import ABTConfig, Budget
from planners.abt.episodes import EpisodeStore
from planners.abt.kernels import backup_max, backup_returns, record_step, ucb_select, ucb_select_legal
from planners.abt.observation_index import DiscreteObservationIndex, GridObservationIndex
from planners.abt.stats import ABTStats, ImproveReport, RepairReport, UpdateReport
from planners.abt.tree import BeliefTree
from planners.pomdp.belief import ParticleBelief, SIRUpdater
from planners.pomdp.problem import has_hook, observation_scale
from planners.pomdp.rollout import rollout_values


class _RootBelief(NamedTuple):
    states: np.ndarray
    terminal: np.ndarray
    from_tree: int = 0
    from_filter: int = 0
    replenished: int = 0
    attempts: int = 0


class ABTPlanner:
    """On-line ABT planner for one agent. Not thread-safe: call `improve` in slices (e.g.
    Budget(seconds=0.05)) from the loop that also handles I/O, rather than from another thread.

    problem        a `planners.pomdp.GenerativePOMDP`
    config         ABTConfig
    rng            numpy Generator (all sampling goes through it)
    root_particles float64 [N, state_dim] initial belief; default: problem.sample_initial_states
    """

    def __init__(self, problem: Any, config: ABTConfig | None = None,
                 rng: np.random.Generator | None = None, root_particles: np.ndarray | None = None,
                 num_initial_particles: int = 1000) -> None:
        self.problem = problem
        self.config = config or ABTConfig()
        if rng is None:
            raise TypeError("ABTPlanner: pass a seeded numpy Generator (rng=): one seed decides a run")
        self.rng = rng
        self.stats = ABTStats()
        self._leaf_mode = self._resolve_leaf_mode()
        # The problem's compiled tree descent (same rule as `_descend`), for continuous observations.
        self._fused_descent = has_hook(problem, "fused_descent") and not problem.observation_is_discrete
        self._filter = self._new_filter()
        if root_particles is None:
            n = self.config.belief_particles or num_initial_particles
            root_particles = problem.sample_initial_states(n, self.rng)
        self.reset_root(root_particles)

    # ----- construction ----------------------------------------------------------------------
    def _resolve_leaf_mode(self) -> str:
        mode = self.config.leaf_value
        if mode == "auto":
            if has_hook(self.problem, "rollout_policy"):
                return "rollout"
            if has_hook(self.problem, "heuristic_value"):
                return "heuristic"
            return "zero"
        if mode in ("mdp", "hypothesis"):
            from planners.abt.mdp import cached_mdp, supports_mdp

            if not supports_mdp(self.problem):
                raise ValueError(f"leaf_value={mode!r} needs problem.enumerate_states and problem.state_index")
            self._mdp = cached_mdp(self.problem)
            self._greedy = np.argmax(self._mdp.q, axis=1)
            return mode
        hook = {"rollout": "rollout_policy", "heuristic": "heuristic_value"}.get(mode)
        if hook is not None and not has_hook(self.problem, hook):
            raise ValueError(f"leaf_value={mode!r} needs problem.{hook}")
        return mode

    def _new_filter(self) -> SIRUpdater | None:
        n = self.config.belief_particles
        if n == 0:
            return None
        if not has_hook(self.problem, "observation_likelihood"):
            raise ValueError("belief_particles > 0 needs problem.observation_likelihood")
        return SIRUpdater(self.problem, n, self.config.belief_resample_below)

    def _new_index(self):
        if self.problem.observation_is_discrete:
            return DiscreteObservationIndex(self.problem.observation_dim)
        threshold = self.config.observation_threshold
        if threshold is None:
            threshold = float(getattr(self.problem, "observation_threshold", 1.0))
        return GridObservationIndex(observation_scale(self.problem), threshold)

    def reset_root(self, particles: np.ndarray, terminal: np.ndarray | None = None) -> None:
        """Discard the tree and plan from `particles` (e.g. an external particle filter's belief);
        with `belief_particles`, the planner's filter restarts from them too."""
        particles = np.ascontiguousarray(particles, dtype=np.float64).reshape(-1, self.problem.state_dim)
        terminal = np.zeros(particles.shape[0], bool) if terminal is None else np.asarray(terminal, bool)
        if self._filter is not None:
            self._belief = ParticleBelief(particles, terminal)
        self._new_tree(particles, terminal)

    def _new_tree(self, particles: np.ndarray, terminal: np.ndarray | None) -> None:
        slots = self.config.hypothesis_slots if self._leaf_mode == "hypothesis" else 0
        self.tree = BeliefTree(self.problem.num_actions, self.problem.observation_dim,
                               particle_slots=slots, state_dim=self.problem.state_dim,
                               with_legal=has_hook(self.problem, "legal_actions"))
        self.store = EpisodeStore(self.problem.state_dim)
        self.index = self._new_index()
        self._set_root_belief(particles, terminal)

    def add_root_particles(self, particles: np.ndarray, terminal: np.ndarray | None = None) -> None:
        """Add states to the root belief (start states of future episodes), keeping the tree; with
        `belief_particles`, they join the filter too, each weighted as its average particle."""
        particles = np.asarray(particles, dtype=np.float64).reshape(-1, self.problem.state_dim)
        term = np.zeros(particles.shape[0], bool) if terminal is None else np.asarray(terminal, bool)
        if self._filter is not None:
            old = self._belief
            weights = np.concatenate([old.normalised_weights() * old.states.shape[0], np.ones(particles.shape[0])])
            self._belief = ParticleBelief(np.concatenate([old.states, particles]),
                                          np.concatenate([old.terminal, term]), weights=weights / weights.sum())
        self._set_root_belief(np.concatenate([self._root_states, particles]),
                              np.concatenate([self._root_terminal, term]))

    def _set_root_belief(self, states: np.ndarray, terminal: np.ndarray | None) -> None:
        self._root_states = states
        self._root_terminal = np.zeros(states.shape[0], bool) if terminal is None else terminal
        self._start_states = states[~self._root_terminal]
        if self.tree.with_legal and self._start_states.shape[0]:
            self.tree.legal[self.tree.root] = self.problem.legal_actions(self._start_states[:1])[0]

    def rebuild(self) -> None:
        """Throw the tree away but keep the root belief (the fallback of `apply_change`)."""
        self._new_tree(self._root_states, self._root_terminal)
        self.stats.rebuilds += 1

    # ----- queries ---------------------------------------------------------------------------
    @property
    def root_particles(self) -> np.ndarray:
        return self._root_states

    @property
    def num_root_particles(self) -> int:
        return int(self._start_states.shape[0])

    @property
    def num_episodes(self) -> int:
        return int(np.count_nonzero(self.store.ep_alive[: self.store.num_episodes]))

    @property
    def num_nodes(self) -> int:
        return int(self.tree.size)

    def action_values(self) -> tuple[np.ndarray, np.ndarray]:
        """(Q-hat [A], NaN where untried; visit counts [A]) at the root."""
        return self.tree.q_values(self.tree.root)

    def best_action(self) -> int:
        """argmax Q-hat at the root; before any episode, the rollout policy's choice (or 0)."""
        q, counts = self.action_values()
        if np.any(counts > 0):
            return int(np.nanargmax(q))
        if self._start_states.shape[0] and has_hook(self.problem, "rollout_policy"):
            return int(self.problem.rollout_policy(self._start_states[:1], self.rng)[0])
        return 0

    # ----- planning --------------------------------------------------------------------------
    def plan(self, budget: Budget) -> int:
        """improve(budget), then best_action()."""
        self.improve(budget)
        return self.best_action()

    def improve(self, budget: Budget, first_action: int | None = None) -> ImproveReport:
        """Sample episodes from the root until `budget` is spent.

        With `first_action`, every episode starts with that action: used while the action is
        being executed, so the subtree below it is already improved when `update` arrives.
        """
        if first_action is not None and not 0 <= first_action < self.problem.num_actions:
            raise ValueError(f"first_action {first_action} outside range({self.problem.num_actions})")
        report = ImproveReport()
        t0 = time.perf_counter()
        depth_sum = 0
        if self._start_states.shape[0]:
            batch = self.config.episodes_per_batch
            while True:
                if budget.episodes is not None and report.episodes >= budget.episodes:
                    break
                if budget.seconds is not None and time.perf_counter() - t0 >= budget.seconds:
                    break
                m = batch if budget.episodes is None else min(batch, budget.episodes - report.episodes)
                depths = self._run_batch(m, first_action, report)
                report.episodes += m
                depth_sum += int(depths.sum())
                report.max_depth = max(report.max_depth, int(depths.max()))
        report.seconds = time.perf_counter() - t0
        report.mean_depth = depth_sum / report.episodes if report.episodes else 0.0
        st = self.stats
        st.episodes_total += report.episodes
        st.model_steps_total += report.model_steps
        st.rollout_steps_total += report.rollout_steps
        st.planning_seconds_total += report.seconds
        st.last_improve = report
        return report

    def _leaf_values(self, states: np.ndarray, remaining: np.ndarray) -> tuple[np.ndarray, int]:
        if states.shape[0] == 0:
            return np.zeros(0), 0
        if self._leaf_mode == "rollout":
            k = self.config.rollouts_per_leaf
            if k > 1:
                states, remaining = np.repeat(states, k, axis=0), np.repeat(remaining, k)
            if has_hook(self.problem, "rollout_values"):  # the problem's fused (compiled) rollouts
                values, steps = self.problem.rollout_values(states, remaining, self.rng)
            else:
                values, steps = rollout_values(self.problem, self.problem.rollout_policy, states, remaining, self.rng)
            if k > 1:
                values = values.reshape(-1, k).mean(axis=1)
            return values, steps
        if self._leaf_mode == "heuristic":
            return np.asarray(self.problem.heuristic_value(states), dtype=np.float64), 0
        if self._leaf_mode in ("mdp", "hypothesis"):  # hypothesis leaves go through _hypothesis_values
            return self._mdp.value_of(self.problem, states), 0
        return np.zeros(states.shape[0]), 0

    def _hypothesis_values(self, st, nd, ac, rows, last) -> tuple[np.ndarray, int]:
        """Leaf values of the "hypothesis" mode (see planners/abt/hypothesis.py)."""
        from planners.abt.hypothesis import draw_hypotheses, hypothesis_rollouts

        k = self.config.rollouts_per_leaf  # k hypotheses per leaf, averaged: a less noisy lower bound
        rows, last = np.repeat(rows, k), np.repeat(last, k)
        own = st[rows, last]
        hypotheses, _ = draw_hypotheses(self.problem, self.tree, nd[rows, last - 1], ac[rows, last - 1],
                                        nd[rows, last], own, self.rng)
        values, steps = hypothesis_rollouts(self.problem, self._mdp, self._greedy, own, hypotheses,
                                            self.config.max_depth - last, self.rng)
        values = values.reshape(-1, k).mean(axis=1)
        w = self.config.hypothesis_weight
        if w < 1.0:
            values = w * values + (1.0 - w) * self._mdp.value_of(self.problem, own[::k])
        return values, steps + rows.shape[0] * self.tree.particle_slots

    def _run_batch(self, m: int, first_action: int | None, report: ImproveReport) -> np.ndarray:
        """Sample `m` episodes in lockstep from the root; returns their tree depths."""
        states = self._start_states[self.rng.integers(0, self._start_states.shape[0], size=m)]
        if self._fused_descent:
            scratch, steps = self.problem.fused_descent(states, self.tree, self.index, self.config,
                                                        -1 if first_action is None else int(first_action), self.rng)
        else:
            scratch, steps = self._descend(states, first_action)
        st, nd, ac, rw, te, lengths, leaf = scratch
        report.model_steps += steps
        leaf_values = np.zeros(m)
        rows = np.flatnonzero(leaf)
        if rows.shape[0]:
            last = lengths[rows] - 1
            if self._leaf_mode == "hypothesis":
                values, steps = self._hypothesis_values(st, nd, ac, rows, last)
            else:
                values, steps = self._leaf_values(st[rows, last], self.config.max_depth - last)
            leaf_values[rows] = values
            report.model_steps += steps
            report.rollout_steps += steps
        self._store_and_backup(st, nd, ac, rw, te, lengths, leaf_values)
        return lengths - 1

    def _descend(self, states: np.ndarray, first_action: int | None) -> tuple[tuple, int]:
        """The tree part of a batch: UCB1 down from the root, one batched model step per depth,
        until each episode ends (terminal, expanded an untried action, or at the depth cap).

        Returns the scratch rows (states, nodes, actions, rewards, terminal [m, depth+1], lengths
        [m], leaf [m]: ended on a non-terminal state that needs a leaf value) and the model steps.
        A problem with `fused_descent` does the same in one compiled call."""
        problem, tree, index, rng = self.problem, self.tree, self.index, self.rng
        depth_cap = self.config.max_depth
        m, d = states.shape
        root = tree.root
        st = np.empty((m, depth_cap + 1, d))
        nd = np.empty((m, depth_cap + 1), dtype=np.int64)
        ac = np.full((m, depth_cap + 1), -1, dtype=np.int64)
        rw = np.zeros((m, depth_cap + 1))
        te = np.zeros((m, depth_cap + 1), dtype=np.bool_)
        st[:, 0] = states
        nd[:, 0] = root
        lengths = np.ones(m, dtype=np.int64)
        leaf = np.zeros(m, dtype=np.bool_)
        active = np.arange(m)
        nodes = np.full(m, root, dtype=np.int64)
        steps = 0
        for t in range(depth_cap):
            if t == 0 and first_action is not None:
                actions = np.full(m, first_action, dtype=np.int64)
                expanded = np.full(m, tree.q_count[root, first_action] == 0)
            elif tree.with_legal:
                actions, expanded = ucb_select_legal(nodes, tree.q_sum, tree.q_count, tree.pending, tree.legal,
                                                     self.config.exploration, rng.random(active.shape[0]))
            else:
                actions, expanded = ucb_select(nodes, tree.q_sum, tree.q_count, tree.pending,
                                               self.config.exploration, rng.random(active.shape[0]))
            next_states, observations, rewards, terminal = problem.step(states, actions, rng)
            size_before = tree.size
            children = index.find_or_add(tree, nodes, actions, observations)
            if tree.with_legal:
                new = children >= size_before  # a new node's legal actions, from the state that made it
                if new.any():
                    tree.legal[children[new]] = problem.legal_actions(next_states[new])
            steps += active.shape[0]
            stop = record_step(t, active, actions, rewards, next_states, children, terminal, expanded,
                               st, nd, ac, rw, te, lengths, depth_cap)
            if stop.any():
                leaf[active[stop & ~terminal]] = True
                keep = ~stop
                active, states, nodes = active[keep], next_states[keep], children[keep]
                if active.shape[0] == 0:
                    break
            else:
                states, nodes = next_states, children
        return (st, nd, ac, rw, te, lengths, leaf), steps

    def _store_and_backup(self, st, nd, ac, rw, te, lengths, leaf_values) -> np.ndarray:
        ids = self.store.append_scratch(st, nd, ac, rw, te, lengths)
        if self.tree.particle_slots:
            from planners.abt.hypothesis import fill_samples

            fill_samples(nd, st, lengths, self.tree.sample_states, self.tree.sample_count)
        self._backup(ids, leaf_values, 1)
        return ids

    def _backup(self, episode_ids: np.ndarray, leaf_values: np.ndarray, sign: int) -> None:
        """Add (+1, with these leaf values) or remove (-1) episodes' contributions to Q-hat."""
        store, tree, gamma = self.store, self.tree, self.problem.discount
        starts, lengths = store.ep_start[episode_ids], store.ep_length[episode_ids]
        if self.config.backup in ("max", "robust"):
            backup_max(starts, lengths, store.node, store.action, store.reward, store.terminal, store.ret,
                       leaf_values, tree.q_sum, tree.q_count, tree.n_particles, tree.n_terminal,
                       tree.leaf_sum, tree.value, gamma, sign, self.config.backup == "robust")
        else:
            backup_returns(starts, lengths, store.node, store.action, store.reward, store.ret, leaf_values,
                           tree.q_sum, tree.q_count, gamma, sign)

    # ----- belief update and tree reuse ------------------------------------------------------
    def update(self, action: int, observation: np.ndarray,
               fallback_particles: np.ndarray | None = None) -> UpdateReport:
        """Advance the root along (action, observation), keeping the episodes below it.

        When the new root holds fewer than `config.min_root_particles` usable particles, it is
        replenished from the old root's particles through the model (importance resampling if
        the problem has `observation_likelihood`, else bounded rejection sampling). If no
        particle can be found the report says `deprived`; `fallback_particles` (e.g. the
        particle filter's belief), when given, then reset the root. Never raises for deprivation.
        """
        obs = np.asarray(observation, dtype=np.float64).reshape(-1)
        tree, store = self.tree, self.store
        old_root = tree.root
        child = self.index.find(tree, old_root, int(action), obs)
        entries = store.live_entries_at(child) if child >= 0 else np.zeros(0, dtype=np.int64)
        nxt = self._next_root_belief(store.state[entries], store.terminal[entries], int(action), obs)
        if child < 0:
            child = int(self.index.find_or_add(tree, np.array([old_root]), np.array([int(action)]),
                                               obs.reshape(1, -1))[0])
        store.cut_before(entries)
        tree.root = child
        self._set_root_belief(nxt.states, nxt.terminal)
        self.stats.updates += 1
        report = UpdateReport(found_child=entries.shape[0] > 0, episodes_kept=int(entries.shape[0]),
                              particles_from_tree=nxt.from_tree, particles_replenished=nxt.replenished,
                              replenish_attempts=nxt.attempts, deprived=self._start_states.shape[0] == 0,
                              used_fallback=False, particles_from_filter=nxt.from_filter)
        if report.deprived:
            self.stats.deprivations += 1
            if fallback_particles is not None and len(fallback_particles):
                self.reset_root(fallback_particles)
                report.used_fallback = True
        else:
            self._maybe_compact()
        return report

    def _next_root_belief(self, states: np.ndarray, terminal: np.ndarray, action: int,
                          obs: np.ndarray) -> _RootBelief:
        """The new root's start states: drawn from the planner's filter when it has one and some
        particle explains the observation, else the tree's (`states`: those of the episodes
        through the new root) topped up from the old root's."""
        if self._filter is not None:
            belief = self._filter.update(self._belief, action, obs, self.rng)
            if not belief.deprived:
                self._belief = belief
                drawn, drawn_terminal = belief.draw(self.config.belief_particles, self.rng)
                return _RootBelief(drawn, drawn_terminal, from_filter=drawn.shape[0])
        need = self.config.min_root_particles - int(np.count_nonzero(~terminal))
        new_states, new_terminal, attempts = self._replenish(self._start_states, action, obs, need)
        out = _RootBelief(np.concatenate([states, new_states]), np.concatenate([terminal, new_terminal]),
                          from_tree=states.shape[0], replenished=new_states.shape[0], attempts=attempts)
        if self._filter is not None:
            # No filter particle explains the observation: the filter restarts from the tree's
            # states (none when the tree has none either: then it stays deprived until reset_root).
            self._belief = ParticleBelief(out.states, out.terminal)
        return out

    def _replenish(self, parent_states: np.ndarray, action: int, obs: np.ndarray,
                   need: int) -> tuple[np.ndarray, np.ndarray, int]:
        d = self.problem.state_dim
        empty = (np.zeros((0, d)), np.zeros(0, bool), 0)
        if need <= 0 or parent_states.shape[0] == 0:
            return empty
        problem, rng, batch = self.problem, self.rng, self.config.replenish_batch
        actions = np.full(batch, action, dtype=np.int64)
        attempts = 0
        if has_hook(problem, "observation_likelihood"):
            attempts += 1
            drawn = parent_states[rng.integers(0, parent_states.shape[0], size=batch)]
            nxt, _, _, term = problem.step(drawn, actions, rng)
            weights = np.asarray(problem.observation_likelihood(nxt, actions, obs), dtype=np.float64)
            total = weights.sum()
            if total > 0 and np.isfinite(total):
                pick = rng.choice(batch, size=need, p=weights / total)
                return nxt[pick], term[pick], attempts
        got_states, got_term, count = [], [], 0
        for _ in range(self.config.replenish_max_attempts):
            attempts += 1
            drawn = parent_states[rng.integers(0, parent_states.shape[0], size=batch)]
            nxt, observations, _, term = problem.step(drawn, actions, rng)
            ok = self.index.matches(observations, obs)
            if ok.any():
                got_states.append(nxt[ok])
                got_term.append(term[ok])
                count += int(ok.sum())
                if count >= need:
                    break
        if not got_states:
            return empty[0], empty[1], attempts
        return np.concatenate(got_states)[:need], np.concatenate(got_term)[:need], attempts

    def _maybe_compact(self) -> None:
        tree, store = self.tree, self.store
        keep = tree.subtree_mask(tree.root)
        live_nodes = int(keep.sum())
        live_entries = store.num_live_entries()
        frac = self.config.compact_live_fraction
        if live_nodes >= frac * tree.size and live_entries >= frac * max(store.size, 1):
            return
        remap = tree.compact(keep)
        store.compact(remap)
        self.index.rebuild(tree)
        self.stats.compactions += 1

    # ----- model change ----------------------------------------------------------------------
    def apply_change(self, change: Any, problem: Any | None = None) -> RepairReport:
        """Repair the episodes that a model change touches (ABT's history correction).

        `problem`, when given, replaces the model (the changed one). Episodes with a state for
        which `problem.is_state_affected(states, change)` holds are re-simulated from the step
        leading into their first affected state, with their old actions, and their Q-hat
        contributions are replaced. Past `config.rebuild_fraction` of episodes, the tree is
        rebuilt instead. Without the hook, the tree is rebuilt.
        """
        from planners.abt.repair import repair_episodes

        if problem is not None:
            if self._filter is not None:
                if not has_hook(problem, "observation_likelihood"):
                    raise ValueError("belief_particles > 0 needs problem.observation_likelihood")
                self._filter.problem = problem
            self.problem = problem
        return repair_episodes(self, change)
