"""The slip suite: exact non-normality of slip mixtures, and BTLT, Trivial Bayes and MSE under slip,
pair-keyed and transition-keyed side by side."""

import numpy as np
import pytest

from btlt_ppl.validation import slip
from btlt_ppl.validation.results import failed_checks, load_result, result_settings, save_result


@pytest.fixture(scope="module")
def result():
    return slip.run("tiny", progress=False)


def test_every_check_of_the_tiny_run_holds(result):
    assert failed_checks(result) == []
    assert result.attrs["passed"] == 1
    assert set(result.check.values) == {
        "rewards_normal_exactly_at_slip_0",
        "rewards_non_normal_at_every_slip_above_0",
        "normaltest_rejects_every_slip_mixture",
        "normaltest_keeps_goal_entry_at_slip_0",
        "every_method_localizes_at_slip_0",
        "btlt_converges_at_slip_0",
        "trivial_bayes_converges_at_slip_0",
        "trivial_bayes_errs_more_under_slip",
        "trivial_bayes_swings_more_under_slip",
        "transition_keyed_rewards_normal_at_every_slip",
        "normaltest_keeps_every_transition_key",
        "transition_keys_restore_trivial_bayes_under_slip",
        "keyings_agree_at_slip_0",
    }
    assert list(result.reward_key.values) == ["pair", "transition"]


def test_trivial_bayes_fails_under_slip_the_negative_control(result):
    final = result.correct_rate.isel(budget=-1).sel(technique="trivial_bayes", reward_key="pair")
    swings = result.mean_swings.sel(technique="trivial_bayes", reward_key="pair")
    assert float(final.sel(slip=0.01)) < float(final.sel(slip=0.0))
    assert float(swings.sel(slip=0.01)) >= slip.SWING_RATIO * float(swings.sel(slip=0.0))


def test_transition_keys_remove_the_mixtures_that_pair_keys_have(result):
    pair, transition = (result.sel(reward_key=k) for k in ("pair", "transition"))
    assert float(pair.fraction_non_normal.sel(slip=0.01)) > 0
    # Every transition key merges outcomes of one normal law: its shape
    # moments are 0 up to float64 rounding of the mixture formulas (~1e-15).
    assert float(transition.max_abs_shape.max()) < 1e-12
    assert np.isnan(transition.abs_skewness_quantile).all()
    assert float(pair.normaltest_pvalue.sel(slip=0.01, pair_kind="goal_slip")) < slip.NORMALITY_LEVEL
    assert float(transition.normaltest_pvalue.sel(slip=0.01, pair_kind="goal_slip")) > slip.NORMALITY_LEVEL


def test_both_keyings_score_the_same_runs_identically_at_slip_0(result):
    at_zero = result.sel(slip=0.0)
    for name in ("correct_curve", "confident_curve", "num_swings"):
        np.testing.assert_array_equal(
            at_zero[name].sel(reward_key="pair"), at_zero[name].sel(reward_key="transition")
        )
    # Under slip they differ: the replay really uses the transition keys.
    under = result.sel(slip=0.01).num_swings
    assert not np.array_equal(under.sel(reward_key="pair"), under.sel(reward_key="transition"))


def test_wall_mixture_moments_match_the_two_point_law(result):
    # Forward along a wall at slip s: 0 w.p. 1 - s/2, -3 w.p. s/2, a scaled
    # Bernoulli(p = s/2): skewness -(1 - 2p)/sqrt(p(1-p)), excess kurtosis
    # (1 - 6p(1-p))/(p(1-p)), exact up to rounding.
    p = 0.01 / 2
    wall = result.sel(slip=0.01, pair_kind="wall", reward_key="pair")
    assert float(wall.kind_skewness) == pytest.approx(-(1 - 2 * p) / np.sqrt(p * (1 - p)), rel=1e-9)
    assert float(wall.kind_excess_kurtosis) == pytest.approx(
        (1 - 6 * p * (1 - p)) / (p * (1 - p)), rel=1e-9
    )


def test_constant_rewards_at_slip_0_are_recorded_as_not_testable(result):
    at_zero = result.normaltest_pvalue.sel(slip=0.0, reward_key="pair")
    assert np.isnan(at_zero.sel(pair_kind="wall")) and np.isnan(at_zero.sel(pair_kind="goal_slip"))


def test_rates_are_fractions_and_mse_has_no_probability(result):
    for name in ("correct_rate", "correct_curve", "settled_fraction"):
        assert np.all((result[name] >= 0) & (result[name] <= 1))
    assert np.isnan(result.confident_rate.sel(technique="mse")).all()
    assert np.isfinite(result.confident_rate.sel(technique="btlt")).all()
    # Settling needs the argmax to be right at the last step.
    num_steps = result_settings(result)["num_steps"]
    steps = result.steps_to_settle.values
    assert np.all((steps >= 1) & (steps <= num_steps + 1))
    # Settling needs the argmax to be right at the last step; num_steps + 1 is a run that never settled.
    settled = steps <= num_steps
    np.testing.assert_allclose(result.settled_fraction.values, settled.mean(axis=-1))


def test_the_same_seed_gives_identical_numbers(result):
    again = slip.run("tiny", progress=False, slips=[0.0, 0.01])
    for name in ("correct_rate", "num_swings", "normaltest_pvalue", "steps_to_settle"):
        np.testing.assert_array_equal(again[name].values, result[name].values)


def test_plot_draws_from_a_saved_result(result, tmp_path):
    loaded = load_result(save_result(result, tmp_path / "slip.nc"))
    figures = slip.plot(loaded)
    assert set(figures) == {"non_normality", "localization", "swings"}
    assert all(fig.axes for fig in figures.values())
    text = slip.describe(loaded)
    assert "Trivial Bayes" in text and "transition-keyed" in text and "<table" in text
    table = slip.table(loaded)
    assert table.shape[0] == len(slip.TECHNIQUES) * loaded.sizes["slip"]
    assert list(table["mean swings"].columns) == ["pair", "transition"]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"profile": "huge"}, "profile must be one of"),
        ({"num_sedes": 3}, "unknown size overrides"),
        ({"slips": [0.01, 0.1]}, "slips must be increasing"),
        ({"budgets": [100, 20_000]}, "budgets must be increasing"),
        ({"num_seeds": 0}, "num_seeds must be an integer >= 1"),
        ({"prior_tau": -1.0}, "prior_tau must be 'moment' or a number > 0"),
    ],
)
def test_bad_settings_are_refused_before_any_work(kwargs, match):
    profile = kwargs.pop("profile", "tiny")
    with pytest.raises(ValueError, match=match):
        slip.run(profile, progress=False, **kwargs)
