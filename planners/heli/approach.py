"""How long a landing approach took: what `approach_steps` in every run's report counts."""
from __future__ import annotations

import numpy as np


class ApproachClock:
    """Steps of a landing approach: from the first step within `radius_m` (horizontally) of the target
    zone's touchdown point, with a pick-up pending, to the touchdown (the first landing's)."""

    def __init__(self, world, radius_m: float = 500.0) -> None:
        self.world, self.radius_m = world, radius_m
        self.started: int | None = None
        self.steps: int | None = None

    def observe(self, t: int, truth: np.ndarray, mission_action) -> None:
        if self.started is not None or self.steps is not None or mission_action.zone_id < 0:
            return
        zone = self.world.landing_zones.zones[mission_action.zone_id]
        tn, te = zone.touchdown_ne
        if np.hypot(truth[0] - tn, truth[1] - te) <= self.radius_m:
            self.started = t

    def touchdown(self, t: int) -> None:
        if self.steps is None and self.started is not None:
            self.steps = t - self.started
