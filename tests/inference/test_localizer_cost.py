"""The anytime update touches one key per reward (O(n_tasks)) and its float32 sums do not drift."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compiled_scan import scan_body_copies

from btlt_ppl import NormalGamma
from btlt_ppl.inference import Localizer, across_library_prior
from btlt_ppl.inference.task_posterior import log_task_posterior

# More keys than any other size, so a [keys]- or [keys, tasks]-sized value is
# recognised by its size alone.
NUM_TASKS, NUM_KEYS = 3, 257
SUMS = ("log_lik_btlt", "log_lik_trivial", "log_lik_generative", "sq_dist_mse", "log_lik_novel")
# Primitives that may read or write a key-sized array: a one-element gather
# or scatter at the reward's key.
ONE_KEY_PRIMITIVES = {"dynamic_slice", "dynamic_update_slice", "gather", "scatter"}


def make_library(dtype, num_tasks=NUM_TASKS, num_keys=NUM_KEYS, seed=0):
    rng = np.random.default_rng(seed)
    shape = (num_tasks, num_keys)
    library = NormalGamma(
        theta=rng.normal(0, 1, shape),
        tau=rng.uniform(50, 500, shape),
        alpha=rng.uniform(25, 250, shape),
        beta=rng.uniform(10, 200, shape),
    )
    return NormalGamma(*(jnp.asarray(x, dtype) for x in library))


def key_sized_ops(jaxpr, size):
    """Names of the equations, at any depth, that read or write an array of ``size`` or more elements."""
    found = []
    for eqn in jaxpr.eqns:
        subs = [v for v in eqn.params.values() if hasattr(v, "jaxpr") or hasattr(v, "eqns")]
        for sub in subs:
            found += key_sized_ops(sub.jaxpr if hasattr(sub, "jaxpr") else sub, size)
        if subs:
            continue
        avals = [v.aval for v in (*eqn.invars, *eqn.outvars) if hasattr(v, "aval")]
        if any(getattr(a, "size", 0) >= size for a in avals):
            found.append(eqn.primitive.name)
    return found


@pytest.fixture(scope="module")
def localizer32():
    library = make_library(jnp.float32)
    return Localizer.build(library, across_library_prior(library))


def test_update_reads_and_writes_only_the_rewards_key(localizer32):
    state = localizer32.init()
    jaxpr = jax.make_jaxpr(localizer32.update)(state, jnp.int32(5), jnp.float32(0.5)).jaxpr
    ops = key_sized_ops(jaxpr, NUM_KEYS)
    assert ops and set(ops) <= ONE_KEY_PRIMITIVES, ops


def test_the_jaxpr_check_catches_a_masked_update_over_all_keys(localizer32):
    # Planted: the statistics updated by a mask over every key, the O(P) way.
    def masked(state, pair, reward):
        hit = jnp.arange(localizer32.num_pairs) == pair
        count = state.stats.count + hit
        return state._replace(stats=state.stats._replace(count=count), num_steps=jnp.sum(count))

    jaxpr = jax.make_jaxpr(masked)(localizer32.init(), jnp.int32(5), jnp.float32(0.5)).jaxpr
    assert not set(key_sized_ops(jaxpr, NUM_KEYS)) <= ONE_KEY_PRIMITIVES


def updates(localizer):
    """The arguments of :func:`scan_body_copies` for 16 updates of ``localizer``."""
    return localizer.init(), (jnp.zeros(16, jnp.int32), jnp.zeros(16, localizer.tables.theta.dtype)), (NUM_KEYS,)


def test_compiled_scan_of_update_copies_no_key_sized_buffer(localizer32):
    assert scan_body_copies(localizer32.update, *updates(localizer32)) == []


def test_the_copy_check_catches_a_step_that_keeps_the_old_statistics_alive(localizer32):
    # Planted: reading the old buffer after the in-place write forces XLA to copy it.
    def step(state, pair, reward):
        new = localizer32.update(state, pair, reward)
        return new._replace(log_lik_novel=new.log_lik_novel + state.stats.mean[(pair + 1) % NUM_KEYS])

    assert scan_body_copies(step, *updates(localizer32))


@pytest.fixture(scope="module")
def localizer64():
    library = make_library(jnp.float64)
    return Localizer.build(library, across_library_prior(library))


def test_compensation_is_on_below_float64_and_off_in_float64(localizer32, localizer64):
    assert localizer32.compensated and not localizer64.compensated
    library = make_library(jnp.float64)
    with pytest.raises(TypeError, match="compensated must be a bool"):
        Localizer.build(library, across_library_prior(library), compensated="yes")


def run_updates(localizer, pairs, rewards):
    def body(state, x):
        return localizer.update(state, *x), None

    return jax.jit(lambda p, r: jax.lax.scan(body, localizer.init(), (p, r))[0])(pairs, rewards)


@pytest.fixture(scope="module")
def drift(localizer32, localizer64):
    """Anytime float32 sums after 10,000 updates, with and without compensation, and their float64 recompute."""
    key_pair, key_reward = jax.random.split(jax.random.key(7))
    pairs = jax.random.randint(key_pair, (10_000,), 0, NUM_KEYS)
    rewards = jax.random.normal(key_reward, (10_000,), jnp.float32)
    states = {
        compensated: run_updates(localizer32.replace(compensated=compensated), pairs, rewards)
        for compensated in (True, False)
    }
    np.testing.assert_array_equal(states[True].stats.mean, states[False].stats.mean)
    # The reference: float64 sums of float64 terms (the same library, from
    # the same float64 numbers) of the float32 statistics both runs share.
    stats64 = jax.tree.map(lambda x: x.astype(jnp.float64), states[True].stats)
    reference = localizer64.recompute(localizer64.init()._replace(stats=stats64))
    return states, reference


@pytest.mark.parametrize("field", SUMS)
def test_compensated_float32_sums_stay_within_a_few_ulps_of_the_exact_sum(drift, field):
    states, reference = drift
    exact = np.asarray(getattr(reference, field))
    error = np.abs(np.asarray(getattr(states[True], field), np.float64) - exact)
    # Kahan's bound 2 eps |S| (eps = 2**-24, float32's unit roundoff) plus
    # the float32 evaluation of the final terms, a few eps of each term's
    # size; 8 eps |S| leaves room for the latter. The plain running sum
    # exceeds it (next test): its error grows with the number of updates.
    bound = 8 * 2.0**-24 * np.maximum(np.abs(exact), 1.0)
    assert np.all(error <= bound), (error, bound)


def test_plain_float32_sums_drift_past_that_bound(drift):
    # The planted variant: the uncompensated running sum of the same updates.
    states, reference = drift
    exact = np.asarray(reference.log_lik_btlt)
    error = np.abs(np.asarray(states[False].log_lik_btlt, np.float64) - exact)
    assert np.any(error > 8 * 2.0**-24 * np.abs(exact))


def mse_distances(library, prior, stats, min_samples):
    r"""Section 3's MSE distances in numpy float64: :math:`d_i = \sum_{n_k \ge m} (E[M_k] - \theta_i)^2`.

    :math:`E[M_k] = (\tau_0\theta_0 + n_k\bar r_k)/(\tau_0 + n_k)`, the target's
    conjugate posterior mean (section 2), :math:`m` = ``min_samples``.
    """
    count, mean = np.asarray(stats.count, np.float64), np.asarray(stats.mean, np.float64)
    theta0, tau0 = np.asarray(prior.theta), np.asarray(prior.tau)
    target_mean = (tau0 * theta0 + count * mean) / (tau0 + count)
    squared = np.where(count >= min_samples, (target_mean - np.asarray(library.theta)) ** 2, 0.0)
    return squared.sum(axis=-1)


def test_compensated_distance_offsets_are_zero_at_mses_best_task_and_hold_the_exact_offsets(
    drift, localizer32, localizer64
):
    states, _ = drift
    state = states[True]
    offsets = np.asarray(localizer32.distance_offsets(state), np.float64)
    # The exact distances of the float32 run's statistics, over the float64
    # library and target prior of the float64 reference (as the sums' test).
    exact_d = mse_distances(
        make_library(jnp.float64), localizer64.target_prior, state.stats, int(localizer64.min_samples)
    )
    exact = exact_d - np.min(exact_d)
    best = int(localizer32.best_task(state, "mse"))
    # What lets the first check fail: the smallest distance's Kahan low part
    # is not 0, so offsets from the rounded minimum alone would read -c_j there.
    assert state.compensation.sq_dist[best] != 0
    assert best == int(np.argmin(exact_d))
    assert offsets[best] == 0 and np.min(offsets) == 0
    # Each distance holds to 8 eps |d| (the sums' test above), both of a
    # difference do, and the float32 answer adds half an ulp of itself.
    bound = 8 * 2.0**-24 * (np.abs(exact_d) + np.abs(exact_d[best])) + 2.0**-24 * exact
    assert np.all(np.abs(offsets - exact) <= bound), (offsets - exact, bound)


@pytest.fixture(scope="module")
def close_drift():
    """8 tasks equal to task 0 but at one key in twenty, after 20,000 float32 updates, and the float64 recompute."""
    num_tasks = 8
    base = make_library(jnp.float64, num_tasks)
    differs = np.random.default_rng(1).random((num_tasks, NUM_KEYS)) < 0.05
    library32 = NormalGamma(*(jnp.asarray(np.where(differs, x, x[:1]), jnp.float32) for x in base))
    library64 = NormalGamma(*(x.astype(jnp.float64) for x in library32))
    localizer32 = Localizer.build(library32, across_library_prior(library32))
    localizer64 = Localizer.build(library64, across_library_prior(library64))
    key_pair, key_reward = jax.random.split(jax.random.key(7))
    pairs = jax.random.randint(key_pair, (20_000,), 0, NUM_KEYS)
    rewards = jax.random.normal(key_reward, (20_000,), jnp.float32)
    state = run_updates(localizer32, pairs, rewards)
    stats64 = jax.tree.map(lambda x: x.astype(jnp.float64), state.stats)
    return localizer32, state, localizer64, localizer64.recompute(localizer64.init()._replace(stats=stats64))


READINGS = (("btlt", "log_lik_btlt"), ("trivial_bayes", "log_lik_trivial"), ("generative", "log_lik_generative"))


def posterior_errors(close_drift, read):
    """Per method: the largest error of ``read(localizer32, state, method, field)`` against the float64 log posterior, and its bound.

    The sums reach |S| = 1.4e4-6.6e4 while the tasks' log-likelihoods spread
    over 1.4e3-4.4e3 nats. A posterior read from the rounded sums is off by up
    to half their ulp, 2**-24 |S|. Read as offsets from the maximum with the
    Kahan low parts, only the float32 evaluation of the terms remains, of
    order eps x (the spread). The bound is a quarter of that half-ulp,
    2**-26 |S| (the offsets measured at most a tenth of the half-ulp).
    """
    localizer32, state, localizer64, exact = close_drift
    errors = {}
    for method, field in READINGS:
        reference = np.asarray(log_task_posterior(getattr(exact, field), localizer64.log_prior))
        got = np.asarray(read(localizer32, state, method, field), np.float64)
        bound = 2.0**-26 * np.max(np.abs(np.asarray(getattr(exact, field))))
        errors[method] = (np.max(np.abs(got - reference)), bound)
    return errors


def test_compensated_posteriors_are_far_closer_than_the_rounded_sums_allow(close_drift):
    errors = posterior_errors(close_drift, lambda loc, state, method, _: loc.log_posterior(state, method))
    assert all(error <= bound for error, bound in errors.values()), errors
    # MSE's distances do not grow with the rewards (|d| ~ 1e2 here, no wider
    # than their spread), so the same premise does not hold for them; their
    # offsets are checked where it does, in benchmarks/bench_drift.py.


def test_posteriors_of_the_rounded_sums_exceed_that_bound(close_drift):
    # The planted reading: the compensated run's sums without their low parts.
    errors = posterior_errors(
        close_drift, lambda loc, state, _, field: log_task_posterior(getattr(state, field), loc.log_prior)
    )
    assert all(error > bound for error, bound in errors.values()), errors


def test_float64_compensation_stays_zero(localizer64):
    # compensated=False (the float64 default) leaves the running sums plain.
    localizer = localizer64
    pairs = jax.random.randint(jax.random.key(0), (200,), 0, NUM_KEYS)
    rewards = jax.random.normal(jax.random.key(1), (200,), jnp.float64)
    state = run_updates(localizer, pairs, rewards)
    assert all(np.all(np.asarray(c) == 0) for c in state.compensation)
