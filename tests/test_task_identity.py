"""The task-identity NumPyro models: exact log densities and the MCMC-versus-exact suite."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from btlt_ppl.models.task_identity import (
    joint_log_likelihood,
    sample_task_identity,
    task_identity_joint_enumerated_model,
    task_identity_joint_model,
    task_identity_model,
)
from btlt_ppl.validation._result import failed_checks
from btlt_ppl.validation.task_identity import scenario, task_identity_conjugacy
from numpyro.infer import Predictive
from numpyro.infer.util import log_density
from scipy import integrate, stats
from scipy.special import logsumexp

from btlt_ppl import NormalGamma
from btlt_ppl.localize import btlt_log_likelihood

# Exact log densities of a handful of float64 terms: 1e-10 relative is far
# above their rounding (~1e-15) and far below any modelling error.
RTOL = 1e-10

DATA = scenario(0)
LIBRARY = NormalGamma(*(jnp.asarray(x) for x in DATA.library))
LOG_PRIOR = jnp.log(jnp.array([0.1, 0.2, 0.3, 0.4]))


def test_marginal_model_log_density_is_the_log_prior_plus_the_btlt_likelihood():
    count, target_mean = jnp.asarray(DATA.count), jnp.asarray(DATA.target_mean)
    want = np.asarray(
        LOG_PRIOR + btlt_log_likelihood(LIBRARY, NormalGamma(target_mean, 1.0, 2.0, 1.0), count)
    )
    for task in range(4):
        got, _ = log_density(
            task_identity_model,
            (LIBRARY, count, LOG_PRIOR, target_mean),
            {},
            {"task": jnp.asarray(task)},
        )
        np.testing.assert_allclose(got, want[task], rtol=RTOL)


def joint_inputs():
    visited = DATA.count >= 1
    library = NormalGamma(*(x[:, visited] for x in LIBRARY))
    return (
        library,
        jnp.asarray(DATA.count[visited]),
        jnp.asarray(DATA.obs_scale[visited]),
        jnp.asarray(DATA.sample_mean[visited]),
    )


def test_enumerated_joint_model_sums_the_discrete_joint_model_over_tasks():
    library, count, obs_scale, sample_mean = joint_inputs()
    mu = sample_mean + 0.3
    args = (library, count, obs_scale, LOG_PRIOR, sample_mean)
    per_task = [
        float(
            log_density(task_identity_joint_model, args, {}, {"task": jnp.asarray(i), "mu": mu})[0]
        )
        for i in range(4)
    ]
    got, trace = log_density(task_identity_joint_enumerated_model, args, {}, {"mu": mu})
    np.testing.assert_allclose(got, logsumexp(per_task), rtol=RTOL)
    np.testing.assert_allclose(
        trace["task_probs"]["value"], np.exp(np.array(per_task) - logsumexp(per_task)), rtol=1e-9
    )


def marginal_density_by_quadrature(r, theta, s, sigma):
    r""":math:`\int N(\mu; \theta, s^2) N(r; \mu, \sigma^2) d\mu` by adaptive quadrature."""
    density, _ = integrate.quad(
        lambda mu: stats.norm.pdf(mu, theta, s) * stats.norm.pdf(r, mu, sigma),
        -np.inf,
        np.inf,
        epsabs=0,
        epsrel=1e-12,
    )
    return density


def test_joint_log_likelihood_integrates_the_latent_mean_out():
    library, count, obs_scale, sample_mean = joint_inputs()
    got = np.asarray(joint_log_likelihood(library, count, obs_scale, sample_mean))
    scale = np.sqrt(library.beta / (library.alpha * count))
    want = [
        sum(
            np.log(
                marginal_density_by_quadrature(
                    float(sample_mean[p]),
                    float(library.theta[i, p]),
                    float(scale[i, p]),
                    float(obs_scale[p]),
                )
            )
            for p in range(len(count))
        )
        for i in range(4)
    ]
    # quad's requested relative error of 1e-12 per pair bounds the tolerance.
    np.testing.assert_allclose(got, want, rtol=1e-10)


def test_prior_predictive_draws_the_task_from_the_prior():
    predictive = Predictive(task_identity_model, num_samples=4000)
    tasks = predictive(jax.random.key(0), LIBRARY, jnp.asarray(DATA.count), LOG_PRIOR)["task"]
    # 4000 multinomial draws: 5 standard errors of the largest cell (p = 0.4) is 0.039.
    np.testing.assert_allclose(np.bincount(tasks, minlength=4) / 4000, np.exp(LOG_PRIOR), atol=0.04)


SIZES = {"num_warmup": 300, "num_samples": 1000, "num_chains": 2}


@pytest.mark.parametrize("case", ["marginal_gibbs", "joint_nuts"])
def test_mcmc_agrees_with_the_exact_task_posterior(case):
    result = task_identity_conjugacy(case, seed=1, **SIZES)
    assert failed_checks(result) == []
    np.testing.assert_allclose(result.exact.sum(), 1.0, rtol=1e-12)


def test_a_wrong_closed_form_fails_the_suite():
    def forgets_the_count(library, target, count):
        return btlt_log_likelihood(library, target, jnp.ones_like(count))

    result = task_identity_conjugacy(
        "marginal_gibbs", seed=1, log_likelihood_fn=forgets_the_count, **SIZES
    )
    assert "z_below_4" in failed_checks(result)


def test_bad_suite_arguments_are_refused():
    with pytest.raises(ValueError, match="case must be one of"):
        task_identity_conjugacy("exact")
    with pytest.raises(ValueError, match="num_samples must be a positive integer"):
        task_identity_conjugacy(num_samples=0)
    with pytest.raises(ValueError, match="sampler must be one of"):
        sample_task_identity(jax.random.key(0), task_identity_model, "gibbs")
