"""The normal-gamma core against independent computations (exact rationals, scipy, quadrature)."""

from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy import integrate, stats

from btlt_ppl import NormalGamma, RewardStats, posterior, reward_stats
from btlt_ppl.inference import (
    add_reward,
    empty_stats,
    mean_marginal,
    mean_variance,
    merge_stats,
    precision_mean,
    precision_variance,
    predictive,
    variance_mean,
)

# The tolerance: float64 closed forms agree with the references to 1e-10 relative.
RTOL = 1e-10
# Hypothesis examples compare two float64 computation orders (Welford vs two-pass,
# Chan merges): each is backward stable, so they differ by a few hundred ulp at most.
RTOL_ORDER = 1e-9

rng = np.random.default_rng(20040101)


def random_parameters(size: int):
    """Log-uniform parameters spanning the issue's extremes (tau 1e-6..1e6, counts 0..1e6)."""
    theta = rng.normal(0, 10, size)
    tau = 10 ** rng.uniform(-6, 6, size)
    alpha = 10 ** rng.uniform(-3, 3, size)
    beta = 10 ** rng.uniform(-3, 3, size)
    count = np.floor(10 ** rng.uniform(0, 6, size))
    count[:3] = 0  # the empty data set: the posterior is the prior
    mean = np.where(count > 0, rng.normal(0, 10, size), 0)
    m2 = np.where(count > 1, count * 10 ** rng.uniform(-3, 3, size), 0)
    return NormalGamma(theta, tau, alpha, beta), RewardStats(count, mean, m2)


def exact_posterior(prior, stats_):
    """DeGroot's update in exact rational arithmetic, beta' by completing the square.

    beta' = beta + (m2 + n rbar^2 + tau theta^2 - tau' theta'^2) / 2 is the same
    number as the SPEC's shrinkage form but a different formula; with exact
    arithmetic its cancellation costs nothing.
    """
    theta, tau, alpha, beta = (Fraction(float(x)) for x in prior)
    n, rbar, m2 = (Fraction(float(x)) for x in stats_)
    tau_post = tau + n
    theta_post = (tau * theta + n * rbar) / tau_post
    beta_post = beta + (m2 + n * rbar**2 + tau * theta**2 - tau_post * theta_post**2) / 2
    return tuple(float(x) for x in (theta_post, tau_post, alpha + n / 2, beta_post))


def test_posterior_equals_exact_rational_degroot_update_at_extremes():
    prior, stats_ = random_parameters(200)
    got = posterior(prior, stats_)
    for i in range(200):
        want = exact_posterior([p[i] for p in prior], [s[i] for s in stats_])
        assert_allclose([float(g[i]) for g in got], want, rtol=RTOL)


def test_posterior_density_is_prior_times_likelihood():
    # Bayes' rule with scipy densities: log p(M, lam | r) - log p(M, lam) - log p(r | M, lam)
    # is the same constant (minus the log evidence) at every (M, lam).
    rewards = rng.normal(2.0, 0.7, 40)
    prior = NormalGamma(-1.0, 0.5, 3.0, 2.0)
    post = posterior(prior, reward_stats(rewards))

    def log_normal_gamma(ng, m, lam):
        theta, tau, alpha, beta = (float(x) for x in ng)
        return stats.gamma.logpdf(lam, alpha, scale=1 / beta) + stats.norm.logpdf(m, theta, (tau * lam) ** -0.5)

    m = rng.uniform(1.0, 3.0, 25)
    lam = rng.uniform(0.5, 4.0, 25)
    log_lik = stats.norm.logpdf(rewards[:, None], m, lam**-0.5).sum(axis=0)
    constant = log_normal_gamma(post, m, lam) - log_normal_gamma(prior, m, lam) - log_lik
    # The terms are O(100); 1e-10 relative of them bounds the constant's spread.
    assert np.ptp(constant) < RTOL * np.max(np.abs(log_lik))


def test_reward_stats_match_scipy_describe():
    rewards = rng.normal(1e3, 10 ** rng.uniform(-3, 3, (5, 1)), (5, 300))
    got = reward_stats(rewards)
    d = stats.describe(rewards, axis=-1)
    assert_allclose(got.count, 300)
    assert_allclose(got.mean, d.mean, rtol=RTOL)
    assert_allclose(got.m2, d.variance * 299, rtol=RTOL)


def test_reward_stats_axis_selects_the_sample_axis():
    rewards = rng.normal(size=(4, 6))
    for got, want in zip(reward_stats(rewards, axis=0), reward_stats(rewards.T)):
        assert_allclose(got, want, rtol=1e-15)


def test_reward_stats_of_no_rewards_are_empty():
    got = reward_stats(np.zeros((3, 0)))
    for g, e in zip(got, empty_stats((3,))):
        np.testing.assert_array_equal(g, e)


def test_derived_moments_match_scipy_at_extremes():
    prior, _ = random_parameters(200)
    ng = NormalGamma(prior.theta, prior.tau, prior.alpha + 2.5, prior.beta)  # alpha > 2: Var[M] finite
    theta, tau, alpha, beta = ng
    t = stats.t(2 * alpha, theta, np.sqrt(beta / (alpha * tau)))
    lam = stats.gamma(alpha, scale=1 / beta)
    assert_allclose(mean_variance(ng), t.var(), rtol=RTOL)
    assert_allclose(variance_mean(ng), stats.invgamma(alpha, scale=beta).mean(), rtol=RTOL)
    assert_allclose(precision_mean(ng), lam.mean(), rtol=RTOL)
    assert_allclose(precision_variance(ng), lam.var(), rtol=RTOL)


def test_variances_are_infinite_where_alpha_at_most_one():
    ng = NormalGamma(0.0, 1.0, jnp.array([0.5, 1.0]), 1.0)
    assert np.all(np.isinf(mean_variance(ng))) and np.all(np.isinf(variance_mean(ng)))


def test_mean_marginal_and_predictive_match_scipy_student_t_at_extremes():
    prior, _ = random_parameters(200)
    theta, tau, alpha, beta = prior
    x = theta + rng.normal(0, 3, 200) * np.sqrt(beta / (alpha * tau))
    num = np.floor(10 ** rng.uniform(0, 6, 200))
    cases = [
        (mean_marginal(prior), np.sqrt(beta / (alpha * tau))),
        (predictive(prior), np.sqrt(beta * (tau + 1) / (alpha * tau))),
        (predictive(prior, num), np.sqrt(beta / alpha * (1 / tau + 1 / num))),
    ]
    for d, scale in cases:
        assert_allclose(d.log_prob(x), stats.t.logpdf(x, 2 * alpha, theta, scale), rtol=RTOL, atol=RTOL)


@pytest.mark.parametrize("num", [1, 7])
def test_predictive_is_the_normal_gamma_mixture_of_normals(num):
    # p(rbar_new) = int N(rbar_new; theta, (1/tau + 1/num)/lam) Gamma(lam; alpha, beta) dlam,
    # by quadrature; quad reaches ~1e-12 relative on this smooth integrand.
    ng = NormalGamma(0.3, 2.0, 3.5, 1.7)
    theta, tau, alpha, beta = (float(v) for v in ng)
    for x in (-2.0, 0.3, 1.1, 4.0):
        def integrand(lam):
            sd = np.sqrt((1 / tau + 1 / num) / lam)
            return stats.norm.pdf(x, theta, sd) * stats.gamma.pdf(lam, alpha, scale=1 / beta)

        density, _ = integrate.quad(integrand, 0, np.inf, epsabs=0, epsrel=1e-13)
        assert_allclose(np.exp(predictive(ng, num).log_prob(x)), density, rtol=1e-10)


def test_mean_marginal_is_the_normal_gamma_mixture_of_normals():
    ng = NormalGamma(-1.0, 0.4, 2.2, 3.0)
    theta, tau, alpha, beta = (float(v) for v in ng)
    for m in (-5.0, -1.0, 0.5):
        density, _ = integrate.quad(
            lambda lam: stats.norm.pdf(m, theta, (tau * lam) ** -0.5) * stats.gamma.pdf(lam, alpha, scale=1 / beta),
            0, np.inf, epsabs=0, epsrel=1e-13,
        )
        assert_allclose(np.exp(mean_marginal(ng).log_prob(m)), density, rtol=1e-10)


def test_shapes_broadcast_like_elementwise_updates():
    prior = NormalGamma(rng.normal(size=(3, 1, 1)), 2.0, rng.uniform(1, 3, (1, 4, 1)), 1.5)
    rewards = rng.normal(size=(4, 5, 10))
    # Each field broadcasts its own inputs (tau' = tau + n has no task axis here).
    got = [np.broadcast_to(g, (3, 4, 5)) for g in posterior(prior, reward_stats(rewards))]
    assert posterior(prior, reward_stats(rewards)).theta.shape == (3, 4, 5)
    for i, j, k in np.ndindex(3, 4, 5):
        one = NormalGamma(prior.theta[i, 0, 0], 2.0, prior.alpha[0, j, 0], 1.5)
        want = posterior(one, reward_stats(rewards[j, k]))
        assert_allclose([g[i, j, k] for g in got], [float(w) for w in want], rtol=1e-14)


def test_results_are_the_same_with_and_without_jit():
    prior, stats_ = random_parameters(50)
    rewards = rng.normal(size=(50, 8))
    # XLA may fuse or reassociate under jit: allow a few ulp.
    rtol = 1e-13
    pairs = [
        (posterior, (prior, stats_)),
        (reward_stats, (rewards,)),
        (add_reward, (stats_, rewards[:, 0])),
        (merge_stats, (stats_, reward_stats(rewards))),
        (mean_variance, (prior,)),
        (variance_mean, (prior,)),
        (lambda ng: mean_marginal(ng).log_prob(0.5), (prior,)),
        (lambda ng: predictive(ng, 3).log_prob(0.5), (prior,)),
    ]
    for fn, args in pairs:
        for a, b in zip(jax.tree.leaves(fn(*args)), jax.tree.leaves(jax.jit(fn)(*args))):
            assert_allclose(a, b, rtol=rtol)


def test_checks_leave_no_trace_in_jitted_kernels():
    prior, stats_ = random_parameters(4)
    primitives = {e.primitive.name for e in jax.make_jaxpr(posterior)(prior, stats_).jaxpr.eqns}
    assert not {p for p in primitives if "callback" in p or "check" in p}


# --- property tests -------------------------------------------------------

floats = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
reward_lists = st.lists(floats, min_size=1, max_size=20)


def assert_stats_close(a: RewardStats, b: RewardStats, scale: float) -> None:
    assert_allclose(a.count, b.count, rtol=0)
    # Means and m2 near zero have no relative precision: compare against the data's scale.
    assert_allclose(a.mean, b.mean, rtol=RTOL_ORDER, atol=RTOL_ORDER * scale)
    assert_allclose(a.m2, b.m2, rtol=RTOL_ORDER, atol=RTOL_ORDER * scale**2 * float(a.count))


def scale_of(*lists) -> float:
    return 1.0 + max(abs(x) for xs in lists for x in xs)


@settings(max_examples=30, deadline=None)
@given(st.data())
def test_sequential_add_reward_equals_batch_reward_stats_in_any_order(data):
    rewards = data.draw(reward_lists)
    order = data.draw(st.permutations(rewards))
    stats_ = empty_stats()
    for r in order:
        stats_ = add_reward(stats_, r)
    assert_stats_close(stats_, reward_stats(np.array(rewards)), scale_of(rewards))


@settings(max_examples=30, deadline=None)
@given(reward_lists, st.lists(st.booleans(), min_size=20, max_size=20))
def test_masked_add_reward_adds_only_where_weight_is_one(rewards, mask):
    stats_ = empty_stats()
    for r, w in zip(rewards, mask):
        stats_ = add_reward(stats_, r, weight=int(w))
    kept = [r for r, w in zip(rewards, mask) if w]
    want = reward_stats(np.array(kept)) if kept else empty_stats()
    assert_stats_close(stats_, want, scale_of(rewards))


@settings(max_examples=30, deadline=None)
@given(reward_lists, reward_lists, reward_lists)
def test_merge_stats_is_associative_and_equals_the_batch(a, b, c):
    sa, sb, sc = (reward_stats(np.array(x)) for x in (a, b, c))
    left = merge_stats(merge_stats(sa, sb), sc)
    right = merge_stats(sa, merge_stats(sb, sc))
    scale = scale_of(a, b, c)
    assert_stats_close(left, right, scale)
    assert_stats_close(left, reward_stats(np.array(a + b + c)), scale)


priors = st.builds(
    NormalGamma,
    st.floats(-1e2, 1e2),
    st.floats(1e-3, 1e3),
    st.floats(1e-2, 1e2),
    st.floats(1e-2, 1e2),
)


@settings(max_examples=30, deadline=None)
@given(priors, reward_lists, reward_lists)
def test_sequential_posteriors_equal_the_posterior_of_merged_stats(prior, a, b):
    sa, sb = reward_stats(np.array(a)), reward_stats(np.array(b))
    twice = posterior(posterior(prior, sa), sb)
    once = posterior(prior, merge_stats(sa, sb))
    scale = scale_of(a, b, [prior.theta])
    assert_allclose(twice.theta, once.theta, rtol=RTOL_ORDER, atol=RTOL_ORDER * scale)
    assert_allclose(twice.tau, once.tau, rtol=RTOL_ORDER)
    assert_allclose(twice.alpha, once.alpha, rtol=RTOL_ORDER)
    # beta' accumulates squared deviations of size scale^2 per reward.
    assert_allclose(twice.beta, once.beta, rtol=RTOL_ORDER, atol=RTOL_ORDER * scale**2 * (len(a) + len(b)))


@settings(max_examples=30, deadline=None)
@given(priors, reward_lists, st.floats(1e-3, 1e3))
def test_scaling_rewards_by_c_scales_theta_by_c_and_beta_by_c_squared(prior, rewards, c):
    theta, tau, alpha, beta = prior
    base = posterior(prior, reward_stats(np.array(rewards)))
    scaled = posterior(NormalGamma(theta * c, tau, alpha, beta * c**2), reward_stats(c * np.array(rewards)))
    scale = scale_of(rewards, [theta])
    assert_allclose(scaled.theta, c * base.theta, rtol=RTOL_ORDER, atol=RTOL_ORDER * c * scale)
    assert_allclose(scaled.tau, base.tau, rtol=RTOL_ORDER)
    assert_allclose(scaled.alpha, base.alpha, rtol=RTOL_ORDER)
    assert_allclose(scaled.beta, c**2 * base.beta, rtol=RTOL_ORDER, atol=RTOL_ORDER * (c * scale) ** 2 * len(rewards))


# --- bad input --------------------------------------------------------------

GOOD_PRIOR = dict(theta=0.0, tau=1.0, alpha=2.0, beta=1.0)
GOOD_STATS = dict(count=3.0, mean=0.5, m2=1.0)

BAD_PRIORS = [
    ("tau", 0.0), ("tau", -1.0), ("alpha", 0.0), ("alpha", -2.0), ("beta", 0.0), ("beta", -1e-9),
    ("theta", np.nan), ("theta", np.inf), ("tau", np.inf),
]
BAD_STATS = [("count", -1.0), ("m2", -1e-3), ("mean", np.nan), ("count", np.inf)]


@pytest.mark.parametrize("field, value", BAD_PRIORS)
def test_invalid_prior_parameters_raise_naming_the_parameter(field, value):
    prior = NormalGamma(**{**GOOD_PRIOR, field: value})
    for call in (
        prior.validate,
        lambda: posterior(prior, RewardStats(**GOOD_STATS)),
        lambda: mean_marginal(prior),
        lambda: predictive(prior),
    ):
        with pytest.raises(ValueError, match=field):
            call()


@pytest.mark.parametrize("field, value", BAD_STATS)
def test_invalid_stats_raise_naming_the_statistic(field, value):
    stats_ = RewardStats(**{**GOOD_STATS, field: value})
    with pytest.raises(ValueError, match=field):
        stats_.validate()
    with pytest.raises(ValueError, match=field):
        posterior(NormalGamma(**GOOD_PRIOR), stats_)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_rewards_raise(bad):
    with pytest.raises(ValueError, match="rewards"):
        reward_stats(np.array([0.0, bad, 1.0]))


def test_reward_stats_rejects_scalars_and_bad_axes():
    with pytest.raises(ValueError, match="rewards"):
        reward_stats(1.0)
    with pytest.raises(ValueError, match="axis"):
        reward_stats(np.zeros((2, 3)), axis=2)


def test_mismatched_shapes_raise_naming_the_arrays():
    with pytest.raises(ValueError, match="theta"):
        NormalGamma(np.zeros(3), np.ones(4), 2.0, 1.0).validate()
    with pytest.raises(ValueError, match="count"):
        RewardStats(np.ones(2), np.zeros(3), np.zeros(3)).validate()
    with pytest.raises(ValueError, match="stats.count"):
        posterior(NormalGamma(np.zeros(3), 1.0, 2.0, 1.0), RewardStats(np.ones(4), np.zeros(4), np.zeros(4)))


def test_predictive_rejects_a_non_positive_number_of_rewards():
    with pytest.raises(ValueError, match="num"):
        predictive(NormalGamma(**GOOD_PRIOR), 0)


# --------------------------------------------------------------------------- marginal likelihood, predictive, simulation

from btlt_ppl.inference.normal_gamma import (  # noqa: E402
    log_gamma_half_ratio,
    log_marginal_likelihood,
    log_predictive_density,
    sample_reward_stats,
)


def test_log_gamma_half_ratio_matches_scipy_across_the_series_switch():
    from scipy.special import poch

    a = np.concatenate([np.geomspace(0.05, 19.9, 40), [20.0], np.geomspace(20.01, 1e7, 60)])
    # scipy's Pochhammer symbol Gamma(a + 1/2)/Gamma(a) is exact to ~2e-12 in
    # log at every a (checked against 40-digit mpmath once), unlike the
    # difference of two log-gammas, which loses digits past 1e4.
    assert_allclose(log_gamma_half_ratio(a), np.log(poch(a, 0.5)), rtol=1e-12, atol=5e-12)


def test_log_gamma_half_ratio_is_accurate_in_float32_where_the_difference_of_log_gammas_is_not():
    from scipy.special import gammaln

    a = np.array([5002.0, 20_000.0, 1e6])
    exact = gammaln(a + 0.5) - gammaln(a)
    got = np.asarray(log_gamma_half_ratio(jnp.asarray(a, jnp.float32)), np.float64)
    # float32 resolves 6e-8 relative of a value near 4-7: 1e-6 absolute.
    assert_allclose(got, exact, atol=1e-6)
    naive = np.asarray(
        jax.scipy.special.gammaln(jnp.asarray(a + 0.5, jnp.float32)) - jax.scipy.special.gammaln(jnp.asarray(a, jnp.float32))
    )
    assert np.max(np.abs(naive - exact)) > 1e-3


@pytest.mark.parametrize("num", [1, 2, 7])
def test_log_marginal_likelihood_is_the_scipy_multivariate_t_of_the_rewards(num):
    ng = NormalGamma(0.4, 2.5, 3.0, 1.7)
    rewards = np.random.default_rng(num).normal(0.3, 1.2, num)
    shape = ng.beta / ng.alpha * (np.eye(num) + 1 / ng.tau)
    want = stats.multivariate_t(loc=np.full(num, ng.theta), shape=shape, df=2 * ng.alpha).logpdf(rewards)
    assert_allclose(log_marginal_likelihood(ng, reward_stats(rewards)), want, rtol=1e-12, atol=1e-12)


def test_log_marginal_likelihood_of_no_rewards_is_zero_and_the_chain_rule_holds():
    ng = NormalGamma(-1.0, 0.5, 2.2, 0.8)
    assert float(log_marginal_likelihood(ng, empty_stats())) == 0.0
    rewards = np.random.default_rng(0).normal(size=12)
    chain, stats_ = 0.0, empty_stats()
    for r in rewards:
        chain += float(log_predictive_density(posterior(ng, stats_), r))
        stats_ = add_reward(stats_, r)
    assert_allclose(chain, log_marginal_likelihood(ng, reward_stats(rewards)), rtol=1e-12)


def test_log_predictive_density_is_the_scipy_student_t_predictive():
    ng = NormalGamma(2.0, 3.0, 4.5, 2.5)
    x = np.linspace(-5, 9, 11)
    scale = np.sqrt(ng.beta * (ng.tau + 1) / (ng.alpha * ng.tau))
    assert_allclose(log_predictive_density(ng, x), stats.t.logpdf(x, 2 * ng.alpha, ng.theta, scale), rtol=1e-12)


def test_sampled_reward_statistics_have_the_exact_marginal_laws():
    # Given (M, lambda): rbar ~ N(M, 1/(n lambda)) and m2 ~ chi2_{n-1}/lambda. Over
    # (M, lambda) ~ NG: rbar ~ t_{2a}(theta, sqrt(b/a (1/tau + 1/n))) and
    # m2 a / (b (n - 1)) ~ F(n - 1, 2a). KS tests at level 1e-3 each.
    ng = NormalGamma(1.0, 2.0, 3.0, 2.0)
    n = 5.0
    _, _, drawn = sample_reward_stats(jax.random.key(0), ng, jnp.full(20_000, n))
    assert np.all(np.asarray(drawn.count) == n)
    rbar = stats.t(2 * ng.alpha, ng.theta, np.sqrt(ng.beta / ng.alpha * (1 / ng.tau + 1 / n)))
    assert stats.kstest(np.asarray(drawn.mean), rbar.cdf).pvalue > 1e-3
    f = np.asarray(drawn.m2) * ng.alpha / (ng.beta * (n - 1))
    assert stats.kstest(f, stats.f(n - 1, 2 * ng.alpha).cdf).pvalue > 1e-3
    # The same test catches a law with the wrong spread (a negative control).
    assert stats.kstest(1.5 * f, stats.f(n - 1, 2 * ng.alpha).cdf).pvalue < 1e-3


def test_sampled_statistics_of_no_rewards_are_zero():
    _, _, drawn = sample_reward_stats(jax.random.key(1), NormalGamma(0.0, 1.0, 2.0, 1.0), jnp.array([0.0, 1.0]))
    assert float(drawn.mean[0]) == 0.0 and float(drawn.m2[0]) == 0.0 and float(drawn.m2[1]) == 0.0
