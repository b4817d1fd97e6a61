"""Transfer suite: automatic transfer beats scratch on near tasks, negative transfer is shown, plots from a saved result."""

import numpy as np
import pytest

from btlt_ppl.validation import transfer
from btlt_ppl.validation.results import all_passed, load_result, save_result


@pytest.fixture(scope="module")
def result():
    return transfer.run("tiny", seed=0, progress=False)


def test_tiny_run_passes_its_checks_and_shows_negative_transfer(result):
    assert all_passed(result), result.check_passed.to_series().to_dict()
    # Negative control: starting from the library task farthest from the
    # target must lose against scratch on far tasks, or the margin statistic
    # could not tell good sources from bad ones.
    assert bool(result.claim_holds.sel(claim="farthest_source_worse_than_scratch_on_far_tasks"))
    margin = result.margin_over_scratch
    assert float(margin.sel(kind="near", agent="nearest")) > float(margin.sel(kind="near", agent="farthest"))
    np.testing.assert_array_equal(result.margin_over_scratch.sel(agent="scratch"), 0.0)


def test_same_seed_gives_identical_numbers_and_plots_load_back(result, tmp_path):
    path = save_result(result, tmp_path / "transfer.nc")
    loaded = load_result(path)
    figures = transfer.plot(loaded)
    assert set(figures) == {"learning_curves"}
    assert "near tasks" in transfer.describe(loaded)
    np.testing.assert_array_equal(loaded.mean_reward.values, result.mean_reward.values)
    again = transfer.run("tiny", seed=0, progress=False)
    np.testing.assert_array_equal(again.learning_curve.values, result.learning_curve.values)


def test_bad_profiles_and_sizes_are_refused():
    with pytest.raises(ValueError, match="profile must be one of"):
        transfer.run("huge")
    with pytest.raises(ValueError, match="num_windows must divide"):
        transfer.run("tiny", num_windows=7)
    with pytest.raises(ValueError, match="num_targets must be <="):
        transfer.run("tiny", num_targets=9)
