"""simuk, ArviZ's SBC tool, runs on every model in models/, and the assertions take its output."""

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest
import simuk
from numpyro.infer import NUTS, DiscreteHMCGibbs

from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.models.normal_gamma import normal_gamma_model
from btlt_ppl.models.task_identity import task_identity_model
from btlt_ppl.testing import assert_sbc_uniform

PRIOR = NormalGamma(0.0, 1.0, 3.0, 2.0)
NUM_SIMULATIONS = 3
SAMPLE = {"num_warmup": 50, "num_samples": 40, "progress_bar": False}


def _ranks_in_range(sbc, num_draws):
    ranks = sbc.simulations["prior_sbc"].to_dataset()
    for name, value in ranks.data_vars.items():
        assert value.sizes["draw"] == NUM_SIMULATIONS, name
        assert 0 <= int(value.min()) and int(value.max()) <= num_draws, name
    return ranks


def test_simuk_runs_on_the_normal_gamma_model_and_assert_sbc_uniform_takes_its_output():
    sbc = simuk.SBC(
        NUTS(normal_gamma_model),
        num_simulations=NUM_SIMULATIONS,
        sample_kwargs=dict(SAMPLE),
        seed=0,
        data_dir={"prior": PRIOR, "num_obs": 8, "reward": np.zeros(8)},
        progress_bar=False,
    )
    sbc.run_simulations()
    ranks = _ranks_in_range(sbc, SAMPLE["num_samples"])
    assert set(ranks.data_vars) == {"mean", "precision"}
    result = assert_sbc_uniform(sbc.simulations, SAMPLE["num_samples"], num_bins=2)
    assert set(result.names) == {"mean", "precision"} and result.counts.sum(axis=1).tolist() == [3, 3]


@pytest.mark.slow
def test_simuk_runs_on_the_task_identity_model():
    # simuk builds a new MCMC per replication, so DiscreteHMCGibbs compiles
    # three times: minutes on a loaded 2-core machine (.ci/run runs slow tests).
    library = NormalGamma(
        jnp.array([[0.0, 1.0], [2.0, -1.0]]), jnp.full((2, 2), 5.0), jnp.full((2, 2), 3.0), jnp.full((2, 2), 2.0)
    )
    key_index = jnp.array([0, 1, 1, 0, 1])
    sbc = simuk.SBC(
        DiscreteHMCGibbs(NUTS(task_identity_model)),
        num_simulations=NUM_SIMULATIONS,
        sample_kwargs=dict(SAMPLE),
        seed=1,
        data_dir={"library": library, "key_index": key_index, "reward": np.zeros(5)},
        progress_bar=False,
    )
    sbc.run_simulations()
    ranks = _ranks_in_range(sbc, SAMPLE["num_samples"])
    assert {"task", "mean", "precision"} <= set(ranks.data_vars)


def test_a_model_whose_observed_argument_is_not_named_after_its_site_is_refused_by_simuk():
    # Negative control: the old signature, obs= for the site "reward".
    def old_style(prior, num_obs=None, obs=None):
        precision = numpyro.sample("precision", dist.Gamma(prior.alpha, prior.beta))
        mean = numpyro.sample("mean", dist.Normal(prior.theta, 1 / jnp.sqrt(prior.tau * precision)))
        with numpyro.plate("obs", num_obs if obs is None else len(obs)):
            numpyro.sample("reward", dist.Normal(mean, 1 / jnp.sqrt(precision)), obs=obs)

    with pytest.raises(ValueError, match="no observed variables we can condition on"):
        simuk.SBC(NUTS(old_style), num_simulations=2, data_dir={"prior": PRIOR, "num_obs": 8, "obs": np.zeros(8)})
