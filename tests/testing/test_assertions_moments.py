"""assert_matches_mcmc on standard deviations and quantiles, with ArviZ's MCSE for each."""

import arviz as az
import numpy as np
import pytest
from scipy import stats

from btlt_ppl.testing import assert_matches_mcmc, mcmc_z_test

# Independent normal draws N(1, 2^2): exact mean, sd and quantiles from scipy.
DRAWS = np.random.default_rng(11).normal(1.0, 2.0, size=(2, 2000))
QUANTILES = {p: {"x": stats.norm.ppf(p, 1.0, 2.0)} for p in (0.05, 0.5, 0.95)}


def test_correct_sd_and_quantiles_pass_with_arviz_mcse():
    result = assert_matches_mcmc({"x": 1.0}, {"x": DRAWS}, sd={"x": 2.0}, quantiles=QUANTILES)
    assert result.names == ("x", "sd(x)", "q0.05(x)", "q0.5(x)", "q0.95(x)")
    # The MCSEs are ArviZ's, method by method.
    # rtol 1e-12: the same formula, its float64 sums taken in another order (1.9e-15 measured at stop 30).
    np.testing.assert_allclose(result.mcse[0], az.mcse(DRAWS, method="mean"), rtol=1e-12)
    np.testing.assert_allclose(result.mcse[1], az.mcse(DRAWS, method="sd"))
    np.testing.assert_allclose(result.mcse[4], az.mcse(DRAWS, method="quantile", prob=0.95))
    np.testing.assert_allclose(result.estimate[1], DRAWS.std(ddof=1))
    np.testing.assert_allclose(result.estimate[4], np.quantile(DRAWS, 0.95))


def test_mean_mcse_is_arvizs_on_autocorrelated_draws_of_every_element():
    # The mean's MCSE is computed from the ESS it reports (one ESS pass, not
    # two); it must still be az.mcse's, element by element, where the
    # autocorrelation makes the ESS far below the number of draws.
    rng = np.random.default_rng(12)
    draws = np.zeros((3, 400, 2, 3))
    for t in range(1, 400):
        draws[:, t] = 0.9 * draws[:, t - 1] + rng.normal(size=(3, 2, 3))
    result = mcmc_z_test({"x": np.zeros((2, 3))}, {"x": draws})
    # rtol 1e-12: float64 rounding of sums in another order, as above.
    np.testing.assert_allclose(result.mcse, np.ravel(az.mcse(draws, method="mean")), rtol=1e-12)
    np.testing.assert_allclose(result.ess, np.ravel(az.ess(draws, method="mean")), rtol=1e-12)
    assert np.all(result.ess < 0.2 * draws.shape[0] * draws.shape[1])


def test_a_sampler_with_the_right_mean_and_the_wrong_spread_passes_on_means_and_fails_on_sd():
    # Planted bug: draws 25 % too wide. The mean test cannot see it (the z of
    # the mean is noise), the sd and tail quantiles are many MCSE off.
    wide = 1.0 + 1.25 * (DRAWS - 1.0)
    assert mcmc_z_test({"x": 1.0}, {"x": wide}).passed
    with pytest.raises(AssertionError, match=r"sd\(x\): expected 2, MCMC sd 2\.[45]"):
        assert_matches_mcmc({"x": 1.0}, {"x": wide}, sd={"x": 2.0})
    with pytest.raises(AssertionError, match=r"q0\.95\(x\)"):
        assert_matches_mcmc(None, {"x": wide}, quantiles=QUANTILES)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"quantiles": {1.5: {"x": 0.0}}}, ValueError, "probabilities in \\(0, 1\\)"),
        ({"quantiles": [0.5]}, TypeError, "quantiles must map"),
        ({}, ValueError, "at least one of exact, sd and quantiles"),
    ],
)
def test_bad_quantile_arguments_raise(kwargs, error, message):
    with pytest.raises(error, match=message):
        mcmc_z_test(None, {"x": DRAWS}, **kwargs)
