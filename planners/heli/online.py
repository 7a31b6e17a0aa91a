"""The trajectory planner on line: ABT on one helicopter POMDP plus the SIR belief, in the paper's
parallel layout ("Parallelization of Belief Update and Policy Computation").

    begin(action)      the action starts executing. Two worker threads (parked between steps,
                       step_workers.py) get their jobs:
                       - belief thread: the SIR particles are propagated through T(s, a, .)
                         (a numba kernel compiled nogil: it runs without the GIL);
                       - policy thread: ABT keeps sampling episodes from the current root with the
                         executing action fixed as the first action (`improve(first_action=a)`), so
                         the subtree the next belief will live in is improved before it exists.
    end(observation)   the observation is in: stop the policy thread, then only the reweighting and
                       resampling of the belief and ABT's root move (update(a, o)) remain; the
                       next action is argmax Q-hat at the new root.

Why threads, given Python's GIL: the tree (thousands of nodes, episode arrays, an observation
index) lives in Python objects; a process would have to copy it every step. The belief's
propagation is a nogil kernel, so it truly runs beside the policy thread; the policy thread spends
part of its time in nogil kernels too (model steps, fused rollouts) and the rest in Python
bookkeeping that holds the GIL. The main thread is free to do I/O (MAVLink in the companion, the
simulated truth in `sm2p plan`) while both run; it only needs the GIL briefly.
"""
from __future__ import annotations

import threading
import time
import weakref
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from planners.abt import ABTConfig, ABTPlanner, Budget
from planners.heli.abt_backup import MaxBackupABTPlanner
from planners.heli.kernels import NUM_MANOEUVRES
from planners.heli.step_workers import StepWorker, quit_all
from planners.belief import SIRBelief, UpdateInfo
from scenarios.helicopter import Action


def default_abt_config() -> ABTConfig:
    """ABT settings for the helicopter problems (rewards in the 1e4 range, Q differences ~10-100)."""
    return ABTConfig(exploration=300.0, max_depth=30, leaf_value="heuristic", episodes_per_batch=16,
                     observation_threshold=1.0, min_root_particles=200)


@dataclass(frozen=True)
class OnlineConfig:
    abt: ABTConfig = field(default_factory=default_abt_config)
    # The landing problem's returns span 0..10,000 (land or not within the rollout) where the
    # navigation problem's Q differences are ~10-100: its UCB constant must scale with that range,
    # or one unlucky rollout of an action leaves it untried for good (scenario 3 at 2,000 episodes a
    # step, 4 runs: 0 landings at 300, 3 at 3,000, 4 at 3,000 with 80-step rollouts). None: as `abt`.
    landing_exploration: float | None = 3000.0
    root_particles: int = 1000        # SIR particles given to a new tree's root
    refresh_particles: int = 300      # SIR particles added to the root after each update
    improve_chunk_s: float = 0.05     # the policy thread checks for the stop signal this often
    backup: str = "max"               # "max": Bellman backups in the tree (abt_backup.py); "mean": ABT's
    snap_radius: float = 3.0          # root move: join the nearest branch within this many grouping radii
    # > 0: keep the steering controller's action when its Q-hat is within this fraction of the best
    # (ABT then only overrides the mission-guided controller when it finds something clearly better).
    prefer_controller_margin: float = 0.0
    # The same in the landing problem. There the rollouts land from each particle's own state (each
    # "knows" where it is), so waiting at rest scores about as well as moving toward the zone and
    # ABT's argmax among them is noise: scenario 3's approaches took a median 40 steps where its own
    # controller alone takes 23. ABT still decides when to land (the exact land value) and overrides
    # a manoeuvre it finds clearly better.
    landing_prefer_controller_margin: float = 0.05
    land_check_particles: int = 300   # landing problem: particles for the unbiased "go on" estimate
    # The advice itself goes through the rollouts' no-fly-zone shield (steering.zone_shield): a
    # manoeuvre that the shield refuses at more than this weighted fraction of the belief's particles
    # (it would fly where braking could no longer stop clear of an active zone) is replaced by the
    # best-valued one it accepts, decelerate at worst: the rollouts' shield keeps only ABT's estimates
    # out of the zones, and its argmax alone could still enter one that braking would have avoided
    # (README, "The same shield on the advice"). None: off.
    advice_shield_max_refused: float | None = 0.1
    advice_shield_particles: int = 200   # every k-th particle of the filter, k = N // this
    # Off by default (None): measured, and not better (README, "A pilot who deviates, measured").
    # With a cost, and a pilot who may fly another manoeuvre (the model's pilot_deviation_prob > 0),
    # the advice is the tried manoeuvre of the best Q-hat - cost x risk whenever ABT's own choice is
    # riskier than the least risky tried one by more than deviation_risk_slack. The risk is
    # deviation_shield.py's exact crash probability with deviations at three steps in a row, at
    # every k-th particle of the filter (k = N // deviation_shield_particles). ABT samples a fatal
    # run of deviations only a handful of times a step. 60,000 (what a crash forfeits: the -50,000
    # and the goal's +10,000) is the cost that was measured. The slack is there because, without it,
    # the rule held the aircraft at rest wherever moving on carried slightly more risk, and a
    # hovering aircraft meets as many deviations as a moving one.
    deviation_risk_cost: float | None = None
    deviation_risk_slack: float = 0.02
    deviation_shield_particles: int = 200
    deviation_shield_margin_m: float = 10.0   # beyond the collision sphere: eq. 2's noise, unmodelled
    # The observation can fall where few of the step's episodes went (the pilot flew another action,
    # a surprise): the new root then holds a few dozen visits and the next advice would be argmax
    # over noise exactly when the aircraft is somewhere unexpected (a pilot-deviation flight: 16 visits
    # at the root two steps before the terrain). A root holding fewer than this fraction of the step's
    # episodes is improved by this fraction of the step's budget before the advice. 0: never.
    thin_root_fraction: float = 0.25
    # A worker still running this long after the stop signal (4 times as long after the end of its
    # time budget) has hung: it is abandoned and reported (WorkerHung) instead of blocking the
    # decision loop for good. Without a time budget and without a stop, `worker_hang_s` bounds it.
    worker_grace_s: float = 0.5
    worker_hang_s: float = 60.0
    # Test and bench hook (None in flight): called with "belief" or "policy" at the start of that
    # worker's body, in its thread; companion/fault_injection.py makes one from SM2P_INJECT_WORKER_FAULT.
    worker_hook: Callable[[str], None] | None = None


WORKER_NAMES = ("belief-propagate", "abt-improve")


class WorkerHung(TimeoutError):
    """A worker thread that did not stop in time (see OnlineConfig.worker_grace_s)."""


class PlannerThreadError(RuntimeError):
    """An exception inside the belief or the policy thread, raised in the decision loop by `end()` or
    `finish_abandoned()`: the step's belief or tree is not to be trusted. `thread` is "belief" or
    "policy"; `original` the exception itself."""

    def __init__(self, thread: str, original: BaseException) -> None:
        super().__init__(f"{thread} thread: {type(original).__name__}: {original}")
        self.thread = thread
        self.original = original


@dataclass
class StepTiming:
    propagate_ms: float = 0.0         # belief thread
    improve_s: float = 0.0            # policy thread, during the action, and a thin root's top-up
    episodes: int = 0
    model_steps: int = 0              # tree steps + rollout steps
    update_ms: float = 0.0            # after the observation: reweight + resample
    root_move_ms: float = 0.0         # after the observation: ABT's update(a, o)
    belief_info: UpdateInfo | None = None
    tree_particles: int = 0
    root_visits: int = 0              # after the root move (before any top-up)
    top_up_episodes: int = 0          # planned at a thin new root before the advice (top_up_thin_root)


class OnlinePlanner:
    def __init__(self, problem, belief: SIRBelief, config: OnlineConfig | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.problem = problem
        self.belief = belief
        self.config = config or OnlineConfig()
        if rng is None:
            raise TypeError("OnlinePlanner: pass a seeded numpy Generator (rng=): one seed decides a run")
        self.rng = rng
        mean = belief.mean()
        problem.recentre(float(mean[0]), float(mean[1]))
        cls = {"max": MaxBackupABTPlanner, "mean": ABTPlanner}[self.config.backup]
        abt_config = self.config.abt
        if getattr(problem, "landing", False) and self.config.landing_exploration is not None:
            abt_config = replace(abt_config, exploration=self.config.landing_exploration)
        self.abt = cls(problem, abt_config, rng=self.rng,
                       root_particles=belief.sample(self.config.root_particles, self.rng))
        self.last_land_value = float("nan")  # Q(b, land) at the last decision of the landing problem
        self.shield_overrides = 0           # advice the no-fly-zone shield changed (_shielded)
        self.risk_overrides = 0             # advice the deviation-risk rule changed (_risk_adjusted)
        self.last_risks: np.ndarray | None = None   # deviation_shield risks [6] of the last decision
        # The belief and policy workers (step_workers.py), made at the first begin() and kept parked
        # between steps; a slot is None until then and after its worker hung or close().
        self._workers: list[StepWorker | None] = [None, None]
        weakref.finalize(self, quit_all, self._workers)
        self._running = False
        self._stop = threading.Event()
        self._action: int | None = None
        self._timing = StepTiming()
        # Planned at decision time (plan(), a few batches for an untried action) since the last begin():
        # the decision's own episodes and seconds, apart from the executing step's StepTiming.
        self.decision_episodes = 0
        self.decision_s = 0.0
        self._errors: list[PlannerThreadError] = []
        self._budget: Budget | None = None
        self._began = 0.0
        self.hung_threads: list[threading.Thread] = []   # abandoned workers (they cannot be killed)
        # Steps the belief thread has propagated the filter for the executing action (0 or 1): a step
        # abandoned without its observation (a telemetry gap) has already moved the belief this far.
        self.steps_propagated = 0
        self.repair_reports: list = []      # planners.abt.RepairReport of each model change, in order

    # ----- planning without an executing action (first step, after a switch or an event) -------
    def plan(self, budget: Budget) -> int:
        self._count_decision(self.abt.improve(budget))
        return self.best_action()

    def best_action(self) -> int:
        """argmax Q-hat at the root; in the landing problem, land when its exact value at the filter's
        belief beats the best manoeuvre's Q-hat."""
        if np.any(self.abt.action_values()[1] == 0):
            # A root where some manoeuvre was never tried (its branch got few of the episodes): a few
            # more episodes first, so the argmax is not over whatever happened to be tried.
            self._count_decision(self.abt.improve(Budget(episodes=4 * self.config.abt.episodes_per_batch)))
        best = self.abt.best_action()
        landing = getattr(self.problem, "landing", False)
        margin = self.config.landing_prefer_controller_margin if landing else self.config.prefer_controller_margin
        if margin > 0 and best < self.problem.num_actions:
            q, counts = self.abt.action_values()
            env = int(self.problem.controller_actions(self.belief.mean()[None, :])[0])
            pref = self.problem.action_index(env) if env in self.problem.action_ids[:self.problem.num_actions] else -1
            if pref >= 0 and counts[pref] > 0 and q[pref] >= q[best] - margin * abs(q[best]):
                best = pref
        if getattr(self.problem, "landing", False) and best < self.problem.num_actions:
            q, counts = self.abt.action_values()
            q_best = float(q[best]) if counts[best] > 0 else -np.inf
            # The max-backup Q-hat is biased upward (a max over noisy estimates) while land's value is
            # exact: compare with the smaller of Q-hat and an unbiased estimate of the best manoeuvre
            # (one step of it from the filter's particles, then the mission-guided rollout).
            q_best = min(q_best, self._continuation_value(best))
            self.last_land_value = self._refusable_land_value(q, counts, q_best)
            if self.last_land_value >= q_best:
                return self.problem.land_index
        return self._shielded(self._risk_adjusted(best))

    def _risk_adjusted(self, best: int) -> int:
        """`best`, or, when another tried manoeuvre is less risky under the model's pilot, the tried
        manoeuvre of the best Q-hat - deviation_risk_cost x risk (see OnlineConfig)."""
        cost = self.config.deviation_risk_cost
        risks_of = getattr(self.problem, "manoeuvre_risks", None)
        self.last_risks = None
        if cost is None or risks_of is None or best >= self.problem.num_actions \
                or self.problem.config.pilot_deviation_prob <= 0.0:
            return best
        stride = max(1, self.belief.particles.shape[0] // self.config.deviation_shield_particles)
        risks = risks_of(self.belief.particles[::stride], self.belief.weights[::stride],
                         self.config.deviation_shield_margin_m)
        self.last_risks = risks
        q, counts = self.abt.action_values()
        tried = np.flatnonzero(counts[:self.problem.num_actions] > 0)
        risk = risks[self.problem.action_ids[tried]]
        if best not in tried or risks[self.problem.action_ids[best]] <= risk.min() + self.config.deviation_risk_slack:
            return best
        choice = int(tried[np.argmax(q[tried] - cost * risk)])
        self.risk_overrides += int(choice != best)
        return choice

    def _shielded(self, best: int) -> int:
        """`best`, or the best-valued manoeuvre the no-fly-zone shield accepts at all but
        `advice_shield_max_refused` of the belief (decelerate, which it always accepts, at worst)."""
        limit = self.config.advice_shield_max_refused
        zones = getattr(self.problem, "has_active_zones", None)
        if limit is None or zones is None or best >= self.problem.num_actions or not zones():
            return best
        stride = max(1, self.belief.particles.shape[0] // self.config.advice_shield_particles)
        states = self.belief.particles[::stride]
        w = self.belief.weights[::stride]
        w = w / w.sum()
        q, counts = self.abt.action_values()
        tried = np.flatnonzero(counts[:self.problem.num_actions] > 0)
        for a in [best] + [int(i) for i in tried[np.argsort(-q[tried], kind="stable")] if i != best]:
            if float(w @ self.problem.shield_refused(states, a)) <= limit:
                if a != best:
                    self.shield_overrides += 1
                return a
        self.shield_overrides += 1
        return self.problem.action_index(int(Action.DECELERATE))

    def _refusable_land_value(self, q: np.ndarray, counts: np.ndarray, q_best: float) -> float:
        """Q(b, land) with the model's pilot: the land flown w.p. 1 - p, else one of the six manoeuvres
        (uniformly, kernels.flown_action) and the tree's value of it (an untried one: the best's).
        Low over the zone the descend among them hits the ground: a land is advised where a pilot who
        does not fly it survives."""
        flown = self.problem.land_value(self.belief.particles, self.belief.weights)
        p = self.problem.config.pilot_deviation_prob
        if p <= 0.0:
            return flown
        manoeuvres = np.flatnonzero(self.problem.action_ids[:self.problem.num_actions] < NUM_MANOEUVRES)
        values = np.where(counts[manoeuvres] > 0, q[manoeuvres], q_best)
        return (1.0 - p) * flown + p * float(values.mean())

    def _continuation_value(self, action: int) -> float:
        states = self.belief.sample(self.config.land_check_particles, self.rng)
        nxt, _, reward, terminal, _ = self.problem.step_with_outcome(
            states, np.full(states.shape[0], action, dtype=np.int64), self.rng)
        values = reward.copy()
        if (~terminal).any():
            later, _ = self.problem.rollouts(nxt[~terminal], self.rng)
            values[~terminal] += self.problem.discount * later
        return float(values.mean())

    def _count_decision(self, report) -> None:
        self.decision_episodes += report.episodes
        self.decision_s += report.seconds

    def _count(self, report) -> None:
        self._timing.improve_s += report.seconds
        self._timing.episodes += report.episodes
        self._timing.model_steps += report.model_steps

    # ----- the parallel step -----------------------------------------------------------------
    def begin(self, action: int, budget: Budget) -> None:
        """`action` (ABT index) starts executing: propagate the belief and improve below it."""
        if self._running:
            raise RuntimeError("begin() called twice without end()")
        if action >= self.abt.problem.num_actions:
            raise ValueError("begin(): land is terminal, there is nothing to plan below it")
        belief_worker, policy_worker = self._ensure_workers()   # may raise: nothing has changed yet
        self._action = int(action)
        # A new stop signal and error list each step: a job abandoned in an earlier step (hung) holds its
        # own, already set, so when it wakes it neither works on the tree or filter nor reports here.
        self._stop = threading.Event()
        self._timing = StepTiming()
        self.decision_episodes, self.decision_s = 0, 0.0
        self._errors = []
        self.steps_propagated = 0
        self._budget, self._began = budget, time.monotonic()
        env_action = int(self.problem.action_ids[self._action])
        self._running = True
        stop, errors = self._stop, self._errors
        belief_worker.submit(self._guarded, "belief", stop, errors, self._propagate, env_action)
        policy_worker.submit(self._guarded, "policy", stop, errors, self._improve, self._action, budget, stop)

    def _ensure_workers(self) -> list[StepWorker]:
        """The two workers, made where a slot is empty (the first step, after a hang or close()) or its
        thread has died (an error that escaped `_guarded` itself: a job given to it would never run)."""
        for slot, name in enumerate(WORKER_NAMES):
            worker = self._workers[slot]
            if worker is None or not worker.thread.is_alive():
                self._workers[slot] = StepWorker(name)
        return list(self._workers)

    def _guarded(self, thread: str, stop: threading.Event, errors: list, work, *args) -> None:
        """A worker's job: an exception is kept for the decision loop (and stops the other worker
        early) instead of dying with the thread. `stop` and `errors` are its step's: a job that wakes
        after its step was given up (the hook hung it) returns without working."""
        try:
            if self.config.worker_hook is not None:
                self.config.worker_hook(thread)
            if stop.is_set():
                return
            work(*args)
        except BaseException as exc:  # noqa: BLE001 - handed to the decision loop, never lost
            errors.append(PlannerThreadError(thread, exc))
            stop.set()

    def _join_workers(self, stopping: bool) -> None:
        """Wait for the workers' jobs, each at most until it should have stopped plus `worker_grace_s`;
        one still running has hung: its worker is abandoned (its thread kept in `hung_threads`, a
        new worker made for the next step) and reported as its thread's error."""
        c, now = self.config, time.monotonic()
        if stopping:
            deadline = now + c.worker_grace_s
        elif self._budget is not None and self._budget.seconds is not None:
            # lockstep: the autopilot waits for the advice anyway, so a slow last batch is not a hang
            deadline = max(self._began + self._budget.seconds, now) + 4.0 * c.worker_grace_s
        else:
            deadline = now + c.worker_hang_s
        for slot, thread in enumerate(("belief", "policy")):
            worker = self._workers[slot]
            if worker is None or worker.wait(max(0.0, deadline - time.monotonic())):
                continue
            self._stop.set()
            worker.quit()
            self.hung_threads.append(worker.thread)
            self._workers[slot] = None
            late = time.monotonic() - self._began
            self._errors.append(PlannerThreadError(thread, WorkerHung(f"still running {late:.1f} s after "
                                                                      f"its action began")))
        self._running = False

    def _raise_thread_errors(self) -> None:
        if self._errors:
            first = self._errors[0]
            self._errors = []
            self._action = None
            raise first from first.original

    def _propagate(self, env_action: int) -> None:
        t0 = time.perf_counter()
        self.belief.propagate(env_action)
        self.steps_propagated = 1
        self._timing.propagate_ms = 1e3 * (time.perf_counter() - t0)

    def _improve(self, first_action: int, budget: Budget, stop: threading.Event) -> None:
        t0 = time.perf_counter()
        done = 0
        chunk = self.config.improve_chunk_s
        while not stop.is_set():
            if budget.seconds is not None:
                left = budget.seconds - (time.perf_counter() - t0)
                if left <= 0:
                    break
                step_budget = Budget(seconds=min(chunk, left))
            else:
                left = budget.episodes - done
                if left <= 0:
                    break
                step_budget = Budget(episodes=min(left, 4 * self.config.abt.episodes_per_batch))
            report = self.abt.improve(step_budget, first_action=first_action)
            done += report.episodes
            self._count(report)

    def end(self, observation: np.ndarray, stop_now: bool = False) -> StepTiming:
        """The observation arrived: finish the step and return what it cost.

        stop_now=False lets the policy thread use its whole budget (the simulated closed loop, where
        the action 'executes' for the budget); True interrupts it (real time: the observation is the
        end of the action)."""
        if not self._running:
            raise RuntimeError("end() without begin()")
        if stop_now:
            self._stop.set()
        self._join_workers(stopping=stop_now)
        self._raise_thread_errors()      # a failed worker: neither its belief nor its tree is used
        timing = self._timing
        t0 = time.perf_counter()
        timing.belief_info = self.belief.update(observation)
        timing.update_ms = 1e3 * (time.perf_counter() - t0)
        t0 = time.perf_counter()
        self._move_root(self._action, observation)
        timing.root_move_ms = 1e3 * (time.perf_counter() - t0)
        timing.tree_particles = self.abt.num_root_particles
        self._action = None
        timing.root_visits = int(self.abt.action_values()[1].sum())
        return timing

    def top_up_thin_root(self) -> None:
        """Before advising from the root the last observation moved to (see
        OnlineConfig.thin_root_fraction): counted as decision-time planning, as a fresh tree's plan
        is. The caller skips it when the tree is replaced anyway (a new mission action, a change)."""
        timing, f, b = self._timing, self.config.thin_root_fraction, self._budget
        if f <= 0 or b is None or timing.episodes == 0 or timing.root_visits >= f * timing.episodes:
            return
        extra = Budget(seconds=f * b.seconds) if b.seconds is not None else \
            Budget(episodes=max(1, int(f * b.episodes)))
        report = self.abt.improve(extra)
        timing.top_up_episodes = report.episodes
        self._count_decision(report)

    def _snap(self, action: int, observation: np.ndarray) -> np.ndarray:
        """The representative observation of the root's (action) child nearest to `observation`, when
        one lies within `snap_radius` grouping radii; else the observation itself.

        ABT groups an observation with a child whose representative (the first observation that
        created it) lies within the grouping radius. The real observation and that first sample are
        two independent draws, so in 4-D they often fall just outside each other's radius and the
        whole subtree planned while the action executed would be lost. The filter supplies the exact
        posterior (root particles are refreshed from it), so the tree only needs the nearest branch."""
        tree = self.abt.tree
        kids = self.abt.index.children_of(tree.root, action)
        if kids.shape[0] == 0:
            return observation
        scale = self.problem.observation_scale
        z = np.asarray(observation, dtype=np.float64) / scale
        d = np.sqrt(np.sum((tree.obs_rep[kids] - z) ** 2, axis=1))
        threshold = self.abt.index.threshold
        best = int(np.argmin(d))
        if d[best] <= threshold or d[best] > self.config.snap_radius * threshold:
            return observation
        return tree.obs_rep[kids[best]] * scale

    def _move_root(self, action: int, observation: np.ndarray) -> None:
        fallback = self.belief.sample(self.config.root_particles, self.rng)
        self.abt.update(action, self._snap(action, observation), fallback_particles=fallback)
        # The filter's particles are the better posterior (the tree's child groups observations
        # within the grouping radius): add a sample of them to the root's start states.
        if self.config.refresh_particles:
            self.abt.add_root_particles(self.belief.sample(self.config.refresh_particles, self.rng))
        mean = self.belief.mean()
        self.problem.recentre(float(mean[0]), float(mean[1]))

    # ----- model changes -----------------------------------------------------------------------
    def apply_change(self, change) -> object:
        """A no-fly zone appeared: repair the affected episodes (ABT's history correction)."""
        self.problem.refresh_zones()
        report = self.abt.apply_change(change)
        self.repair_reports.append(report)      # read (and emptied) by whoever reports the repairs
        return report

    def finish_abandoned(self) -> int:
        """The executing step ended without its observation (a telemetry gap): stop and join the
        workers; the steps the belief has already been propagated for it (0 or 1). A worker's
        exception is raised here (PlannerThreadError), as in `end()`."""
        self.close()
        self._raise_thread_errors()
        self._action = None
        return self.steps_propagated

    def close(self) -> None:
        """Stop the step in flight and the workers (a later begin() makes new ones)."""
        if self._running:
            self._stop.set()
            self._join_workers(stopping=True)
        parked = [w for w in self._workers if w is not None]
        quit_all(self._workers)
        for w in parked:    # parked: they exit at once; joined so that the process is left single-threaded
            w.thread.join(self.config.worker_grace_s)
