"""Calibration suite: the exact posterior is calibrated on its own model; the controls are caught."""

import matplotlib.figure
import numpy as np
import pytest

from btlt_ppl.validation import calibration
from btlt_ppl.validation.results import failed_checks, load_result, save_result


@pytest.fixture(scope="module")
def result():
    return calibration.run("tiny", seed=0, progress=False)


def test_exact_posterior_is_calibrated_on_generative_data_and_controls_are_flagged(result):
    assert failed_checks(result) == []
    generative = result.sel(data="generative")
    assert bool(generative.within_bound.sel(predictor="generative").all())
    assert not bool(generative.within_bound.sel(predictor="generative_overconfident").all())
    assert not bool(result.within_bound.sel(data="grid_world", predictor="trivial_bayes").all())


def test_kl_to_the_exact_posterior_is_zero_for_itself_and_positive_for_the_others(result):
    kl = result.kl_to_exact
    np.testing.assert_allclose(kl.sel(predictor="generative"), 0.0, atol=1e-12)
    assert bool((kl.sel(predictor="generative_overconfident") > 0.01).all())
    # KL is non-negative up to rounding for every predictor, data and budget.
    assert float(kl.min()) > -1e-9


def test_reliability_bins_count_every_probability(result):
    sizes = calibration.SIZES["tiny"]
    num_episodes = 14 * sizes["num_seeds"]
    assert int(result.num_episodes) == num_episodes
    # Every (episode, budget, task) probability falls in exactly one bin.
    np.testing.assert_array_equal(result.bin_count.sum("bin").values, num_episodes * len(sizes["budgets"]) * 14)
    ok = np.isfinite(result.bin_frequency.values)
    assert np.all(result.bin_low.values[ok] <= result.bin_frequency.values[ok])
    assert np.all(result.bin_frequency.values[ok] <= result.bin_high.values[ok])


def test_ece_of_a_perfect_and_a_hopeless_predictor():
    truth = np.array([0, 1, 2, 1])
    onehot = np.eye(3)[truth]
    assert calibration.expected_calibration_error(onehot, truth) == 0.0
    # Certain and always wrong: every bin's frequency is off by 1 on 2 of the 3 entries per row.
    wrong = np.eye(3)[(truth + 1) % 3]
    assert calibration.expected_calibration_error(wrong, truth) == pytest.approx(2 / 3)


def test_plots_draw_from_a_saved_result(result, tmp_path):
    loaded = load_result(save_result(result, tmp_path / "calibration.nc"))
    figures = calibration.plot(loaded)
    assert set(figures) == {"calibration_reliability", "calibration_by_budget"}
    assert all(isinstance(f, matplotlib.figure.Figure) for f in figures.values())
    text = calibration.describe(loaded)
    assert "btlt" in text and "MSE gives no probability" in text and "KL" in text


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"profile": "huge"}, "profile"),
        ({"budgets": (100, 50)}, "budgets"),
        ({"num_seeds": 0}, "num_seeds"),
        ({"slip": 1.5}, "slip"),
        ({"batch_size": 2}, "batch_size"),
    ],
)
def test_run_rejects_bad_input(kwargs, name):
    with pytest.raises(ValueError, match=name):
        calibration.run(**{"profile": "tiny", **kwargs})


def test_ece_rejects_bad_input():
    with pytest.raises(ValueError, match="truth"):
        calibration.expected_calibration_error(np.full((2, 3), 1 / 3), np.array([0, 3]))
