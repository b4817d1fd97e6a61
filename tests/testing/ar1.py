"""Stationary AR(1) chains: autocorrelated draws with a known mean, for the MCMC z-test and ESS tests."""

import numpy as np
from scipy import signal


def ar1_chains(rng, shape, rho=0.8):
    """Stationary AR(1) draws ``[chain, draw, *shape]`` with mean 0 and variance 1.

    Autocorrelated like MCMC output: an MCSE that ignored it would be
    ``sqrt((1 - rho) / (1 + rho)) = 1/3`` of the truth at ``rho = 0.8`` and
    fail the rate test. ``rho < 0`` alternates; ``rho`` near 1 wanders.
    """
    noise = rng.normal(size=shape) * np.sqrt(1 - rho**2)
    noise[:, 0] = rng.normal(size=noise[:, 0].shape)
    return signal.lfilter([1.0], [1.0, -rho], noise, axis=1)
