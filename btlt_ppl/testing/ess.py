r"""ArviZ's effective sample size of the mean, computed for many quantities at once.

:func:`arviz.ess` with ``method="mean"`` loops over the quantities in
Python, about 1 ms each: :func:`~btlt_ppl.testing.mcmc_z_test` over 20,000
quantities spent 17-18 s there in one process (1.7-2.6 s with
:func:`ess_mean`, back to back), and the slow suite's two
200,000-replication rate tests 255 and 351 s in CI (41 and 209 s with it). :func:`ess_mean` is the same computation
(``arviz_stats.base.diagnostics._ess_mean``) on a block of quantities at
a time: split each chain in two halves, autocovariances :math:`\hat\gamma_{c,t}`
of every split chain by FFT, and

.. math::

    \hat\rho_t = 1 - \frac{W - \bar\gamma_t}{\widehat{\mathrm{var}}^+},
    \qquad
    \hat\tau = -1 + 2 \sum_{t < 2J} \hat\rho'_t + \hat\rho'_{2J},
    \qquad
    \mathrm{ESS} = \frac{M N}{\max(\hat\tau, 1/\log_{10}(M N))},

with :math:`W` the mean within-chain variance, :math:`\bar\gamma_t` the
autocovariance at lag :math:`t` averaged over the :math:`M` split chains of
:math:`N` draws, :math:`J` the first pair :math:`(\hat\rho_{2j}, \hat\rho_{2j+1})`
whose sum is not positive (Geyer's initial positive sequence) and
:math:`\hat\rho'` the pairs made non-increasing (Geyer's initial monotone
sequence: a running minimum of the pair sums). The float64 operations are
ArviZ's, in ArviZ's order, so the values are ArviZ's bit for bit
(``tests/testing/test_ess.py``). Draws with a NaN, or with fewer than four
draws per chain, go to :func:`arviz.ess` itself.
"""

from __future__ import annotations

import arviz as az
import numpy as np
from arviz_stats.base import array_stats

__all__ = ["ess_mean"]

#: Quantities per block: 1,024 quantities of 8 split chains x 500 draws hold
#: about 70 MB of FFT coefficients.
BLOCK = 1024


def ess_mean(draws) -> np.ndarray:
    """``arviz.ess(draws, method="mean")`` for ``draws`` of shape ``[chain, draw, *shape]``, of shape ``shape``."""
    draws = np.asarray(draws, dtype=float)
    if draws.ndim < 2:
        raise ValueError(f"draws must have shape [chain, draw, ...]; got shape {draws.shape}")
    num_chains, num_draws = draws.shape[:2]
    shape = draws.shape[2:]
    if num_draws < 4 or np.isnan(draws).any():
        return np.asarray(az.ess(draws, method="mean"), dtype=float).reshape(shape)
    quantities = np.moveaxis(draws.reshape(num_chains, num_draws, -1), -1, 0)
    out = np.concatenate(
        [_ess_split(quantities[i : i + BLOCK]) for i in range(0, quantities.shape[0], BLOCK)]
    )
    return out.reshape(shape)


def _ess_split(block: np.ndarray) -> np.ndarray:
    """The mean's ESS of each ``[quantity, chain, draw]`` row, chains split in halves as ArviZ does."""
    half = block.shape[-1] // 2
    split = np.concatenate((block[..., :half], block[..., -half:]), axis=1)
    num_quantities, num_chains, n = split.shape
    size = num_chains * n
    # Every reduction runs on a 2-D [rows, axis] array, as in ArviZ: numpy
    # sums the reduced axis of a 3-D array in another order. ArviZ's own
    # autocovariances (by FFT) of the [quantity x chain, draw] rows:
    acov = array_stats.autocov(split.reshape(-1, n), axis=-1).reshape(split.shape)
    chain_mean = split.reshape(-1, n).mean(1).reshape(num_quantities, num_chains)
    mean_acov = np.moveaxis(acov, 1, -1).reshape(-1, num_chains).mean(1).reshape(num_quantities, n)
    mean_var = mean_acov[:, 0] * n / (n - 1.0)
    var_plus = mean_var * (n - 1.0) / n
    if num_chains > 1:
        var_plus += np.var(chain_mean, axis=-1, ddof=1)
    with np.errstate(invalid="ignore", divide="ignore"):  # constant rows: ArviZ's answer is set below
        rho = 1.0 - (mean_var[:, None] - mean_acov) / var_plus[:, None]
    rho[:, 0] = 1.0

    # Geyer's initial positive sequence: pair j = (rho[2j], rho[2j+1]); ArviZ
    # computes pair j >= 1 while 2j - 1 < n - 3 and every earlier pair's sum
    # is positive, and stores a pair whose sum is >= 0.
    last_pair = (n - 3) // 2
    num_pairs = max(last_pair, 0) + 1
    pairs = rho[:, : 2 * num_pairs].reshape(num_quantities, num_pairs, 2)
    pair_sum = pairs[..., 0] + pairs[..., 1]
    not_positive = ~(pair_sum > 0)
    first_not_positive = np.where(not_positive.any(1), not_positive.argmax(1), num_pairs)
    J = np.clip(np.minimum(last_pair, first_not_positive), 0, None)
    index = np.arange(num_pairs)
    kept = (index < J[:, None]) | ((index == J[:, None]) & (pair_sum >= 0))
    kept[:, 0] = True
    stored = np.where(kept[..., None], pairs, 0.0)
    # "improve estimation": the last computed even lag, if positive (for
    # J = 0 it is rho[0] = 1, already kept).
    rows = np.arange(num_quantities)
    last_even = pairs[rows, J, 0]
    stored[rows, J, 0] = np.where(last_even > 0, last_even, stored[rows, J, 0])

    # Geyer's initial monotone sequence over pairs 1..J-1: a pair whose sum
    # exceeds the previous pair's (as modified) becomes two halves of it.
    # Pairs 0..J-1 are kept pairs, so their sums are pair_sum.
    previous = np.roll(np.minimum.accumulate(pair_sum, axis=1), 1, axis=1)
    lowered = (index >= 1) & (index < J[:, None]) & (pair_sum > previous)
    stored = np.where(lowered[..., None], (previous / 2.0)[..., None], stored)

    # tau = -1 + 2 sum(rho'[:2J]) + rho'[2J], the sum over rows of one J at a
    # time: a row sum of a 2-D array is numpy's pairwise sum of that prefix,
    # as ArviZ's np.sum of it; zeros past 2J would change its rounding.
    flat = stored.reshape(num_quantities, 2 * num_pairs)
    tau = np.empty(num_quantities)
    for j in np.unique(J):
        group = J == j
        tau[group] = -1.0 + 2.0 * flat[group, : 2 * j].sum(1) + flat[group, 2 * j]
    tau = np.maximum(tau, 1 / np.log10(size))
    ess = size / tau
    ess[np.isnan(flat).any(1)] = np.nan
    constant = (split.max(axis=(1, 2)) - split.min(axis=(1, 2))) < np.finfo(float).resolution
    ess[constant] = size
    return ess
