"""Novelty-methods suite: corrected type-I error, Bayesian reliability, level monotonicity, plots from a saved result."""

import numpy as np
import pytest

from btlt_ppl.validation import novelty
from btlt_ppl.validation.results import all_passed, load_result, save_result


@pytest.fixture(scope="module")
def result():
    return novelty.run("tiny", seed=0, progress=False)


def test_tiny_run_passes_its_checks(result):
    assert all_passed(result), result.check_passed.to_series().to_dict()
    # Negative control of the type-I check: the uncorrected test repeated over
    # every pair rejects a true null far above the nominal 5 %.
    assert float(result.type_one_error.sel(correction="none")) > 0.5


def test_the_reliability_check_rejects_a_miscalibrated_probability(result):
    # Negative control: the same targets scored with 1 - P(novel) must fail.
    p, hit = result.calibration_prob_novel.values, result.calibration_is_novel.values
    assert novelty._reliable(novelty._reliability(p, hit))
    assert not novelty._reliable(novelty._reliability(1 - p, hit))


def test_plots_and_description_come_from_a_saved_result(result, tmp_path):
    loaded = load_result(save_result(result, tmp_path / "novelty.nc"))
    assert set(novelty.plot(loaded)) == {"over_time", "trade_off", "reliability"}
    assert "bayes" in novelty.describe(loaded)
    np.testing.assert_array_equal(loaded.ever_flagged.values, result.ever_flagged.values)


def test_bad_profiles_and_sizes_are_refused():
    with pytest.raises(ValueError, match="profile must be one of"):
        novelty.run("huge")
    with pytest.raises(ValueError, match="unknown size overrides"):
        novelty.run("tiny", confidence=0.9)
    with pytest.raises(ValueError, match="shift_sd must be > 0"):
        novelty.run("tiny", shift_sd=0.0)
