"""The SIR belief: tracking, outliers, resampling against filterpy, reproducibility."""
from __future__ import annotations

import numpy as np
import pytest

from planners.belief import BeliefConfig, SIRBelief, filterpy_resampler, seeded_global_random
from planners.pomdp.belief import systematic_indices, systematic_resample
from scenarios.helicopter import HelicopterModel, make_state

MODEL = HelicopterModel()


def simulate(seed: int, steps: int, config: BeliefConfig | None = None, jump_at: int | None = None,
             jump: tuple = (0.0, 0.0), glitch_at: int | None = None):
    rng = np.random.default_rng(seed)
    truth = make_state(0.0, 0.0, 500.0, 0.3, 40.0, 100.0, 800.0)[None, :]
    belief = SIRBelief.around(MODEL, truth[0], config or BeliefConfig(num_particles=3000),
                              rng=np.random.default_rng(seed + 100))
    errors, obs_errors, infos = [], [], []
    for t in range(steps):
        a = int(rng.integers(0, 6))
        truth = MODEL.step(truth, a, rng)
        if jump_at == t:
            truth[0, :2] += jump
        o = MODEL.observe(truth, rng)[0]
        if glitch_at == t:
            o = o.copy()
            o[:2] += jump
        belief.propagate(a)
        infos.append(belief.update(o))
        errors.append(belief.mean()[:3] - truth[0, :3])
        obs_errors.append(o[:3] - truth[0, :3])
    return np.array(errors), np.array(obs_errors), infos, belief


def test_tracks_a_trajectory_better_than_the_sensor():
    errors, obs_errors, _, _ = simulate(1, 80)
    e, o = errors[10:], obs_errors[10:]
    horizontal_rms = np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2) / 2.0)   # per axis
    assert horizontal_rms < 8.0                                             # sensor: 10 m per axis
    assert np.mean(np.hypot(e[:, 0], e[:, 1])) < 0.8 * np.mean(np.hypot(o[:, 0], o[:, 1]))
    assert np.mean(np.abs(e[:, 2])) < 5.0                                   # altitude: sensor 10 m


def test_outlier_does_not_collapse_the_belief_and_is_forgotten():
    errors, _, infos, _ = simulate(2, 40, glitch_at=20, jump=(400.0, 0.0))
    info = infos[20]
    assert info.outlier and 0.0 < info.tempering < 1.0 and info.reseeded > 0
    assert info.ess_before >= 0.49 * 3000  # tempered: one observation cannot take more than half
    assert np.hypot(*errors[20, :2]) < 200.0        # not dragged all the way to the glitch
    assert np.all(np.hypot(errors[26:, 0], errors[26:, 1]) < 30.0)  # and back on track soon after
    assert not any(i.outlier for i in infos[:20])


def test_a_real_jump_is_followed():
    errors, _, infos, belief = simulate(3, 40, jump_at=20, jump=(400.0, 0.0))
    assert infos[20].outlier
    assert np.all(np.hypot(errors[30:, 0], errors[30:, 1]) < 30.0)
    assert np.all(np.isfinite(belief.particles))


def test_systematic_resampling_matches_filterpy():
    from filterpy.monte_carlo import systematic_resample as filterpy_systematic

    w = np.random.default_rng(5).random(2000) ** 4
    w /= w.sum()
    with seeded_global_random(np.random.default_rng(6)):
        state = np.random.get_state()
        u = np.random.random()
        np.random.set_state(state)
        reference = filterpy_systematic(w)
    ours = systematic_indices(w, (u + np.arange(w.shape[0])) / w.shape[0])
    assert np.array_equal(ours, reference)


def test_filterpy_wrapper_is_reproducible_and_leaves_global_state_alone():
    w = np.random.default_rng(0).dirichlet(np.ones(500))
    before = np.random.get_state()[1].copy()
    for name in ("systematic", "stratified", "residual", "multinomial"):
        fn = filterpy_resampler(name)
        a, b = fn(w, np.random.default_rng(9)), fn(w, np.random.default_rng(9))
        assert np.array_equal(a, b) and a.shape == (500,)
    assert np.array_equal(np.random.get_state()[1], before)


def test_reproducible_with_seeds_and_propagation_matches_the_model():
    e1, _, _, b1 = simulate(4, 15)
    e2, _, _, b2 = simulate(4, 15)
    assert np.array_equal(b1.particles, b2.particles) and np.array_equal(e1, e2)
    s = np.repeat(make_state(0, 0, 300, 0.1, 30, 90, 800)[None, :], 100, axis=0)
    b = SIRBelief(MODEL, s, BeliefConfig(num_particles=100), rng=np.random.default_rng(0))
    b.propagate(4, np.random.default_rng(11))
    assert np.array_equal(b.particles, MODEL.step(s, 4, np.random.default_rng(11)))
    held = b.particles.copy()
    b.propagate(7)  # land: the state is held
    assert np.array_equal(b.particles, held)


def test_resamples_only_below_the_ess_threshold():
    s = np.repeat(make_state(0, 0, 300, 0.0, 0.0, 90, 800)[None, :], 1000, axis=0)
    s[:, :2] += np.random.default_rng(1).normal(0.0, 1.0, (1000, 2))  # tight: every particle explains o
    b = SIRBelief(MODEL, s, BeliefConfig(num_particles=1000, ess_fraction=0.5), rng=np.random.default_rng(2))
    info = b.update(np.array([0.0, 0.0, 300.0, 0.0]))
    assert not info.resampled and info.ess_before > 900
    assert b.weights.sum() == pytest.approx(1.0)
    info = b.update(np.array([25.0, 0.0, 300.0, 0.0]))
    assert info.ess_before == pytest.approx(1000, rel=0.2)


def test_config_errors():
    with pytest.raises(ValueError):
        BeliefConfig(resampler="bogus")
    with pytest.raises(ValueError):
        BeliefConfig(ess_fraction=0.0)
    idx = systematic_resample(np.array([0.0, 1.0, 0.0]), np.random.default_rng(0))
    assert idx.tolist() == [1, 1, 1]


def _deviating_pilot_errors(deviation_prob: float, seed: int = 5, steps: int = 60) -> np.ndarray:
    """The belief propagates the advised action; the pilot flies another one a fifth of the time."""
    rng = np.random.default_rng(seed)
    truth = make_state(0.0, 0.0, 500.0, 0.3, 40.0, 100.0, 800.0)[None, :]
    belief = SIRBelief.around(MODEL, truth[0], BeliefConfig(num_particles=3000, deviation_prob=deviation_prob),
                              rng=np.random.default_rng(seed + 100))
    errors = []
    for t in range(steps):
        advised = int(rng.integers(0, 6))
        flown = int(rng.integers(0, 6)) if rng.random() < 0.2 else advised
        truth = MODEL.step(truth, flown, rng)
        belief.propagate(advised)
        belief.update(MODEL.observe(truth, rng)[0])
        errors.append(belief.mean()[:3] - truth[0, :3])
    return np.array(errors)


def test_modelled_pilot_deviations_keep_the_belief_on_the_truth():
    blind = _deviating_pilot_errors(0.0)
    aware = _deviating_pilot_errors(0.15)
    err = lambda e: float(np.mean(np.abs(e[10:, 2])) + np.mean(np.hypot(e[10:, 0], e[10:, 1])))  # noqa: E731
    assert err(aware) < 0.7 * err(blind)
    assert np.max(np.abs(aware[10:, 2])) < 25.0


def test_deviation_prob_zero_is_the_plain_propagation():
    a = SIRBelief.around(MODEL, make_state(0, 0, 500, 0.3, 40, 100, 800), BeliefConfig(num_particles=500),
                         rng=np.random.default_rng(1))
    b = SIRBelief.around(MODEL, make_state(0, 0, 500, 0.3, 40, 100, 800),
                         BeliefConfig(num_particles=500, deviation_prob=0.0), rng=np.random.default_rng(1))
    a.propagate(2)
    b.propagate(2)
    assert np.array_equal(a.particles, b.particles)
    with pytest.raises(ValueError):
        BeliefConfig(deviation_prob=1.0)


def test_a_belief_needs_a_seeded_generator():
    """No draw from the OS's entropy in a product path: the caller's seed decides."""
    s = make_state(0, 0, 500, 0.3, 40, 100, 800)
    with pytest.raises(TypeError, match="seeded"):
        SIRBelief(MODEL, s[None, :], BeliefConfig(num_particles=10))
    with pytest.raises(TypeError, match="seeded"):
        SIRBelief.around(MODEL, s, BeliefConfig(num_particles=10))


def hover(regularize: bool, seed: int, steps: int = 15):
    """A helicopter at rest (decelerate at rest: no motion, no noise) observed every step. The exact
    posterior of its position is Gaussian: the belief starts from one fix with the sensor's sigma,
    so after k more fixes its mean is the mean of the k + 1 fixes (equal variances)."""
    rng = np.random.default_rng(seed)
    truth = make_state(0.0, 0.0, 500.0, 0.3, 0.0, 100.0, 800.0)[None, :]
    first = MODEL.observe(truth, rng)[0]
    start = truth[0].copy()
    start[:4] = first
    belief = SIRBelief.around(MODEL, start, BeliefConfig(num_particles=2000, regularize=regularize),
                              rng=np.random.default_rng(seed + 1))
    belief.particles[:, :4] -= belief.particles[:, :4].mean(axis=0) - first  # centred on the first fix
    fixes = [first]
    for _ in range(steps):
        belief.propagate(1)  # decelerate
        o = MODEL.observe(truth, rng)[0]
        fixes.append(o)
        belief.update(o)
    exact = np.mean(fixes, axis=0)[:2]
    return float(np.hypot(*(belief.mean()[:2] - exact))), len(np.unique(belief.particles[:, 0]))


def test_hovering_the_regularised_belief_follows_the_exact_posterior():
    """Over 8 seeds of 30 fixes at rest, the regularised belief's mean is within 1.5 m of the exact
    posterior's (whose own sigma is 10 / sqrt(31) = 1.8 m) and keeps 2,000 distinct particles;
    without the regularisation the resampled cloud collapses onto a few dozen positions or fewer
    and its mean strays more than twice as far on average (measured 1.25 m against 0.45 m)."""
    with_reg = [hover(True, s, 30) for s in range(8)]
    without = [hover(False, s, 30) for s in range(8)]
    assert max(err for err, _ in with_reg) < 1.5
    assert min(distinct for _, distinct in with_reg) == 2000
    assert max(distinct for _, distinct in without) < 100
    assert np.mean([err for err, _ in without]) > 2 * np.mean([err for err, _ in with_reg])


def test_regularised_resampling_keeps_the_clouds_mean_and_spread():
    """Liu & West's shrinkage keeps the weighted cloud's first two moments: the resampled particles'
    mean and spread per column match the weighted ones computed here (heading around +-pi
    included), within Monte Carlo error, and every particle is distinct again."""
    rng = np.random.default_rng(4)
    s = make_state(100.0, -50.0, 400.0, 3.1, 30.0, 100.0, 800.0)
    p = np.repeat(s[None, :], 4000, axis=0)
    p[:, [0, 1, 2, 4]] += rng.normal(0.0, [20.0, 10.0, 5.0, 3.0], (4000, 4))
    p[:, 3] = (p[:, 3] + rng.normal(0.0, 0.1, 4000) + np.pi) % (2 * np.pi) - np.pi  # straddles +-pi
    obs = MODEL.observe(s[None, :], rng)[0]
    ll = MODEL.log_likelihood(obs, p)
    w = np.exp(ll - ll.max())
    w /= w.sum()
    unwrapped = p.copy()
    unwrapped[:, 3] = np.where(unwrapped[:, 3] < 0, unwrapped[:, 3] + 2 * np.pi, unwrapped[:, 3])
    cols = [0, 1, 2, 3, 4]
    mean = w @ unwrapped[:, cols]
    std = np.sqrt(w @ (unwrapped[:, cols] - mean) ** 2)
    b = SIRBelief(MODEL, p, BeliefConfig(num_particles=4000, ess_fraction=1.0), rng=np.random.default_rng(5))
    assert b.update(obs).resampled
    after = b.particles.copy()
    after[:, 3] = np.where(after[:, 3] < 0, after[:, 3] + 2 * np.pi, after[:, 3])
    got_mean, got_std = after[:, cols].mean(axis=0), after[:, cols].std(axis=0)
    ess = 1.0 / np.sum(w * w)
    assert np.all(np.abs(got_mean - mean) < 4 * std / np.sqrt(ess))
    assert np.allclose(got_std, std, rtol=0.1)
    assert len(np.unique(b.particles[:, 0])) == 4000
    assert np.all(b.particles[:, 4] >= 0)


def test_the_jitter_kernel_is_numpys_regularisation_bit_for_bit():
    """Liu & West's shrink-and-jitter of the resampled particles, written as numpy over the columns
    (the formula the kernel replaced), against the compiled pass: equal to the last bit, headings
    near +-pi wrapped, speeds clipped at 0 and v_max, the other columns copied."""
    from planners.belief import _JITTERED, shrink_and_jitter_kernel
    from scenarios.helicopter import wrap_angle

    rng = np.random.default_rng(31)
    n, v_max = 3000, MODEL.vehicle.v_max
    particles = np.column_stack([rng.normal(0, 500, n), rng.normal(0, 500, n), rng.normal(600, 80, n),
                                 rng.uniform(-np.pi, np.pi, n), rng.uniform(-5.0, v_max + 5.0, n),
                                 rng.uniform(100, 800, n), rng.uniform(300, 2000, n)])
    particles[:20, 3] = np.pi - 1e-9
    idx = rng.integers(0, n, n)
    mean = np.array([3.0, -2.0, 610.0, 3.1, 30.0])
    spread = np.array([12.0, 9.0, 4.0, 0.4, 8.0])
    h = (4.0 / (n * 7)) ** (1.0 / 9)
    a = np.sqrt(1.0 - h * h)
    noise = rng.standard_normal((n, 5))
    expected = particles[idx]
    x = expected[:, _JITTERED]
    x[:, 3] = mean[3] + wrap_angle(x[:, 3] - mean[3])
    x = a * x + (1.0 - a) * mean + h * spread * noise
    x[:, 3] = wrap_angle(x[:, 3])
    x[:, 4] = np.clip(x[:, 4], 0.0, v_max)
    expected[:, _JITTERED] = x
    got = np.empty_like(expected)
    shrink_and_jitter_kernel(particles, idx, _JITTERED, mean, spread, a, h, noise, v_max, got)
    assert np.array_equal(got, expected)
    assert (got[:, 4] == 0.0).any() and (got[:, 4] == v_max).any()
    assert np.abs(got[:, 3]).max() <= np.pi and np.array_equal(got[:, 5:], particles[idx, 5:])


def test_a_speed_the_belief_never_considered_is_found_after_the_outlier():
    """The pilot accelerated twice from rest where the advice braked (the belief propagated the
    advice, so it holds 0 m/s while the truth flies 40 m/s). The next fixes are outliers. The
    re-seeded particles try every speed (it is not observed), and by the sixth fix after the two
    deviations the belief flies as the aircraft does. Re-seeds that copied the particles' speed, as
    before, kept about 0 m/s, and this test failed on that code."""
    for seed in (11, 12, 13):
        rng = np.random.default_rng(seed)
        truth = make_state(0.0, 0.0, 600.0, 0.3, 0.0, 100.0, 800.0)[None, :]
        belief = SIRBelief.around(MODEL, truth[0], BeliefConfig(num_particles=2000), rng=np.random.default_rng(seed))
        for flown, advised in ((0, 1), (0, 1), (2, 2), (2, 2), (2, 2), (2, 2), (2, 2), (2, 2)):
            truth = MODEL.step(truth, flown, rng)                 # 0 accelerate, 1 decelerate, 2 climb
            belief.propagate(advised)
            belief.update(MODEL.observe(truth, rng)[0])
        assert abs(belief.mean()[4] - truth[0, 4]) < 5.0 and truth[0, 4] > 30.0
        assert np.hypot(*(belief.mean()[:2] - truth[0, :2])) < 30.0
