"""Empirical and subjective priors against brute-force numpy and scipy computations."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import stats

from btlt_ppl import NormalGamma, reward_stats
from btlt_ppl.inference import (
    across_library_prior,
    subjective_prior,
    task_frequency_log_prior,
    within_task_prior,
)
from btlt_ppl.inference.priors import MIN_VARIANCE

# Float64 sums of a few hundred O(1) rewards in different orders: ~1e-13 apart.
RTOL = 1e-10

rng = np.random.default_rng(7)


def test_subjective_prior_broadcasts_the_given_parameters():
    ng = subjective_prior(1.5, 2.0, 3.0, 4.0, shape=(2, 3))
    assert all(v.shape == (2, 3) for v in ng)
    assert_allclose([v[1, 2] for v in ng], [1.5, 2.0, 3.0, 4.0], rtol=0)


@pytest.mark.parametrize("field, value", [("tau", 0.0), ("alpha", -1.0), ("beta", 0.0), ("theta", np.nan)])
def test_subjective_prior_rejects_invalid_parameters(field, value):
    with pytest.raises(ValueError, match=field):
        subjective_prior(**{field: value})


def pair_rewards(num_states=3, num_actions=4):
    """Ragged raw rewards per pair (one pair unvisited, one constant)."""
    counts = rng.integers(1, 30, (num_states, num_actions))
    counts[0, 0] = 0
    rewards = [[rng.normal(rng.normal(0, 3), rng.uniform(0.1, 2), counts[s, a]) for a in range(num_actions)]
               for s in range(num_states)]
    rewards[1][2] = np.full(counts[1, 2], -3.0)
    return rewards


def stats_of(rewards):
    per_pair = [[reward_stats(r) if r.size else reward_stats(np.zeros(0)) for r in row] for row in rewards]
    return type(per_pair[0][0])(*(np.array([[getattr(p, f) for p in row] for row in per_pair], dtype=float)
                                  for f in ("count", "mean", "m2")))


def test_within_task_prior_equals_brute_force_leave_one_out():
    rewards = pair_rewards()
    tau, alpha = 2.5, 3.0
    got = within_task_prior(stats_of(rewards), tau=tau, alpha=alpha)
    for s, a in np.ndindex(3, 4):
        others = np.concatenate([r for (i, j), r in np.ndenumerate(np.array(rewards, dtype=object)) if (i, j) != (s, a)])
        variance = max(np.var(others, ddof=1), MIN_VARIANCE)
        assert_allclose(got.theta[s, a], np.mean(others), rtol=RTOL)
        assert_allclose(got.tau[s, a], tau, rtol=0)
        assert_allclose(got.alpha[s, a], alpha, rtol=0)
        # E[S^2] = beta / (alpha - 1) is the pooled sample variance of the other pairs.
        assert_allclose(got.beta[s, a] / (alpha - 1), variance, rtol=RTOL)


def test_within_task_prior_pools_each_task_separately():
    tasks = [stats_of(pair_rewards()) for _ in range(2)]
    batched = within_task_prior(type(tasks[0])(*(np.stack(f) for f in zip(*tasks))))
    for i, task in enumerate(tasks):
        for got, want in zip(batched, within_task_prior(task)):
            assert_allclose(got[i], want, rtol=1e-14)


def test_within_task_prior_floors_the_variance_of_constant_rewards():
    constant = reward_stats(np.full((2, 2, 5), -3.0))
    ng = within_task_prior(constant, alpha=2.0)
    assert_allclose(ng.beta, MIN_VARIANCE, rtol=0)


def random_library(num_tasks=6, shape=(3, 4)):
    return NormalGamma(
        rng.normal(0, 2, (num_tasks, *shape)),
        rng.uniform(1, 50, (num_tasks, *shape)),
        rng.uniform(1.5, 40, (num_tasks, *shape)),
        rng.uniform(0.1, 30, (num_tasks, *shape)),
    )


def test_across_library_prior_averages_the_tasks_mean_and_noise():
    library = random_library()
    got = across_library_prior(library, tau=0.5, alpha=4.0)
    noise = stats.invgamma(library.alpha, scale=library.beta).mean().mean(axis=0)
    assert got.theta.shape == (3, 4)
    assert_allclose(got.theta, library.theta.mean(axis=0), rtol=RTOL)
    assert_allclose(got.beta / (4.0 - 1), noise, rtol=RTOL)
    assert_allclose(got.tau, 0.5, rtol=0)


def test_across_library_prior_moment_matches_the_spread_of_the_means():
    library = random_library()
    got = across_library_prior(library, alpha=3.0)
    noise = stats.invgamma(library.alpha, scale=library.beta).mean().mean(axis=0)
    # Var[M_i] from scipy's Student-t marginal; the spread by the law of total variance.
    var_m = stats.t(2 * library.alpha, library.theta, np.sqrt(library.beta / (library.alpha * library.tau))).var()
    spread = np.var(library.theta, axis=0) + var_m.mean(axis=0)
    assert_allclose(got.tau, np.clip(noise / spread, 1e-2, 1e4), rtol=RTOL)
    # The prior variance of the mean, E[S^2] / tau_0, is the library's spread where unclipped.
    unclipped = (noise / spread > 1e-2) & (noise / spread < 1e4)
    assert unclipped.any()
    assert_allclose((got.beta / (3.0 - 1) / got.tau)[unclipped], spread[unclipped], rtol=RTOL)


def test_across_library_prior_is_strong_where_tasks_agree_and_weak_where_they_differ():
    theta = np.stack([np.array([-3.0, 5.0]), np.array([-3.0, -5.0])])
    one = np.ones_like(theta)
    prior = across_library_prior(NormalGamma(theta, 100.0 * one, 50.0 * one, 0.49 * one))
    # Wall pair: E[S^2] = 0.01 over Var[M] = 0.49 / (100 * 49) = 1e-4, tau_0 = 100.
    # Goal pair: the means differ by 10, tau_0 = 0.01 / 25 clipped to 1e-2.
    assert_allclose(prior.tau, [100.0, 1e-2], rtol=RTOL)


@pytest.mark.parametrize("kwargs, name", [(dict(tau="median"), "tau"), (dict(tau_range=(10.0, 1.0)), "tau_range"),
                                          (dict(tau=-1.0), "tau")])
def test_across_library_prior_rejects_bad_pseudo_counts(kwargs, name):
    with pytest.raises(ValueError, match=name):
        across_library_prior(random_library(), **kwargs)


def test_empirical_priors_reject_alpha_at_most_one():
    stats_ = stats_of(pair_rewards())
    with pytest.raises(ValueError, match="alpha"):
        within_task_prior(stats_, alpha=1.0)
    library = NormalGamma(np.zeros(3), np.ones(3), np.array([2.0, 0.5, 2.0]), np.ones(3))
    with pytest.raises(ValueError, match="alpha"):
        across_library_prior(library)
    with pytest.raises(ValueError, match="tau"):
        within_task_prior(stats_, tau=0.0)


def test_within_task_prior_rejects_invalid_stats():
    stats_ = stats_of(pair_rewards())
    with pytest.raises(ValueError, match="m2"):
        within_task_prior(stats_._replace(m2=-stats_.m2 - 1))


def test_task_frequency_log_prior_is_the_dirichlet_predictive():
    counts = np.array([0.0, 3.0, 10.0, 1.0])
    got = task_frequency_log_prior(counts, concentration=0.5)
    # The Dirichlet-multinomial predictive of one more draw (scipy, n = 1).
    for i in range(4):
        x = np.eye(4)[i]
        assert_allclose(np.exp(got[i]), stats.dirichlet_multinomial.pmf(x, counts + 0.5, 1), rtol=RTOL)
    assert_allclose(task_frequency_log_prior(np.zeros(5)), np.full(5, -np.log(5)), rtol=RTOL)


@pytest.mark.parametrize(
    "counts, concentration, name",
    [([1.0, -1.0], 1.0, "counts"), ([1.0, np.nan], 1.0, "counts"), ([1.0, 2.0], 0.0, "concentration"),
     (np.ones((2, 2)), 1.0, "counts"), ([], 1.0, "counts")],
)
def test_task_frequency_log_prior_rejects_bad_input(counts, concentration, name):
    with pytest.raises(ValueError, match=name):
        task_frequency_log_prior(np.asarray(counts), concentration)
