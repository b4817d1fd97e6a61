"""Task libraries shared by the validation suites and the paper figures.

Building a thoroughly learned 14-task library takes seconds; several suites
need the same ones, so they are built once per process (``functools.cache``)
from a seed and their sizes, and are therefore identical wherever they are used.
The cache is keyed on the arguments with every default filled in and every
number in one type, so ``four_corner_library()`` and
``four_corner_library(slip=0.01, num_tasks=14, width=10, reward_key="pair")``
are one library, built once in a ``btlt report`` process.
"""

from __future__ import annotations

from functools import cache

import jax

from btlt_ppl.envs.suites import four_corner_suite, single_goal_suite
from btlt_ppl.learning.library import TaskLibrary, build_library

__all__ = ["LIBRARY_SIZES", "four_corner_library", "single_goal_library"]

#: The entries of a suite's sizes that choose its library (besides the seed).
LIBRARY_SIZES = ("slip", "num_tasks", "samples_per_pair", "width", "height")

#: Library learning keys are derived from the suite seed by folding in this tag.
_LIBRARY_KEY_TAG = 1


def _learn(suite, samples_per_pair: int, seed: int, reward_key: str) -> TaskLibrary:
    key = jax.random.fold_in(jax.random.key(seed), _LIBRARY_KEY_TAG)
    return build_library(suite, samples_per_pair=samples_per_pair, key=key, reward_key=reward_key)


@cache
def _learned(make_suite, slip, num_tasks, samples_per_pair, seed, width, height, reward_key) -> TaskLibrary:
    suite = make_suite(num_tasks=num_tasks, slip=slip, key=seed, width=width, height=height)
    return _learn(suite, samples_per_pair, seed, reward_key)


def _shared(make_suite, slip, num_tasks, samples_per_pair, seed, width, height, reward_key) -> TaskLibrary:
    """:func:`_learned` cached on canonical arguments: one entry per library, however the caller spelled it."""
    return _learned(
        make_suite, float(slip), int(num_tasks), int(samples_per_pair), int(seed), int(width), int(height),
        str(reward_key),
    )


def four_corner_library(
    slip: float = 0.01,
    num_tasks: int = 14,
    samples_per_pair: int = 10_000,
    seed: int = 0,
    width: int = 10,
    height: int = 10,
    reward_key: str = "pair",
) -> TaskLibrary:
    """The paper's four-corner suite (seed ``seed``), learned thoroughly, keyed by ``reward_key``."""
    return _shared(four_corner_suite, slip, num_tasks, samples_per_pair, seed, width, height, reward_key)


def single_goal_library(
    slip: float = 0.01,
    num_tasks: int = 14,
    samples_per_pair: int = 10_000,
    seed: int = 0,
    width: int = 10,
    height: int = 10,
    reward_key: str = "pair",
) -> TaskLibrary:
    """The paper's single-goal suite (seed ``seed``), learned thoroughly, keyed by ``reward_key``."""
    return _shared(single_goal_suite, slip, num_tasks, samples_per_pair, seed, width, height, reward_key)
