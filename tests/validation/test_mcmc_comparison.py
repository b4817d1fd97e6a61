"""The conjugacy suites' exact-versus-MCMC comparison: the published z-test plus an exact tail for constant draws."""

import numpy as np
import pytest
from scipy import stats

from btlt_ppl.testing import mcmc_z_test
from btlt_ppl.validation.mcmc import compare_with_mcmc


def test_varying_quantities_are_judged_by_the_published_z_test():
    rng = np.random.default_rng(0)
    draws = rng.normal([0.0, 1.0, 2.0], 1.0, size=(2, 500, 3))
    got = compare_with_mcmc([0.0, 1.0, 2.0], draws, alpha=1e-3)
    ref = mcmc_z_test(np.array([0.0, 1.0, 2.0]), draws, alpha=1e-3)
    np.testing.assert_allclose(got.p_value, ref.p_value)
    np.testing.assert_allclose(got.z_threshold, ref.threshold)
    assert got.level == pytest.approx(1e-3 / 3) and got.passed


def test_a_shifted_mean_fails():
    rng = np.random.default_rng(1)
    draws = rng.normal(0.0, 1.0, size=(2, 500, 2))
    # 0.3 is about 9.5 standard errors (1 / sqrt(1000)) off: p ~ 1e-20.
    assert not compare_with_mcmc([0.0, 0.3], draws).passed


def test_a_never_drawn_task_gets_the_exact_binomial_tail():
    rng = np.random.default_rng(2)
    exact = np.array([0.7, 0.3, 1e-4])
    task = rng.choice(2, p=[0.7, 0.3], size=(2, 400))  # the rare task is never drawn
    indicators = np.stack([task == i for i in range(3)], axis=-1).astype(float)
    got = compare_with_mcmc(exact, indicators)
    # P(no draw of task 2 in 800 independent draws) from scipy, independently of the formula.
    assert got.p_value[2] == pytest.approx(stats.binom.pmf(0, 800, 1e-4))
    assert got.passed
    # A task of probability 0.05 never drawn in 800 draws is a stuck sampler: p = 0.95**800 ~ 1e-18.
    assert not compare_with_mcmc([0.65, 0.3, 0.05], indicators).passed


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="draws must have shape"):
        compare_with_mcmc([0.0, 1.0], np.zeros((2, 10, 3)))
