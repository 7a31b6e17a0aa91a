"""The particle belief's life in the co-pilot: started at the first observation, restarted at one
(relocated, back on the map, a belief thread that failed), replaced by a new object (a hung worker
still holds the old one), put on the ground after a touch-down, resampled to a new particle count.

Every draw comes from the one belief generator, in the order the loop asks for them: a replay or a
second run with the same seed draws the same particles.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from planners.belief import SIRBelief
from scenarios.helicopter import ALT, EAST, FUEL, NORTH, SPEED, make_state


class BeliefLife:
    """The belief (None before the first observation of a flight) and the step whose fix it has taken.

    `world` gives the model the particles follow and the terrain they sit on; `rng` is the belief's
    generator; `config` (planners.belief's) and the cloud `ceiling` are passed in, as they change."""

    def __init__(self, world, rng: np.random.Generator) -> None:
        self.world = world
        self.rng = rng
        self.belief: SIRBelief | None = None
        self.fix_step: int | None = None       # the step whose observation the belief has taken

    def forget(self) -> None:
        """A new flight: no belief until its first observation."""
        self.belief, self.fix_step = None, None

    def _around(self, obs, speed: float, fuel_kg: float, ceiling: float, config) -> SIRBelief:
        state = make_state(*obs.vector, speed, fuel_kg, ceiling)
        return SIRBelief.around(self.world.model, state, config, self.rng)

    def start(self, obs, speed: float, fuel_kg: float, ceiling: float, config) -> None:
        self.belief = self._around(obs, speed, fuel_kg, ceiling, config)
        self.fix_step = obs.step

    def replace_at(self, obs, ceiling: float, config) -> SIRBelief:
        """A new belief object around the observation (the old one may still be written by a hung
        worker); the caller hands it to whoever held the old one."""
        self.belief = self._around(obs, obs.ground_speed_mps, float(self.belief.mean()[FUEL]), ceiling, config)
        self.fix_step = obs.step
        return self.belief

    def reset_at(self, obs, speed: float, ceiling: float, config) -> None:
        """The same belief object, its particles drawn afresh around the observation."""
        mean = self.belief.mean()
        fresh = self._around(obs, speed, float(mean[FUEL]), ceiling, config)
        self.belief.particles[:] = fresh.particles
        self.belief.log_weights[:] = 0.0
        self.fix_step = obs.step

    def take_fix(self, obs) -> None:
        self.belief.update(obs.vector)
        self.fix_step = obs.step

    def note_fix(self, step: int) -> None:
        """The agent's planner took this step's fix into the belief (MissionAgent.observe)."""
        self.fix_step = step

    def ground(self, obs) -> None:
        """On the ground where it touched down (a vertical landing): each particle keeps its position
        and heading, its altitude is the terrain under it and its speed 0, and the fix reweights them.
        Re-centring the belief on the fix instead left its altitude a fix's error (sigma 10 m) off the
        ground, and the take-off carried that into the air: in pilot-deviation flights the belief sat
        10-16 m above a climbing aircraft and the planner held 30 m above the terrain, where one descend
        flown by mistake hit it."""
        self.pin_to_ground()
        if self.fix_step != obs.step:
            self.take_fix(obs)
            self.pin_to_ground()   # resampling jitters and an outlier reseeds around the fix

    def pin_to_ground(self) -> None:
        p = self.belief.particles
        p[:, ALT] = self.world.terrain.surface(p[:, NORTH], p[:, EAST])
        p[:, SPEED] = 0.0

    def reconfigure(self, config) -> None:
        """A new deviation model and particle count (set from the ground station): the particles are
        resampled to the count at once."""
        self.belief.config = replace(self.belief.config, deviation_prob=config.deviation_prob,
                                     num_particles=config.num_particles)
        if self.belief.particles.shape[0] != config.num_particles:
            self.resample(config.num_particles)

    def resample(self, n: int) -> None:
        """The belief with n particles: drawn from the current ones by weight (then equally weighted)."""
        b = self.belief
        w = np.exp(b.log_weights - np.max(b.log_weights))
        w /= w.sum()
        idx = self.rng.choice(b.particles.shape[0], size=n, p=w)
        b.particles = np.ascontiguousarray(b.particles[idx])
        b.log_weights = np.zeros(n)
