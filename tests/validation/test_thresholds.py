"""The threshold suite: false novelty and detection of the novelty test over confidence x min_samples,
pair-keyed and transition-keyed side by side."""

import numpy as np
import pytest
import xarray as xr

from btlt_ppl.validation import thresholds
from btlt_ppl.validation.results import failed_checks, load_result, result_settings, save_result


@pytest.fixture(scope="module")
def result():
    return thresholds.run("tiny", progress=False)


def test_every_check_of_the_tiny_run_holds(result):
    assert failed_checks(result) == []
    assert result.attrs["passed"] == 1
    assert set(result.check.values) == {
        "flags_non_increasing_in_confidence",
        "flags_non_increasing_in_min_samples",
        "loosest_setting_flags_nearly_every_library_run",
        "min_samples_7_lowers_false_novelty",
        "transition_keys_flag_fewer_library_runs",
    }
    assert list(result.claim.values) == list(thresholds.CLAIMS)
    assert list(result.reward_key.values) == ["pair", "transition"]


def test_the_grid_covers_the_issue_settings_with_the_defaults_in_it(result):
    assert list(result.confidence.values) == [0.8, 0.9, 0.95, 0.99, 0.999]
    assert list(result.min_samples.values) == [1, 2, 4, 7, 10, 15]
    assert result_settings(result)["paper_default"] == {"confidence": 0.95, "min_samples": 7}


def test_rates_fall_as_the_test_gets_stricter(result):
    # Flags are non-increasing in c and m run by run, so every rate is too.
    for name in ("false_novelty_ever", "detection_ever", "false_novelty_curve", "detection_rate"):
        for dim in ("confidence", "min_samples"):
            assert np.all(result[name].diff(dim) <= 0), (name, dim)


def test_a_flag_at_least_once_bounds_the_flag_now(result):
    assert np.all(result.false_novelty_ever >= result.false_novelty_rate)
    assert np.all(result.detection_ever >= result.detection_rate)
    detected = np.isfinite(result.first_detection)
    settled = result.settled_detection <= result_settings(result)["num_steps"]
    assert np.all(detected | ~settled)
    assert np.all(
        result.first_detection.values[settled.values]
        <= result.settled_detection.values[settled.values]
    )


def test_held_out_runs_replay_the_library_runs_of_their_target(result):
    # Leave-one-out replays run j through the library without task j mod 14:
    # every task is held out in the same number of runs.
    counts = np.bincount(result.target.values)
    assert counts.size == result.sizes["task"] and np.all(counts == counts[0])
    by_task = result.detection_ever_by_task.isel(novelty_test=0, drop=True)
    overall = result.detection_ever.isel(novelty_test=0, budget=-1, drop=True)
    xr.testing.assert_allclose(by_task.mean("task"), overall, rtol=0, atol=1e-12)


def test_both_keyings_replay_the_same_runs_but_score_them_differently(result):
    # Same runs (targets, steps), so the keyings differ only through their statistics:
    # at slip 0.01 the wall mixtures that flag pair-keyed runs are constants transition-keyed.
    pair, transition = (result.sel(reward_key=k) for k in ("pair", "transition"))
    assert not np.array_equal(pair.first_false_novelty, transition.first_false_novelty, equal_nan=True)
    no_floor = {"confidence": 0.95, "min_samples": 1}
    assert float(transition.false_novelty_ever.sel(**no_floor).isel(budget=-1, novelty_test=0)) < float(
        pair.false_novelty_ever.sel(**no_floor).isel(budget=-1, novelty_test=0)
    )


def test_plot_draws_from_a_saved_result(result, tmp_path):
    loaded = load_result(save_result(result, tmp_path / "thresholds.nc"))
    figures = thresholds.plot(loaded)
    assert set(figures) == {f"{kind}_{test}" for kind in ("heat_maps", "over_time") for test in thresholds.NOVELTY_TESTS}
    assert all(fig.axes for fig in figures.values())
    # One row of three heat maps (and their colour bars) per keying.
    assert len(figures["heat_maps_z"].axes) == 2 * 3 * 2
    text = thresholds.describe(loaded)
    assert "c = 0.95, m = 7" in text and "pair-keyed" in text and "transition-keyed" in text


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"profile": "huge"}, "profile must be one of"),
        ({"num_runs": 3}, "unknown size overrides"),
        ({"slip": 1.0}, "slip must lie in"),
        ({"runs_per_task": 0}, "runs_per_task must be an integer >= 1"),
    ],
)
def test_bad_settings_are_refused_before_any_work(kwargs, match):
    profile = kwargs.pop("profile", "tiny")
    with pytest.raises(ValueError, match=match):
        thresholds.run(profile, progress=False, **kwargs)
