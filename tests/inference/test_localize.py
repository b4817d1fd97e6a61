"""Localization methods against independent scipy references computed from the raw rewards, invariances and bad input."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import special, stats

from btlt_ppl import NormalGamma, RewardStats, posterior
from btlt_ppl.inference import (
    btlt_log_likelihood,
    generative_log_likelihood,
    log_task_posterior,
    mse_distance,
    novelty_test,
    subjective_prior,
    task_posterior,
    trivial_bayes_log_likelihood,
)

# Every closed form here is a sum of a few hundred float64 terms, each exact to
# a few ulps, so 1e-10 relative leaves a margin of about 1e4 over rounding;
# the absolute 1e-9 covers log-likelihoods that happen to be near 0.
RTOL, ATOL = 1e-10, 1e-9

NUM_TASKS, SHAPE = 5, (4, 3)
PRIOR = (0.5, 2.0, 2.0, 1.0)  # a target prior (theta0, tau0, alpha0, beta0) for the literal reading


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


def target_prior():
    return subjective_prior(*PRIOR, shape=SHAPE)


@pytest.fixture
def case():
    rng = np.random.default_rng(42)
    library = random_library(rng)
    _counts, rewards = random_rewards(rng)
    return library, rewards, stats_of(rewards)


def per_task(library, fn):
    """``[n_tasks]`` sums over pairs of ``fn(index, theta, tau, alpha, beta)`` (None skips a pair)."""
    lib = [np.asarray(x) for x in library]
    total = np.zeros(lib[0].shape[0])
    for i in range(total.size):
        for index in np.ndindex(lib[0].shape[1:]):
            term = fn(index, *(x[(i, *index)] for x in lib))
            total[i] += 0.0 if term is None else term
    return total


def scipy_btlt(library, rewards, min_samples, prior=None):
    """The Student-t of the mean of n rewards at the sample mean, or (``prior``) at the shrunk posterior mean."""

    def term(index, theta, tau, alpha, beta):
        r = rewards[index]
        if len(r) < min_samples:
            return None
        x = r.mean()
        if prior is not None:
            theta0, tau0 = prior[0], prior[1]
            x = (tau0 * theta0 + r.sum()) / (tau0 + len(r))
        return stats.t.logpdf(x, df=2 * alpha, loc=theta, scale=np.sqrt(beta / (alpha * len(r))))

    return per_task(library, term)


def scipy_trivial(library, rewards, min_samples):
    def term(index, theta, tau, alpha, beta):
        r = rewards[index]
        if len(r) < min_samples:
            return None
        return stats.norm.logpdf(r, theta, np.sqrt(beta / (alpha - 1))).sum()

    return per_task(library, term)


def scipy_generative(library, rewards):
    r"""The normal-gamma marginal of a key's rewards is the multivariate t_{2a}(theta 1, b/a (I + 1 1^T / tau))."""

    def term(index, theta, tau, alpha, beta):
        r = rewards[index]
        if len(r) == 0:
            return None
        shape = beta / alpha * (np.eye(len(r)) + 1 / tau)
        return stats.multivariate_t(loc=np.full(len(r), theta), shape=shape, df=2 * alpha).logpdf(r)

    return per_task(library, term)


@pytest.mark.parametrize("min_samples", [1, 3, 4])
def test_btlt_scores_the_sample_mean_with_the_scipy_student_t(case, min_samples):
    library, rewards, rewards_stats = case
    got = btlt_log_likelihood(library, rewards_stats, min_samples)
    np.testing.assert_allclose(got, scipy_btlt(library, rewards, min_samples), rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("min_samples", [1, 3])
def test_the_literal_reading_scores_the_prior_shrunk_posterior_mean(case, min_samples):
    library, rewards, rewards_stats = case
    got = btlt_log_likelihood(
        library, rewards_stats, min_samples, statistic="posterior_mean", target_prior=target_prior()
    )
    want = scipy_btlt(library, rewards, min_samples, prior=PRIOR)
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL)
    assert not np.allclose(got, btlt_log_likelihood(library, rewards_stats, min_samples))


def test_scoring_the_sample_mean_equals_scoring_the_shrunk_mean_under_its_exact_law(case):
    # Under T_i the shrunk mean w rbar + (1 - w) theta0, w = n/(tau0 + n), has
    # location w theta_i + (1 - w) theta0 and scale w s_i: a change of variable
    # whose Jacobian 1/w is the same for every task, so the posteriors are equal.
    library, rewards, rewards_stats = case
    theta0, tau0 = PRIOR[:2]

    def term(index, theta, tau, alpha, beta):
        r = rewards[index]
        if not len(r):
            return None
        w = len(r) / (tau0 + len(r))
        shrunk = w * r.mean() + (1 - w) * theta0
        scale = w * np.sqrt(beta / (alpha * len(r)))
        return stats.t.logpdf(shrunk, df=2 * alpha, loc=w * theta + (1 - w) * theta0, scale=scale)

    exact_law = special.softmax(per_task(library, term))
    np.testing.assert_allclose(
        task_posterior(btlt_log_likelihood(library, rewards_stats)), exact_law, rtol=1e-9, atol=1e-12
    )


@pytest.mark.parametrize("min_samples", [1, 3, 4])
def test_trivial_bayes_matches_scipy_normal_over_raw_rewards(case, min_samples):
    library, rewards, rewards_stats = case
    got = trivial_bayes_log_likelihood(library, rewards_stats, min_samples)
    np.testing.assert_allclose(got, scipy_trivial(library, rewards, min_samples), rtol=RTOL, atol=ATOL)


def test_generative_log_likelihood_is_the_scipy_multivariate_t_of_each_keys_rewards(case):
    library, rewards, rewards_stats = case
    got = generative_log_likelihood(library, rewards_stats)
    np.testing.assert_allclose(got, scipy_generative(library, rewards), rtol=1e-9, atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**16), max_count=st.integers(1, 12))
def test_generative_log_likelihood_matches_scipy_on_random_libraries(seed, max_count):
    rng = np.random.default_rng(seed)
    library = random_library(rng, 3, (2, 2))
    _, rewards = random_rewards(rng, (2, 2), max_count)
    np.testing.assert_allclose(
        generative_log_likelihood(library, stats_of(rewards)),
        scipy_generative(library, rewards),
        rtol=1e-9,
        atol=1e-9,
    )


def test_generative_tends_to_trivial_bayes_when_the_library_is_known_exactly(case):
    # tau, alpha, beta -> infinity at fixed beta/alpha: the predictive of every
    # reward becomes N(theta, beta/alpha), Trivial Bayes' law (its E[S^2] =
    # beta/(alpha - 1) tends to the same). The gap shrinks like 1/alpha.
    library, rewards, rewards_stats = case
    gaps = []
    for scale in (1e4, 1e6):
        known = library._replace(
            tau=library.tau * scale, alpha=library.alpha * scale, beta=library.beta * scale
        )
        gaps.append(
            np.max(
                np.abs(
                    generative_log_likelihood(known, rewards_stats)
                    - trivial_bayes_log_likelihood(known, rewards_stats)
                )
            )
        )
    assert gaps[1] < 1e-2 and gaps[1] < gaps[0] / 50


@pytest.mark.parametrize("min_samples", [1, 3, 4])
def test_mse_distance_sums_squared_posterior_mean_differences_of_visited_pairs(case, min_samples):
    library, rewards, rewards_stats = case
    theta0, tau0 = PRIOR[:2]
    count = np.vectorize(len)(rewards)
    shrunk = np.vectorize(lambda r: (tau0 * theta0 + r.sum()) / (tau0 + len(r)))(rewards)
    used = count >= min_samples
    want = (((shrunk - np.asarray(library.theta)) ** 2) * used).sum(axis=(1, 2))
    got = mse_distance(library, posterior(target_prior(), rewards_stats), rewards_stats.count, min_samples)
    np.testing.assert_allclose(got, want, rtol=RTOL)


def test_unvisited_pairs_do_not_contribute(case):
    library, _, rewards_stats = case
    # Changing the library at a pair with n_k = 0 (pair (0, 0) by construction)
    # must leave every method unchanged.
    moved = library._replace(theta=library.theta.at[:, 0, 0].add(100.0))
    target = posterior(target_prior(), rewards_stats)
    for fn in (btlt_log_likelihood, trivial_bayes_log_likelihood, generative_log_likelihood):
        np.testing.assert_array_equal(fn(library, rewards_stats), fn(moved, rewards_stats))
    np.testing.assert_array_equal(
        mse_distance(library, target, rewards_stats.count), mse_distance(moved, target, rewards_stats.count)
    )


# --------------------------------------------------------------------------- novelty test


def target_posterior_numpy(rewards):
    """The target's posterior under :data:`PRIOR` per pair, by DeGroot's update written out in numpy."""
    theta0, tau0, alpha0, beta0 = PRIOR
    count = np.vectorize(len)(rewards).astype(float)
    total = np.vectorize(np.sum)(rewards).astype(float)
    sq = np.vectorize(lambda r: ((r - r.mean()) ** 2).sum() if len(r) else 0.0)(rewards)
    mean = total / np.maximum(count, 1)
    tau_k, alpha_k = tau0 + count, alpha0 + count / 2
    beta_k = beta0 + sq / 2 + tau0 * count * (mean - theta0) ** 2 / (2 * (tau0 + count))
    return count, mean, (tau0 * theta0 + total) / tau_k, tau_k, alpha_k, beta_k


def scipy_novelty(task, rewards, confidence, min_samples, statistic="sample_mean"):
    """z, tested and rejected per pair, with numpy means and scipy quantiles."""
    theta_g, tau_g, alpha_g, beta_g = (np.asarray(x) for x in task)
    count, mean, theta_k, tau_k, alpha_k, beta_k = target_posterior_numpy(rewards)
    tested = count >= min_samples
    var_g = beta_g / (tau_g * (alpha_g - 1))
    if statistic == "sample_mean":
        # The sample mean against g's mean, with its own sampling variance E[S_k^2]/n_k.
        diff = mean - theta_g
        var = beta_k / (alpha_k - 1) / np.maximum(count, 1) + var_g
    else:
        diff = theta_k - theta_g
        var = beta_k / (tau_k * (alpha_k - 1)) + var_g
    z = np.where(tested, diff / np.sqrt(var), 0.0)
    rejected = tested & (np.abs(z) > stats.norm.ppf((1 + confidence) / 2))
    return z, tested, rejected


@pytest.mark.parametrize("confidence, min_samples", [(0.95, 7), (0.5, 3), (0.999, 1), (0.95, 4)])
@pytest.mark.parametrize("statistic", ["sample_mean", "posterior_mean"])
def test_novelty_test_decisions_match_scipy(case, confidence, min_samples, statistic):
    library, rewards, rewards_stats = case
    task = NormalGamma(*(x[2] for x in library))
    result = novelty_test(
        task, rewards_stats, confidence, min_samples, statistic=statistic, target_prior=target_prior()
    )
    z, tested, rejected = scipy_novelty(task, rewards, confidence, min_samples, statistic)
    np.testing.assert_allclose(result.z, z, rtol=RTOL, atol=1e-12)
    np.testing.assert_array_equal(result.tested, tested)
    np.testing.assert_array_equal(result.rejected, rejected)
    np.testing.assert_allclose(result.critical_value, stats.norm.ppf((1 + confidence) / 2), rtol=RTOL)
    assert int(result.num_tested) == tested.sum()
    assert bool(result.is_novel) == bool(rejected.any())


@pytest.mark.parametrize("correction", ["bonferroni", "holm"])
def test_corrected_novelty_p_values_are_the_scipy_t_of_the_targets_variance(case, correction):
    library, rewards, rewards_stats = case
    task = NormalGamma(*(x[1] for x in library))
    result = novelty_test(task, rewards_stats, 0.9, 1, correction, target_prior=target_prior())
    theta, tau, alpha, beta = (np.asarray(x) for x in task)
    count, mean, _, _, alpha_k, beta_k = target_posterior_numpy(rewards)
    visited = count >= 1
    # t_{2 alpha_k} of the difference, scale^2 = beta_k/(alpha_k n_k) + Var[M_g].
    scale = np.sqrt(beta_k / (alpha_k * np.maximum(count, 1)) + beta / (tau * (alpha - 1)))
    p = np.where(visited, 2 * stats.t.sf(np.abs(mean - theta) / scale, 2 * alpha_k), 1.0)
    np.testing.assert_allclose(result.p_value, p, rtol=1e-8, atol=1e-14)


@settings(max_examples=25, deadline=None)
@given(
    count=st.sampled_from([7.0, 30.0]),
    confidence=st.sampled_from([0.5, 0.8, 0.95, 0.999]),
    seed=st.integers(0, 2**16),
)
def test_data_that_match_a_library_task_exactly_are_never_rejected(count, confidence, seed):
    task = NormalGamma(*(x[0] for x in random_library(np.random.default_rng(seed), 1)))
    perfect = RewardStats(jnp.full(SHAPE, count), task.theta, count * task.beta / (task.alpha - 1))
    for correction in ("none", "bonferroni", "holm"):
        result = novelty_test(task, perfect, confidence, 1, correction, target_prior=target_prior())
        assert not bool(result.is_novel) and not bool(result.rejected.any())


def test_novelty_test_flags_a_far_target_and_keeps_a_matching_one():
    shape = (6,)
    task = NormalGamma(jnp.zeros(shape), jnp.full(shape, 500.0), jnp.full(shape, 250.0), jnp.full(shape, 250.0))
    count = jnp.full(shape, 20.0)
    near = RewardStats(count, jnp.zeros(shape), count)
    far = RewardStats(count, jnp.zeros(shape).at[3].set(5.0), count)
    prior = subjective_prior(0.0, 1.0, 2.0, 1.0, shape=shape)
    assert not novelty_test(task, near, target_prior=prior).is_novel
    result = novelty_test(task, far, target_prior=prior)
    assert result.is_novel
    assert np.argmax(np.abs(result.z)) == 3


# --------------------------------------------------------------------------- task posterior


def test_task_posterior_matches_scipy_softmax_with_a_prior():
    log_lik = np.array([-3.0, 0.5, -1.0, 2.0])
    log_prior = np.log([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(task_posterior(log_lik, log_prior), special.softmax(log_lik + log_prior), rtol=RTOL)
    np.testing.assert_allclose(task_posterior(log_lik), special.softmax(log_lik), rtol=RTOL)
    np.testing.assert_allclose(
        log_task_posterior(log_lik, log_prior),
        special.log_softmax(log_lik + log_prior),
        rtol=RTOL,
        atol=1e-14,
    )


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
    stats_ = RewardStats(count, library.theta[1], count * 1e-4)
    for log_lik in (
        btlt_log_likelihood(library, stats_),
        trivial_bayes_log_likelihood(library, stats_),
        generative_log_likelihood(library, stats_),
    ):
        # Task 1 wins by an astronomical margin: the others' log-likelihoods
        # are below -1e8, far past exp's underflow.
        assert float(jnp.max(log_lik) - jnp.sort(log_lik)[-2]) > 1e8
        probs = task_posterior(log_lik)
        assert not np.isnan(probs).any()
        np.testing.assert_allclose(probs, [0.0, 1.0, 0.0], atol=1e-300)


def test_permuting_the_tasks_permutes_the_posterior(case):
    library, _, rewards_stats = case
    order = np.array([3, 0, 4, 1, 2])
    permuted = NormalGamma(*(x[order] for x in library))
    log_prior = jnp.log(jnp.array([0.1, 0.15, 0.2, 0.25, 0.3]))
    for fn in (btlt_log_likelihood, trivial_bayes_log_likelihood, generative_log_likelihood):
        probs = task_posterior(fn(library, rewards_stats), log_prior)
        np.testing.assert_allclose(
            task_posterior(fn(permuted, rewards_stats), log_prior[order]), probs[order], rtol=RTOL, atol=1e-15
        )


@pytest.mark.parametrize("scale, shift", [(3.0, -7.0), (0.01, 2.5), (-2.0, 1.0)])
def test_an_affine_change_of_rewards_and_library_leaves_the_posterior_unchanged(case, scale, shift):
    library, rewards, rewards_stats = case
    moved_library = library._replace(theta=scale * library.theta + shift, beta=scale**2 * library.beta)
    moved_stats = stats_of(np.vectorize(lambda r: scale * r + shift, otypes=[object])(rewards))
    # Probabilities near 1 carry absolute rounding of the log-likelihood
    # differences (~1e-13 here), hence atol rather than rtol.
    for fn in (btlt_log_likelihood, trivial_bayes_log_likelihood, generative_log_likelihood):
        np.testing.assert_allclose(
            task_posterior(fn(moved_library, moved_stats)),
            task_posterior(fn(library, rewards_stats)),
            atol=1e-10,
        )
    task = NormalGamma(*(x[1] for x in library))
    moved_task = NormalGamma(*(x[1] for x in moved_library))
    prior = target_prior()
    moved_prior = prior._replace(theta=scale * prior.theta + shift, beta=scale**2 * prior.beta)
    np.testing.assert_allclose(
        novelty_test(moved_task, moved_stats, min_samples=1, target_prior=moved_prior).z * np.sign(scale),
        novelty_test(task, rewards_stats, min_samples=1, target_prior=prior).z,
        rtol=1e-9,
        atol=1e-12,
    )


# --------------------------------------------------------------------------- bad input


def test_shape_mismatch_between_library_and_statistics_is_refused(case):
    library, _, rewards_stats = case
    with pytest.raises(ValueError, match=r"pair shape is \(4, 3\).*stats.count\(4, 2\)"):
        btlt_log_likelihood(library, RewardStats(jnp.ones((4, 2)), jnp.zeros((4, 2)), jnp.zeros((4, 2))))
    target = posterior(target_prior(), rewards_stats)
    with pytest.raises(ValueError, match="target.theta"):
        mse_distance(library, target._replace(theta=jnp.zeros((5, 4, 3))), rewards_stats.count)
    with pytest.raises(ValueError, match="stats.count"):
        trivial_bayes_log_likelihood(library, RewardStats(jnp.ones(4), jnp.zeros(4), jnp.zeros(4)))
    with pytest.raises(ValueError, match="stats.count"):
        novelty_test(
            NormalGamma(*(x[0] for x in library)),
            RewardStats(jnp.ones(12), jnp.zeros(12), jnp.zeros(12)),
            target_prior=target_prior(),
        )


def test_a_posterior_instead_of_statistics_is_refused_by_name(case):
    library, _, rewards_stats = case
    with pytest.raises(TypeError, match="stats must be the target's RewardStats"):
        btlt_log_likelihood(library, posterior(target_prior(), rewards_stats))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"statistic": "median"}, "statistic must be one of"),
        ({"statistic": "posterior_mean"}, "needs its prior: pass target_prior"),
    ],
)
def test_an_unknown_statistic_or_a_literal_reading_without_a_prior_is_refused(case, kwargs, message):
    library, _, rewards_stats = case
    with pytest.raises(ValueError, match=message):
        btlt_log_likelihood(library, rewards_stats, **kwargs)
    with pytest.raises(ValueError, match=message):
        novelty_test(NormalGamma(*(x[0] for x in library)), rewards_stats, **kwargs)


def test_the_novelty_test_needs_the_target_prior_for_the_targets_variance(case):
    library, _, rewards_stats = case
    with pytest.raises(ValueError, match="reward variance under its prior and needs its prior"):
        novelty_test(NormalGamma(*(x[0] for x in library)), rewards_stats)


@pytest.mark.parametrize("confidence", [0.0, 1.0, -0.5, 1.5, float("nan")])
def test_confidence_outside_the_open_unit_interval_is_refused(case, confidence):
    library, _, rewards_stats = case
    with pytest.raises(ValueError, match=r"confidence must lie in \(0.0, 1.0\)"):
        novelty_test(NormalGamma(*(x[0] for x in library)), rewards_stats, confidence, target_prior=target_prior())


@pytest.mark.parametrize("min_samples", [0, -3, 1.5, 2.0])
def test_min_samples_below_one_or_not_an_integer_is_refused(case, min_samples):
    library, _, rewards_stats = case
    with pytest.raises(ValueError, match="min_samples must be an integer >= 1"):
        btlt_log_likelihood(library, rewards_stats, min_samples)
    with pytest.raises(ValueError, match="min_samples must be an integer >= 1"):
        novelty_test(
            NormalGamma(*(x[0] for x in library)), rewards_stats, min_samples=min_samples, target_prior=target_prior()
        )


def test_log_prior_of_the_wrong_length_is_refused():
    with pytest.raises(ValueError, match=r"log_prior must have shape \(3,\)"):
        task_posterior(jnp.zeros(3), jnp.zeros(4))


@pytest.mark.parametrize("log_prior", [[-np.inf, -np.inf, -np.inf], [0.0, np.nan, 0.0], [0.0, np.inf, 0.0]])
def test_a_log_prior_that_is_not_normalisable_is_refused(log_prior):
    with pytest.raises(ValueError, match="log_prior is not normalisable"):
        log_task_posterior(jnp.zeros(3), jnp.asarray(log_prior))


def test_a_nan_log_likelihood_is_refused():
    with pytest.raises(ValueError, match="log_likelihood"):
        task_posterior(jnp.array([0.0, np.nan]))


def test_a_library_alpha_at_most_one_is_refused_and_the_pair_named(case):
    library, _, rewards_stats = case
    bad = library._replace(alpha=library.alpha.at[2, 1, 0].set(0.9))
    message = r"library alpha must be > 1.*task 2, pair \(1, 0\) has alpha=0.9"
    with pytest.raises(ValueError, match=message):
        btlt_log_likelihood(bad, rewards_stats)
    with pytest.raises(ValueError, match=message):
        trivial_bayes_log_likelihood(bad, rewards_stats)
    with pytest.raises(ValueError, match=r"task 0, pair \(1, 0\) has alpha=0.9"):
        novelty_test(NormalGamma(*(x[2] for x in bad)), rewards_stats, target_prior=target_prior())
