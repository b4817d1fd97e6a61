"""The active suite's ratio of medians: bootstrap interval against simulated lognormal samples."""

import numpy as np
import pytest

from btlt_ppl.validation.active import median_ratio_interval

# Lognormal samples: medians exp(mu), so the ratio of medians is 2 / 6 = 1/3,
# while the ratio of means, exp(mu + sigma^2 / 2), is 0.52.
TRUE_RATIO = 1 / 3


def _samples(rng, n):
    return rng.lognormal(np.log(2.0), 1.0, n), rng.lognormal(np.log(6.0), 0.3, n)


def test_interval_covers_the_true_ratio_of_medians_at_its_level():
    rng = np.random.default_rng(0)
    reps = 100
    covered = 0
    for r in range(reps):
        _, low, high = median_ratio_interval(*_samples(rng, 120), num_boot=500, seed=r)
        covered += low <= TRUE_RATIO <= high
    # Binomial(100, 0.95): P(X < 88) < 1e-3; percentile-bootstrap intervals of a median undercover a little.
    assert covered >= 88


def test_interval_narrows_and_centres_on_the_sample_ratio():
    rng = np.random.default_rng(1)
    x, y = _samples(rng, 2000)
    ratio, low, high = median_ratio_interval(x, y)
    assert ratio == pytest.approx(np.median(x) / np.median(y))
    assert low < ratio < high and high - low < 0.1 and low <= TRUE_RATIO <= high
    _, low_small, high_small = median_ratio_interval(x[:100], y[:100])
    assert high_small - low_small > 2 * (high - low)


def test_bad_samples_and_settings_are_rejected():
    with pytest.raises(ValueError, match="numerator"):
        median_ratio_interval([], [1.0])
    with pytest.raises(ValueError, match="denominator"):
        median_ratio_interval([1.0], [0.0])
    with pytest.raises(ValueError, match="level"):
        median_ratio_interval([1.0], [1.0], level=1.0)
    with pytest.raises(ValueError, match="num_boot"):
        median_ratio_interval([1.0], [1.0], num_boot=0)
