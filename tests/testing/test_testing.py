"""Tests of btlt_ppl.testing: each assertion passes on a calibrated case, fails on a
planted mis-calibration, and rejects calibrated cases at its declared rate.

Rate checks: the number of rejections among ``n`` independent calibrated
replications is ``Bin(n, rate)``; ``_rate_bound`` accepts the central
``1 - 1e-4`` of that law, so a correct test fails it with probability 1e-4 for
a fresh seed (and never with the fixed seeds here).
"""

import re

import arviz as az
import numpy as np
import pytest
from ar1 import ar1_chains
from scipy import stats

from btlt_ppl.testing import (
    assert_coverage,
    assert_matches_mcmc,
    assert_sbc_uniform,
    coverage_test,
    mcmc_z_test,
    sbc_uniformity_test,
)
from btlt_ppl.testing.plugin import node_seed

pytest_plugins = ("pytester",)

RATE = 0.05


def _rate_bound(num_trials: int, rate: float) -> tuple[float, float]:
    return stats.binom.interval(1 - 1e-4, num_trials, rate)


def _normal_normal(rng, num_cases):
    """Truth ``mu ~ N(0, 1)``, one ``y ~ N(mu, 1)``: the exact posterior is ``N(y/2, 1/2)``."""
    mu = rng.normal(size=num_cases)
    y = rng.normal(mu)
    return mu, y / 2, np.sqrt(0.5)


def _sbc_ranks(rng, shape, num_draws, scale_factor=1.0, shift=0.0):
    """SBC ranks of the normal-normal model; ``scale_factor``/``shift`` plant a mis-calibration."""
    mu, loc, scale = _normal_normal(rng, shape)
    draws = rng.normal(loc[..., None] + shift, scale * scale_factor, size=shape + (num_draws,))
    return np.sum(draws < mu[..., None], axis=-1)


# --------------------------------------------------------------------------- assert_matches_mcmc


def test_matches_mcmc_passes_on_correct_autocorrelated_draws():
    draws = 2.0 + ar1_chains(np.random.default_rng(0), (4, 1000, 3))
    result = assert_matches_mcmc(2.0, draws)
    assert result.passed and result.names == ("x[0]", "x[1]", "x[2]")
    # ESS of an AR(1) mean is N (1 - rho)/(1 + rho) = 4000/9; ArviZ's estimate is within 30 %.
    np.testing.assert_allclose(result.ess, 4000 / 9, rtol=0.3)


def test_matches_mcmc_fails_on_planted_offset_and_says_by_how_much():
    draws = ar1_chains(np.random.default_rng(1), (4, 1000))
    mcse = float(az.mcse(draws, method="mean"))
    with pytest.raises(AssertionError) as info:
        assert_matches_mcmc(10 * mcse, draws, err_msg="posterior of M")
    message = str(info.value)
    assert "expected" in message and "MCMC mean" in message and "MCSE" in message
    assert "posterior of M" in message
    z = float(message.split(" = ")[1].split(" MCSE")[0])
    # The draws' own mean is within 4 MCSE of 0, so the offset reads as -10 +- 4.
    assert -14 < z < -6


def test_matches_mcmc_reads_arrays_mappings_datasets_and_datatrees_alike():
    rng = np.random.default_rng(2)
    posterior = {"mu": rng.normal(size=(2, 200)), "sigma": 1 + rng.normal(size=(2, 200, 2))}
    exact = {"mu": 0.0, "sigma": [1.0, 1.0]}
    from_dict = mcmc_z_test(exact, posterior)
    tree = az.from_dict({"posterior": posterior})
    for samples in (tree, tree["posterior"].to_dataset()):
        other = mcmc_z_test(exact, samples)
        assert other.names == from_dict.names == ("mu", "sigma[0]", "sigma[1]")
        np.testing.assert_array_equal(other.z, from_dict.z)
    only_mu = mcmc_z_test({"mu": 0.0}, posterior)
    np.testing.assert_array_equal(only_mu.z, from_dict.z[:1])
    np.testing.assert_array_equal(mcmc_z_test(0.0, posterior["mu"]).z, only_mu.z)


@pytest.fixture(scope="module")
def calibrated_test():
    """The z-test of 20,000 quantities of two AR(1) chains of 500 draws, ESS about 115, against their true mean.

    The short chains whose noisy MCSE made a normal reference fail 2 times
    too often at 1e-3. ``alpha`` sets only the test's level, not its
    p-values, so one test serves every rate.
    """
    num = 20_000
    return mcmc_z_test(np.zeros(num), ar1_chains(np.random.default_rng(3), (2, 500, num)))


@pytest.mark.parametrize("rate", [RATE, 1e-3])
def test_matches_mcmc_rejects_calibrated_draws_at_the_declared_rate(calibrated_test, rate):
    result = calibrated_test
    num = result.p_value.size
    rejected = int(np.sum(result.p_value < rate))
    low, high = _rate_bound(num, rate)
    assert low <= rejected <= high, f"{rejected} of {num} rejected, expected {num * rate}"
    # Bonferroni over 5 quantities keeps the family-wise rate at most the rate.
    families = result.p_value.reshape(-1, 5).min(axis=1) < rate / 5
    assert families.sum() <= _rate_bound(families.size, rate)[1]


def test_matches_mcmc_refers_z_to_student_t_with_ess_over_3_5_degrees_of_freedom():
    draws = ar1_chains(np.random.default_rng(8), (2, 300, 4))
    result = mcmc_z_test(np.zeros(4), draws)
    np.testing.assert_allclose(result.dof, result.ess / 3.5)
    np.testing.assert_allclose(result.p_value, 2 * stats.t.sf(np.abs(result.z), result.ess / 3.5))
    np.testing.assert_allclose(result.threshold, stats.t.isf(1e-3 / 8, result.ess / 3.5))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"exact": 0.0, "samples": np.zeros((2, 3))}, "at least 4 draws"),
        ({"exact": 0.0, "samples": np.zeros((2, 10))}, "constant"),
        ({"exact": [0.0, 1.0], "samples": np.ones((2, 10, 3))}, "does not broadcast"),
        ({"exact": np.nan, "samples": np.ones((2, 10))}, "finite"),
        ({"exact": {"nu": 0.0}, "samples": {"mu": np.ones((2, 10))}}, "not in samples"),
        ({"exact": 0.0, "samples": np.ones((2, 10)), "alpha": 1.5}, "alpha must be"),
    ],
)
def test_matches_mcmc_rejects_bad_input_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        mcmc_z_test(**kwargs)


# --------------------------------------------------------------------------- assert_sbc_uniform


def test_sbc_uniform_passes_on_the_exact_posterior():
    ranks = _sbc_ranks(np.random.default_rng(4), (500, 2), num_draws=49)
    result = assert_sbc_uniform(ranks, 49)
    assert result.names == ("x[0]", "x[1]") and result.expected.size == 50


@pytest.mark.parametrize(
    ("planted", "kwargs"),
    [
        ("too narrow", {"scale_factor": 0.6}),
        ("too wide", {"scale_factor": 1.6}),
        ("biased", {"shift": 0.4}),
    ],
)
def test_sbc_uniform_fails_on_planted_miscalibration(planted, kwargs):
    ranks = _sbc_ranks(np.random.default_rng(5), (500,), num_draws=49, **kwargs)
    with pytest.raises(AssertionError, match=r"not uniform.*\n  mu: X\^2 = .* expected .* seen"):
        assert_sbc_uniform({"mu": ranks}, 49)


def test_sbc_bins_have_exact_probabilities_when_they_do_not_divide_the_ranks():
    # 7 rank values in 3 bins: values {0,1,2}, {3,4}, {5,6}.
    result = sbc_uniformity_test(np.arange(7).repeat(10), 6, num_bins=3)
    np.testing.assert_allclose(result.expected, [30, 20, 20])
    np.testing.assert_array_equal(result.counts, [[30, 20, 20]])
    assert result.statistic[0] == 0


@pytest.mark.parametrize("rate", [RATE, 1e-3])
@pytest.mark.parametrize(
    ("num_sims", "num_draws", "num_bins"),
    [(100, 19, 10), (24, 99, None)],
    ids=["10-per-bin", "2-bins"],
)
def test_sbc_uniform_rejects_calibrated_ranks_at_the_declared_rate(rate, num_sims, num_draws, num_bins):
    # Ranks of a calibrated posterior are uniform on 0..L. 10 expected counts per
    # bin made the chi-square p-value fail 14 % too often at 1e-3, and 2 bins
    # (the default for 24 simulations) 3.5 times too rarely; the Monte Carlo p-value is exact.
    num = 50_000
    ranks = np.random.default_rng(6).integers(0, num_draws + 1, size=(num_sims, num))
    pvalue = sbc_uniformity_test(ranks, num_draws, num_bins=num_bins).pvalue
    rejected = int(np.sum(pvalue < rate))
    low, high = _rate_bound(num, rate)
    assert low <= rejected <= high, f"{rejected} of {num} rejected, expected {num * rate}"


def test_sbc_pvalue_is_the_same_for_the_same_ranks_and_splits_ties_at_random():
    ranks = np.random.default_rng(9).integers(0, 20, size=(100, 3))
    first, again = (sbc_uniformity_test(ranks, 19, num_bins=10).pvalue for _ in range(2))
    np.testing.assert_array_equal(first, again)
    # Two parameters with the same counts tie with each other's reference mass
    # but get their own uniform draw.
    twins = np.repeat(ranks[:, :1], 2, axis=1)
    p = sbc_uniformity_test(twins, 19, num_bins=10).pvalue
    assert p[0] != p[1] and abs(p[0] - p[1]) < 0.05


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        ((np.array([0, 5, 11]), 10), {}, r"ranks must lie in \[0, num_draws=10\]"),
        ((np.array([0.5, 1.0]), 10), {}, "integers"),
        (
            (np.array([0, 1]), 10),
            {"num_bins": 12},
            r"num_bins must lie in \[2, num_draws \+ 1 = 11\]",
        ),
        ((np.array([0]), 10), {}, "at least 2 simulations"),
        ((np.array([0, 1]), 0), {}, "num_draws must be an integer >= 1"),
    ],
)
def test_sbc_uniform_rejects_bad_input_by_name(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        sbc_uniformity_test(*args, **kwargs)


# --------------------------------------------------------------------------- assert_coverage


def _posterior_intervals(rng, num_cases, level, scale_factor=1.0):
    mu, loc, scale = _normal_normal(rng, num_cases)
    half = stats.norm.isf((1 - level) / 2) * scale * scale_factor
    return np.stack([loc - half, loc + half], axis=-1), mu


def test_coverage_passes_on_exact_posterior_intervals():
    intervals, truths = _posterior_intervals(np.random.default_rng(7), 2000, 0.9)
    result = assert_coverage(intervals, truths, 0.9)
    assert result.accept_low < 1800 < result.accept_high


@pytest.mark.parametrize(("scale_factor", "word"), [(0.8, "under-cover"), (1.3, "over-cover")])
def test_coverage_fails_on_planted_miscalibration(scale_factor, word):
    intervals, truths = _posterior_intervals(np.random.default_rng(8), 2000, 0.9, scale_factor)
    with pytest.raises(
        AssertionError, match=rf"{word}: expected 1800.0 of 2000 covered .* seen .* off by"
    ):
        assert_coverage(intervals, truths, 0.9)


def test_coverage_acceptance_region_matches_scipy_binomtest():
    result = coverage_test(np.zeros((50, 2)), np.zeros(50), 0.8, alpha=RATE)
    pvalues = np.array([stats.binomtest(k, 50, 0.8).pvalue for k in range(51)])
    accepted = np.flatnonzero(pvalues >= RATE)
    assert (result.accept_low, result.accept_high) == (accepted[0], accepted[-1])
    assert result.pvalue == pytest.approx(pvalues[50], rel=1e-12)


def test_coverage_rejects_calibrated_intervals_at_its_exact_size():
    num, level = 4000, 0.9
    rng = np.random.default_rng(9)
    results = [
        coverage_test(*_posterior_intervals(rng, 100, level), level, alpha=RATE) for _ in range(num)
    ]
    size = results[0].false_alarm_rate
    # Discreteness makes the exact size smaller than the declared rate, never larger.
    assert 0 < size <= RATE
    rejected = sum(not r.passed for r in results)
    low, high = _rate_bound(num, size)
    assert low <= rejected <= high, f"{rejected} of {num} rejected, expected {num * size:.1f}"


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((np.zeros((3, 2)), np.zeros(4), 0.9), r"shape truths.shape \+ \(2,\)"),
        ((np.ones((3, 2)) * [1, 0], np.zeros(3), 0.9), "lower <= upper"),
        ((np.zeros((3, 2)), np.zeros(3), 1.0), r"level must be a coverage probability in \(0, 1\)"),
        ((np.zeros((0, 2)), np.zeros(0), 0.9), "at least one case"),
    ],
)
def test_coverage_rejects_bad_input_by_name(args, match):
    with pytest.raises(ValueError, match=match):
        coverage_test(*args)


# --------------------------------------------------------------------------- pytest plugin


def _plugin_args(request) -> list[str]:
    # Once the entry point is installed the plugin is already loaded; loading it twice is an error.
    from btlt_ppl.testing import plugin

    return (
        []
        if request.config.pluginmanager.is_registered(plugin)
        else ["-p", "btlt_ppl.testing.plugin"]
    )


def test_node_seed_is_stable_and_separates_tests_and_base_seeds():
    assert node_seed("tests/test_a.py::test_x") == node_seed("tests/test_a.py::test_x")
    seeds = {node_seed(f"t.py::test_{i}", base) for i in range(100) for base in (0, 1)}
    assert len(seeds) == 200 and all(0 <= s < 2**31 for s in seeds)


def test_plugin_gives_reproducible_keys_and_switches_sizes(pytester, request):
    pytester.makepyfile(
        """
        import jax
        import numpy as np
        from btlt_ppl.testing.plugin import node_seed

        def test_first(btlt_key, btlt_seed, btlt_rng, request):
            assert btlt_seed == node_seed(request.node.nodeid, request.config.getoption("btlt_seed"))
            assert jax.random.key_data(btlt_key).tolist() == jax.random.key_data(jax.random.key(btlt_seed)).tolist()
            assert btlt_rng.integers(2**31) == np.random.default_rng(btlt_seed).integers(2**31)
            print("SEED", btlt_seed)

        def test_second(btlt_seed, btlt_size, btlt_full):
            print("SEED", btlt_seed, "SIZE", btlt_size(10, 10_000), btlt_full)
        """
    )
    args = _plugin_args(request) + [
        "-s",
        "-p",
        "no:cacheprovider",
        "-W",
        "ignore::pytest.PytestAssertRewriteWarning",
    ]
    small, full = (
        pytester.runpytest(*args, *extra) for extra in ([], ["--btlt-full", "--btlt-seed", "7"])
    )
    for run in (small, full):
        run.assert_outcomes(passed=2)

    def printed(run):
        return re.findall(r"SEED (\d+)(?: SIZE (\d+) (\w+))?", run.stdout.str())

    (first, *_), (second, size, flag) = printed(small)
    assert first != second and (size, flag) == ("10", "False")
    (first_7, *_), (second_7, size, flag) = printed(full)
    assert (size, flag) == ("10000", "True") and {first_7, second_7}.isdisjoint({first, second})
    assert "btlt_ppl: full sizes, base seed 7" in full.stdout.str()


# --------------------------------------------------------------------------- declared rates at scale


@pytest.mark.slow
@pytest.mark.parametrize(
    ("shape", "rho"),
    [((2, 500), 0.8), ((4, 1000), 0.6)],
    ids=["ess-115", "ess-1000"],
)
def test_matches_mcmc_keeps_its_default_rate_over_200_000_replications(shape, rho):
    # The measurement: at the default alpha = 1e-3 the normal reference
    # failed 2.4 times too often at ESS 110. 2e5 replications give 200 expected
    # failures; the 1 - 1e-4 binomial interval is about [150, 255].
    num, rng = 200_000, np.random.default_rng(12)
    p_values = np.concatenate(
        [
            mcmc_z_test(np.zeros(20_000), ar1_chains(rng, (*shape, 20_000), rho)).p_value
            for _ in range(num // 20_000)
        ]
    )
    rejected = int(np.sum(p_values < 1e-3))
    low, high = _rate_bound(num, 1e-3)
    assert low <= rejected <= high, f"{rejected} of {num} rejected, expected {num * 1e-3:.0f}"


@pytest.mark.slow
@pytest.mark.parametrize(("num_sims", "num_draws"), [(100, 99), (500, 49), (1000, 99)])
def test_sbc_uniform_keeps_its_default_rate_over_200_000_replications(num_sims, num_draws):
    num = 200_000
    ranks = np.random.default_rng(13).integers(0, num_draws + 1, size=(num_sims, num))
    rejected = int(np.sum(sbc_uniformity_test(ranks, num_draws).pvalue < 1e-3))
    low, high = _rate_bound(num, 1e-3)
    assert low <= rejected <= high, f"{rejected} of {num} rejected, expected {num * 1e-3:.0f}"
