"""The exact-versus-NUTS conjugacy suite, its datasets and the labelled results it returns."""

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from btlt_ppl import NormalGamma
from btlt_ppl.validation.conjugacy import QUANTITIES, SUITES, normal_gamma_conjugacy
from btlt_ppl.validation.datasets import DATASETS, make_dataset
from btlt_ppl.validation.mcmc import MCMC_ALPHA, NUM_MCMC_CASES
from btlt_ppl.validation.results import (
    all_passed,
    failed_checks,
    format_result,
    load_result,
    make_result,
    result_settings,
    save_result,
)


@pytest.fixture(scope="module")
def conjugacy(conjugacy_tiny):
    return conjugacy_tiny


def test_closed_form_agrees_with_nuts_on_every_dataset(conjugacy):
    assert failed_checks(conjugacy) == []
    assert all_passed(conjugacy)
    assert set(conjugacy["normal_gamma"].children) == set(DATASETS)


def test_result_labels_every_quantity_and_check(conjugacy):
    ds = conjugacy["normal_gamma/slip_mixture"].to_dataset()
    assert list(ds.quantity.values) == list(QUANTITIES)
    assert set(ds.check.values) == {"matches_mcmc", "r_hat_below_1_01", "ess_above_400", "ks_pvalue_above_0_001",
                                    "no_divergences"}
    assert np.all(np.abs(ds.z) <= ds.z_threshold) and np.all(ds.ess > 400) and np.all(ds.r_hat < 1.01)
    # The check is the published test: its p-values and bounds are mcmc_z_test's on the same functionals.
    assert float(ds.p_level) == pytest.approx(MCMC_ALPHA / len(QUANTITIES))
    assert np.all(ds.p_value >= ds.p_level)
    assert result_settings(ds)["dataset"] == "slip_mixture"
    assert result_settings(ds)["seed"] == 0


def test_the_suite_wide_false_alarm_rate_counts_every_mcmc_case(conjugacy):
    # Bonferroni over the cases holds the suite's rate only if every MCMC case is counted.
    mcmc_cases = [path for path, node in conjugacy.subtree_with_keys if "p_level" in node.data_vars]
    assert len(mcmc_cases) == NUM_MCMC_CASES
    assert set(SUITES) == {"normal_gamma", "task_identity"}


def posterior_without_shrinkage(prior, stats):
    """DeGroot's update with the term tau n (rbar - theta)^2 / (2 (tau + n)) of beta' dropped."""
    theta, tau, alpha, beta = prior
    n, rbar, m2 = stats
    return NormalGamma((tau * theta + n * rbar) / (tau + n), tau + n, alpha + n / 2, beta + m2 / 2)


@pytest.mark.parametrize("dataset", sorted(DATASETS))
def test_a_posterior_without_the_shrinkage_term_fails(dataset):
    ds = normal_gamma_conjugacy(dataset, posterior_fn=posterior_without_shrinkage)
    assert "matches_mcmc" in failed_checks(ds)
    assert not all_passed(ds)
    # E[lambda] is the quantity most sensitive to beta'.
    assert abs(float(ds.z.sel(quantity="mean_lambda"))) > 10


def test_too_few_draws_fail_the_ess_check():
    ds = normal_gamma_conjugacy("normal", num_warmup=100, num_samples=100, num_chains=1)
    assert "ess_above_400" in failed_checks(ds)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(rewards="uniform"), "name"),
        (dict(rewards="normal", num_samples=0), "num_samples"),
        (dict(rewards="normal", num_chains=1.5), "num_chains"),
        (dict(rewards=np.zeros((2, 3))), "rewards"),
        (dict(rewards=np.array([0.0, np.nan])), "rewards"),
        (dict(rewards="normal", prior=NormalGamma(0.0, -1.0, 2.0, 1.0)), "tau"),
        (dict(rewards="normal", prior=NormalGamma(np.zeros(2), 1.0, 2.0, 1.0)), "prior"),
    ],
)
def test_conjugacy_rejects_bad_input(kwargs, name):
    with pytest.raises(ValueError, match=name):
        normal_gamma_conjugacy(**kwargs)


# --- datasets ---------------------------------------------------------------


def test_datasets_are_reproducible_from_their_seed():
    for name in DATASETS:
        np.testing.assert_array_equal(make_dataset(name, seed=3), make_dataset(name, seed=3))
        assert not np.array_equal(make_dataset(name, seed=3), make_dataset(name, seed=4))
        assert make_dataset(name, num=17).shape == (17,)


def test_slip_mixture_hits_the_wall_with_probability_five_percent():
    rewards = make_dataset("slip_mixture", seed=0, num=20_000)
    hits = np.mean(rewards < -1.5)
    # Binomial standard error sqrt(0.05 * 0.95 / 20000) = 0.0015; allow 5 of them.
    assert abs(hits - 0.05) < 5 * 0.0015
    # Away from the two points there is only the N(0, 0.1^2) noise.
    assert np.all(np.minimum(np.abs(rewards), np.abs(rewards + 3)) < 0.6)


def test_heavy_tailed_rewards_have_excess_kurtosis():
    from scipy import stats

    # A normal sample of this size has excess kurtosis within +-0.2; t_3 has none finite.
    assert stats.kurtosis(make_dataset("heavy_tailed", num=20_000)) > 2
    assert abs(stats.kurtosis(make_dataset("normal", num=20_000))) < 0.2


@pytest.mark.parametrize("kwargs, name", [(dict(name="cauchy"), "name"), (dict(name="normal", num=0), "num")])
def test_make_dataset_rejects_bad_input(kwargs, name):
    with pytest.raises(ValueError, match=name):
        make_dataset(**kwargs)


# --- labelled results ---------------------------------------------------------


def small_result(ok=True):
    return make_result(
        "demo/case",
        {"z": (("quantity",), np.array([0.5, -1.0]))},
        {"z_below_4": True, "other": ok},
        {"seed": 1, "prior": {"tau": 2.0}},
        coords={"quantity": ["a", "b"]},
    )


def test_result_records_checks_settings_and_versions():
    ds = small_result(ok=False)
    assert ds.check_passed.sel(check="z_below_4") and not ds.check_passed.sel(check="other")
    assert ds.attrs["passed"] == 0 and failed_checks(ds) == ["other"]
    assert result_settings(ds) == {"seed": 1, "prior": {"tau": 2.0}}
    assert "numpyro" in ds.attrs["versions"]
    assert "[ ] other" in format_result(ds) and "[x] z_below_4" in format_result(ds)


def test_results_round_trip_through_netcdf(tmp_path):
    tree = xr.DataTree.from_dict({"suite/good": small_result(), "suite/bad": small_result(ok=False)})
    assert failed_checks(tree) == ["/suite/bad:other"]
    loaded = load_result(save_result(tree, tmp_path / "tree.nc"))
    assert failed_checks(loaded) == ["/suite/bad:other"]
    one = load_result(save_result(small_result(), tmp_path / "one.nc"))
    xr.testing.assert_identical(one, small_result())
    assert not list(tmp_path.glob("*.tmp"))


def test_a_failed_save_keeps_the_old_file_and_leaves_no_temporary_file(tmp_path):
    path = save_result(small_result(), tmp_path / "one.nc")
    before = path.read_bytes()

    class Interrupted:
        def to_netcdf(self, target, engine=None):
            Path(target).write_bytes(b"half a file")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        save_result(Interrupted(), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.nc"]


def test_make_result_rejects_reserved_names_and_no_checks():
    with pytest.raises(ValueError, match="checks"):
        make_result("x", {}, {}, {})
    with pytest.raises(ValueError, match="check"):
        make_result("x", {"check": ((), 1)}, {"a": True}, {})
