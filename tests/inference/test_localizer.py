"""The anytime localizer against a scipy reference from the raw rewards, and equal to its own full recompute."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from btlt_ppl import NormalGamma
from btlt_ppl.inference import (
    Localizer,
    across_library_prior,
    novel_task_prior,
    subjective_prior,
    task_frequency_log_prior,
    task_posterior,
)
from btlt_ppl.inference.localizer import first_argmax, first_argmin
from btlt_ppl.inference.normal_gamma import RewardStats
from btlt_ppl.inference.task_posterior import log_task_posterior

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
    for field in ("log_lik_btlt", "log_lik_trivial", "log_lik_generative", "sq_dist_mse", "log_lik_novel"):
        np.testing.assert_allclose(
            getattr(state, field), getattr(full, field), rtol=RTOL, atol=1e-9, err_msg=field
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


PRIOR = (0.3, 1.5, 2.0, 1.0)  # a subjective target prior, so that the reference needs no library moments


def scipy_reference(library, pairs, rewards, min_samples, novelty_min_samples, confidence, statistic, novel):
    """Every running sum of the localizer, from the raw rewards with numpy and scipy only.

    ``library`` fields are ``[n_tasks, P]``; ``novel`` is the novel task's
    ``(theta0, tau0, alpha0, beta0)`` per pair; the target prior is :data:`PRIOR`.
    """
    theta, tau, alpha, beta = (np.asarray(x) for x in library)
    t0, k0, a0, b0 = PRIOR
    num_tasks, num_pairs = theta.shape
    out = {k: np.zeros(num_tasks) for k in ("btlt", "trivial", "generative", "mse")}
    out["exceed"], out["novel"] = np.zeros(num_tasks, int), 0.0
    critical = stats.norm.ppf((1 + confidence) / 2)
    for p in range(num_pairs):
        r = rewards[pairs == p]
        n = len(r)
        if n == 0:
            continue
        mean, sq = r.mean(), ((r - r.mean()) ** 2).sum()
        k_tau, k_alpha = k0 + n, a0 + n / 2
        k_theta = (k0 * t0 + r.sum()) / k_tau
        k_beta = b0 + sq / 2 + k0 * n * (mean - t0) ** 2 / (2 * k_tau)
        scored = mean if statistic == "sample_mean" else k_theta
        for i in range(num_tasks):
            th, ta, al, be = theta[i, p], tau[i, p], alpha[i, p], beta[i, p]
            shape = be / al * (np.eye(n) + 1 / ta)
            out["generative"][i] += stats.multivariate_t(np.full(n, th), shape, df=2 * al).logpdf(r)
            if n >= min_samples:
                out["btlt"][i] += stats.t.logpdf(scored, 2 * al, th, np.sqrt(be / (al * n)))
                out["trivial"][i] += stats.norm.logpdf(r, th, np.sqrt(be / (al - 1))).sum()
                out["mse"][i] += (k_theta - th) ** 2
            if n >= novelty_min_samples:
                if statistic == "sample_mean":
                    var = k_beta / (k_alpha - 1) / n + be / (ta * (al - 1))
                else:
                    var = k_beta / (k_tau * (k_alpha - 1)) + be / (ta * (al - 1))
                out["exceed"][i] += abs(scored - th) / np.sqrt(var) > critical
        if n >= min_samples:
            nt, nk, na, nb = (float(x[p]) for x in novel)
            out["novel"] += stats.t.logpdf(scored, 2 * na, nt, np.sqrt(nb / na * (1 / nk + 1 / n)))
    return out


@pytest.mark.parametrize("statistic", ["sample_mean", "posterior_mean"])
def test_running_sums_equal_a_scipy_reference_from_the_raw_rewards(statistic):
    rng = np.random.default_rng(5)
    num_steps = 120
    pairs = rng.integers(0, NUM_PAIRS, num_steps)
    # Rewards of library task 2's laws, so that task 2 passes the novelty test and others fail it.
    theta2 = np.asarray(LIBRARY.theta[2]).ravel()
    sd2 = np.sqrt(np.asarray(LIBRARY.beta[2] / (LIBRARY.alpha[2] - 1)).ravel())
    rewards = theta2[pairs] + sd2[pairs] * rng.normal(size=num_steps)
    prior = subjective_prior(*PRIOR, shape=SHAPE)
    localizer = Localizer.build(
        LIBRARY, prior, min_samples=2, confidence=0.9, novelty_min_samples=3, statistic=statistic
    )
    state = run(localizer, jax.jit(localizer.update), pairs, rewards)
    flat = NormalGamma(*(np.asarray(x).reshape(NUM_TASKS, NUM_PAIRS) for x in LIBRARY))
    novel = [np.asarray(x).reshape(NUM_PAIRS) for x in novel_task_prior(LIBRARY)]
    want = scipy_reference(flat, pairs, rewards, 2, 3, 0.9, statistic, novel)
    for field, key in (
        ("log_lik_btlt", "btlt"),
        ("log_lik_trivial", "trivial"),
        ("log_lik_generative", "generative"),
        ("sq_dist_mse", "mse"),
        ("log_lik_novel", "novel"),
    ):
        np.testing.assert_allclose(getattr(state, field), want[key], rtol=1e-9, atol=1e-9, err_msg=field)
    np.testing.assert_array_equal(state.num_exceed, want["exceed"])
    assert want["exceed"].any() and not want["exceed"].all(), "the case must test both outcomes"
    best = int(np.argmax(want["btlt"]))
    assert int(localizer.best_task(state)) == best
    assert bool(localizer.is_novel(state)) == (want["exceed"][best] > 0)
    np.testing.assert_allclose(
        localizer.posterior(state, "generative"), task_posterior(want["generative"]), rtol=1e-8, atol=1e-14
    )


def test_the_running_bonferroni_count_equals_scipy_t_p_values_at_its_fixed_level():
    rng = np.random.default_rng(6)
    pairs, rewards = rng.integers(0, NUM_PAIRS, 80), rng.normal(0, 2, 80)
    localizer = Localizer.build(
        LIBRARY, subjective_prior(*PRIOR, shape=SHAPE), correction="bonferroni", confidence=0.5
    )
    state = run(localizer, jax.jit(localizer.update), pairs, rewards)
    theta, tau, alpha, beta = (np.asarray(x).reshape(NUM_TASKS, NUM_PAIRS) for x in LIBRARY)
    t0, k0, a0, b0 = PRIOR
    want = np.zeros(NUM_TASKS, int)
    for p in range(NUM_PAIRS):
        r = rewards[pairs == p]
        n = len(r)
        if n < 7:
            continue
        # The target's posterior under PRIOR, then t_{2 alpha_k} with scale^2 beta_k/(alpha_k n) + Var[M_g].
        alpha_k = a0 + n / 2
        beta_k = b0 + ((r - r.mean()) ** 2).sum() / 2 + k0 * n * (r.mean() - t0) ** 2 / (2 * (k0 + n))
        scale = np.sqrt(beta_k / (alpha_k * n) + beta[:, p] / (tau[:, p] * (alpha[:, p] - 1)))
        p_t = 2 * stats.t.sf(np.abs(r.mean() - theta[:, p]) / scale, 2 * alpha_k)
        want += p_t <= 0.5 / NUM_PAIRS
    assert want.any(), "the case must reject some pair to test anything"
    np.testing.assert_array_equal(state.num_exceed, want)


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
        np.testing.assert_allclose(batched.log_lik_btlt[seed], single.log_lik_btlt, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(batched.num_exceed[seed], single.num_exceed)


def test_the_readings_of_a_float64_localizer_are_its_sums_as_they_are():
    # Not compensated (float64), the posteriors read the running sums
    # unchanged: log_posterior is log_task_posterior of the sum bit for bit,
    # posterior its exp, and distance_offsets the distances less their
    # minimum, whose argmin is MSE's best task.
    rng = np.random.default_rng(11)
    state = run(LOCALIZER, UPDATE, rng.integers(0, NUM_PAIRS, 30).astype(np.int32), rng.normal(0, 2, 30))
    for method, field in (("btlt", "log_lik_btlt"), ("trivial_bayes", "log_lik_trivial"),
                          ("generative", "log_lik_generative")):
        log_post = LOCALIZER.log_posterior(state, method)
        np.testing.assert_array_equal(log_post, log_task_posterior(getattr(state, field), LOCALIZER.log_prior))
        np.testing.assert_array_equal(LOCALIZER.posterior(state, method), jnp.exp(log_post))
    joint = np.append(state.log_lik_btlt, state.log_lik_novel)
    np.testing.assert_array_equal(LOCALIZER.log_novelty_posterior(state),
                                  log_task_posterior(joint, LOCALIZER.log_prior_novel))
    offsets = LOCALIZER.distance_offsets(state)
    np.testing.assert_array_equal(offsets, state.sq_dist_mse - np.min(state.sq_dist_mse))
    assert int(np.argmin(offsets)) == int(LOCALIZER.best_task(state, "mse"))


def test_the_localizer_respects_float32():
    library32 = NormalGamma(*(x.astype(jnp.float32) for x in LIBRARY))
    localizer = Localizer.build(library32, across_library_prior(library32))
    state = localizer.update(localizer.init(), 3, jnp.float32(0.5))
    assert state.log_lik_btlt.dtype == jnp.float32 and state.stats.mean.dtype == jnp.float32


@pytest.mark.parametrize("low, large", [(20.0, True), (1.5, False)])
def test_the_generative_sum_equals_scipy_on_either_side_of_the_series_switch(low, large):
    # Library shapes all >= 20 let the generative increment skip the
    # log-gamma branch (``large_shapes``); shapes from 1.5 up must keep it.
    # Both are scored against scipy's multivariate t of each pair's rewards.
    rng = np.random.default_rng(11)
    library = LIBRARY._replace(alpha=jnp.asarray(rng.uniform(low, 40.0, (NUM_TASKS, *SHAPE))))
    localizer = Localizer.build(library, subjective_prior(*PRIOR, shape=SHAPE))
    assert localizer.large_shapes is large
    pairs = rng.integers(0, NUM_PAIRS, 60)
    rewards = rng.normal(size=60)
    flat = NormalGamma(*(np.asarray(x).reshape(NUM_TASKS, NUM_PAIRS) for x in library))
    novel = [np.asarray(x).reshape(NUM_PAIRS) for x in novel_task_prior(library)]
    want = scipy_reference(flat, pairs, rewards, 1, 7, 0.95, "sample_mean", novel)["generative"]

    def generative(localizer):
        return run(localizer, jax.jit(localizer.update), pairs, rewards).log_lik_generative

    # RTOL: the float64 contract of the running sums (top of this file).
    np.testing.assert_allclose(generative(localizer), want, rtol=RTOL, atol=RTOL)
    if not large:
        # The check has power: below the switch the series alone is off by
        # 13 nats on this case (measured), far beyond RTOL.
        assert np.max(np.abs(generative(localizer.replace(large_shapes=True)) - want)) > 1.0


def test_the_task_axis_is_padded_for_vectors_and_cut_away_everywhere():
    assert LOCALIZER.rows.shape == (NUM_PAIRS, 10, 8) and LOCALIZER.num_tasks == NUM_TASKS
    assert LOCALIZER.tables.theta.shape == (NUM_PAIRS, NUM_TASKS)
    np.testing.assert_array_equal(LOCALIZER.tables.theta.T, np.asarray(LIBRARY.theta).reshape(NUM_TASKS, -1))
    state = LOCALIZER.update(LOCALIZER.init(), 2, 0.4)
    assert state.log_lik_btlt.shape == state.num_exceed.shape == (NUM_TASKS,)
    assert LOCALIZER.rejections(2, RewardStats(*(x[2] for x in state.stats))).shape == (NUM_TASKS,)
    eight = NormalGamma(*(jnp.concatenate([x, x]) for x in LIBRARY))
    assert Localizer.build(eight, across_library_prior(eight)).rows.shape[2] == 8


def test_first_argmax_and_argmin_are_numpys_on_ties_signed_zeros_infinities_and_nans():
    # NumPy's rule: the first extreme, a NaN counting as the extreme; 2,000
    # random rows from a small alphabet, so that ties and NaNs are common.
    rng = np.random.default_rng(0)
    alphabet = np.array([0.0, -0.0, 1.0, -1.0, 2.5, np.inf, -np.inf, np.nan])
    for _ in range(200):
        x = rng.choice(alphabet, size=(10, int(rng.integers(1, 20))), p=[0.2, 0.1, 0.2, 0.2, 0.08, 0.08, 0.08, 0.06])
        for dtype in (np.float32, np.float64):
            y = x.astype(dtype)
            np.testing.assert_array_equal(jax.jit(first_argmax)(y), np.argmax(y, axis=-1))
            np.testing.assert_array_equal(jax.jit(first_argmin)(y), np.argmin(y, axis=-1))
    assert first_argmax(x).dtype == jnp.argmax(x, axis=-1).dtype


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
