"""The vectorised ESS of the mean against ArviZ's own ``az.ess(method="mean")``, bit for bit."""

import arviz as az
import numpy as np
import pytest
from ar1 import ar1_chains

from btlt_ppl.testing.ess import ess_mean

# Shapes from the fewest draws ArviZ accepts (4) to 8 split chains, odd and
# even draws; correlations that end Geyer's positive sequence at the first
# pair (alternating draws), early (white noise), late or at the chain's end
# (rho 0.99 over 5 to 50 draws), and with noisy pair sums that the monotone
# sequence lowers.
SHAPES = [(1, 4), (2, 5), (3, 6), (1, 7), (3, 9), (2, 20), (8, 50), (2, 500), (4, 1000)]
RHOS = [-0.95, -0.6, 0.0, 0.8, 0.99]


@pytest.mark.parametrize("shape", SHAPES, ids=str)
def test_ess_mean_is_arvizs_bit_for_bit(shape):
    rng = np.random.default_rng(sum(shape))
    for rho in RHOS:
        draws = ar1_chains(rng, (*shape, 40), rho)
        np.testing.assert_array_equal(ess_mean(draws), az.ess(draws, method="mean"), err_msg=f"rho {rho}")


def test_ess_mean_is_arvizs_where_the_first_pair_sum_is_not_positive_and_in_blocks():
    rng = np.random.default_rng(1)
    # Alternating draws: lag-1 autocorrelation about -1, so 1 + rho_1 <= 0 in some quantities.
    alternating = np.where(np.arange(60) % 2, 1.0, -1.0)[None, :, None] + 1e-3 * rng.normal(size=(2, 60, 30))
    # 2,500 quantities: three blocks of ess_mean's 1,024, the last one short.
    many = ar1_chains(rng, (2, 30, 2500), 0.5)
    for draws in (alternating, many):
        np.testing.assert_array_equal(ess_mean(draws), az.ess(draws, method="mean"))


def test_constant_nan_float32_and_short_draws_are_arvizs():
    rng = np.random.default_rng(2)
    draws = rng.normal(size=(2, 50, 3))
    draws[..., 1] = 4.0
    np.testing.assert_array_equal(ess_mean(draws), az.ess(draws, method="mean"))
    assert ess_mean(draws)[1] == 100
    np.testing.assert_array_equal(ess_mean(draws.astype(np.float32)), az.ess(draws.astype(np.float32), method="mean"))
    with_nan = draws.copy()
    with_nan[0, 3, 2] = np.nan
    np.testing.assert_array_equal(ess_mean(with_nan), az.ess(with_nan, method="mean"))
    assert np.isnan(ess_mean(with_nan)[2])
    assert np.all(np.isnan(ess_mean(draws[:, :3])))
    with pytest.raises(ValueError, match=r"draws must have shape \[chain, draw, ...\]"):
        ess_mean(np.zeros(5))
