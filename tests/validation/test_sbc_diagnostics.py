"""The SBC calibration views: bands against scipy and simulation, and a planted miscalibration leaves them."""

import numpy as np
import pytest
from scipy import stats

from btlt_ppl.validation import sbc_diagnostics as views

RNG = np.random.default_rng(7)


def test_rank_histogram_counts_and_band_match_a_binomial_reference():
    num_draws, num_bins, n = 99, 20, 2000
    ranks = RNG.integers(0, num_draws + 1, size=n)
    h = views.rank_histogram(ranks, num_draws, num_bins, prob=0.99)
    # Reference: 100 rank values in 20 bins of 5, so every bin has p = 1/20.
    np.testing.assert_array_equal(h.counts, np.bincount(ranks // 5, minlength=20))
    np.testing.assert_allclose(h.expected, n / 20)
    eps = 0.01 / 20
    np.testing.assert_array_equal(h.lower, stats.binom.ppf(eps / 2, n, 1 / 20))
    np.testing.assert_array_equal(h.upper, stats.binom.ppf(1 - eps / 2, n, 1 / 20))


def test_rank_histogram_band_holds_uniform_ranks_and_not_over_confident_ones():
    # Simulation of the band's simultaneous coverage: 400 uniform histograms;
    # Bonferroni makes it at least 0.99, so at most 4 expected outside, 12 a
    # 4-sigma binomial bound.
    num_draws, num_bins, n = 99, 20, 1000
    outside = 0
    for _ in range(400):
        h = views.rank_histogram(RNG.integers(0, 100, size=n), num_draws, num_bins)
        outside += bool(np.any((h.counts < h.lower) | (h.counts > h.upper)))
    assert outside <= 12
    # Negative control: an over-confident posterior (truth often outside the draws) piles ranks at 0 and L.
    ranks = np.where(RNG.uniform(size=n) < 0.2, RNG.choice([0, num_draws], size=n), RNG.integers(0, 100, size=n))
    h = views.rank_histogram(ranks, num_draws, num_bins)
    assert h.counts[0] > h.upper[0] and h.counts[-1] > h.upper[-1]


def test_ecdf_and_coverage_differences_stay_in_band_for_uniform_pit_and_leave_it_when_biased():
    u = RNG.uniform(size=1000)
    for view in (views.ecdf_difference, views.coverage_difference):
        b = view(u)
        assert np.all((b.difference >= b.lower) & (b.difference <= b.upper))
    # The coverage difference is the ECDF of |2u - 1| minus the level: recomputed directly.
    b = views.coverage_difference(u)
    level = b.x[100]
    assert b.difference[100] == pytest.approx(np.mean(np.abs(2 * u - 1) <= level) - level)
    # Negative controls: a biased PIT (u^1.5) leaves the ECDF band; an
    # over-confident one (mass pushed to 0 and 1) under-covers.
    biased = views.ecdf_difference(u**1.5)
    assert np.any(biased.difference > biased.upper)
    pushed = np.where(u < 0.5, u**2, 1 - (1 - u) ** 2)
    b = views.coverage_difference(pushed)
    assert np.any(b.difference < b.lower)


@pytest.mark.parametrize(("num_values", "num_simulations"), [(2, 40), (33, 60), (1000, 60), (4097, 30), (30000, 8)])
def test_uniform_band_is_arviz_stats_ecdf_pit_band_bit_for_bit(num_values, num_simulations):
    # Reference: arviz-stats' own simulation, which reads every binomial tail.
    # The sizes cover one block, a partial last block (33, 4097 values) and
    # a grid where most blocks are skipped; the draws are the same, so the
    # band must be the same to the last bit.
    from arviz_stats.ecdf_utils import ecdf_pit

    x, _, lower, upper = ecdf_pit(
        np.linspace(0, 1, num_values), 0.99, num_simulations, rng=np.random.default_rng(views.BAND_SEED)
    )
    band = views.uniform_band.__wrapped__(num_values, 0.99, num_simulations)
    for got, want in zip(band, (x, lower, upper)):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: views.rank_histogram([0, 5], 3, 2), "ranks must be"),
        (lambda: views.rank_histogram([0, 1], 3, 9), "num_bins"),
        (lambda: views.rank_histogram([0, 1], 3, 2, prob=1.0), "prob"),
        (lambda: views.ecdf_difference([0.5, 1.5]), "values must be"),
    ],
)
def test_bad_input_raises(call, message):
    with pytest.raises(ValueError, match=message):
        call()
