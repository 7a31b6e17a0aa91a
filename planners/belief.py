"""The SIR particle belief of the helicopter (paper: "Sequential-Importance-Resampling particle
filter"; SPEC sections 1 and 4), split as in the paper's parallel scheme:

  propagate(action, rng)  s' ~ T(s, a, .) for every particle (eq. 2 with control noise). Runs while
                          the action executes; the kernel releases the GIL (numba nogil) so a thread
                          running it does not hold up the planner thread.
  update(observation)     weights *= Z(o | s') (eq. 3 log-likelihood), normalise, and resample when
                          the effective sample size falls below `ess_fraction * N`. All that is left
                          when the observation arrives; measured in `sm2p bench abt`
                          (belief_update_ms, 5,000 particles).

Resampling: the default is systematic resampling vectorised with the caller's numpy Generator
(`systematic_resample`). filterpy's resamplers (filterpy.monte_carlo: systematic, stratified,
residual, multinomial) are available with `resampler="filterpy-<name>"`: they draw from NumPy's
global generator and loop in Python, so they are called inside `seeded_global_random(rng)`, which
seeds the global generator from our Generator and restores its previous state afterwards (runs stay
reproducible, no global state leaks). filterpy's systematic resampler is the reference of ours in the
tests (same offset, same indices).

Outliers (an observation no particle explains -- a GPS jump, a glitch): when the best particle's
normalised squared residual exceeds `outlier_chi2` (the log-likelihood is -chi2/2), the update is
tempered -- the likelihood is raised to the largest power beta in (0, 1] that keeps the effective
sample size at least `outlier_min_ess_fraction * N` (bisection) -- so one observation cannot collapse
the belief, and `outlier_reseed_fraction` of the particles are re-seeded around the observation
(position and heading drawn from the sensor noise, the speed uniform over [0, v_max], the other
components copied from random particles), so a real jump is followed within a few updates while a glitch is forgotten (the
re-seeded particles do not explain the next observations and die out).
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit

from scenarios.helicopter import (ALT, CEILING, EAST, NAVIGATION_ACTIONS, NORTH, SPEED, YAW, HelicopterModel,
                                  noisy_eq2_step, wrap_angle)
from scenarios.jit import FASTMATH
from planners.pomdp.belief import systematic_resample

LAND_ACTION = 7  # scenarios.helicopter.Action.LAND: the state is held
_NAVIGATION = tuple(int(a) for a in NAVIGATION_ACTIONS)
_JITTERED = np.array([NORTH, EAST, ALT, YAW, SPEED])  # the columns regularised resampling moves


@dataclass(frozen=True)
class BeliefConfig:
    num_particles: int = 5000
    ess_fraction: float = 0.5             # resample when ESS < ess_fraction * N
    resampler: str = "systematic"         # or "filterpy-systematic|stratified|residual|multinomial"
    outlier_chi2: float = 25.0            # best particle's squared normalised residual (4 dof) beyond this
    outlier_min_ess_fraction: float = 0.5
    outlier_reseed_fraction: float = 0.05
    # The pilot may fly another action than the advised one (SPEC: the pilot executes the strategy
    # "with some potential deviations"): each particle is propagated with another navigation action,
    # uniformly chosen, with this probability. 0 (the model's own closed loop): every particle flies
    # the advised action. With 0 a deviation is an outlier the belief follows only slowly.
    deviation_prob: float = 0.0
    # Regularised resampling (Liu & West's kernel shrinkage): each resampled particle is moved toward
    # the cloud's mean by a = sqrt(1 - h^2) and jittered by h times the cloud's spread, per column
    # (north, east, altitude, heading, speed), which keeps the cloud's mean and variance and gives it
    # N distinct particles again. Without it a hovering aircraft (decelerate at rest: no motion, no
    # noise) resamples the same few positions over and over: its belief stayed 11-13 m off for 9
    # steps while sitting on a 15 m landing zone. h: Silverman's rule for 5 dimensions, about 0.4 at
    # 2,000 particles; 0 switches it off.
    regularize: bool = True

    def __post_init__(self) -> None:
        if self.num_particles < 1:
            raise ValueError("num_particles must be >= 1")
        if not 0.0 < self.ess_fraction <= 1.0 or not 0.0 < self.outlier_min_ess_fraction <= 1.0:
            raise ValueError("ess fractions must be in (0, 1]")
        if not 0.0 <= self.outlier_reseed_fraction < 1.0:
            raise ValueError("outlier_reseed_fraction must be in [0, 1)")
        if not 0.0 <= self.deviation_prob < 1.0:
            raise ValueError("deviation_prob must be in [0, 1)")
        if self.resampler != "systematic" and self.resampler.removeprefix("filterpy-") not in FILTERPY_NAMES:
            raise ValueError(f"unknown resampler {self.resampler!r}")


FILTERPY_NAMES = ("systematic", "stratified", "residual", "multinomial")


@dataclass
class UpdateInfo:
    ess_before: float        # effective sample size after weighting, before any resampling
    resampled: bool
    outlier: bool
    tempering: float         # beta used (1.0 without outlier)
    best_chi2: float         # best particle's squared normalised residual
    reseeded: int


@contextlib.contextmanager
def seeded_global_random(rng: np.random.Generator):
    """Seed NumPy's global generator from `rng` for the duration, then put its old state back."""
    saved = np.random.get_state()
    np.random.seed(int(rng.integers(0, 2**32 - 1)))
    try:
        yield
    finally:
        np.random.set_state(saved)


def filterpy_resampler(name: str) -> Callable[[np.ndarray, np.random.Generator], np.ndarray]:
    from filterpy import monte_carlo

    fn = getattr(monte_carlo, f"{name}_resample")

    def resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        with seeded_global_random(rng):
            return np.asarray(fn(weights), dtype=np.int64)

    return resample


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def propagate_kernel(states, action, rates, sigma, rng, dt, v_max, fuel_burn):
    """Eq. 2 with control noise, in place, for every particle (same draws as HelicopterModel.step)."""
    if action == LAND_ACTION:
        return
    for k in range(states.shape[0]):
        noisy_eq2_step(states, states, k, action, rates, sigma, rng, dt, v_max, fuel_burn)


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def propagate_deviating_kernel(states, action, others, deviation_prob, rates, sigma, rng, dt, v_max, fuel_burn):
    """As propagate_kernel, but each particle flies one of `others` (uniformly) with `deviation_prob`."""
    for k in range(states.shape[0]):
        a = action
        if rng.random() < deviation_prob:
            a = others[rng.integers(0, others.shape[0])]
        if a == LAND_ACTION:
            continue
        noisy_eq2_step(states, states, k, a, rates, sigma, rng, dt, v_max, fuel_burn)


@njit(cache=True, nogil=True)
def shrink_and_jitter_kernel(particles, idx, columns, mean, spread, a, h, noise, v_max, out):
    """out[i] = particles[idx[i]] with each of `columns` (north, east, alt, yaw, speed) moved to
    a * x + (1 - a) * mean + h * spread * noise (Liu & West), the yaw taken around mean's yaw first
    and wrapped after, the speed clipped to [0, v_max]; the other columns copied. One pass instead of
    a dozen numpy temporaries; the same arithmetic, in the same order (tested bit for bit)."""
    two_pi = 2.0 * np.pi
    for i in range(idx.shape[0]):
        src = idx[i]
        for c in range(particles.shape[1]):
            out[i, c] = particles[src, c]
        for j in range(columns.shape[0]):
            c = columns[j]
            x = out[i, c]
            if j == 3:
                x = mean[3] + (((x - mean[3]) + np.pi) % two_pi - np.pi)
            x = (a * x + (1.0 - a) * mean[j]) + (h * spread[j]) * noise[i, j]
            if j == 3:
                x = (x + np.pi) % two_pi - np.pi
            elif j == 4:
                x = min(max(x, 0.0), v_max)
            out[i, c] = x


class SIRBelief:
    """Particles [N, 7] (scenarios.helicopter columns) with log-weights."""

    def __init__(self, model: HelicopterModel, particles: np.ndarray, config: BeliefConfig | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.model = model
        self.config = config or BeliefConfig()
        if rng is None:
            raise TypeError("SIRBelief: pass a seeded numpy Generator (rng=): one seed decides a run")
        self.rng = rng
        self.particles = np.array(particles, dtype=np.float64, copy=True, order="C")
        self.log_weights = np.zeros(self.particles.shape[0])
        self._rates = model.vehicle.rates()
        self._ctrl_sigma = model.noise.control_sigmas()
        self._obs_sigma = model.noise.observation_sigmas()
        name = self.config.resampler.removeprefix("filterpy-")
        self._resample = (systematic_resample if self.config.resampler == "systematic" else filterpy_resampler(name))
        self.last_update: UpdateInfo | None = None

    @classmethod
    def around(cls, model: HelicopterModel, state: np.ndarray, config: BeliefConfig | None = None,
               rng: np.random.Generator | None = None) -> "SIRBelief":
        """A belief after one position fix at `state`: the sensor's noise on north/east/alt/yaw."""
        config = config or BeliefConfig()
        if rng is None:
            raise TypeError("SIRBelief.around: pass a seeded numpy Generator (rng=): one seed decides a run")
        p = np.repeat(np.asarray(state, dtype=np.float64)[None, :], config.num_particles, axis=0)
        p[:, :4] += rng.standard_normal((config.num_particles, 4)) * model.noise.observation_sigmas()
        p[:, YAW] = wrap_angle(p[:, YAW])
        return cls(model, p, config, rng)

    # ----- the two halves of an update ---------------------------------------------------------
    def propagate(self, action: int, rng: np.random.Generator | None = None, deviations: bool = True) -> None:
        """s' ~ T(s, action, .) for every particle (call while the action executes); with
        `deviation_prob` (and `deviations`) some particles fly another navigation action (the pilot's
        deviations)."""
        v = self.model.vehicle
        rng = self.rng if rng is None else rng
        p = self.config.deviation_prob if deviations else 0.0
        if p > 0.0 and int(action) != LAND_ACTION:
            others = np.array([a for a in _NAVIGATION if a != int(action)], dtype=np.int64)
            propagate_deviating_kernel(self.particles, int(action), others, p, self._rates, self._ctrl_sigma, rng,
                                       v.dt_s, v.v_max, v.fuel_per_step_kg)
            return
        propagate_kernel(self.particles, int(action), self._rates, self._ctrl_sigma, rng, v.dt_s, v.v_max,
                         v.fuel_per_step_kg)

    def update(self, observation: np.ndarray) -> UpdateInfo:
        """Reweight by the observation's likelihood (tempered for an outlier), resample if needed."""
        c = self.config
        n = self.particles.shape[0]
        obs = np.ascontiguousarray(observation, dtype=np.float64).reshape(-1)
        ll = self.model.log_likelihood(obs, self.particles)
        best_chi2 = float(-2.0 * ll.max())
        beta, outlier, reseeded = 1.0, best_chi2 > c.outlier_chi2, 0
        if outlier:
            beta = self._tempering(ll, c.outlier_min_ess_fraction * n)
        lw = self.log_weights + beta * ll
        lw -= lw.max()
        w = np.exp(lw)
        w /= w.sum()
        ess = float(1.0 / np.sum(w * w))
        resampled = outlier or ess < c.ess_fraction * n
        if resampled:
            idx = self._resample(w, self.rng)
            if c.regularize:
                mean, spread = self._moments(w)
                self.particles = self._shrunk_and_jittered(idx, mean, spread)
            else:
                self.particles = self.particles[idx]
            self.log_weights = np.zeros(n)
            if outlier and c.outlier_reseed_fraction > 0:
                reseeded = self._reseed(obs, int(round(c.outlier_reseed_fraction * n)))
        else:
            self.log_weights = np.log(np.maximum(w, 1e-300))
        self.last_update = UpdateInfo(ess, resampled, outlier, beta, best_chi2, reseeded)
        return self.last_update

    def _moments(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Weighted mean and standard deviation of the regularised columns (heading: around its
        circular mean, unwrapped)."""
        x = self.particles[:, _JITTERED].copy()
        mean_yaw = np.arctan2(w @ np.sin(x[:, 3]), w @ np.cos(x[:, 3]))
        x[:, 3] = mean_yaw + wrap_angle(x[:, 3] - mean_yaw)
        mean = w @ x
        return mean, np.sqrt(np.maximum(w @ (x - mean) ** 2, 0.0))

    def _shrunk_and_jittered(self, idx: np.ndarray, mean: np.ndarray, spread: np.ndarray) -> np.ndarray:
        """The particles `idx`, each regularised column shrunk toward `mean` and jittered by the kernel
        bandwidth times `spread` (heading around its mean, wrapped; speed clipped to [0, v_max])."""
        n = idx.shape[0]
        h = (4.0 / (n * (_JITTERED.size + 2))) ** (1.0 / (_JITTERED.size + 4))
        noise = self.rng.standard_normal((n, _JITTERED.size))
        out = np.empty((n, self.particles.shape[1]))
        shrink_and_jitter_kernel(self.particles, idx, _JITTERED, mean, spread, np.sqrt(1.0 - h * h), h, noise,
                                 self.model.vehicle.v_max, out)
        return out

    def _tempering(self, ll: np.ndarray, min_ess: float) -> float:
        """Largest beta in (0, 1] whose tempered weights keep ESS >= min_ess (bisection)."""
        base = self.log_weights

        def ess(beta: float) -> float:
            lw = base + beta * ll
            w = np.exp(lw - lw.max())
            return float(w.sum() ** 2 / np.sum(w * w))

        if ess(1.0) >= min_ess:
            return 1.0
        lo, hi = 0.0, 1.0
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            if ess(mid) >= min_ess:
                lo = mid
            else:
                hi = mid
        return lo

    def _reseed(self, obs: np.ndarray, count: int) -> int:
        if count <= 0:
            return 0
        n = self.particles.shape[0]
        rows = self.rng.choice(n, size=count, replace=False)
        donors = self.particles[self.rng.integers(0, n, size=count)]
        fresh = donors.copy()
        fresh[:, [NORTH, EAST, ALT, YAW]] = obs + self.rng.standard_normal((count, 4)) * self._obs_sigma
        fresh[:, YAW] = wrap_angle(fresh[:, YAW])
        # The speed is not observed: an observation no particle explains is often a speed the belief
        # never considered (a pilot who accelerated twice where the advice braked), so the re-seeded
        # particles try every speed and the next fix picks the one that moved as the aircraft did.
        fresh[:, SPEED] = self.rng.uniform(0.0, self.model.vehicle.v_max, count)
        self.particles[rows] = fresh
        return count

    # ----- queries -----------------------------------------------------------------------------
    @property
    def weights(self) -> np.ndarray:
        w = np.exp(self.log_weights - self.log_weights.max())
        return w / w.sum()

    def mean(self) -> np.ndarray:
        """Weighted mean state (heading as a circular mean)."""
        w = self.weights
        m = w @ self.particles
        m[YAW] = np.arctan2(w @ np.sin(self.particles[:, YAW]), w @ np.cos(self.particles[:, YAW]))
        return m

    def std(self) -> np.ndarray:
        w = self.weights
        d = self.particles - w @ self.particles
        d[:, YAW] = wrap_angle(self.particles[:, YAW] - self.mean()[YAW])
        return np.sqrt(w @ (d * d))

    def sample(self, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """n states drawn by weight (systematic: low variance), e.g. for ABT's root."""
        rng = self.rng if rng is None else rng
        return self.particles[systematic_resample(self.weights, rng, n)].copy()

    def set_ceiling(self, ceiling_m: float) -> None:
        """A cloud-ceiling report: the ceiling column is known, not estimated."""
        self.particles[:, CEILING] = ceiling_m
