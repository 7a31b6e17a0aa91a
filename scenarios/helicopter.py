"""The helicopter model of the paper's eq. 2 and eq. 3, vectorised over particles.

One implementation serves the SITL (the truth, with N = 1) and the planners (belief particles,
rollouts). States are float64 arrays [N, STATE_DIM] with the columns below; heading is radians from
north, clockwise (MAVLink yaw), wrapped to [-pi, pi). The observation is expressed in the local frame
(north, east, altitude, heading); the SITL converts it to lat/lon for MAVLink, and converting it back
is exact to well under the 10 m noise.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numba import njit

from scenarios.jit import FASTMATH

NORTH, EAST, ALT, YAW, SPEED, FUEL, CEILING = range(7)
STATE_DIM = 7
OBS_DIM = 4  # north, east, altitude, heading


class Action(IntEnum):
    ACCELERATE = 0
    DECELERATE = 1
    CLIMB = 2
    DESCEND = 3
    TURN_LEFT = 4
    TURN_RIGHT = 5
    HOLD = 6   # all rates zero: the empty slot of the paper's action list (see README for whether it is used)
    LAND = 7   # only in the landing POMDP; a vertical touch-down, the dynamics hold the state

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", "-")


NAVIGATION_ACTIONS = tuple(a for a in Action if a not in (Action.HOLD, Action.LAND))


@dataclass(frozen=True)
class VehicleParams:
    """Eq. 2 constants (SPEC section 3); all configurable per scenario."""

    dt_s: float = 5.0
    v_max: float = 60.0            # m/s
    accel: float = 4.0             # m/s^2, accelerate / decelerate
    climb_rate: float = 6.0        # m/s, climb / descend
    turn_rate_deg: float = 4.0     # deg/s, turn right (+) / left (-)
    fuel_per_step_kg: float = 1.0 / 3.0
    radius_m: float = 10.0         # collision sphere

    def rates(self) -> np.ndarray:
        """[len(Action), 3] table of (alpha, delta_h, delta_theta [rad/s]) per action."""
        t = np.zeros((len(Action), 3))
        t[Action.ACCELERATE, 0] = self.accel
        t[Action.DECELERATE, 0] = -self.accel
        t[Action.CLIMB, 1] = self.climb_rate
        t[Action.DESCEND, 1] = -self.climb_rate
        t[Action.TURN_LEFT, 2] = -np.radians(self.turn_rate_deg)
        t[Action.TURN_RIGHT, 2] = np.radians(self.turn_rate_deg)
        return t


@dataclass(frozen=True)
class NoiseParams:
    """Control noise (eq. 2) and sensor noise (eq. 3) standard deviations."""

    accel: float = 0.5             # sigma(e_nu), m/s^2
    climb: float = 0.5             # sigma(e_h), m/s
    turn_deg: float = 0.5          # sigma(e_theta), deg/s
    obs_horizontal_m: float = 10.0
    obs_vertical_m: float = 10.0
    obs_heading_deg: float = 2.0

    def control_sigmas(self) -> np.ndarray:
        return np.array([self.accel, self.climb, np.radians(self.turn_deg)])

    def observation_sigmas(self) -> np.ndarray:
        return np.array([self.obs_horizontal_m, self.obs_horizontal_m, self.obs_vertical_m,
                         np.radians(self.obs_heading_deg)])


@dataclass(frozen=True)
class HelicopterModel:
    vehicle: VehicleParams = VehicleParams()
    noise: NoiseParams = NoiseParams()

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rates", self.vehicle.rates())
        object.__setattr__(self, "_ctrl_sigma", self.noise.control_sigmas())
        object.__setattr__(self, "_obs_sigma", self.noise.observation_sigmas())

    def step(self, states: np.ndarray, actions, rng: np.random.Generator, out: np.ndarray | None = None) -> np.ndarray:
        """Eq. 2 with control noise: one 5 s step of every particle. `actions` is an int or int array [N]."""
        n = states.shape[0]
        acts = np.broadcast_to(np.asarray(actions, dtype=np.int64), (n,))
        if out is None:
            out = np.empty_like(states)
        v = self.vehicle
        # The noise is drawn inside the compiled kernel from the caller's Generator: half the cost of
        # drawing an [N, 3] array first, and still reproducible from the seed.
        _noisy_step_kernel(states, acts, self._rates, rng, self._ctrl_sigma, v.dt_s, v.v_max, v.fuel_per_step_kg, out)
        return out

    def step_deterministic(self, states: np.ndarray, actions, out: np.ndarray | None = None) -> np.ndarray:
        """Eq. 2 with the noise set to zero (the rollouts' 'assume deterministic effects')."""
        n = states.shape[0]
        acts = np.broadcast_to(np.asarray(actions, dtype=np.int64), (n,))
        if out is None:
            out = np.empty_like(states)
        v = self.vehicle
        _deterministic_step_kernel(states, acts, self._rates, v.dt_s, v.v_max, v.fuel_per_step_kg, out)
        return out

    def observe(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Eq. 3: [north, east, altitude, heading] + Gaussian noise, heading wrapped."""
        o = states[:, [NORTH, EAST, ALT, YAW]] + rng.standard_normal((states.shape[0], OBS_DIM)) * self._obs_sigma
        o[:, 3] = wrap_angle(o[:, 3])
        return o

    def log_likelihood(self, observation: np.ndarray, states: np.ndarray) -> np.ndarray:
        """log p(o | s) per particle (up to a constant), the heading residual wrapped."""
        return _log_likelihood_kernel(np.ascontiguousarray(observation, dtype=np.float64), states, self._obs_sigma)


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@njit(cache=True, fastmath=FASTMATH, inline="always")
def eq2_step(src, dst, k, alpha, dh, dth, dt, v_max, fuel_burn):
    """Eq. 2 for row k: position moves with the speed and heading held over the step."""
    yaw = src[k, 3]
    v = src[k, 4]
    dst[k, 0] = src[k, 0] + dt * v * np.cos(yaw)
    dst[k, 1] = src[k, 1] + dt * v * np.sin(yaw)
    dst[k, 2] = src[k, 2] + dt * dh
    y = yaw + dt * dth + np.pi
    dst[k, 3] = y - 2.0 * np.pi * np.floor(y / (2.0 * np.pi)) - np.pi
    dst[k, 4] = min(max(v + dt * alpha, 0.0), v_max)
    dst[k, 5] = src[k, 5] - fuel_burn
    dst[k, 6] = src[k, 6]


@njit(cache=True, fastmath=FASTMATH, inline="always")
def noisy_eq2_step(src, dst, k, a, rates, sigma, rng, dt, v_max, fuel_burn):
    """Eq. 2 for row k under action a with the control noise: one normal draw each for the
    acceleration, climb and turn rates, in that order. The one noise routine of the SITL, the belief
    and the rollouts, so that a seed means the same draws everywhere."""
    alpha = rates[a, 0] + sigma[0] * rng.standard_normal()
    dh = rates[a, 1] + sigma[1] * rng.standard_normal()
    dth = rates[a, 2] + sigma[2] * rng.standard_normal()
    eq2_step(src, dst, k, alpha, dh, dth, dt, v_max, fuel_burn)


@njit(cache=True, fastmath=FASTMATH)
def _noisy_step_kernel(states, actions, rates, rng, sigma, dt, v_max, fuel_burn, out):
    for k in range(states.shape[0]):
        noisy_eq2_step(states, out, k, actions[k], rates, sigma, rng, dt, v_max, fuel_burn)


@njit(cache=True, fastmath=FASTMATH)
def _deterministic_step_kernel(states, actions, rates, dt, v_max, fuel_burn, out):
    for k in range(states.shape[0]):
        a = actions[k]
        eq2_step(states, out, k, rates[a, 0], rates[a, 1], rates[a, 2], dt, v_max, fuel_burn)


@njit(cache=True, fastmath=FASTMATH)
def _log_likelihood_kernel(obs, states, sigma):
    out = np.empty(states.shape[0])
    two_pi = 2.0 * np.pi
    for k in range(states.shape[0]):
        dn = (obs[0] - states[k, 0]) / sigma[0]
        de = (obs[1] - states[k, 1]) / sigma[1]
        dh = (obs[2] - states[k, 2]) / sigma[2]
        d = obs[3] - states[k, 3] + np.pi
        d = d - two_pi * np.floor(d / two_pi) - np.pi
        dy = d / sigma[3]
        out[k] = -0.5 * (dn * dn + de * de + dh * dh + dy * dy)
    return out


def make_state(north: float, east: float, alt: float, yaw_rad: float, speed: float, fuel_kg: float,
               ceiling_m: float) -> np.ndarray:
    s = np.empty(STATE_DIM)
    s[[NORTH, EAST, ALT, YAW, SPEED, FUEL, CEILING]] = [north, east, alt, wrap_angle(yaw_rad), speed, fuel_kg, ceiling_m]
    return s
