"""Fuzzing the array inputs of the public API: every call raises a named error or returns finite numbers.

Hypothesis draws the target's statistics, rewards, keys, weights and settings
from ranges that include NaN, infinities, negative counts, keys outside the
library, vectors and strings. A call passes when it returns only finite
numbers, or raises ``ValueError``/``TypeError`` whose message names one of the
arguments it was given; anything else (a NaN result, a raw NumPy error, an
IndexError) fails. Shapes are fixed, so nothing recompiles per example.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from btlt_ppl.inference import Localizer, across_library_prior
from btlt_ppl.inference.likelihoods import btlt_log_likelihood, mse_distance
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, add_reward, posterior
from btlt_ppl.inference.novelty import novelty_test
from btlt_ppl.learning.rollout import replay

NUM_TASKS, NUM_PAIRS = 2, 3
LIBRARY = NormalGamma(
    theta=jnp.array([[0.0, 1.0, -3.0], [0.5, 1.0, -3.0]]),
    tau=jnp.full((NUM_TASKS, NUM_PAIRS), 50.0),
    alpha=jnp.full((NUM_TASKS, NUM_PAIRS), 20.0),
    beta=jnp.full((NUM_TASKS, NUM_PAIRS), 10.0),
)
PRIOR = across_library_prior(LIBRARY)
LOCALIZER = Localizer.build(LIBRARY, PRIOR)
#: One compiled checked step for every checkify test.
CHECKED_STEP = jax.jit(LOCALIZER.checked_update)
FUZZ = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])

#: Any float up to 1e100 in magnitude, NaN and the infinities included; and counts that may be
#: negative, fractional or not finite. Finite values near 1e154 overflow float64 in their squares (the
#: squared distances and m2 of every method); such magnitudes are outside the contract (README).
anything = st.one_of(
    st.floats(-1e100, 1e100, allow_nan=False, width=64), st.sampled_from([np.nan, np.inf, -np.inf])
)
counts = st.one_of(st.integers(-5, 30).map(float), anything)
vectors = st.lists(anything, min_size=NUM_PAIRS, max_size=NUM_PAIRS).map(np.array)
count_vectors = st.lists(counts, min_size=NUM_PAIRS, max_size=NUM_PAIRS).map(np.array)
settings_values = st.one_of(
    anything, st.text(max_size=3), st.lists(st.floats(0.1, 0.9), min_size=2, max_size=3).map(np.array)
)


def finite_or_named(call, names):
    """Run ``call``: finite output, or a ValueError/TypeError naming one of ``names``."""
    try:
        out = call()
    except (ValueError, TypeError) as err:
        assert any(name in str(err) for name in names), f"unnamed error: {err!r}"
        return None
    for leaf in jax.tree.leaves(out):
        value = np.asarray(leaf)
        if value.dtype.kind in "fc":
            assert np.all(np.isfinite(value)), f"non-finite output {value}"
    return out


@FUZZ
@given(count=count_vectors, mean=vectors, m2=count_vectors)
def test_btlt_log_likelihood_is_finite_or_names_the_bad_statistic(count, mean, m2):
    stats = RewardStats(count, mean, m2)
    finite_or_named(lambda: btlt_log_likelihood(LIBRARY, stats), ["count", "mean", "m2"])


@FUZZ
@given(theta=vectors, count=count_vectors, min_samples=st.one_of(st.integers(-2, 5), anything))
def test_mse_distance_is_finite_or_names_the_bad_argument(theta, count, min_samples):
    target = PRIOR._replace(theta=theta)
    finite_or_named(lambda: mse_distance(LIBRARY, target, count, min_samples), ["target.theta", "count", "min_samples"])


@FUZZ
@given(count=count_vectors, mean=vectors, confidence=settings_values)
def test_novelty_test_is_finite_or_names_the_bad_argument(count, mean, confidence):
    stats = RewardStats(count, mean, np.ones(NUM_PAIRS))
    task = NormalGamma(*(x[0] for x in LIBRARY))
    finite_or_named(
        lambda: novelty_test(task, stats, confidence, target_prior=PRIOR)._replace(is_novel=0.0),
        ["count", "mean", "confidence"],
    )


@FUZZ
@given(reward=anything, weight=st.one_of(st.sampled_from([0, 1, -1, 0.5, 2]), anything))
def test_add_reward_keeps_valid_statistics_or_names_the_bad_argument(reward, weight):
    stats = RewardStats(jnp.asarray(3.0), jnp.asarray(1.0), jnp.asarray(2.0))
    out = finite_or_named(lambda: add_reward(stats, reward, weight), ["reward", "weight"])
    if out is not None:
        assert float(out.count) in (3.0, 4.0) and float(out.m2) >= 0
        posterior(NormalGamma(0.0, 1.0, 2.0, 1.0), out).validate()


@FUZZ
@given(
    pairs=st.lists(st.integers(-2, NUM_PAIRS + 1), min_size=4, max_size=4).map(np.array),
    rewards=st.lists(anything, min_size=4, max_size=4).map(np.array),
)
def test_replay_is_finite_or_names_the_bad_key_or_reward(pairs, rewards):
    finite_or_named(lambda: replay(LOCALIZER, pairs, rewards), ["keys", "rewards"])


@FUZZ
@given(pair=st.one_of(st.integers(-2, NUM_PAIRS + 1), anything), reward=anything)
def test_localizer_update_is_finite_or_names_the_bad_argument(pair, reward):
    finite_or_named(lambda: LOCALIZER.update(LOCALIZER.init(), pair, reward), ["pair", "reward"])


@pytest.mark.parametrize(("pair", "reward"), [(NUM_PAIRS, 1.0), (-1, 1.0), (0, np.nan), (1, np.inf)])
def test_checked_update_inside_a_users_jit_raises_on_throw(pair, reward):
    from jax.experimental import checkify

    error, _ = CHECKED_STEP(LOCALIZER.init(), jnp.asarray(pair), jnp.asarray(reward))
    with pytest.raises(checkify.JaxRuntimeError, match="pair must lie|reward must be finite"):
        error.throw()


def test_checked_update_of_valid_input_equals_update():
    error, state = CHECKED_STEP(LOCALIZER.init(), jnp.asarray(2), jnp.asarray(-3.0))
    error.throw()
    expected = LOCALIZER.update(LOCALIZER.init(), 2, -3.0)
    jax.tree.map(np.testing.assert_array_equal, state, expected)
