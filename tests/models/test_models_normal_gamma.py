"""The NumPyro normal-gamma program: its density, its plate and its NUTS sampler."""

import jax
import numpy as np
from numpy.testing import assert_allclose
from numpyro import handlers
from numpyro.infer import Predictive
from numpyro.infer.util import log_density
from scipy import stats

from btlt_ppl import NormalGamma
from btlt_ppl.models.normal_gamma import normal_gamma_model, sample_nuts

PRIOR = NormalGamma(0.5, 2.0, 3.0, 1.5)


def test_log_joint_equals_the_scipy_normal_gamma_density():
    obs = np.array([0.1, -0.4, 2.0, 0.7])
    m, lam = 0.3, 1.7
    got, _ = log_density(normal_gamma_model, (PRIOR,), {"reward": obs}, {"mean": m, "precision": lam})
    theta, tau, alpha, beta = PRIOR
    want = (
        stats.gamma.logpdf(lam, alpha, scale=1 / beta)
        + stats.norm.logpdf(m, theta, (tau * lam) ** -0.5)
        + stats.norm.logpdf(obs, m, lam**-0.5).sum()
    )
    # float64 sums of four O(1) terms.
    assert_allclose(got, want, rtol=1e-12)


def test_rewards_sit_in_the_named_plate_obs():
    trace = handlers.trace(handlers.seed(normal_gamma_model, 0)).get_trace(PRIOR, num_obs=5)
    assert [f.name for f in trace["reward"]["cond_indep_stack"]] == ["obs"]
    assert trace["reward"]["value"].shape == (5,)
    assert_allclose(trace["variance"]["value"], 1 / trace["precision"]["value"], rtol=1e-15)


def test_prior_predictive_generates_num_obs_rewards_per_draw():
    draws = Predictive(normal_gamma_model, num_samples=3)(jax.random.key(0), PRIOR, num_obs=7)
    assert draws["reward"].shape == (3, 7)
    assert draws["mean"].shape == draws["precision"].shape == (3,)


def test_sample_nuts_reuses_one_compilation_for_new_data_and_keys():
    # The default sizes and 50 rewards are the conjugacy suite's: one compilation serves both.
    rng = np.random.default_rng(0)
    first = sample_nuts(jax.random.key(0), PRIOR, rng.normal(size=50))
    compiled = sample_nuts._cache_size()
    second = sample_nuts(jax.random.key(1), PRIOR._replace(theta=-1.0), rng.normal(size=50))
    assert sample_nuts._cache_size() == compiled
    assert set(first) == {"mean", "precision", "variance", "diverging"}
    assert all(v.shape == (2, 1000) for v in second.values())
    assert not np.allclose(first["mean"], second["mean"])


def test_sample_nuts_vmaps_over_replications():
    # Simulation-based calibration runs many replications in one compiled call.
    keys = jax.random.split(jax.random.key(3), 3)
    obs = np.random.default_rng(1).normal(size=(3, 8))
    draws = jax.vmap(lambda k, o: sample_nuts(k, PRIOR, o, num_warmup=20, num_samples=10, num_chains=1))(keys, obs)
    assert draws["mean"].shape == (3, 1, 10)
    assert np.all(np.isfinite(draws["precision"])) and np.all(draws["precision"] > 0)
