"""The anytime localizer equals the full recompute and the batch functions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from btlt_ppl import (
    NormalGamma,
    RewardStats,
    across_library_prior,
    posterior,
    task_frequency_log_prior,
)
from btlt_ppl.localize import (
    Localizer,
    btlt_log_likelihood,
    mse_distance,
    novelty_test,
    task_posterior,
    trivial_bayes_log_likelihood,
)

NUM_TASKS, SHAPE = 4, (3, 2)
NUM_PAIRS = 6

# Float64 sums of O(100) terms, each updated by a remove-and-add whose
# rounding is ~1e-16 relative per step: 1e-9 is the contract (SPEC section 3)
# and stays ~1e4 times above the accumulated error even after 5,000 steps.
RTOL = 1e-9


def make_library(seed=0):
    rng = np.random.default_rng(seed)
    full = (NUM_TASKS, *SHAPE)
    return NormalGamma(
        theta=jnp.asarray(rng.normal(0, 1, full)),
        tau=jnp.asarray(rng.uniform(50, 200, full)),
        alpha=jnp.asarray(rng.uniform(20, 100, full)),
        beta=jnp.asarray(rng.uniform(10, 60, full)),
    )


LIBRARY = make_library()
LOCALIZER = Localizer.build(
    LIBRARY,
    across_library_prior(LIBRARY),
    log_prior=task_frequency_log_prior(jnp.array([3.0, 0.0, 1.0, 5.0])),
    min_samples=2,
    confidence=0.9,
    novelty_min_samples=3,
)
UPDATE = jax.jit(LOCALIZER.update)


def assert_state_equals_recompute(localizer, state):
    full = localizer.recompute(state)
    # Same dtypes, so that recompute can run inside lax.scan too.
    assert jax.tree.map(lambda x: x.dtype, full) == jax.tree.map(lambda x: x.dtype, state)
    for field in ("log_lik_btlt", "log_lik_trivial", "sq_dist_mse"):
        np.testing.assert_allclose(
            getattr(state, field), getattr(full, field), rtol=RTOL, atol=1e-12, err_msg=field
        )
    np.testing.assert_array_equal(state.num_exceed, full.num_exceed)


def run(localizer, update, pairs, rewards):
    state = localizer.init()
    for pair, reward in zip(pairs, rewards):
        state = update(state, pair, reward)
    return state


@settings(max_examples=30, deadline=None)
@given(
    pairs=st.lists(st.integers(0, NUM_PAIRS - 1), min_size=1, max_size=40),
    seed=st.integers(0, 2**16),
)
def test_any_sequence_of_updates_equals_the_full_recompute(pairs, seed):
    # Few pairs and short sequences make every pair cross the likelihood
    # (2) and novelty (3) thresholds at some step.
    rewards = np.random.default_rng(seed).normal(0, 2, len(pairs))
    state = run(LOCALIZER, UPDATE, np.asarray(pairs, np.int32), rewards)
    assert int(state.num_steps) == len(pairs)
    assert_state_equals_recompute(LOCALIZER, state)


def test_a_long_sequence_inside_scan_equals_the_full_recompute():
    rng = np.random.default_rng(3)
    num_steps = 5_000
    pairs = jnp.asarray(rng.integers(0, NUM_PAIRS, num_steps))
    # A skewed mixture (rare large rewards), like slip next to a goal.
    rewards = jnp.asarray(
        np.where(rng.random(num_steps) < 0.05, 10.0, 0.0) + rng.normal(0, 0.3, num_steps)
    )

    def step(state, x):
        return LOCALIZER.update(state, *x), None

    state, _ = jax.lax.scan(step, LOCALIZER.init(), (pairs, rewards))
    assert_state_equals_recompute(LOCALIZER, state)


def test_recompute_equals_the_batch_functions():
    rng = np.random.default_rng(5)
    pairs = rng.integers(0, NUM_PAIRS, 25)
    state = run(LOCALIZER, UPDATE, pairs, rng.normal(0, 1, 25))
    stats = RewardStats(*(x.reshape(SHAPE) for x in state.stats))
    target = posterior(across_library_prior(LIBRARY), stats)
    np.testing.assert_allclose(
        state.log_lik_btlt, btlt_log_likelihood(LIBRARY, target, stats.count, 2), rtol=RTOL
    )
    np.testing.assert_allclose(
        state.log_lik_trivial, trivial_bayes_log_likelihood(LIBRARY, stats, 2), rtol=RTOL
    )
    np.testing.assert_allclose(
        state.sq_dist_mse, mse_distance(LIBRARY, target, stats.count, 2), rtol=RTOL
    )
    exceed = [
        int(jnp.sum(jnp.abs(r.z) > r.critical_value))
        for r in (
            novelty_test(NormalGamma(*(x[i] for x in LIBRARY)), target, stats.count, 0.9, 3)
            for i in range(NUM_TASKS)
        )
    ]
    np.testing.assert_array_equal(state.num_exceed, exceed)
    log_prior = task_frequency_log_prior(jnp.array([3.0, 0.0, 1.0, 5.0]))
    np.testing.assert_allclose(
        LOCALIZER.posterior(state), task_posterior(state.log_lik_btlt, log_prior), rtol=RTOL
    )
    best = int(jnp.argmax(LOCALIZER.posterior(state)))
    assert LOCALIZER.best_task(state) == best
    assert LOCALIZER.best_task(state, "mse") == int(jnp.argmin(state.sq_dist_mse))
    assert bool(LOCALIZER.is_novel(state)) == (exceed[best] > 0)


def test_init_gives_the_prior_and_no_novelty():
    state = LOCALIZER.init()
    np.testing.assert_allclose(
        LOCALIZER.posterior(state, "trivial_bayes"),
        np.array([4.0, 1.0, 2.0, 6.0]) / 13.0,
        rtol=1e-12,
    )
    assert not LOCALIZER.is_novel(state)


def test_the_localizer_finds_a_library_task_and_flags_a_novel_one():
    rng = np.random.default_rng(11)
    num_steps = 600
    pairs = rng.integers(0, NUM_PAIRS, num_steps)
    theta = np.asarray(LIBRARY.theta).reshape(NUM_TASKS, NUM_PAIRS)
    sigma = np.sqrt(np.asarray(LIBRARY.beta / (LIBRARY.alpha - 1)).reshape(NUM_TASKS, NUM_PAIRS))
    known = run(
        LOCALIZER, UPDATE, pairs, theta[2, pairs] + sigma[2, pairs] * rng.normal(size=num_steps)
    )
    assert LOCALIZER.posterior(known)[2] > 0.99
    # Shifting one pair's mean by 3 (several reward sds) makes a task the
    # library does not hold.
    novel_means = theta[2].copy()
    novel_means[4] += 3.0
    novel = run(
        LOCALIZER, UPDATE, pairs, novel_means[pairs] + sigma[2, pairs] * rng.normal(size=num_steps)
    )
    assert LOCALIZER.is_novel(novel)


def test_update_vmaps_over_seeds_like_one_agent_at_a_time():
    rng = np.random.default_rng(7)
    pairs = jnp.asarray(rng.integers(0, NUM_PAIRS, (3, 50)))
    rewards = jnp.asarray(rng.normal(size=(3, 50)))

    def rollout(pairs, rewards):
        def step(state, x):
            return LOCALIZER.update(state, *x), None

        return jax.lax.scan(step, LOCALIZER.init(), (pairs, rewards))[0]

    batched = jax.jit(jax.vmap(rollout))(pairs, rewards)
    for seed in range(3):
        single = run(LOCALIZER, UPDATE, pairs[seed], rewards[seed])
        np.testing.assert_allclose(batched.log_lik_btlt[seed], single.log_lik_btlt, rtol=1e-12)
        np.testing.assert_array_equal(batched.num_exceed[seed], single.num_exceed)


def test_the_localizer_respects_float32():
    library32 = NormalGamma(*(x.astype(jnp.float32) for x in LIBRARY))
    localizer = Localizer.build(library32, across_library_prior(library32))
    state = localizer.update(localizer.init(), 3, jnp.float32(0.5))
    assert state.log_lik_btlt.dtype == jnp.float32 and state.stats.mean.dtype == jnp.float32


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("pair", [-1, NUM_PAIRS, 2.0])
def test_a_pair_outside_the_library_is_refused(pair):
    with pytest.raises(ValueError, match=r"pair must be an integer in \[0, 6\)"):
        LOCALIZER.update(LOCALIZER.init(), pair, 1.0)


def test_an_unknown_method_is_refused():
    with pytest.raises(ValueError, match="method must be one of"):
        LOCALIZER.posterior(LOCALIZER.init(), "mse")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"confidence": 1.0}, "confidence must lie in"),
        ({"min_samples": 0}, "min_samples must be an integer >= 1"),
        ({"novelty_min_samples": 6.5}, "novelty_min_samples must be an integer >= 1"),
        ({"log_prior": jnp.zeros(3)}, r"log_prior must have shape \(4,\)"),
        ({"log_prior": jnp.full(4, -jnp.inf)}, "log_prior is not normalisable"),
    ],
)
def test_build_refuses_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Localizer.build(LIBRARY, across_library_prior(LIBRARY), **kwargs)


def test_build_refuses_a_target_prior_of_another_shape_and_a_library_alpha_at_most_one():
    prior = across_library_prior(LIBRARY)
    with pytest.raises(ValueError, match=r"pair shape is \(3, 2\).*target_prior.theta\(2, 3\)"):
        Localizer.build(LIBRARY, NormalGamma(*(x.T for x in prior)))
    bad = LIBRARY._replace(alpha=LIBRARY.alpha.at[1, 2, 1].set(1.0))
    with pytest.raises(ValueError, match=r"task 1, pair \(2, 1\) has alpha=1.0"):
        Localizer.build(bad, prior)
