"""The task library: thorough learning, file format, bad input."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from btlt_ppl.envs.exact import reward_moments
from btlt_ppl.envs.grid import GridWorld
from btlt_ppl.envs.suites import four_corner_suite
from btlt_ppl.inference.normal_gamma import RewardStats, posterior, reward_stats, variance_mean
from btlt_ppl.inference.priors import subjective_prior
from btlt_ppl.learning.agents import value_iteration
from btlt_ppl.learning.files import content_checksum
from btlt_ppl.learning.library import (
    DEFAULT_LIBRARY_PRIOR,
    FORMAT_VERSION,
    TaskLibrary,
    build_library,
    sample_pair_rewards,
    sample_pair_stats,
)


@pytest.fixture(scope="module")
def suite():
    return four_corner_suite(num_tasks=3, slip=0.1, key=0, width=4, height=4)


@pytest.fixture(scope="module")
def library(suite):
    return build_library(suite, samples_per_pair=400, key=jax.random.key(1))


def test_library_posterior_means_match_the_exact_reward_means(suite, library):
    # With n = 400 samples, theta is the sample mean shrunk by one pseudo-count
    # at 0; its error is sd/sqrt(n). 6 standard errors bound every pair of 3
    # tasks x 128 pairs with false-alarm probability ~1e-9 * 384.
    for i in range(suite.num_tasks):
        exact = reward_moments(suite.world, suite.task(i))
        theta = library.posterior.theta[i]
        shrink = np.asarray(exact.mean) * 400 / 401
        se = np.sqrt(np.asarray(exact.variance) / 400) + 1e-12
        assert np.all(np.abs(theta - shrink) <= 6 * se + 1e-9)


def test_library_expected_variance_tracks_the_exact_variance(suite, library):
    exact = reward_moments(suite.world, suite.task(0))
    n = library.samples_per_pair
    ideal = posterior(
        subjective_prior(**DEFAULT_LIBRARY_PRIOR),
        RewardStats(jnp.full(exact.mean.shape, float(n)), exact.mean, n * exact.variance),
    )
    estimate = np.asarray(variance_mean(library.posterior))[0]
    target = np.asarray(variance_mean(ideal))
    noisy = np.asarray(exact.variance) > 0.5
    # The sample variance of n rewards has relative sd sqrt((excess kurtosis + 2) / n)
    # (to first order); 5 sd over ~100 noisy pairs is a ~1e-4 false-alarm rate.
    tolerance = 5 * np.sqrt((np.asarray(exact.excess_kurtosis) + 2) / n)
    assert np.all(np.abs(estimate[noisy] / target[noisy] - 1) < tolerance[noisy])


def test_value_iteration_policies_differ_between_tasks(library):
    greedy = library.q_values.argmax(-1)
    assert (greedy[0] != greedy[1]).any() or (greedy[0] != greedy[2]).any()


def test_q_values_are_value_iterations_at_this_processs_xla_level(suite, library):
    # The learner compiles its value iteration at XLA's default level whatever
    # XLA_FLAGS say (SOLVE_COMPILER_OPTIONS: sweeps 5-6 times faster under the
    # default suite's level 0). At the default level (the CLI's, and the rerun
    # in tests/test_compile_levels.py) the Q-values are those of value iteration jitted
    # plainly, bit for bit; under level 0 the two programs are compiled at
    # different levels, and where LLVM contracts a multiply-add a last bit may
    # differ (72 of 1,536 entries by at most 2.7e-15 here). A sweep contracts
    # earlier differences by gamma and adds about an ulp of |Q|, so they stay
    # within 1/(1 - gamma) = 20 ulps; rtol 1e-14 is 45 float64 ulps. The
    # Q-values' own check is value iteration's against the dense model
    # (tests/learning/test_agents.py).
    plain = jax.jit(lambda tasks, gamma: jax.lax.map(lambda p: value_iteration(suite.world, p, gamma), tasks))
    q = plain(jax.tree.map(jnp.asarray, suite.params), 0.95)
    if "xla_backend_optimization_level" in os.environ.get("XLA_FLAGS", ""):
        np.testing.assert_allclose(library.q_values, q, rtol=1e-14, atol=1e-14)
    else:
        np.testing.assert_array_equal(library.q_values, q)


def test_save_load_round_trips_bit_for_bit(library, tmp_path):
    path = library.save(tmp_path / "lib.nc")
    loaded = TaskLibrary.load(path)
    assert loaded.equals(library)
    for a, b in zip(loaded.posterior, library.posterior):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert loaded.world == library.world and loaded.names == library.names
    assert not list(tmp_path.glob("*.tmp"))


def test_save_replaces_atomically_and_keeps_the_old_file_on_failure(library, tmp_path, monkeypatch):
    path = library.save(tmp_path / "lib.nc")
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr("xarray.Dataset.to_netcdf", boom)
    with pytest.raises(RuntimeError):
        library.save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib.nc"]


def test_load_rejects_truncated_corrupt_and_wrong_version_files(library, tmp_path):
    path = library.save(tmp_path / "lib.nc")
    data = path.read_bytes()
    truncated = tmp_path / "truncated.nc"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable"):
        TaskLibrary.load(truncated)
    corrupt = tmp_path / "corrupt.nc"
    corrupt.write_bytes(b"\x89HDF garbage" * 100)
    with pytest.raises(ValueError, match="not a readable"):
        TaskLibrary.load(corrupt)
    ds = library.to_dataset()
    ds.attrs["format_version"] = FORMAT_VERSION + 1
    ds.to_netcdf(tmp_path / "future.nc", engine="h5netcdf")
    with pytest.raises(ValueError, match="format_version"):
        TaskLibrary.load(tmp_path / "future.nc")
    ds = library.to_dataset().drop_vars("q_values")
    ds.attrs["checksum"] = content_checksum(ds)
    ds.to_netcdf(tmp_path / "missing.nc", engine="h5netcdf")
    with pytest.raises(ValueError, match="damaged"):
        TaskLibrary.load(tmp_path / "missing.nc")
    with pytest.raises(FileNotFoundError):
        TaskLibrary.load(tmp_path / "absent.nc")


def test_library_refuses_tasks_that_disagree_on_slip_or_shape(suite, library):
    slips = np.array([0.1, 0.1, 0.2])
    with pytest.raises(ValueError, match="share one slip"):
        build_library(suite.params._replace(slip=slips), suite.world, 10, key=jax.random.key(0))
    with pytest.raises(ValueError, match="share one slip"):
        TaskLibrary(
            world=library.world,
            tasks=library.tasks._replace(slip=slips),
            posterior=library.posterior,
            q_values=library.q_values,
            names=library.names,
        )
    with pytest.raises(ValueError, match="shape"):
        TaskLibrary(
            world=GridWorld(5, 5),
            tasks=library.tasks,
            posterior=library.posterior,
            q_values=library.q_values,
            names=library.names,
        )


def test_build_library_bad_arguments(suite):
    with pytest.raises(ValueError, match="key"):
        build_library(suite, samples_per_pair=10)
    with pytest.raises(ValueError, match="samples_per_pair"):
        build_library(suite, samples_per_pair=1, key=jax.random.key(0))
    with pytest.raises(ValueError, match="names"):
        build_library(suite, samples_per_pair=10, key=jax.random.key(0), names=["a"])


def test_subset_keeps_the_chosen_tasks(library):
    sub = library.subset([2, 0])
    assert sub.names == (library.names[2], library.names[0])
    assert np.array_equal(sub.posterior.theta[0], library.posterior.theta[2])
    assert np.array_equal(sub.q_values[1], library.q_values[0])


def test_log_prior_follows_the_counts(library):
    lib = TaskLibrary(
        world=library.world,
        tasks=library.tasks,
        posterior=library.posterior,
        q_values=library.q_values,
        names=library.names,
        counts=np.array([3.0, 0.0, 1.0]),
    )
    np.testing.assert_allclose(np.exp(lib.log_prior()), np.array([4, 1, 2]) / 7, rtol=1e-12)
    assert jnp.isclose(jnp.exp(library.log_prior()).sum(), 1.0)


def test_sample_pair_stats_has_the_law_of_statistics_of_sampled_rewards(suite):
    # Compare the two samplers on 200 replications of every pair: the averages
    # of the mean and of m2 agree within 5 Monte-Carlo standard errors (a
    # false-alarm rate ~6e-7 per pair and statistic, ~1e-4 over all 256).
    world, params = suite.world, suite.task(1)
    keys = jax.random.split(jax.random.key(4), 200)
    direct = jax.vmap(lambda k: reward_stats(sample_pair_rewards(k, world, params, 20), axis=-1))(keys)
    fast = jax.vmap(lambda k: sample_pair_stats(k, world, params, 20))(keys)
    for field in ("mean", "m2"):
        a, b = np.asarray(getattr(direct, field)), np.asarray(getattr(fast, field))
        se = np.sqrt((a.var(0) + b.var(0)) / len(keys)) + 1e-12
        assert np.all(np.abs(a.mean(0) - b.mean(0)) <= 5 * se + 1e-9)
    np.testing.assert_array_equal(fast.count, 20)
