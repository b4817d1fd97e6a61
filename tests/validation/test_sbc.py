"""Simulation-based calibration suite: correct posteriors pass, mis-specified ones are flagged."""

import matplotlib.figure
import numpy as np
import pytest
import xarray as xr

from btlt_ppl.validation import sbc
from btlt_ppl.validation.results import failed_checks, load_result, save_result


@pytest.fixture(scope="module")
def result():
    return sbc.run("tiny", seed=0, progress=False)


def test_correct_posteriors_are_uniform_and_negative_controls_flagged(result):
    assert failed_checks(result) == []
    summary = result.to_dataset()
    assert set(summary.check.values) == {
        "exact_uniform",
        "nuts_uniform",
        "task_identity_uniform",
        "exact_misspecified_flagged",
        "exact_prior_only_flagged",
        "exact_prior_only_missed_by_parameters",
        "task_identity_misspecified_flagged",
    }
    # Dropping the shrinkage term makes beta' too small, so lambda's draws sit
    # too high and the true lambda ranks low: its mean PIT falls below 1/2.
    # 1000 uniform PITs have a mean within 0.5 +- 0.03 (3.3 standard errors of sqrt(1/12/1000)).
    assert float(summary.mean_pit.sel(test="exact_misspecified/lambda")) < 0.47
    assert abs(float(summary.mean_pit.sel(test="exact/lambda")) - 0.5) < 0.03
    assert int(summary.num_divergent) == 0


def test_ranks_lie_in_zero_to_L_and_pit_in_the_unit_interval(result):
    for case in sbc.CASES:
        ranks = result[case]["prior_sbc"].to_dataset()
        pit = result[case]["pit"].to_dataset()
        num_draws = ranks.attrs["num_draws"]
        for q in ranks.data_vars:
            assert ranks[q].dtype.kind == "i"
            assert 0 <= int(ranks[q].min()) and int(ranks[q].max()) <= num_draws
            # The PIT jitter stays inside the rank's cell [r, r + 1) / (L + 1).
            np.testing.assert_array_equal(np.floor(pit[q].values * (num_draws + 1)), ranks[q].values)
    sizes = sbc.SIZES["tiny"]
    assert result["nuts"]["prior_sbc"].sizes["replication"] == sizes["num_nuts"]
    assert result["exact"]["prior_sbc"].sizes["replication"] == sizes["num_exact"]


def test_same_seed_gives_identical_results(result):
    xr.testing.assert_identical(
        sbc.run("tiny", seed=0, progress=False)["/"].to_dataset(), result["/"].to_dataset()
    )


def test_plots_draw_from_a_saved_result(result, tmp_path):
    loaded = load_result(save_result(result, tmp_path / "sbc.nc"))
    figures = sbc.plot(loaded)
    assert set(figures) == {f"sbc_{case}" for case in sbc.CASES} | set(sbc.HOW_TO_READ)
    assert all(isinstance(f, matplotlib.figure.Figure) for f in figures.values())
    assert "exact" in sbc.describe(loaded)


@pytest.mark.parametrize(
    "kwargs, name",
    [({"profile": "huge"}, "profile"), ({"num_exact": 0}, "num_exact"), ({"num_chains": 2}, "num_chains")],
)
def test_run_rejects_bad_input(kwargs, name):
    with pytest.raises(ValueError, match=name):
        sbc.run(**{"profile": "tiny", **kwargs})


def test_log_likelihood_catches_the_prior_only_posterior_that_the_parameters_miss(result):
    summary = result.to_dataset()
    p = summary.p_value
    # The parameters' ranks of prior draws are uniform (exchangeable with a prior truth) ...
    assert float(p.sel(test="exact_prior_only/M")) > sbc.LEVEL
    assert float(p.sel(test="exact_prior_only/lambda")) > sbc.LEVEL
    # ... but the truth explains its own data better than prior draws: its log-likelihood ranks high.
    assert float(p.sel(test="exact_prior_only/loglik")) <= sbc.LEVEL
    assert float(summary.mean_pit.sel(test="exact_prior_only/loglik")) > 0.6
    assert float(p.sel(test="exact/loglik")) > sbc.LEVEL and float(p.sel(test="nuts/loglik")) > sbc.LEVEL
    # The margins are saved with the checks, for btlt diagnose.
    assert float(summary.check_threshold.sel(check="exact_uniform")) == sbc.LEVEL


def test_log_likelihood_ranks_are_those_of_an_independent_recomputation():
    # Reference: scipy's normal log-density summed over the rewards, against the suite's sufficient-statistic form.
    from scipy import stats

    from btlt_ppl.inference.normal_gamma import reward_stats

    rng = np.random.default_rng(3)
    rewards = rng.normal(0.3, 1.2, size=8)
    mean, precision = rng.normal(size=50), rng.gamma(3.0, 0.5, size=50)
    reference = stats.norm.logpdf(rewards[None, :], mean[:, None], 1 / np.sqrt(precision[:, None])).sum(axis=1)
    ours = np.asarray(sbc.log_likelihood(mean, precision, reward_stats(rewards)))
    # Equal up to the constant -n/2 log(2 pi) that the rank does not see.
    np.testing.assert_allclose(ours - 4 * np.log(2 * np.pi), reference, rtol=1e-10)


def test_z_and_contraction_of_the_exact_posterior_and_the_prior_only_control(result):
    exact = result["exact"]["posterior_summary"].to_dataset()
    prior_only = result["exact_prior_only"]["posterior_summary"].to_dataset()
    # A calibrated posterior's z has mean 0 and sd 1: 1000 replications give
    # standard errors 0.032 and about 0.03 (4 of them allowed).
    assert abs(float(exact.z.sel(quantity="M").mean())) < 0.13
    assert abs(float(exact.z.sel(quantity="M").std()) - 1) < 0.13
    # By the law of total variance E[Var(theta | y)] <= Var(theta): the contraction
    # is positive on average, though a single dataset can widen the posterior of M.
    assert float(exact.contraction.mean()) > 0.2
    # The prior learns nothing: contraction 0 exactly.
    np.testing.assert_allclose(prior_only.contraction.values, 0.0, atol=1e-12)
