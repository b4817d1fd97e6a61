"""Localization methods against independent scipy implementations, invariances and bad input."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import special, stats

from btlt_ppl import NormalGamma, RewardStats, posterior, subjective_prior
from btlt_ppl.localize import (
    btlt_log_likelihood,
    log_task_posterior,
    mse_distance,
    novelty_test,
    task_posterior,
    trivial_bayes_log_likelihood,
)

# Every closed form here is a sum of a few hundred float64 terms, each exact to
# a few ulps, so 1e-10 relative leaves a margin of about 1e4 over rounding.
RTOL = 1e-10

NUM_TASKS, SHAPE = 5, (4, 3)


def random_library(rng, num_tasks=NUM_TASKS, shape=SHAPE):
    full = (num_tasks, *shape)
    return NormalGamma(
        theta=jnp.asarray(rng.normal(0, 2, full)),
        tau=jnp.asarray(rng.uniform(20, 200, full)),
        alpha=jnp.asarray(rng.uniform(1.5, 60, full)),
        beta=jnp.asarray(rng.uniform(1, 40, full)),
    )


def random_rewards(rng, shape=SHAPE, max_count=9):
    """Raw rewards per pair, as an object array of 1-D arrays; some pairs get none."""
    counts = rng.integers(0, max_count + 1, shape)
    counts.flat[0] = 0
    counts.flat[1] = 3
    rewards = np.empty(shape, dtype=object)
    for index in np.ndindex(shape):
        rewards[index] = rng.normal(rng.normal(), 1.5, counts[index])
    return counts, rewards


def stats_of(rewards):
    count = np.vectorize(len)(rewards).astype(float)
    mean = np.vectorize(lambda r: r.mean() if len(r) else 0.0)(rewards)
    m2 = np.vectorize(lambda r: ((r - r.mean()) ** 2).sum() if len(r) else 0.0)(rewards)
    return RewardStats(jnp.asarray(count), jnp.asarray(mean), jnp.asarray(m2))


def target_of(stats):
    return posterior(subjective_prior(0.0, 1.0, 2.0, 1.0, shape=SHAPE), stats)


@pytest.fixture
def case():
    rng = np.random.default_rng(42)
    library = random_library(rng)
    _counts, rewards = random_rewards(rng)
    stats = stats_of(rewards)
    return library, rewards, stats, target_of(stats)


def scipy_btlt(library, target, count, min_samples):
    lib = [np.asarray(x) for x in library]
    total = np.zeros(lib[0].shape[0])
    for i in range(total.size):
        for index in np.ndindex(SHAPE):
            n = count[index]
            if n < min_samples:
                continue
            theta, _, alpha, beta = (x[(i, *index)] for x in lib)
            total[i] += stats.t.logpdf(
                target.theta[index], df=2 * alpha, loc=theta, scale=np.sqrt(beta / (alpha * n))
            )
    return total


def scipy_trivial(library, rewards, min_samples):
    lib = [np.asarray(x) for x in library]
    total = np.zeros(lib[0].shape[0])
    for i in range(total.size):
        for index in np.ndindex(SHAPE):
            r = rewards[index]
            if len(r) < min_samples:
                continue
            theta, _, alpha, beta = (x[(i, *index)] for x in lib)
            total[i] += stats.norm.logpdf(r, theta, np.sqrt(beta / (alpha - 1))).sum()
    return total


@pytest.mark.parametrize("min_samples", [1, 3, 4])
def test_btlt_log_likelihood_matches_scipy_student_t(case, min_samples):
    library, _, rewards_stats, target = case
    got = btlt_log_likelihood(library, target, rewards_stats.count, min_samples)
    want = scipy_btlt(library, target, np.asarray(rewards_stats.count), min_samples)
    np.testing.assert_allclose(got, want, rtol=RTOL)


@pytest.mark.parametrize("min_samples", [1, 3, 4])
def test_trivial_bayes_matches_scipy_normal_over_raw_rewards(case, min_samples):
    library, rewards, rewards_stats, _ = case
    got = trivial_bayes_log_likelihood(library, rewards_stats, min_samples)
    np.testing.assert_allclose(got, scipy_trivial(library, rewards, min_samples), rtol=RTOL)


@pytest.mark.parametrize("min_samples", [1, 3, 4])
def test_mse_distance_sums_squared_mean_differences_of_visited_pairs(case, min_samples):
    library, _, rewards_stats, target = case
    used = np.asarray(rewards_stats.count) >= min_samples
    want = (((np.asarray(target.theta) - np.asarray(library.theta)) ** 2) * used).sum(axis=(1, 2))
    got = mse_distance(library, target, rewards_stats.count, min_samples)
    np.testing.assert_allclose(got, want, rtol=RTOL)


def test_unvisited_pairs_do_not_contribute(case):
    library, _, rewards_stats, target = case
    # Changing the library at a pair with n_k = 0 (pair (0, 0) by construction)
    # must leave every method unchanged.
    moved = library._replace(theta=library.theta.at[:, 0, 0].add(100.0))
    for fn, data in [
        (btlt_log_likelihood, (target, rewards_stats.count)),
        (mse_distance, (target, rewards_stats.count)),
    ]:
        np.testing.assert_array_equal(fn(library, *data), fn(moved, *data))
    np.testing.assert_array_equal(
        trivial_bayes_log_likelihood(library, rewards_stats),
        trivial_bayes_log_likelihood(moved, rewards_stats),
    )


@pytest.mark.parametrize("confidence, min_samples", [(0.95, 7), (0.5, 3), (0.999, 1), (0.95, 4)])
def test_novelty_test_matches_scipy_normal_quantile(case, confidence, min_samples):
    library, _, rewards_stats, target = case
    task = NormalGamma(*(x[2] for x in library))
    result = novelty_test(task, target, rewards_stats.count, confidence, min_samples)
    theta_g, tau_g, alpha_g, beta_g = (np.asarray(x) for x in task)
    theta_k, tau_k, alpha_k, beta_k = (np.asarray(x) for x in target)
    var = beta_k / (tau_k * (alpha_k - 1)) + beta_g / (tau_g * (alpha_g - 1))
    tested = np.asarray(rewards_stats.count) >= min_samples
    z = np.where(tested, (theta_k - theta_g) / np.sqrt(var), 0.0)
    critical = stats.norm.ppf((1 + confidence) / 2)
    np.testing.assert_allclose(result.z, z, rtol=RTOL)
    np.testing.assert_array_equal(result.tested, tested)
    np.testing.assert_allclose(result.critical_value, critical, rtol=RTOL)
    assert int(result.num_tested) == tested.sum()
    assert bool(result.is_novel) == bool((np.abs(z) > critical).any())


def test_novelty_test_flags_a_far_target_and_keeps_a_matching_one():
    shape = (6,)
    task = NormalGamma(
        jnp.zeros(shape), jnp.full(shape, 500.0), jnp.full(shape, 250.0), jnp.full(shape, 250.0)
    )
    count = jnp.full(shape, 20.0)
    prior = subjective_prior(0.0, 1.0, 2.0, 1.0, shape=shape)
    near = posterior(prior, RewardStats(count, jnp.zeros(shape), count))
    far = posterior(prior, RewardStats(count, jnp.zeros(shape).at[3].set(5.0), count))
    assert not novelty_test(task, near, count).is_novel
    result = novelty_test(task, far, count)
    assert result.is_novel
    assert np.argmax(np.abs(result.z)) == 3


def test_task_posterior_matches_scipy_softmax_with_a_prior():
    log_lik = np.array([-3.0, 0.5, -1.0, 2.0])
    log_prior = np.log([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(
        task_posterior(log_lik, log_prior), special.softmax(log_lik + log_prior), rtol=RTOL
    )
    np.testing.assert_allclose(task_posterior(log_lik), special.softmax(log_lik), rtol=RTOL)


def test_probabilities_sum_to_one_and_are_never_nan_with_extreme_log_likelihoods():
    extreme = jnp.array([[-1e300, 0.0, -1e308, -1e-300], [-1e308, -1e308 * 1.5, -1e300, -1e300]])
    probs = task_posterior(extreme)
    assert not np.isnan(probs).any()
    np.testing.assert_allclose(probs.sum(axis=-1), 1.0, rtol=1e-15)
    # Row 0: 0 and -1e-300 tie; row 1: the two -1e300 tie, which needs the
    # max-shift (-1e300 + log 2 rounds to -1e300).
    np.testing.assert_allclose(probs, [[0.0, 0.5, 0.0, 0.5], [0.0, 0.0, 0.5, 0.5]], rtol=1e-15)


def test_probabilities_stay_finite_with_a_hundred_thousand_pairs():
    rng = np.random.default_rng(1)
    num_pairs = 100_000
    library = NormalGamma(
        theta=jnp.asarray(rng.normal(0, 5, (3, num_pairs))),
        tau=jnp.full((3, num_pairs), 1e4),
        alpha=jnp.full((3, num_pairs), 1e4),
        beta=jnp.full((3, num_pairs), 1.0),
    )
    count = jnp.full(num_pairs, 1e3)
    stats = RewardStats(count, library.theta[1], count * 1e-4)
    target = posterior(subjective_prior(shape=(num_pairs,)), stats)
    for log_lik in (
        btlt_log_likelihood(library, target, count),
        trivial_bayes_log_likelihood(library, stats),
    ):
        # Task 1 wins by an astronomical margin: the others' log-likelihoods
        # are below -1e8, far past exp's underflow.
        assert float(jnp.max(log_lik) - jnp.sort(log_lik)[-2]) > 1e8
        probs = task_posterior(log_lik)
        assert not np.isnan(probs).any()
        np.testing.assert_allclose(probs, [0.0, 1.0, 0.0], atol=1e-300)


def test_permuting_the_tasks_permutes_the_posterior(case):
    library, _, rewards_stats, target = case
    order = np.array([3, 0, 4, 1, 2])
    permuted = NormalGamma(*(x[order] for x in library))
    log_prior = jnp.log(jnp.array([0.1, 0.15, 0.2, 0.25, 0.3]))
    for fn, data in [
        (btlt_log_likelihood, (target, rewards_stats.count)),
        (lambda lib, s: trivial_bayes_log_likelihood(lib, s), (rewards_stats,)),
    ]:
        probs = task_posterior(fn(library, *data), log_prior)
        np.testing.assert_allclose(
            task_posterior(fn(permuted, *data), log_prior[order]), probs[order], rtol=RTOL
        )
    np.testing.assert_allclose(
        mse_distance(permuted, target, rewards_stats.count),
        mse_distance(library, target, rewards_stats.count)[order],
        rtol=RTOL,
    )


@pytest.mark.parametrize("scale, shift", [(3.0, -7.0), (0.01, 2.5), (-2.0, 1.0)])
def test_an_affine_change_of_rewards_and_priors_leaves_the_posterior_unchanged(case, scale, shift):
    library, rewards, rewards_stats, target = case
    moved_library = library._replace(
        theta=scale * library.theta + shift, beta=scale**2 * library.beta
    )
    moved_rewards = np.vectorize(lambda r: scale * r + shift, otypes=[object])(rewards)
    moved_stats = stats_of(moved_rewards)
    prior = subjective_prior(0.0, 1.0, 2.0, 1.0, shape=SHAPE)
    moved_prior = prior._replace(theta=scale * prior.theta + shift, beta=scale**2 * prior.beta)
    moved_target = posterior(moved_prior, moved_stats)
    count = rewards_stats.count
    # Probabilities near 1 carry absolute rounding of the log-likelihood
    # differences (~1e-13 here), hence atol rather than rtol.
    np.testing.assert_allclose(
        task_posterior(btlt_log_likelihood(moved_library, moved_target, count)),
        task_posterior(btlt_log_likelihood(library, target, count)),
        atol=1e-10,
    )
    np.testing.assert_allclose(
        task_posterior(trivial_bayes_log_likelihood(moved_library, moved_stats)),
        task_posterior(trivial_bayes_log_likelihood(library, rewards_stats)),
        atol=1e-10,
    )
    task = NormalGamma(*(x[1] for x in library))
    moved_task = NormalGamma(*(x[1] for x in moved_library))
    np.testing.assert_allclose(
        novelty_test(moved_task, moved_target, count, min_samples=1).z * np.sign(scale),
        novelty_test(task, target, count, min_samples=1).z,
        rtol=1e-9,
    )
    np.testing.assert_allclose(
        mse_distance(moved_library, moved_target, count),
        scale**2 * mse_distance(library, target, count),
        rtol=1e-9,
    )


# --------------------------------------------------------------------------- bad input


def test_shape_mismatch_between_library_target_and_count_is_refused(case):
    library, _, rewards_stats, target = case
    with pytest.raises(ValueError, match=r"pair shape is \(4, 3\).*count\(4, 2\)"):
        btlt_log_likelihood(library, target, jnp.ones((4, 2)))
    bad_target = target._replace(theta=jnp.zeros((5, 4, 3)))
    with pytest.raises(ValueError, match="target.theta"):
        mse_distance(library, bad_target, rewards_stats.count)
    with pytest.raises(ValueError, match="stats.count"):
        trivial_bayes_log_likelihood(library, RewardStats(jnp.ones(4), jnp.zeros(4), jnp.zeros(4)))
    with pytest.raises(ValueError, match="count"):
        novelty_test(NormalGamma(*(x[0] for x in library)), target, jnp.ones(12))


@pytest.mark.parametrize("confidence", [0.0, 1.0, -0.5, 1.5, float("nan")])
def test_confidence_outside_the_open_unit_interval_is_refused(case, confidence):
    library, _, rewards_stats, target = case
    with pytest.raises(ValueError, match=r"confidence must lie in \(0.0, 1.0\)"):
        novelty_test(NormalGamma(*(x[0] for x in library)), target, rewards_stats.count, confidence)


@pytest.mark.parametrize("min_samples", [0, -3, 1.5, 2.0])
def test_min_samples_below_one_or_not_an_integer_is_refused(case, min_samples):
    library, _, rewards_stats, target = case
    with pytest.raises(ValueError, match="min_samples must be an integer >= 1"):
        btlt_log_likelihood(library, target, rewards_stats.count, min_samples)
    with pytest.raises(ValueError, match="min_samples must be an integer >= 1"):
        novelty_test(
            NormalGamma(*(x[0] for x in library)),
            target,
            rewards_stats.count,
            min_samples=min_samples,
        )


def test_log_prior_of_the_wrong_length_is_refused():
    with pytest.raises(ValueError, match=r"log_prior must have shape \(3,\)"):
        task_posterior(jnp.zeros(3), jnp.zeros(4))


@pytest.mark.parametrize(
    "log_prior", [[-np.inf, -np.inf, -np.inf], [0.0, np.nan, 0.0], [0.0, np.inf, 0.0]]
)
def test_a_log_prior_that_is_not_normalisable_is_refused(log_prior):
    with pytest.raises(ValueError, match="log_prior is not normalisable"):
        log_task_posterior(jnp.zeros(3), jnp.asarray(log_prior))


def test_a_nan_log_likelihood_is_refused():
    with pytest.raises(ValueError, match="log_likelihood"):
        task_posterior(jnp.array([0.0, np.nan]))


def test_a_library_alpha_at_most_one_is_refused_and_the_pair_named(case):
    library, _, rewards_stats, target = case
    bad = library._replace(alpha=library.alpha.at[2, 1, 0].set(0.9))
    message = r"library alpha must be > 1.*task 2, pair \(1, 0\) has alpha=0.9"
    with pytest.raises(ValueError, match=message):
        btlt_log_likelihood(bad, target, rewards_stats.count)
    with pytest.raises(ValueError, match=message):
        trivial_bayes_log_likelihood(bad, rewards_stats)
    with pytest.raises(ValueError, match=r"task 0, pair \(1, 0\) has alpha=0.9"):
        novelty_test(NormalGamma(*(x[2] for x in bad)), target, rewards_stats.count)
