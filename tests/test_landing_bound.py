"""The idealised landing bound of `sm2p bench landing-bound` (planners/heli/landing_bound.py)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planners.heli.landing_bound import LandingBoundConfig, StopNoise, ZoneGrid, landing_bound
from scenarios.world import load_world

REPO = Path(__file__).resolve().parents[1]


def victim_zone(scenario: str, k: int = 0):
    w = load_world(scenario)
    v = w.scenario.victims[k]
    return w, w.landing_zones.zone_for(*w.site_to_local(v.lat, v.lon))


@pytest.fixture(scope="module")
def small():
    return victim_zone("3")          # Victim #2's zone: one 50 m right triangle


def test_the_stop_noise_is_the_models_by_hand(small):
    """The 20 m/s hop (4 m/s^2 x 5 s) flown for 5 s with sigma 0.5 m/s^2 x 5 s of speed noise: 12.5 m
    along; 100 m with sigma 0.5 deg/s x 5 s of heading: 100 tan 2.5 deg = 4.37 m across; fixes 10 m."""
    w, _ = small
    noise = StopNoise.of_model(w.model)
    assert noise.along_m == pytest.approx(12.5)
    assert noise.cross_m == pytest.approx(100.0 * np.tan(np.radians(2.5)))
    assert noise.fix_m == pytest.approx(10.0)


def test_the_blurred_indicator_is_the_gaussian_probability_by_monte_carlo(small):
    """P(over the zone) read from the blurred grid against 40,000 Gaussian draws tested with shapely."""
    _, zone = small
    grid = ZoneGrid(zone, 0.25, 80.0)
    rng = np.random.default_rng(3)
    tn, te = zone.touchdown_ne
    for dn, de, sigma in ((0.0, 0.0, 5.0), (6.0, -4.0, 3.0), (15.0, 10.0, 8.0)):
        pts = rng.normal(0.0, sigma, (40000, 2)) + [tn + dn, te + de]
        direct = float(zone.contains(pts[:, 0], pts[:, 1]).mean())
        got = float(grid.probability(np.array([tn + dn]), np.array([te + de]), sigma)[0])
        assert got == pytest.approx(direct, abs=0.012)
    inside = grid.inside(np.array([tn, tn + 40.0]), np.array([te, te + 40.0]))
    assert inside.tolist() == [True, bool(zone.contains(tn + 40.0, te + 40.0))]


def test_a_large_zone_lands_at_the_first_fix_and_the_small_one_does_not():
    """Scenario 1's zone (inscribed radius 75 m): a 7 m belief anywhere within the stop's spread is
    sure of it at once. Scenario 3's triangle (14.6 m): a fraction of the stops is outside it, the rest
    need fixes, and a stricter p* never needs fewer."""
    w1, big = victim_zone("1")
    cfg = LandingBoundConfig(draws=400, headings=4, max_fixes=30)
    (r,) = landing_bound(w1.model, big, [0.99], cfg)
    assert r["median_fixes"] == 0 and r["landed_within"] == 1.0 and r["stop_inside"] == 1.0
    w3, tri = victim_zone("3")
    lax, strict = landing_bound(w3.model, tri, [0.9, 0.99], cfg)
    assert 0.5 < strict["stop_inside"] < 1.0
    assert strict["landed_within"] < 0.95 and strict["median_fixes"] >= lax["median_fixes"]
    assert strict["landed_within"] <= lax["landed_within"] + 0.05
    # The stop's inside fraction against shapely on fresh draws of the reported heading.
    noise, th = StopNoise.of_model(w3.model), np.radians(strict["heading_deg"])
    rng = np.random.default_rng(9)
    a, c = rng.normal(0, noise.along_m, 20000), rng.normal(0, noise.cross_m, 20000)
    tn, te = tri.touchdown_ne
    direct = tri.contains(tn + a * np.cos(th) - c * np.sin(th), te + a * np.sin(th) + c * np.cos(th)).mean()
    assert strict["stop_inside"] == pytest.approx(direct, abs=4 * np.sqrt(direct * (1 - direct) / 400) + 0.01)


def test_the_seed_decides_the_draws(small):
    w, zone = small
    cfg = LandingBoundConfig(draws=300, headings=2, max_fixes=20)
    one = landing_bound(w.model, zone, [0.97], cfg)
    assert landing_bound(w.model, zone, [0.97], cfg) == one
    other = landing_bound(w.model, zone, [0.97], LandingBoundConfig(draws=300, headings=2, max_fixes=20, seed=2))
    assert other != one


def test_the_bench_prints_one_line_per_p_star_and_refuses_bad_flags():
    cmd = [sys.executable, "-m", "companion.cli", "bench", "landing-bound", "--scenario", "1", "--draws", "50",
           "--p-star", "0.9", "--p-star", "0.99"]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = [json.loads(x) for x in done.stdout.splitlines()]
    assert [x["p_star"] for x in lines] == [0.9, 0.99] and all(x["victim"] == "Victim #1" for x in lines)
    for bad in (["--p-star", "1.5"], ["--victim", "3"]):
        out = subprocess.run(cmd[:7] + bad, cwd=REPO, capture_output=True, text=True, timeout=300)
        assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_the_readme_figures_of_scenario_3(small):
    """The README quotes the default bench on Victim #2's zone: p* 0.97 / 0.985 / 0.99 -> median 5 / 7 /
    8 fixes, 77.6 / 74.3 / 72.5 % within 22 fixes, 88.0 % of the stops inside; p* 0.9 / 0.95 -> 84.3 /
    80.4 % within 22 fixes, 1.2 / 0.65 % of the draws landed off the zone."""
    w, zone = small
    got = landing_bound(w.model, zone, [0.97, 0.985, 0.99])
    assert [r["median_fixes"] for r in got] == [5.0, 7.0, 8.0]
    assert [round(4000 * r["landed_within"]) for r in got] == [3104, 2970, 2901]     # of 4,000 draws
    assert round(100 * got[0]["stop_inside"]) == 88
    lax = landing_bound(w.model, zone, [0.9, 0.95])
    assert [round(4000 * r["landed_within"]) for r in lax] == [3373, 3215]
    assert [round(4000 * r["landings_on_a_miss"]) for r in lax] == [49, 26]
