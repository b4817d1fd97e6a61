r"""The exact-versus-MCMC comparison of the conjugacy suites, through the package's own published test.

Both conjugacy suites (:mod:`~btlt_ppl.validation.conjugacy`,
:mod:`~btlt_ppl.validation.task_identity`) compare MCMC estimates of
posterior expectations with closed forms by
:func:`btlt_ppl.testing.mcmc_z_test`, the test users call through
:func:`btlt_ppl.testing.assert_matches_mcmc`: for each of the :math:`m`
quantities

.. math::

    z = \frac{\hat q - q}{\mathrm{MCSE}(\hat q)}, \qquad
    p = 2 P(t_\nu > |z|), \qquad \nu = \mathrm{ESS}/3.5,

with ArviZ's MCSE and ESS of the mean, and the check passes iff every
:math:`p \ge \alpha / m` (Bonferroni: the family-wise false-alarm rate is at
most :math:`\alpha`).

A quantity whose draws are constant (a task the discrete sampler never, or
always, visits) has MCSE 0 and no z-test. Its p-value is then the exact
binomial tail of the observed run of :math:`N` equal indicators at the exact
probability :math:`p_0`: :math:`(1 - p_0)^N` for a task never drawn,
:math:`p_0^N` for a task always drawn (independent draws; autocorrelated
chains make such runs likelier, so a stuck chain fails sooner, not later).
Its ``z`` is shown with the i.i.d. binomial error
:math:`\sqrt{p_0 (1 - p_0) / N}` in place of the MCSE.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from btlt_ppl.testing import DEFAULT_ALPHA, mcmc_z_test

__all__ = ["MCMC_ALPHA", "NUM_MCMC_CASES", "SUITE_ALPHA", "McmcComparison", "compare_with_mcmc"]

#: Family-wise false-alarm rate of all the conjugacy suite's exact-versus-MCMC
#: comparisons together, one verdict of the report: the published default.
SUITE_ALPHA = DEFAULT_ALPHA

#: MCMC cases of the conjugacy suite: three normal-gamma datasets, and NUTS
#: and Gibbs on the task-identity model (enumeration is exact, not MCMC).
NUM_MCMC_CASES = 5

#: Family-wise false-alarm rate of one case (Bonferroni over the suite's cases).
MCMC_ALPHA = SUITE_ALPHA / NUM_MCMC_CASES


class McmcComparison(NamedTuple):
    r"""Per-quantity numbers of :func:`compare_with_mcmc`; arrays over the compared quantities.

    Parameters
    ----------
    estimate, mcse, ess, z, p_value : numpy.ndarray
        The MCMC estimate, its ArviZ MCSE and ESS (method ``"mean"``), the z
        and its two-sided p-value (module docstring).
    z_threshold : numpy.ndarray
        :math:`t_\nu^{-1}(1 - \alpha / (2m))`, the largest passing :math:`|z|`
        (NaN for a constant quantity, which is judged by its binomial tail).
    level : float
        :math:`\alpha / m`, the smallest passing p-value.
    passed : bool
        Every ``p_value >= level``.
    """

    estimate: np.ndarray
    mcse: np.ndarray
    ess: np.ndarray
    z: np.ndarray
    p_value: np.ndarray
    z_threshold: np.ndarray
    level: float
    passed: bool


def compare_with_mcmc(exact, draws, alpha: float = MCMC_ALPHA) -> McmcComparison:
    """Compare exact posterior expectations with the means of per-draw quantities.

    Parameters
    ----------
    exact : array_like, shape [m]
        The exact expectations.
    draws : array_like, shape [chain, draw, m]
        Per-draw quantities whose means estimate ``exact``.
    alpha : float
        The family-wise false-alarm rate, in (0, 1).

    Returns
    -------
    McmcComparison

    Raises
    ------
    ValueError
        For shapes that do not match, or what :func:`btlt_ppl.testing.mcmc_z_test` refuses.
    """
    exact = np.asarray(exact, dtype=float)
    draws = np.asarray(draws, dtype=float)
    if exact.ndim != 1 or draws.ndim != 3 or draws.shape[2] != exact.size:
        raise ValueError(
            f"draws must have shape [chain, draw, {exact.size}] for exact of shape [m]; got "
            f"{draws.shape} and {exact.shape}"
        )
    num_draws = draws.shape[0] * draws.shape[1]
    constant = np.all(draws == draws[:1, :1], axis=(0, 1))
    varying = np.flatnonzero(~constant)
    level = alpha / exact.size
    estimate = draws.mean(axis=(0, 1))
    mcse, ess, z, p_value, z_threshold = (np.full(exact.size, np.nan) for _ in range(5))
    if varying.size:
        # The p-values are per quantity; the Bonferroni level is over all m below.
        test = mcmc_z_test(exact[varying], draws[:, :, varying], alpha=alpha * varying.size / exact.size)
        mcse[varying], ess[varying], z[varying] = test.mcse, test.ess, test.z
        p_value[varying], z_threshold[varying] = test.p_value, test.threshold
    for i in np.flatnonzero(constant):
        seen = estimate[i]
        if seen not in (0.0, 1.0):
            raise ValueError(f"quantity {i} is constant at {seen}: only constant indicators (0 or 1) are judged")
        mcse[i] = np.sqrt(exact[i] * (1 - exact[i]) / num_draws)
        z[i] = (seen - exact[i]) / mcse[i] if mcse[i] > 0 else (0.0 if seen == exact[i] else np.inf)
        p_value[i] = (1 - exact[i]) ** num_draws if seen == 0 else exact[i] ** num_draws
    return McmcComparison(estimate, mcse, ess, z, p_value, z_threshold, level, bool(np.all(p_value >= level)))
