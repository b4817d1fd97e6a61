"""What the benchmark scripts share (they import it as ``common``: a script's folder is on ``sys.path``)."""

from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np

from btlt_ppl import NormalGamma


def random_library(num_tasks: int, num_keys: int, dtype, seed: int = 0) -> NormalGamma:
    r"""A thoroughly learned-looking library of random posteriors, ``[num_tasks, num_keys]`` in ``dtype``.

    Means N(0, 1); :math:`\tau` U(50, 500), :math:`\alpha` U(25, 250), :math:`\beta` U(10, 200), drawn in
    that order from ``numpy.random.default_rng(seed)``.
    """
    rng = np.random.default_rng(seed)
    shape = (num_tasks, num_keys)
    draws = (
        rng.normal(0, 1, shape),
        rng.uniform(50, 500, shape),
        rng.uniform(25, 250, shape),
        rng.uniform(10, 200, shape),
    )
    return NormalGamma(*(jnp.asarray(x, dtype) for x in draws))


def python_gauge(repeats: int = 3) -> float:
    """Seconds of 10**7 additions in a pure-Python loop, the best of ``repeats``: how fast the machine is now.

    This machine's speed drifts by up to 1.7 times within a day (stop 30: the
    same clean-clone suite took 7 min 22 s, then 12 min 51 s; this gauge read
    0.88-0.90 s in the slow phase). Benchmarks record it beside their figures, so that
    runs from different hours can be told apart; only figures measured in one
    run, or beside the same gauge, compare.
    """
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        total = 0
        for i in range(10**7):
            total += i
        best = min(best, time.perf_counter() - start)
    return best
