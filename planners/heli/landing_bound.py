"""What a landing zone allows under the model's noise: an idealised landing, for `sm2p bench landing-bound`.

The idealisation gives the landing every advantage the planner does not have: the last hop is aimed
at the touchdown point along the best of `headings` directions; it stops with only the errors the model
cannot avoid -- along the track the speed noise of the 20 m/s hop flown for one step (sigma_accel * dt *
dt), across it the heading noise over that hop (hop * tan(sigma_turn * dt)); then the aircraft hovers
exactly (decelerate at rest: the speed stays 0) and takes a fix a step with the model's horizontal
sigma; the belief is the exact Gaussian posterior from a prior of `prior_sigma_m` at the stop, and the
land is made at the first fix where P(over the zone) >= p*. No correcting move is made: a stop from
which that never happens counts at `max_fixes`. The figures are therefore lower bounds on the steps of
any landing on the zone that stops with one hop, under the model's noise.

P(over the zone) of an isotropic Gaussian belief is the zone's indicator blurred by the belief's sigma
(scipy.ndimage.gaussian_filter on a grid), read at the posterior mean.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LandingBoundConfig:
    draws: int = 4000             # stops simulated per heading
    headings: int = 36            # aim directions tried over 180 degrees (the best is reported)
    max_fixes: int = 80
    within_fixes: int = 22        # report the fraction landed within this many fixes
    prior_sigma_m: float = 7.0    # the belief's sigma per axis when the aircraft stops (traces: 5-8 m)
    grid_m: float = 0.25
    half_width_m: float = 80.0    # the grid spans the touchdown point +- this
    seed: int = 1

    def __post_init__(self) -> None:
        if self.draws < 1 or self.headings < 1 or self.max_fixes < 1 or self.within_fixes < 0:
            raise ValueError("draws, headings and max_fixes must be >= 1, within_fixes >= 0")
        if not (self.prior_sigma_m > 0 and self.grid_m > 0 and self.half_width_m > 0):
            raise ValueError("prior_sigma_m, grid_m and half_width_m must be > 0")


@dataclass(frozen=True)
class StopNoise:
    along_m: float
    cross_m: float
    fix_m: float

    @classmethod
    def of_model(cls, model) -> "StopNoise":
        v, n = model.vehicle, model.noise
        hop = v.dt_s * v.accel * v.dt_s                     # 20 m/s flown for a step: the shortest hop
        return cls(along_m=n.accel * v.dt_s * v.dt_s, cross_m=hop * float(np.tan(np.radians(n.turn_deg) * v.dt_s)),
                   fix_m=n.obs_horizontal_m)


class ZoneGrid:
    """The zone's indicator on a grid about its touchdown point, and its Gaussian blurs."""

    def __init__(self, zone, grid_m: float, half_width_m: float) -> None:
        self.tn, self.te = zone.touchdown_ne
        self.res, self.half = grid_m, half_width_m
        g = np.arange(-half_width_m, half_width_m, grid_m)
        n, e = np.meshgrid(self.tn + g, self.te + g, indexing="ij")
        self.size = g.shape[0]
        self.indicator = zone.contains(n.ravel(), e.ravel()).reshape(n.shape).astype(np.float64)
        self._blurred: dict[float, np.ndarray] = {}

    def _cells(self, n: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.clip(np.round((n - self.tn + self.half) / self.res).astype(np.int64), 0, self.size - 1)
        j = np.clip(np.round((e - self.te + self.half) / self.res).astype(np.int64), 0, self.size - 1)
        return i, j

    def inside(self, n: np.ndarray, e: np.ndarray) -> np.ndarray:
        i, j = self._cells(n, e)
        return self.indicator[i, j] > 0.5

    def probability(self, n: np.ndarray, e: np.ndarray, sigma: float) -> np.ndarray:
        """P(over the zone) of an isotropic Gaussian of `sigma` per axis centred at (n, e)."""
        from scipy.ndimage import gaussian_filter

        img = self._blurred.get(sigma)
        if img is None:
            img = self._blurred[sigma] = gaussian_filter(self.indicator, sigma / self.res, mode="constant")
        i, j = self._cells(n, e)
        return img[i, j]


def fixes_to_land(grid: ZoneGrid, stops: np.ndarray, p_star: float, noise: StopNoise, config: LandingBoundConfig,
                  rng: np.random.Generator) -> np.ndarray:
    """Per stop (rows north, east), the first fix count k >= 0 at which the posterior is sure enough."""
    m = stops.shape[0]
    steps = np.full(m, config.max_fixes)
    done = np.zeros(m, dtype=bool)
    prior_err = rng.normal(0.0, config.prior_sigma_m, (m, 2))
    fix_err = rng.normal(0.0, noise.fix_m, (m, config.max_fixes, 2))
    cum = np.zeros((m, 2))
    p0, pf = 1.0 / config.prior_sigma_m ** 2, 1.0 / noise.fix_m ** 2
    for k in range(config.max_fixes + 1):
        if k:
            cum += fix_err[:, k - 1]
        precision = p0 + k * pf
        mean_err = (prior_err * p0 + cum * pf) / precision
        p = grid.probability(stops[:, 0] + mean_err[:, 0], stops[:, 1] + mean_err[:, 1], float(precision ** -0.5))
        hit = ~done & (p >= p_star)
        steps[hit] = k
        done |= hit
    return steps


def landing_bound(model, zone, p_stars, config: LandingBoundConfig = LandingBoundConfig()) -> list[dict]:
    """One record per p*: the best heading (most stops landed within `within_fixes`) and its figures."""
    noise = StopNoise.of_model(model)
    grid = ZoneGrid(zone, config.grid_m, config.half_width_m)
    out = []
    for p_star in p_stars:
        if not 0.0 < p_star < 1.0:
            raise ValueError(f"p* must be in (0, 1), got {p_star}")
        rng = np.random.default_rng(config.seed)
        best = None
        for heading in np.arange(config.headings) * (180.0 / config.headings):
            th = np.radians(heading)
            a = rng.normal(0.0, noise.along_m, config.draws)
            c = rng.normal(0.0, noise.cross_m, config.draws)
            stops = np.column_stack([grid.tn + a * np.cos(th) - c * np.sin(th), grid.te + a * np.sin(th) + c * np.cos(th)])
            fixes = fixes_to_land(grid, stops, p_star, noise, config, rng)
            within = float(np.mean(fixes <= config.within_fixes))
            if best is None or within > best["landed_within"]:
                inside = grid.inside(stops[:, 0], stops[:, 1])
                best = {"heading_deg": float(heading), "landed_within": within,
                        "median_fixes": float(np.median(fixes)), "p90_fixes": float(np.percentile(fixes, 90)),
                        "stop_inside": float(inside.mean()),
                        "landings_on_a_miss": float(np.mean((fixes < config.max_fixes) & ~inside))}
        out.append({"p_star": float(p_star), **best, "within_fixes": config.within_fixes,
                    "stop_sigma_along_m": noise.along_m, "stop_sigma_cross_m": round(noise.cross_m, 3),
                    "fix_sigma_m": noise.fix_m, "prior_sigma_m": config.prior_sigma_m, "draws": config.draws,
                    "headings": config.headings, "seed": config.seed})
    return out
