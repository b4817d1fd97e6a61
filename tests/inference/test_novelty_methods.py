"""Corrected novelty tests and the Bayesian novelty hypothesis T_{n+1}: formulas, error rates, calibration."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from btlt_ppl import NormalGamma, RewardStats
from btlt_ppl.inference import (
    Localizer,
    across_library_prior,
    btlt_log_likelihood,
    log_gamma_half_ratio,
    novel_log_likelihood,
    novel_task_prior,
    novelty_posterior,
    novelty_test,
    subjective_prior,
)
from btlt_ppl.inference.likelihoods import btlt_term, library_tables, novel_term

# Sums of a few dozen float64 terms, each exact to a few ulps.
RTOL = 1e-10

NUM_TASKS, SHAPE = 4, (5, 4)


def make_library(seed=0, tau=1e4):
    rng = np.random.default_rng(seed)
    full = (NUM_TASKS, *SHAPE)
    return NormalGamma(
        theta=jnp.asarray(rng.normal(0, 2, full)),
        tau=jnp.full(full, tau),
        alpha=jnp.asarray(rng.uniform(30, 300, full)),
        beta=jnp.asarray(rng.uniform(10, 300, full)),
    )


LIBRARY = make_library()


def some_target(seed=1, max_count=12):
    rng = np.random.default_rng(seed)
    count = rng.integers(0, max_count + 1, SHAPE).astype(float)
    return RewardStats(
        jnp.asarray(count),
        jnp.asarray(np.where(count > 0, rng.normal(0, 2, SHAPE), 0.0)),
        jnp.asarray(count * rng.uniform(0.5, 2, SHAPE)),
    )


def task(i):
    return NormalGamma(*(x[i] for x in LIBRARY))


def holm_reference(p, tested, level):
    """Holm (1979) by the textbook loop."""
    order = [i for i in np.argsort(p, kind="stable") if tested[i]]
    m = len(order)
    rejected = np.zeros(p.size, bool)
    for j, i in enumerate(order):
        if p[i] > level / (m - j):
            break
        rejected[i] = True
    return rejected


@pytest.mark.parametrize("confidence, min_samples", [(0.95, 7), (0.8, 3), (0.99, 1)])
def test_corrected_tests_match_scipy_and_holm_reference(confidence, min_samples):
    stats_ = some_target()
    prior = subjective_prior(0.0, 1.0, 2.0, 1.0, shape=SHAPE)
    results = {
        c: novelty_test(task(1), stats_, confidence, min_samples, correction=c, target_prior=prior)
        for c in ("none", "bonferroni", "holm")
    }
    m = int(np.sum(np.asarray(stats_.count) >= min_samples))
    level = 1 - confidence
    z = np.asarray(results["none"].z)
    np.testing.assert_allclose(
        results["none"].p_value, np.where(z != 0, 2 * stats.norm.sf(abs(z)), 1.0), rtol=RTOL, atol=1e-15
    )
    np.testing.assert_allclose(results["bonferroni"].critical_value, stats.norm.isf(level / (2 * m)), rtol=RTOL)
    theta, tau, alpha, beta = (np.asarray(x) for x in task(1))
    count, mean, m2 = (np.asarray(x) for x in stats_)
    # The target's posterior under the prior (0, 1, 2, 1), written out: alpha_k and beta_k.
    alpha_k = 2.0 + count / 2
    beta_k = 1.0 + m2 / 2 + count * mean**2 / (2 * (1 + count))
    # t_{2 alpha_k} of the difference, scale^2 = beta_k/(alpha_k n) + Var[M_g].
    scale = np.sqrt(beta_k / (alpha_k * np.maximum(count, 1)) + beta / (tau * (alpha - 1)))
    p_t = 2 * stats.t.sf(np.abs(mean - theta) / scale, 2 * alpha_k)
    tested_grid = count >= min_samples
    np.testing.assert_allclose(results["holm"].p_value, np.where(tested_grid, p_t, 1.0), rtol=1e-8, atol=1e-15)
    tested = np.asarray(results["holm"].tested).ravel()
    holm = holm_reference(np.asarray(results["holm"].p_value).ravel(), tested, level)
    np.testing.assert_array_equal(np.asarray(results["holm"].rejected).ravel(), holm)
    bonf = np.asarray(results["bonferroni"].rejected).ravel()
    np.testing.assert_array_equal(bonf, tested & (np.asarray(results["holm"].p_value).ravel() <= level / m))
    # Holm rejects every pair Bonferroni rejects, and the global decisions agree.
    assert (holm >= bonf).all()
    assert bool(results["holm"].is_novel) == bool(results["bonferroni"].is_novel)
    assert int(np.sum(results["none"].rejected)) >= int(np.sum(bonf))


def test_holm_rejects_more_pairs_than_bonferroni_when_several_pairs_differ():
    shape = (10,)
    lib_task = NormalGamma(jnp.zeros(shape), jnp.full(shape, 1e4), jnp.full(shape, 500.0), jnp.full(shape, 500.0))
    count = jnp.full(shape, 1e4)
    # A vanishing target prior: alpha_k = n/2 = 5000, beta_k = m2/2 = n/2, so
    # the difference's scale is sqrt(beta_k/(alpha_k n) + Var[M_g]) = sqrt(1/n + 500/(1e4 * 499)).
    prior = subjective_prior(0.0, 1e-3, 1e-3, 1e-3, shape=shape)
    sd = jnp.sqrt(1 / count + 500.0 / (1e4 * 499.0))
    # t of 2.75, 2.79 and 3.56 at 1e4 degrees of freedom: Bonferroni's 10-pair
    # level needs |t| > 2.81, Holm's second and third steps only 2.77 and 2.73.
    means = sd * jnp.zeros(shape).at[:3].set(jnp.array([2.75, 2.79, 3.56]))
    target = RewardStats(count, means, count)
    bonf = novelty_test(lib_task, target, 0.95, 7, "bonferroni", target_prior=prior)
    holm = novelty_test(lib_task, target, 0.95, 7, "holm", target_prior=prior)
    assert int(bonf.rejected.sum()) == 1 and int(holm.rejected.sum()) == 3


def simulate_null_targets(key, lib_task, count, num_reps):
    """Target statistics of normal rewards from library task ``lib_task``'s own means and variances."""
    key_mean, key_m2 = jax.random.split(key)
    sd = jnp.sqrt(lib_task.beta / (lib_task.alpha - 1))
    shape = (num_reps, *count.shape)
    mean = lib_task.theta + sd * jax.random.normal(key_mean, shape) / jnp.sqrt(count)
    m2 = sd**2 * jax.random.chisquare(key_m2, count - 1, shape)
    return RewardStats(jnp.broadcast_to(count, shape), mean, m2)


def test_type_one_error_of_the_corrected_tests_is_at_most_nominal():
    lib_task = task(2)
    count = jnp.full(SHAPE, 60.0)
    num_reps = 4000
    null = simulate_null_targets(jax.random.key(3), lib_task, count, num_reps)
    # A vanishing prior (tau, alpha, beta -> 0): the target's variance estimate
    # is its own m2/(n - 2) and the corrected tests' t has n = 60 degrees of
    # freedom, within a few per cent of the classical t of n - 1.
    prior = subjective_prior(0.0, 1e-6, 1e-3, 1e-6, shape=SHAPE)

    def reject(stats_, correction):
        return novelty_test(lib_task, stats_, 0.95, 7, correction, target_prior=prior).is_novel

    rates = {
        c: float(jnp.mean(jax.vmap(lambda s: reject(s, c))(null))) for c in ("none", "bonferroni", "holm")
    }
    # One-sided binomial 99.9 % upper bound of a true 5 % rate over num_reps replications.
    bound = stats.binom.ppf(0.999, num_reps, 0.05) / num_reps
    assert rates["bonferroni"] <= bound and rates["holm"] <= bound
    # Negative control: uncorrected, 20 pairs at 5 % each reject far more often (1 - 0.95^20 = 0.64).
    assert rates["none"] > 0.5


def test_novel_log_likelihood_matches_the_scipy_prior_predictive_of_the_sample_mean():
    stats_ = some_target()
    prior = novel_task_prior(LIBRARY)
    got = novel_log_likelihood(prior, stats_, 2)
    theta0, tau0, alpha0, beta0 = (np.asarray(x) for x in prior)
    count = np.asarray(stats_.count)
    used = count >= 2
    n = np.where(used, count, 1)
    want = stats.t.logpdf(
        np.asarray(stats_.mean), 2 * alpha0, theta0, np.sqrt(beta0 / alpha0 * (1 / tau0 + 1 / n))
    )
    np.testing.assert_allclose(got, want[used].sum(), rtol=RTOL, atol=1e-9)


#: Counts whose reciprocal float32 cannot hold (no powers of two), 10,000 keys each.
BIAS_COUNTS, BIAS_KEYS = (3, 5, 6, 7, 9, 10, 11, 12), 10_000


def float32_log_odds_errors(novel_fn, seed=0):
    """``[counts, keys]``: the float32 log-odds of the new task against a library task, less scipy's at the same float32 inputs.

    The log-odds is ``novel_fn``'s float32 term less :func:`btlt_term`'s: what
    the novelty posterior reads per key (every library task's BTLT term sits
    against the one new-task term).
    """
    rng = np.random.default_rng(seed)
    size = len(BIAS_COUNTS) * BIAS_KEYS

    def float32(*fields):
        return NormalGamma(*(jnp.asarray(x, jnp.float32) for x in fields))

    # Per-key priors like the across-library fits of benchmarks/bench_drift.py's
    # close library, and a library task like its tasks (benchmarks/common.py)
    # but near the data (means N(0, 0.1)): the tasks a posterior turns on, and
    # whose terms are small enough (float32 noise 3.5e-7 a key) for a bias of
    # 1e-8 to show over 80,000 keys.
    prior = float32(rng.normal(0, 0.5, size), rng.uniform(200, 500, size),
                    rng.uniform(30, 140, size), rng.uniform(50, 170, size))
    task = float32(rng.normal(0, 0.1, size), rng.uniform(50, 500, size),
                   rng.uniform(25, 250, size), rng.uniform(10, 200, size))
    count = jnp.asarray(np.repeat(BIAS_COUNTS, BIAS_KEYS), jnp.float32)
    mean = jnp.asarray(rng.normal(0, 1, size) / np.sqrt(count), jnp.float32)

    @jax.jit
    def log_odds(prior, task, mean, count):
        return novel_fn(prior, mean, count) - btlt_term(library_tables(task), mean, count, 1)

    got = np.asarray(log_odds(prior, task, mean, count), np.float64)
    (theta0, tau0, alpha0, beta0), (theta, _, alpha, beta) = (
        [np.asarray(x, np.float64) for x in ng] for ng in (prior, task)
    )
    n, x = np.asarray(count, np.float64), np.asarray(mean, np.float64)
    want = (
        stats.t.logpdf(x, 2 * alpha0, theta0, np.sqrt(beta0 / alpha0 * (1 / tau0 + 1 / n)))
        - stats.t.logpdf(x, 2 * alpha, theta, np.sqrt(beta / (alpha * n)))
    )
    return (got - want).reshape(len(BIAS_COUNTS), BIAS_KEYS)


def equal_mean_p_value(errors):
    """One-way ANOVA p-value that every count's mean float32 error is the same."""
    return stats.f_oneway(*errors).pvalue


#: The mean per-key error of the log-odds that the check allows: 1e-8 nats a
#: key adds up to issue 19's 1e-2 nats at 10^6 keys.
MEAN_ERROR_BOUND = 1e-8


def unbiased(errors):
    """Whether float32's per-key log-odds errors show no bias, at a declared false-alarm rate of 1e-3 each.

    Every count's mean error is the same (one-way ANOVA, p > 1e-3), and the
    99.9 % confidence interval of the mean over all keys (Student's t) lies
    within :data:`MEAN_ERROR_BOUND`. What is left of float32's rounding is
    not tested as zero: XLA's CPU ``log`` is itself biased by 0.03-0.04 ulp
    (about 3e-9 relative) and ``log1p`` by up to 0.03 ulp, and the two terms'
    kernels take different arguments.
    """
    flat = np.ravel(errors)
    half_width = stats.t.ppf(1 - 5e-4, flat.size - 1) * flat.std(ddof=1) / np.sqrt(flat.size)
    return equal_mean_p_value(errors) > 1e-3 and abs(flat.mean()) + half_width < MEAN_ERROR_BOUND


def test_float32_novelty_log_odds_are_not_biased_by_the_count_or_a_constant():
    # The localizer's log_lik_novel adds one term per key and the novelty
    # posterior sets it against BTLT's sums: an error that is the same at
    # every key with the same count, or at every key, adds up over the keys
    # instead of cancelling. Measured: ANOVA p = 0.48, mean -4.9e-10 with a
    # 99.9 % half-width of 4.1e-9, against the bound 1e-8 (seeds 1 and 2:
    # p = 0.05 and 0.35, mean plus half-width at most 7e-9).
    assert unbiased(float32_log_odds_errors(lambda prior, mean, count: novel_term(prior, mean, count, 1)))


def one_log_form(nu_scale2):
    """A planted new-task term, ``-1/2 log(pi nu s^2)`` in one logarithm, with ``nu s^2 = nu_scale2(beta0, tau0, n)``."""

    def term(prior, mean, count):
        theta0, tau0, alpha0, beta0 = prior
        scale2 = nu_scale2(beta0, tau0, count)
        return (
            log_gamma_half_ratio(alpha0)
            - 0.5 * jnp.log(jnp.pi * scale2)
            - (alpha0 + 0.5) * jnp.log1p((mean - theta0) ** 2 / scale2)
        )

    return term


def test_the_count_bias_check_catches_the_rounded_reciprocal_of_the_count():
    # Planted: nu s^2 = 2 beta0 (1/tau0 + 1/n), whose float32 1/n is rounded
    # the same way at every key with that count (the form before stop 35).
    errors = float32_log_odds_errors(one_log_form(lambda beta0, tau0, n: 2 * beta0 * (1 / tau0 + 1 / n)))
    assert not unbiased(errors)
    # Far below the check's 1e-3, so the check does not fail it by chance:
    # measured p = 2e-17 (seeds 1 and 2: 2e-19 and 8e-11).
    assert equal_mean_p_value(errors) < 1e-10


def test_the_bias_check_catches_a_new_task_term_that_rounds_pi_and_log_n_its_own_way():
    # Planted: -1/2 log(pi nu s^2) in one logarithm (the form of stop 35), whose
    # float32 pi and log n are rounded apart from BTLT's 2 pi and 1/2 log n.
    errors = float32_log_odds_errors(one_log_form(lambda beta0, tau0, n: 2 * beta0 / n * (1 + n / tau0)))
    assert not unbiased(errors)
    # Beyond both of the check's margins, so it does not fail by chance:
    # measured p = 7e-14 and a mean of -1.6e-8 (seeds 1 and 2: p = 1e-7 and
    # 4e-8, means -1.6e-8 and -1.8e-8, each 99.9 % half-width 4e-9).
    assert equal_mean_p_value(errors) < 1e-6 and np.mean(errors) < -MEAN_ERROR_BOUND


def test_novel_task_prior_is_never_more_certain_than_the_library():
    prior = novel_task_prior(LIBRARY)
    assert (np.asarray(prior.alpha) >= 2).all()
    assert (np.asarray(prior.alpha) <= np.asarray(LIBRARY.alpha).min(axis=0) + 1e-9).all()
    # Tasks that agree on a pair's variance give the largest shape there.
    same = LIBRARY._replace(alpha=jnp.full_like(LIBRARY.alpha, 100.0), beta=jnp.full_like(LIBRARY.beta, 50.0))
    np.testing.assert_allclose(novel_task_prior(same).alpha, 100.0)


def test_anytime_novelty_posterior_equals_the_batch_function():
    prior = across_library_prior(LIBRARY)
    localizer = Localizer.build(LIBRARY, prior, min_samples=2, prior_novel=0.2)
    rng = np.random.default_rng(4)
    pairs, rewards = rng.integers(0, 20, 200), rng.normal(0, 3, 200)

    def body(state, x):
        return localizer.update(state, *x), None

    state, _ = jax.lax.scan(body, localizer.init(), (jnp.asarray(pairs), jnp.asarray(rewards)))
    np.testing.assert_allclose(
        state.log_lik_novel, localizer.recompute(state).log_lik_novel, rtol=1e-9, atol=1e-9
    )
    stats_ = RewardStats(*(x.reshape(SHAPE) for x in state.stats))
    want = novelty_posterior(LIBRARY, novel_task_prior(LIBRARY), stats_, prior_novel=0.2, min_samples=2)
    np.testing.assert_allclose(localizer.novelty_posterior(state), want, rtol=1e-9, atol=1e-15)
    assert abs(float(jnp.sum(want)) - 1) < 1e-12
    np.testing.assert_allclose(
        jnp.log(want[:-1] / want[:-1].sum()),
        jax.nn.log_softmax(btlt_log_likelihood(LIBRARY, stats_, 2)),
        rtol=1e-9,
        atol=1e-9,
    )


def test_on_demand_novelty_equals_the_running_flag_without_correction_and_is_exact_with_it():
    prior = across_library_prior(LIBRARY)
    plain = Localizer.build(LIBRARY, prior, novelty_min_samples=3)
    rng = np.random.default_rng(8)
    pairs, rewards = jnp.asarray(rng.integers(0, 20, 150)), jnp.asarray(rng.normal(0, 4, 150))
    state = jax.lax.scan(lambda st, x: (plain.update(st, *x), None), plain.init(), (pairs, rewards))[0]
    assert bool(plain.novelty(state, "none").is_novel) == bool(plain.is_novel(state))
    stats_ = RewardStats(*(x.reshape(SHAPE) for x in state.stats))
    g = int(plain.best_task(state))
    want = novelty_test(task(g), stats_, 0.95, 3, "holm", target_prior=prior)
    np.testing.assert_array_equal(np.asarray(plain.novelty(state).rejected).reshape(SHAPE), want.rejected)
    # The anytime Bonferroni counts at the fixed m = P = 20 pairs, and with
    # m given equal to the pairs tested so far it is the exact test.
    bonf = Localizer.build(LIBRARY, prior, correction="bonferroni")
    np.testing.assert_allclose(bonf.pair_level, 0.05 / 20, rtol=RTOL)
    m = int(np.sum(np.asarray(state.stats.count) >= 7))
    exact = Localizer.build(LIBRARY, prior, correction="bonferroni", num_comparisons=m)
    assert int(exact.recompute(state).num_exceed[g]) == int(exact.novelty(state, "bonferroni").rejected.sum())


def novelty_model_targets(num_reps=20_000):
    """``(truth is novel, per-pair means, counts)`` drawn from the novelty posterior's own model.

    T from its uniform prior over n + 1 hypotheses; sample means from BTLT's law
    of a library task's mean (scale^2 = beta/(alpha n)) or, for T_{n+1}, the
    prior predictive (scale^2 = beta/alpha (1/tau + 1/n)): exactly the model's
    likelihoods. One reward at two pairs only: little evidence, so that
    P(novel) spreads over (0, 1).
    """
    count = jnp.zeros(SHAPE).at[0, :2].set(1.0)
    novel_prior = novel_task_prior(LIBRARY)
    key_task, key_t = jax.random.split(jax.random.key(11))
    truth = jax.random.randint(key_task, (num_reps,), 0, NUM_TASKS + 1)
    stacked = NormalGamma(*(jnp.concatenate([x, y[None]]) for x, y in zip(LIBRARY, novel_prior)))
    chosen = NormalGamma(*(x[truth] for x in stacked))
    is_novel = (truth == NUM_TASKS)[:, None, None]
    scale2 = chosen.beta / chosen.alpha * (jnp.where(is_novel, 1 / chosen.tau, 0.0) + 1 / jnp.maximum(count, 1))
    mean = chosen.theta + jnp.sqrt(scale2) * jax.random.t(key_t, 2 * chosen.alpha, chosen.theta.shape)
    return np.asarray(truth == NUM_TASKS), mean, count


def prob_novel(mean, count):
    novel_prior = novel_task_prior(LIBRARY)
    return np.asarray(
        jax.vmap(lambda m: novelty_posterior(LIBRARY, novel_prior, RewardStats(count, m, jnp.zeros_like(m)))[-1])(mean)
    )


def reliability_misses(p, hit, min_size=200):
    """Per populated probability bin: is the novel frequency outside 4 binomial SEs of the mean prediction?

    A two-sided false alarm of 6e-5 per bin for a calibrated predictor.
    """
    bins = np.digitize(p, [0.1, 0.3, 0.5, 0.7, 0.9])
    misses, sizes = [], np.bincount(bins, minlength=6)
    for b in np.flatnonzero(sizes >= min_size):
        sel = bins == b
        se = np.sqrt(max(p[sel].mean() * (1 - p[sel].mean()), 1e-3) / sel.sum())
        misses.append(abs(hit[sel].mean() - p[sel].mean()) >= 4 * se + 1e-3)
    return np.array(misses), sizes


def test_the_novelty_posterior_is_calibrated_on_its_own_generative_model():
    hit, mean, count = novelty_model_targets()
    p = prob_novel(mean, count)
    misses, sizes = reliability_misses(p, hit)
    assert (sizes >= 200).all(), f"every bin needs targets to test; got {sizes}"
    assert not misses.any()
    assert abs(hit.mean() - p.mean()) < 4 * np.sqrt(0.2 * 0.8 / hit.size)


def test_the_calibration_check_catches_an_overconfident_novelty_posterior():
    # Negative control of the test above: the same targets scored as if each
    # pair had 4 times its samples must fail the reliability band in some bin.
    hit, mean, count = novelty_model_targets()
    misses, _ = reliability_misses(prob_novel(mean, 4 * count), hit)
    assert misses.any()


def test_bad_corrections_and_novel_priors_are_refused():
    stats_ = some_target()
    with pytest.raises(ValueError, match="correction must be one of"):
        novelty_test(task(0), stats_, correction="sidak", target_prior=across_library_prior(LIBRARY))
    with pytest.raises(ValueError, match="correction must be one of"):
        Localizer.build(LIBRARY, across_library_prior(LIBRARY), correction="fdr")
    with pytest.raises(ValueError, match=r"prior_novel must lie in \(0.0, 1.0\)"):
        Localizer.build(LIBRARY, across_library_prior(LIBRARY), prior_novel=1.0)
    with pytest.raises(ValueError, match="num_comparisons must be an integer >= 1"):
        Localizer.build(LIBRARY, across_library_prior(LIBRARY), correction="bonferroni", num_comparisons=0)
