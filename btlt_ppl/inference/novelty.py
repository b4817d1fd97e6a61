r"""The novelty test: is the target one of the library tasks? (Carroll & Seppi, section 4; SPEC sections 3 and 7).

Against the most probable task :math:`g`, every key with at least
``min_samples`` rewards is tested, and the target is novel when some key is
rejected. :func:`null_contrast` says what is compared: by default the target's
sample mean with task :math:`g`'s mean, against the sampling variance of the
target's mean (the target prior carries its variance estimate while it has few
rewards), so data that match task :math:`g` exactly are never rejected; the
paper's literal reading compares the prior-shrunk posterior mean instead.
Beyond the paper: multiplicity corrections across the tested keys
(``correction="bonferroni" | "holm"``).

References
----------
J. Carroll and K. Seppi, "A Bayesian Technique for Task Localization in
Multiple Goal Markov Decision Processes", ICMLA 2004, section 4.
S. Holm, "A simple sequentially rejective multiple test procedure",
*Scandinavian Journal of Statistics* 6, 65-70, 1979.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import betainc
from jax.scipy.stats import norm

from btlt_ppl.inference.checks import check_choice, check_count, check_in_open_interval
from btlt_ppl.inference.likelihoods import (
    LibraryTables,
    check_library,
    check_pairs,
    check_statistic,
    check_stats,
    library_tables,
)
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, mean_variance, posterior, variance_mean

__all__ = [
    "CORRECTIONS",
    "Contrast",
    "NoveltyResult",
    "check_correction",
    "critical_z",
    "exceeds",
    "novelty_decision",
    "novelty_test",
    "null_contrast",
    "t_p_value",
    "z_score",
]

#: Multiplicity corrections of the novelty test across the tested keys.
CORRECTIONS = ("none", "bonferroni", "holm")


def check_correction(correction: str) -> str:
    """``correction`` or ``ValueError`` naming :data:`CORRECTIONS`."""
    return check_choice("correction", correction, CORRECTIONS)


class Contrast(NamedTuple):
    r"""What the novelty test compares at each pair: ``diff`` against its null ``variance``.

    ``nu`` and ``scale2`` define the Student-t null law of ``diff`` that the
    corrected tests take their :math:`p` from.
    """

    diff: jnp.ndarray
    variance: jnp.ndarray
    nu: jnp.ndarray
    scale2: jnp.ndarray


def null_contrast(tables: LibraryTables, stats: RewardStats, target: NormalGamma, statistic: str) -> Contrast:
    r"""The novelty test's difference and its variance under :math:`H_0: k = g`.

    ``"sample_mean"``: the target's sample mean against task :math:`g`'s mean,
    :math:`\bar r_k - \theta_g`, with the variance of that difference: the
    sampling variance :math:`E[S_k^2]/n_k` of the target's mean, its reward
    variance :math:`E[S_k^2] = \beta_k/(\alpha_k - 1)` estimated from its own
    rewards under the target prior (which carries the estimate while
    :math:`n_k` is small), plus task :math:`g`'s :math:`\mathrm{Var}[M_g]`. Data
    that match task :math:`g` exactly give a difference of 0 and are never
    rejected; a single outlier raises the target's own variance estimate with
    its difference, so it does not alone make a huge :math:`z`. The corrected
    tests refer the difference to :math:`t_{2\alpha_k}` with scale
    :math:`\sqrt{\beta_k/(\alpha_k n_k) + \mathrm{Var}[M_g]}`.

    ``"posterior_mean"`` (the paper): :math:`E[M_k] - E[M_g]` against
    :math:`\mathrm{Var}[M_k] + \mathrm{Var}[M_g]`, with the target's posterior
    :math:`t_{2\alpha_k}` for the :math:`p`-value.
    """
    if statistic == "sample_mean":
        inv_n = 1 / jnp.maximum(stats.count, 1)
        return Contrast(
            diff=stats.mean - tables.theta,
            variance=variance_mean(target) * inv_n + tables.var_mean,
            nu=2 * target.alpha,
            scale2=target.beta / target.alpha * inv_n + tables.var_mean,
        )
    return Contrast(
        diff=target.theta - tables.theta,
        variance=mean_variance(target) + tables.var_mean,
        nu=2 * target.alpha,
        scale2=target.beta / (target.alpha * target.tau) + tables.var_mean,
    )


def z_score(contrast: Contrast):
    return contrast.diff / jnp.sqrt(contrast.variance)


def critical_z(confidence, num_comparisons=1):
    r""":math:`\Phi^{-1}(1 - (1 - c)/(2m))`: the paper's :math:`\Phi^{-1}((1+c)/2)` at :math:`m = 1`, Bonferroni's beyond.

    Written through the lower tail, :math:`-\Phi^{-1}((1-c)/(2m))`, because
    :math:`1 - (1-c)/(2m)` rounds away the level when :math:`m` is large.
    """
    return _critical_z(1 - jnp.asarray(confidence, dtype=jnp.result_type(float)), num_comparisons)


@jax.jit
def _critical_z(level, num_comparisons):
    """:func:`critical_z` of the level :math:`1 - c`, one compiled program per shape (``norm.ppf`` is dozens of operations)."""
    return -norm.ppf(level / (2 * jnp.maximum(num_comparisons, 1)))


def exceeds(contrast: Contrast, critical_value):
    r""":math:`|z| > c^*`, compared as :math:`d^2 > c^{*2} v`.

    The squared form needs no square root or division, which matters in the
    localizer's per-step work; it is also false, not NaN, where a variance is
    infinite.
    """
    return contrast.diff**2 > critical_value**2 * contrast.variance


def t_p_value(contrast: Contrast):
    r"""Two-sided Student-t :math:`p` of the difference, for the corrected tests.

    :math:`P(|T_\nu| > x) = I_{\nu/(\nu + x^2)}(\nu/2, 1/2)` with
    :math:`x^2 = d^2/s^2` (:func:`null_contrast` gives :math:`\nu` and :math:`s^2`).
    A multiplicity correction needs valid :math:`p` far in the tail, where
    :math:`\Phi` under-states a Student-t's: at the level :math:`0.05/40` the
    normal tail is too small by 1.6 times at 60 samples and 4.5 times at 7.
    """
    x2 = contrast.diff**2 / contrast.scale2
    return betainc(contrast.nu / 2, 0.5, contrast.nu / (contrast.nu + x2))


class NoveltyResult(NamedTuple):
    r"""Outcome of the novelty test of the target against one library task :math:`g`.

    Parameters
    ----------
    is_novel : bool array
        True when some tested pair is rejected.
    z : array
        Per-pair :math:`z`, 0 where the pair is not tested (never NaN).
    tested : bool array
        Per pair, :math:`n_k \ge` ``min_samples``.
    critical_value : array
        :math:`\Phi^{-1}((1 + c)/2)` uncorrected; when corrected, the normal
        :math:`\Phi^{-1}(1 - (1-c)/(2m))` for reference only (the corrected
        decisions use the Student-t :math:`p_t`).
    num_tested : int array
        :math:`m`, the number of tested pairs.
    p_value : array
        Per-pair two-sided :math:`p`, 1 where not tested: :math:`2\Phi(-|z|)`
        uncorrected (the paper), the Student-t :math:`p_t` when corrected.
    rejected : bool array
        Per pair, rejected after the correction.
    """

    is_novel: jnp.ndarray
    z: jnp.ndarray
    tested: jnp.ndarray
    critical_value: jnp.ndarray
    num_tested: jnp.ndarray
    p_value: jnp.ndarray
    rejected: jnp.ndarray


def _holm_rejected(p_value, tested, level, num_tested):
    r"""Holm's step-down: reject :math:`p_{(1)}..p_{(k)}`, the longest run with :math:`p_{(j)} \le a/(m - j + 1)`."""
    flat_p = jnp.where(tested, p_value, 2.0).ravel()
    order = jnp.argsort(flat_p)
    rank = jnp.arange(flat_p.size)
    threshold = jnp.where(rank < num_tested, level / jnp.maximum(num_tested - rank, 1), -1.0)
    run = jnp.cumprod(flat_p[order] <= threshold)
    rejected_sorted = run.astype(bool)
    rejected = jnp.zeros(flat_p.size, bool).at[order].set(rejected_sorted)
    return rejected.reshape(p_value.shape) & tested


def novelty_decision(contrast: Contrast, count, confidence, min_samples, correction):
    """The novelty test of one task's ``contrast``, without argument checks (jittable)."""
    tested = count >= min_samples
    num_tested = jnp.sum(tested)
    z = jnp.where(tested, z_score(contrast), 0.0)
    critical_value = critical_z(confidence, 1 if correction == "none" else num_tested)
    level = 1 - jnp.asarray(confidence, dtype=z.dtype)
    if correction == "none":
        p_value = jnp.where(tested, 2 * norm.cdf(-jnp.abs(z)), 1.0)
        rejected = tested & exceeds(contrast, critical_value)
    else:
        p_value = jnp.where(tested, t_p_value(contrast), 1.0)
        if correction == "holm":
            rejected = _holm_rejected(p_value, tested, level, num_tested)
        else:
            rejected = tested & (p_value <= level / jnp.maximum(num_tested, 1))
    return NoveltyResult(
        is_novel=jnp.any(rejected),
        z=z,
        tested=tested,
        critical_value=critical_value,
        num_tested=num_tested,
        p_value=p_value,
        rejected=rejected,
    )


def novelty_test(
    library_task: NormalGamma,
    stats: RewardStats,
    confidence=0.95,
    min_samples=7,
    correction="none",
    *,
    statistic="sample_mean",
    target_prior=None,
) -> NoveltyResult:
    r"""Test :math:`H_0: k = g` pair by pair (Carroll & Seppi, section 4), optionally corrected.

    For every pair with :math:`n_k \ge` ``min_samples`` the default
    (``statistic="sample_mean"``) compares the target's sample mean with task
    :math:`g`'s mean, against the variance of their difference (SPEC section 3's
    test with the sample mean :math:`\bar r_k` in place of :math:`E[M_k]` and its
    sampling variance in place of :math:`\mathrm{Var}[M_k]`),

    .. math::

        z = \frac{\bar r_k - E[M_g]}{\sqrt{E[S_k^2]/n_k + \mathrm{Var}[M_g]}},
        \qquad E[S^2] = \frac{\beta}{\alpha - 1},
        \qquad \mathrm{Var}[M] = \frac{\beta}{\tau(\alpha - 1)},
        \qquad p = 2\Phi(-|z|),

    with :math:`E[S_k^2]` the target's reward variance under its posterior
    from ``target_prior`` (the prior carries the estimate while :math:`n_k` is
    small). Data that match task :math:`g` exactly (:math:`\bar r_k = E[M_g]`)
    have :math:`z = 0` and are never rejected. ``statistic="posterior_mean"``
    is the paper read literally,
    :math:`z = (E[M_k] - E[M_g]) / \sqrt{\mathrm{Var}[M_k] + \mathrm{Var}[M_g]}`
    with the target's posterior under ``target_prior``; under a strong target
    prior it rejects perfect data, because :math:`E[M_k]` stays near the prior
    mean while :math:`\mathrm{Var}[M_k]` shrinks.

    The caller picks :math:`g = \arg\max_i P(T_i)`. With :math:`a = 1 - c`
    and :math:`m` tested pairs:

    - ``"none"`` (the paper): novel iff some :math:`|z| > \Phi^{-1}(1 - a/2)`.
      Repeated over :math:`m` pairs its false-novelty rate grows towards
      :math:`1 - (1 - a)^m`.
    - ``"bonferroni"``: reject pairs with :math:`p_t \le a/m`, the two-sided
      Student-t :math:`p` of the difference with the target's
      :math:`2\alpha_k` degrees of freedom (``null_contrast``); the family-wise
      error over the pairs is at most :math:`a`.
    - ``"holm"``: step-down on the sorted :math:`p_{t(1)} \le .. \le p_{t(m)}`,
      rejecting :math:`p_{(j)}` while :math:`p_{(i)} \le a/(m - i + 1)` for
      all :math:`i \le j`. Its first step *is* Bonferroni's, so the global
      decision ``is_novel`` is identical; Holm only adds which pairs are
      rejected.

    These bound the error of one test at one time; the localizer tests at
    every step, which no per-step correction controls.

    Parameters
    ----------
    library_task : NormalGamma
        Task :math:`g`'s posterior, of shape ``pair_shape``, every :math:`\alpha > 1`.
    stats : RewardStats
        The target's statistics, broadcasting to ``pair_shape``.
    confidence : float
        :math:`c \in (0, 1)`.
    min_samples : int
        Pairs with fewer samples are not tested; >= 1.
    correction : {"none", "bonferroni", "holm"}
        The multiplicity correction across the tested pairs.
    statistic : {"sample_mean", "posterior_mean"}
        What is compared (above).
    target_prior : NormalGamma
        The target's prior, broadcasting to ``pair_shape`` (required: both
        statistics need the target's posterior).

    Raises
    ------
    ValueError
        On a shape mismatch, ``confidence`` outside (0, 1), ``min_samples``
        not an integer >= 1, an unknown ``correction`` or ``statistic``, a
        missing ``target_prior``, or a library :math:`\alpha \le 1` (named).
    """
    as_library = NormalGamma(*(jnp.asarray(x)[None] for x in library_task))
    shape = check_library(as_library, need_variance=True)
    check_stats(shape[1:], stats)
    check_in_open_interval("confidence", confidence, 0.0, 1.0)
    check_count("min_samples", min_samples)
    check_correction(correction)
    check_statistic(statistic, target_prior, needs_prior=True)
    target_prior.validate()
    check_pairs(shape[1:], **{f"target_prior.{k}": v for k, v in target_prior._asdict().items()})
    pair_shape = shape[1:]
    tables = LibraryTables(*(jnp.broadcast_to(x, pair_shape) for x in library_tables(library_task)))
    stats = RewardStats(*(jnp.broadcast_to(jnp.asarray(x), pair_shape) for x in stats))
    target = posterior(target_prior, stats)
    contrast = null_contrast(tables, stats, target, statistic)
    return novelty_decision(contrast, stats.count, confidence, min_samples, correction)
