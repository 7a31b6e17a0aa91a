"""95 % intervals: Wilson's score interval for a success rate, Student's t (or a percentile bootstrap)
for a mean."""
from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054      # the standard normal's 97.5 % quantile


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (lower, upper); (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def t_half_width(values, level: float = 0.95) -> float | None:
    """Half width of Student's t interval of the mean; None with fewer than two values."""
    xs = np.asarray(list(values), dtype=float)
    n = xs.size
    if n < 2:
        return None
    from scipy.stats import t

    return float(t.ppf(0.5 + level / 2, n - 1) * xs.std(ddof=1) / math.sqrt(n))


def bootstrap_half_width(values, level: float = 0.95, resamples: int = 10_000, seed: int = 0) -> float | None:
    """Half the width of the percentile bootstrap interval of the mean (seeded: the same every time)."""
    xs = np.asarray(list(values), dtype=float)
    n = xs.size
    if n < 2:
        return None
    rng = np.random.default_rng(seed)
    means = xs[rng.integers(0, n, size=(resamples, n))].mean(axis=1)
    lo, hi = np.quantile(means, [0.5 - level / 2, 0.5 + level / 2])
    return float((hi - lo) / 2)


def mean_ci(values, method: str = "t") -> tuple[float | None, float | None]:
    """(mean, half width of its 95 % interval)."""
    xs = [float(v) for v in values]
    if not xs:
        return None, None
    half = t_half_width(xs) if method == "t" else bootstrap_half_width(xs)
    return float(np.mean(xs)), half
