r"""The calibration views the SBC tools show (the R package SBC, simuk, bayesflow), from saved ranks.

Every function computes the numbers of one plot from the saved ranks or PIT
values of :mod:`btlt_ppl.validation.sbc`; the ``draw_*`` functions only draw
them. With :math:`N` replications, :math:`L` posterior draws each, rank
:math:`r_i \in \{0..L\}` and randomised PIT :math:`u_i = (r_i + v_i)/(L + 1)`:

- **Rank histogram** (Talts et al. 2018, figure 3): counts :math:`c_b` of the
  ranks in :math:`B` contiguous bins of :math:`L_b` rank values each; under
  calibration :math:`c_b \sim \mathrm{Bin}(N, p_b)`, :math:`p_b = L_b/(L+1)`.
  The band holds each count with probability :math:`1 - (1 - \gamma)/B`, so
  all :math:`B` at once with probability at least :math:`\gamma` (Bonferroni).
- **ECDF difference** (Säilynoja, Bürkner and Vehtari 2022):
  :math:`F_N(x) - x` with :math:`F_N` the ECDF of the :math:`u_i`, against
  the simultaneous :math:`\gamma` band of :func:`arviz_stats.ecdf_utils.ecdf_pit`
  (computed here as :func:`uniform_band`, the same numbers with the
  binomial tails read only where they can be smallest).
- **Coverage difference** (SBC's ``plot_coverage_diff``): the central
  :math:`\gamma'` posterior interval holds the truth iff
  :math:`|2u - 1| \le \gamma'`, so the empirical coverage is the ECDF of
  :math:`w_i = |2u_i - 1|` and the difference :math:`C_N(\gamma') - \gamma'`.
  Under calibration :math:`w \sim U(0, 1)` exactly, so the same simultaneous
  band applies.
- **z-score against contraction** (Schad, Betancourt and Vasishth 2021):

  .. math::

      z_i = \frac{E[\vartheta \mid y_i] - \tilde\vartheta_i}{\mathrm{sd}[\vartheta \mid y_i]}, \qquad
      s_i = 1 - \frac{\mathrm{Var}[\vartheta \mid y_i]}{\mathrm{Var}[\vartheta]};

  a calibrated posterior keeps :math:`|z|` of order 1; a contraction near 0
  means the data taught the posterior nothing.

References
----------
S. Talts et al., "Validating Bayesian inference algorithms with
simulation-based calibration", arXiv:1804.06788, 2018.
T. Säilynoja, P.-C. Bürkner and A. Vehtari, "Graphical test for discrete
uniformity and its applications in goodness-of-fit evaluation and multiple
sample comparison", Statistics and Computing 32, 2022.
D. J. Schad, M. Betancourt and S. Vasishth, "Toward a principled Bayesian
workflow in cognitive science", Psychological Methods 26, 2021.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from arviz_stats.ecdf_utils import compute_ecdf, get_pointwise_confidence_band
from scipy import special, stats

__all__ = [
    "BAND_SEED",
    "Band",
    "RankHistogram",
    "coverage_difference",
    "draw_lines",
    "draw_rank_histograms",
    "draw_z_contraction",
    "ecdf_difference",
    "rank_histogram",
    "uniform_band",
]

#: Seed of the band simulations: the same saved ranks always give the same figure.
BAND_SEED = 0


class RankHistogram(NamedTuple):
    """Counts per rank bin, their expectation and the Bonferroni band (all ``[B]``)."""

    counts: np.ndarray
    expected: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


class Band(NamedTuple):
    """A difference curve and its simultaneous band on the grid ``x`` (all ``[G]``)."""

    x: np.ndarray
    difference: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def _check_prob(prob) -> float:
    if isinstance(prob, bool) or not isinstance(prob, (int, float, np.floating)) or not 0 < prob < 1:
        raise ValueError(f"prob must be a band probability in (0, 1); got {prob!r}")
    return float(prob)


def rank_histogram(ranks, num_draws: int, num_bins: int, prob: float = 0.99) -> RankHistogram:
    r"""Rank counts in ``num_bins`` bins with a band that holds all of them with probability ``prob``.

    Bin :math:`b` holds the rank values with :math:`\lfloor rB/(L+1)\rfloor = b`;
    under calibration :math:`c_b \sim \mathrm{Bin}(N, p_b)`, and the band is
    its :math:`[\epsilon/2, 1 - \epsilon/2]` quantiles with
    :math:`\epsilon = (1 - \gamma)/B`.

    Parameters
    ----------
    ranks : int array ``[N]``
        Ranks in ``[0, num_draws]``.
    num_draws : int
        :math:`L \ge 1`.
    num_bins : int
        :math:`B \in [1, L + 1]`.
    prob : float
        :math:`\gamma \in (0, 1)`.

    Raises
    ------
    ValueError
        For ranks outside ``[0, num_draws]``, a bad ``num_draws``, ``num_bins`` or ``prob``.
    """
    prob = _check_prob(prob)
    ranks = np.asarray(ranks)
    if isinstance(num_draws, bool) or not isinstance(num_draws, (int, np.integer)) or num_draws < 1:
        raise ValueError(f"num_draws must be an integer >= 1; got {num_draws!r}")
    if isinstance(num_bins, bool) or not isinstance(num_bins, (int, np.integer)) or not 1 <= num_bins <= num_draws + 1:
        raise ValueError(f"num_bins must be an integer in [1, num_draws + 1 = {num_draws + 1}]; got {num_bins!r}")
    if ranks.ndim != 1 or ranks.size == 0 or ranks.min() < 0 or ranks.max() > num_draws:
        raise ValueError(f"ranks must be a non-empty 1-D array in [0, {num_draws}]")
    bin_of_value = np.arange(num_draws + 1) * num_bins // (num_draws + 1)
    p = np.bincount(bin_of_value, minlength=num_bins) / (num_draws + 1)
    counts = np.bincount(bin_of_value[ranks.astype(np.int64)], minlength=num_bins)
    eps = (1 - prob) / num_bins
    n = ranks.size
    return RankHistogram(counts, n * p, stats.binom.ppf(eps / 2, n, p), stats.binom.ppf(1 - eps / 2, n, p))


#: Points per block of :func:`_smallest_tail`'s bound (fastest of 8 to 64 at 100,000 values).
_TAIL_BLOCK = 32
#: Stride of the exact tails that seed its bound (every 64th point).
_TAIL_STRIDE = 64
#: Relative slack on that bound, far above the rounding of ``bdtr`` (about 1e-15).
_TAIL_SLACK = 1e-9


def _smallest_tail(tail, bound, size: int) -> float:
    r""":math:`\min_i` ``tail(i)`` over the grid, reading ``tail`` only in blocks whose ``bound`` can reach the minimum.

    ``tail(idx)`` gives the exact tail probabilities at the indices ``idx``
    of a grid of ``size`` points; ``bound[b]`` is at most every value of block
    ``b`` (points ``b * _TAIL_BLOCK`` to the next block). An exact minimum over every
    :data:`_TAIL_STRIDE`-th point bounds the answer from above; a block whose
    lower bound exceeds it cannot hold the minimum, so the minimum of the rest
    is the minimum of all, bit for bit.
    """
    best = np.min(tail(np.arange(0, size, _TAIL_STRIDE)))
    blocks = np.flatnonzero(bound <= best + _TAIL_SLACK * abs(best))
    idx = (blocks[:, None] * _TAIL_BLOCK + np.arange(_TAIL_BLOCK)).ravel()
    return np.min(tail(idx[idx < size]))


def _simultaneous_level(num_values: int, prob: float, num_simulations: int, rng) -> float:
    r"""arviz-stats' ``simulate_confidence_bands`` (one chain), with the same draws and the same result.

    Per simulation of ``num_values`` uniforms with ECDF counts :math:`k_i` at
    :math:`x_i = i/N`, :math:`\gamma = 1 - 2\min(\min_i F(k_i), \min_i[1 - F(k_i - 1)])`,
    :math:`F` the :math:`\mathrm{Bin}(N, x_i)` CDF; the level is the ``prob``
    quantile of :math:`\gamma`. Both inner minima are over monotone pieces:
    :math:`k_i` never decreases and :math:`x_i` increases, and :math:`F(k; N, x)`
    rises in :math:`k` and falls in :math:`x`, so over a block :math:`[a, b]`
    :math:`F(k_i) \ge F(k_a; x_b)` and :math:`1 - F(k_i - 1) \ge 1 - F(k_b - 1; x_a)`.
    :func:`_smallest_tail` reads the tails only where these bounds reach the
    minimum: about 7 % of the ``bdtr`` calls at 100,000 values.

    As in arviz-stats 1.3, ``bdtr(-1, ...)`` is NaN, so where the first count
    is 0 the upper tail is NaN and Python's ``min`` keeps the lower one.
    """
    x = np.arange(1, num_values) / num_values
    starts = np.arange(0, x.size, _TAIL_BLOCK)
    ends = np.minimum(starts + _TAIL_BLOCK, x.size) - 1
    gamma = np.empty(num_simulations)
    for i in range(num_simulations):
        sample = rng.uniform(0, 1, size=num_values)
        k = (compute_ecdf(sample, x) * num_values).astype(int)
        lower = _smallest_tail(
            lambda j: special.bdtr(k[j], num_values, x[j]), special.bdtr(k[starts], num_values, x[ends]), x.size
        )
        if k[0] < 1:
            upper = np.nan
        else:
            upper = _smallest_tail(
                lambda j: 1 - special.bdtr(k[j] - 1, num_values, x[j]),
                1 - special.bdtr(k[ends] - 1, num_values, x[starts]),
                x.size,
            )
        gamma[i] = 1 - 2 * min(lower, upper)
    return np.quantile(gamma, prob)


@lru_cache(maxsize=64)
def uniform_band(num_values: int, prob: float, num_simulations: int):
    """Grid and simultaneous ``prob`` ECDF band ``(x, lower, upper)`` of ``num_values`` uniforms.

    :func:`arviz_stats.ecdf_utils.ecdf_pit`'s band (``num_simulations``
    draws seeded with :data:`BAND_SEED`), bit for bit, by
    :func:`_simultaneous_level`: 11 s at 100,000 values and 500 simulations
    on a 2-core machine, where arviz-stats' loop takes about 170 s (0.34 s a
    simulation). It depends on nothing else, so it
    is cached: the PIT-ECDF panels and the ECDF and coverage differences of
    one report share one simulation per size.
    """
    level = _simultaneous_level(num_values, prob, num_simulations, np.random.default_rng(BAND_SEED))
    x = np.arange(1, num_values) / num_values
    lower, upper = get_pointwise_confidence_band(level, num_values, x)
    x, lower, upper = (np.concatenate(([0.0], a, [1.0])) for a in (x, lower, upper))
    for a in (x, lower, upper):
        a.setflags(write=False)
    return x, lower, upper


def _band(values, prob: float, num_simulations: int) -> Band:
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or values.size < 2 or np.any((values < 0) | (values > 1)):
        raise ValueError("values must be a 1-D array of at least 2 numbers in [0, 1]")
    x, lower, upper = uniform_band(values.size, prob, num_simulations)
    ecdf = np.searchsorted(np.sort(values), x, side="right") / values.size
    return Band(x, ecdf - x, lower - x, upper - x)


def ecdf_difference(pit, prob: float = 0.99, num_simulations: int = 500) -> Band:
    r""":math:`F_N(x) - x` of the PIT values with a simultaneous ``prob`` band.

    Raises
    ------
    ValueError
        For PIT values outside [0, 1], fewer than 2, or a bad ``prob``.
    """
    return _band(pit, _check_prob(prob), num_simulations)


def coverage_difference(pit, prob: float = 0.99, num_simulations: int = 500) -> Band:
    r"""Coverage of the central intervals minus their level, :math:`C_N(\gamma') - \gamma'`, with a ``prob`` band.

    The central :math:`\gamma'` interval holds the truth iff :math:`w = |2u - 1| \le \gamma'`.

    Raises
    ------
    ValueError
        For PIT values outside [0, 1], fewer than 2, or a bad ``prob``.
    """
    return _band(np.abs(2 * np.asarray(pit, dtype=float) - 1), _check_prob(prob), num_simulations)


def draw_rank_histograms(axes_row, histograms: dict, title: str) -> None:
    """One bar chart per quantity on ``axes_row``: counts, expectation and band."""
    for ax, (quantity, h) in zip(axes_row, histograms.items()):
        edges = np.arange(h.counts.size)
        ax.fill_between(edges, h.lower, h.upper, step="mid", color="grey", alpha=0.3, linewidth=0)
        outside = (h.counts < h.lower) | (h.counts > h.upper)
        ax.bar(edges, h.counts, width=1.0, color=np.where(outside, "tab:red", "tab:blue"), alpha=0.8)
        ax.plot(edges, h.expected, color="k", lw=0.8)
        ax.set_title(f"{title} {quantity}", fontsize=8)
        ax.set_xticks([])


def draw_lines(axes_row, bands: dict, title: str, xlabel: str) -> None:
    """One difference curve with its band per quantity on ``axes_row``."""
    for ax, (quantity, b) in zip(axes_row, bands.items()):
        ax.fill_between(b.x, b.lower, b.upper, color="grey", alpha=0.3, linewidth=0)
        outside = (b.difference < b.lower) | (b.difference > b.upper)
        ax.plot(b.x, b.difference, color="tab:red" if outside.any() else "tab:blue", lw=1)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(f"{title} {quantity}", fontsize=8)
        ax.set_xlabel(xlabel, fontsize=7)


def draw_z_contraction(axes_row, summaries: dict, title: str) -> None:
    """Z against contraction per quantity; dashed lines at |z| = 3."""
    for ax, (quantity, (z, contraction)) in zip(axes_row, summaries.items()):
        ax.scatter(contraction, z, s=3, alpha=0.4, color="tab:red" if np.mean(np.abs(z) > 3) > 0.01 else "tab:blue")
        for edge in (-3, 3):
            ax.axhline(edge, color="k", ls="--", lw=0.6)
        ax.set_xlim(-0.05, 1.05)
        ax.set_title(f"{title} {quantity}", fontsize=8)
        ax.set_xlabel("posterior contraction", fontsize=7)
        ax.set_ylabel("z", fontsize=7)
