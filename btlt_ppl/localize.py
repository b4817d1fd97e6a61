r"""Task localization: MSE, Trivial Bayes, BTLT, the generative model, the novelty test and the anytime localizer.

SPEC section 3. ``library`` is a :class:`~btlt_ppl.NormalGamma` whose fields
have shape ``[n_tasks, *pair_shape]`` (e.g. ``[tasks, states, actions]``): the
thoroughly learned posteriors :math:`(\theta_i, \tau_i, \alpha_i, \beta_i)`.
The target's data are its reward statistics per pair, a
:class:`~btlt_ppl.RewardStats` :math:`(n_k, \bar r_k, m_{2,k})` of shape
``pair_shape``. Only pairs with :math:`n_k \ge` ``min_samples`` contribute to
the BTLT and Trivial Bayes likelihoods (default 1, the paper's formula; the
novelty test's default is 7). Every sum is taken in log space and
probabilities come from a log-sum-exp normalisation.

Which statistic BTLT scores (SPEC section 3). The BTLT Student-t is the
sampling law of the target's *sample mean* :math:`\bar r_k` of :math:`n_k`
rewards under task :math:`i`, so ``statistic="sample_mean"`` (the default)
scores :math:`\bar r_k`, and the novelty test compares :math:`\bar r_k` with task
:math:`g`'s mean against the variance of their difference (the target prior
carries the target's variance estimate while it has few rewards). The target's
posterior mean under a prior,
:math:`\theta_k = w\bar r_k + (1 - w)\theta_0` with :math:`w = n_k/(\tau_0 + n_k)`,
does not follow that law; scoring it as if it did (``statistic="posterior_mean"``,
the paper read literally, with a ``target_prior``) makes the evidence depend on
:math:`\tau_0` and, where tasks predict a reward exactly, point the wrong way:
one reward of 0 where every task but :math:`j` predicts exactly 0 then *favours*
:math:`j`, because :math:`\theta_k` is pulled off 0 toward :math:`\theta_0`. The
option is kept to measure the paper beside the default.

The generative task-identity model (SPEC section 6,
:func:`generative_log_likelihood`) is what the task posterior claims to be the
posterior of; its exact likelihood is a normal-gamma marginal likelihood per
key. Trivial Bayes is its limit when the library is known exactly; BTLT its
central-limit approximation that keeps only :math:`\bar r_k`.

One function computes each method's per-pair term; the batch functions sum it
over all pairs and the :class:`Localizer` adds and removes it one pair at a
time, so the two cannot drift apart by construction.

Beyond the paper (SPEC section 7): multiplicity corrections of the novelty
test (``correction="bonferroni" | "holm"``) and a Bayesian novelty hypothesis
:math:`T_{n+1}` (:func:`novel_log_likelihood`, :func:`novelty_posterior`).

References
----------
J. Carroll and K. Seppi, "A Bayesian Technique for Task Localization in
Multiple Goal Markov Decision Processes", ICMLA 2004, sections 3-4.
M. H. DeGroot, *Optimal Statistical Decisions*, McGraw-Hill, 1970, section 9.6.
S. Holm, "A simple sequentially rejective multiple test procedure",
*Scandinavian Journal of Statistics* 6, 65-70, 1979.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import betainc, logsumexp
from jax.scipy.stats import norm

from btlt_ppl._checks import check_in_open_interval, concrete
from btlt_ppl.normal_gamma import (
    NormalGamma,
    RewardStats,
    add_reward,
    empty_stats,
    expected_variance,
    log_gamma_half_ratio,
    log_marginal_likelihood,
    log_predictive_density,
    mean_variance,
    posterior,
)
from btlt_ppl.priors import across_library_prior

__all__ = [
    "CORRECTIONS",
    "METHODS",
    "STATISTICS",
    "LibraryTables",
    "Localizer",
    "LocalizerState",
    "NoveltyResult",
    "btlt_log_likelihood",
    "generative_log_likelihood",
    "log_task_posterior",
    "mse_distance",
    "novel_log_likelihood",
    "novel_task_prior",
    "novelty_posterior",
    "novelty_test",
    "task_posterior",
    "trivial_bayes_log_likelihood",
]

#: Methods that give task probabilities (MSE gives only an argmin).
METHODS = ("btlt", "trivial_bayes", "generative")
#: Multiplicity corrections of the novelty test across the tested pairs.
CORRECTIONS = ("none", "bonferroni", "holm")
#: What BTLT and the novelty test score: the target's sample mean (default) or,
#: the paper read literally, its posterior mean under a target prior.
STATISTICS = ("sample_mean", "posterior_mean")


# --------------------------------------------------------------------------- checks


def _check_min_samples(name: str, min_samples) -> None:
    value = concrete(min_samples)
    if value is None:
        return
    if value.ndim != 0 or not np.issubdtype(value.dtype, np.integer) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1; got {min_samples!r}")


def _check_correction(correction: str) -> None:
    if correction not in CORRECTIONS:
        raise ValueError(f"correction must be one of {CORRECTIONS}; got {correction!r}")


def _check_prior_novel(prior_novel) -> None:
    if prior_novel is not None:
        check_in_open_interval("prior_novel", prior_novel, 0.0, 1.0)


def _check_library(library: NormalGamma, *, need_variance: bool) -> tuple[int, ...]:
    """Validate ``library`` and return its broadcast shape ``[n_tasks, *pair_shape]``."""
    library.validate()
    shape = np.broadcast_shapes(*(np.shape(x) for x in library))
    if len(shape) == 0 or shape[0] == 0:
        raise ValueError(f"library must have a leading task axis of length >= 1; got shape {shape}")
    alpha = concrete(library.alpha)
    if need_variance and alpha is not None:
        bad = np.broadcast_to(alpha, shape) <= 1
        if bad.any():
            task, *pair = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                "library alpha must be > 1, where E[S^2] = beta/(alpha - 1) is defined; "
                f"task {task}, pair {tuple(pair)} has alpha={float(np.broadcast_to(alpha, shape)[task, *pair])}"
            )
    return shape


def _check_pairs(pair_shape: tuple[int, ...], **arrays) -> None:
    """Raise unless every array broadcasts to exactly the library's ``pair_shape``."""
    shapes = {name: np.shape(a) for name, a in arrays.items()}
    try:
        joint = np.broadcast_shapes(pair_shape, *shapes.values())
    except ValueError:
        joint = None
    if joint != tuple(pair_shape):
        listed = ", ".join(f"{name}{shape}" for name, shape in shapes.items())
        raise ValueError(
            f"shape mismatch: the library's pair shape is {tuple(pair_shape)} "
            f"(its shape less the task axis), but got {listed}"
        )


def _check_log_prior(log_prior, num_tasks: int) -> None:
    value = concrete(log_prior)
    if value is None:
        return
    if value.shape != (num_tasks,):
        raise ValueError(
            f"log_prior must have shape ({num_tasks},), one entry per task; got {value.shape}"
        )
    if np.isnan(value).any() or np.isposinf(value).any() or np.isneginf(value).all():
        raise ValueError(
            "log_prior is not normalisable: it needs no NaN or +inf and at least one "
            f"finite entry; got {value!r}"
        )


def _check_statistic(statistic, target_prior, *, needs_prior=False) -> None:
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {STATISTICS}; got {statistic!r}")
    if (needs_prior or statistic == "posterior_mean") and not isinstance(target_prior, NormalGamma):
        what = (
            "statistic='posterior_mean' scores the target's posterior mean"
            if statistic == "posterior_mean"
            else "the novelty test estimates the target's reward variance under its prior"
        )
        raise ValueError(
            f"{what} and needs its prior: pass target_prior=NormalGamma(...) "
            "(e.g. across_library_prior(library))"
        )


def _check_stats(pair_shape, stats: RewardStats) -> None:
    if not isinstance(stats, RewardStats):
        raise TypeError(
            f"stats must be the target's RewardStats (count, mean, m2); got {type(stats).__name__}"
        )
    stats.validate()
    _check_pairs(pair_shape, **{f"stats.{k}": v for k, v in stats._asdict().items()})


def _scored(stats: RewardStats, statistic: str, target_prior) -> jnp.ndarray:
    r"""The number BTLT scores per pair: :math:`\bar r_k`, or :math:`\theta_k` under ``target_prior``."""
    if statistic == "sample_mean":
        return stats.mean
    return posterior(target_prior, stats).theta


# --------------------------------------------------------------------------- per-pair terms


class LibraryTables(NamedTuple):
    r"""Per task and pair quantities of a library, precomputed once.

    Reciprocals are stored because the localizer multiplies by them at every
    step, and a multiply is several times cheaper than a divide.

    Parameters
    ----------
    theta, tau, alpha, beta : array
        The posterior :math:`(\theta_i, \tau_i, \alpha_i, \beta_i)`; :math:`\theta_i = E[M_i]`.
    inv_two_beta : array
        :math:`1 / (2\beta_i)`.
    log_norm_btlt : array
        :math:`\log\Gamma(\alpha_i + \tfrac12) - \log\Gamma(\alpha_i) - \tfrac12\log(2\pi\beta_i)`,
        the part of the BTLT log density that does not depend on the target.
    var_reward : array
        :math:`v_i = E[S_i^2] = \beta_i / (\alpha_i - 1)`, Trivial Bayes' reward variance.
    inv_two_var : array
        :math:`1 / (2 v_i)`.
    log_norm_trivial : array
        :math:`\log(2\pi v_i)`.
    var_mean : array
        :math:`\mathrm{Var}[M_i] = \beta_i / (\tau_i(\alpha_i - 1))`, for the novelty test.
    """

    theta: jnp.ndarray
    tau: jnp.ndarray
    alpha: jnp.ndarray
    beta: jnp.ndarray
    inv_two_beta: jnp.ndarray
    log_norm_btlt: jnp.ndarray
    var_reward: jnp.ndarray
    inv_two_var: jnp.ndarray
    log_norm_trivial: jnp.ndarray
    var_mean: jnp.ndarray


def _tables(library: NormalGamma) -> LibraryTables:
    theta, tau, alpha, beta = jnp.broadcast_arrays(*library)
    var_reward = expected_variance(library)
    return LibraryTables(
        theta=theta,
        tau=tau,
        alpha=alpha,
        beta=beta,
        inv_two_beta=1 / (2 * beta),
        log_norm_btlt=log_gamma_half_ratio(alpha) - 0.5 * jnp.log(2 * jnp.pi * beta),
        var_reward=var_reward,
        inv_two_var=1 / (2 * var_reward),
        log_norm_trivial=jnp.log(2 * jnp.pi * var_reward),
        var_mean=mean_variance(library),
    )


def _library_of(tables: LibraryTables) -> NormalGamma:
    return NormalGamma(tables.theta, tables.tau, tables.alpha, tables.beta)


def _btlt_term(tables: LibraryTables, scored, count, min_samples):
    r""":math:`\log t_{2\alpha_i}(x; \theta_i, \sqrt{\beta_i/(\alpha_i n_k)})` of the scored ``x``, 0 below ``min_samples``.

    With :math:`\nu = 2\alpha` and :math:`s^2 = \beta/(\alpha n)` the Student-t
    kernel :math:`(z/s)^2/\nu` is :math:`n(x - \theta_i)^2/(2\beta)`, so the
    log-gamma terms are target-free and precomputed in ``log_norm_btlt``.
    """
    used = count >= min_samples
    n = jnp.where(used, count, 1)
    term = (
        tables.log_norm_btlt
        + 0.5 * jnp.log(n)
        - (tables.alpha + 0.5) * jnp.log1p(n * (scored - tables.theta) ** 2 * tables.inv_two_beta)
    )
    return jnp.where(used, term, 0.0)


def _trivial_term(tables: LibraryTables, stats: RewardStats, min_samples):
    r""":math:`\sum_j \log\mathcal N(r_j; \theta_i, v_i)` of one pair from its statistics, 0 below ``min_samples``."""
    count, mean, m2 = stats
    term = (
        -0.5 * count * tables.log_norm_trivial
        - (m2 + count * (mean - tables.theta) ** 2) * tables.inv_two_var
    )
    return jnp.where(count >= min_samples, term, 0.0)


def _generative_term(tables: LibraryTables, stats: RewardStats):
    r"""The normal-gamma log marginal likelihood of one key's rewards under task :math:`i` (0 when unvisited)."""
    return log_marginal_likelihood(_library_of(tables), stats)


def _generative_increment(tables: LibraryTables, stats: RewardStats, reward):
    r"""The log predictive of one more reward given the key's earlier ones: the anytime step of :func:`_generative_term`."""
    return log_predictive_density(posterior(_library_of(tables), stats), reward)


def _sq_dist_term(tables: LibraryTables, target_mean, count, min_samples):
    return jnp.where(count >= min_samples, (target_mean - tables.theta) ** 2, 0.0)


class _Contrast(NamedTuple):
    r"""What the novelty test compares at each pair: ``diff`` against its null ``variance``.

    ``nu`` and ``scale2`` define the Student-t null law of ``diff`` that the
    corrected tests take their :math:`p` from.
    """

    diff: jnp.ndarray
    variance: jnp.ndarray
    nu: jnp.ndarray
    scale2: jnp.ndarray


def _contrast(tables: LibraryTables, stats: RewardStats, target: NormalGamma, statistic: str) -> _Contrast:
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
        return _Contrast(
            diff=stats.mean - tables.theta,
            variance=expected_variance(target) * inv_n + tables.var_mean,
            nu=2 * target.alpha,
            scale2=target.beta / target.alpha * inv_n + tables.var_mean,
        )
    return _Contrast(
        diff=target.theta - tables.theta,
        variance=mean_variance(target) + tables.var_mean,
        nu=2 * target.alpha,
        scale2=target.beta / (target.alpha * target.tau) + tables.var_mean,
    )


def _z_score(contrast: _Contrast):
    return contrast.diff / jnp.sqrt(contrast.variance)


def _critical_value(confidence, num_comparisons=1):
    r""":math:`\Phi^{-1}(1 - (1 - c)/(2m))`: the paper's :math:`\Phi^{-1}((1+c)/2)` at :math:`m = 1`, Bonferroni's beyond.

    Written through the lower tail, :math:`-\Phi^{-1}((1-c)/(2m))`, because
    :math:`1 - (1-c)/(2m)` rounds away the level when :math:`m` is large.
    """
    level = 1 - jnp.asarray(confidence, dtype=jnp.result_type(float))
    return -norm.ppf(level / (2 * jnp.maximum(num_comparisons, 1)))


def _novel_term(prior: NormalGamma, scored, count, min_samples):
    r"""The prior predictive :math:`\log t_{2\alpha_0}(x;\ \theta_0,\ \sqrt{\beta_0/\alpha_0\,(1/\tau_0 + 1/n_k)})`, 0 below ``min_samples``.

    With :math:`\nu s^2 = 2\beta_0(1/\tau_0 + 1/n)` the Student-t kernel is
    :math:`\log(1 + (x - \theta_0)^2 / (\nu s^2))`.
    """
    theta0, tau0, alpha0, beta0 = prior
    used = count >= min_samples
    n = jnp.where(used, count, 1)
    nu_scale2 = 2 * beta0 * (1 / tau0 + 1 / n)
    term = (
        log_gamma_half_ratio(alpha0)
        - 0.5 * jnp.log(jnp.pi * nu_scale2)
        - (alpha0 + 0.5) * jnp.log1p((scored - theta0) ** 2 / nu_scale2)
    )
    return jnp.where(used, term, 0.0)


def _exceeds(contrast: _Contrast, critical_value):
    r""":math:`|z| > c^*`, compared as :math:`d^2 > c^{*2} v`.

    The squared form needs no square root or division, which matters in the
    localizer's per-step work; it is also false, not NaN, where a variance is
    infinite.
    """
    return contrast.diff**2 > critical_value**2 * contrast.variance


def _t_p_value(contrast: _Contrast):
    r"""Two-sided Student-t :math:`p` of the difference, for the corrected tests.

    :math:`P(|T_\nu| > x) = I_{\nu/(\nu + x^2)}(\nu/2, 1/2)` with
    :math:`x^2 = d^2/s^2` (:func:`_contrast` gives :math:`\nu` and :math:`s^2`).
    A multiplicity correction needs valid :math:`p` far in the tail, where
    :math:`\Phi` under-states a Student-t's: at the level :math:`0.05/40` the
    normal tail is too small by 1.6 times at 60 samples and 4.5 times at 7.
    """
    x2 = contrast.diff**2 / contrast.scale2
    return betainc(contrast.nu / 2, 0.5, contrast.nu / (contrast.nu + x2))


def _pair_axes(shape) -> tuple[int, ...]:
    return tuple(range(1, len(shape)))


# --------------------------------------------------------------------------- batch functions


def btlt_log_likelihood(
    library: NormalGamma, stats: RewardStats, min_samples=1, *, statistic="sample_mean", target_prior=None
):
    r"""BTLT log-likelihood of the target's per-pair sample means under each library task.

    .. math::

        \log P(\bar r_k \mid T_i) = \sum_{s,a:\ n_k \ge m}
        \log t_{2\alpha_i}\!\left(\bar r_k;\ \theta_i,\ \sqrt{\beta_i / (\alpha_i n_k)}\right),

    the Student-t law of the mean of :math:`n_k` rewards given task :math:`i`
    with its unknown precision integrated out; its variance is
    :math:`E[S_i^2]/n_k` (Carroll & Seppi, section 4). With
    ``statistic="posterior_mean"`` the same law scores the target's posterior
    mean :math:`\theta_k` under ``target_prior`` instead (the paper read
    literally; module docstring).

    Parameters
    ----------
    library : NormalGamma
        Library posteriors, ``[n_tasks, *pair_shape]``, every :math:`\alpha_i > 1`.
    stats : RewardStats
        The target's statistics, broadcasting to ``pair_shape``; ``count`` and
        ``mean`` are used.
    min_samples : int
        :math:`m \ge 1`: pairs with fewer samples are ignored.
    statistic : {"sample_mean", "posterior_mean"}
        What is scored.
    target_prior : NormalGamma, optional
        The target's prior, required by ``statistic="posterior_mean"``.

    Returns
    -------
    array
        ``[n_tasks]`` log-likelihoods.

    Raises
    ------
    ValueError
        On a shape mismatch, invalid statistics, ``min_samples`` not an
        integer >= 1, an unknown ``statistic`` (or ``"posterior_mean"`` without
        ``target_prior``), or a library :math:`\alpha \le 1` (the pair is named).
    """
    shape = _check_library(library, need_variance=True)
    _check_stats(shape[1:], stats)
    _check_min_samples("min_samples", min_samples)
    _check_statistic(statistic, target_prior)
    scored = _scored(stats, statistic, target_prior)
    term = _btlt_term(_tables(library), scored, stats.count, min_samples)
    return jnp.sum(term, axis=_pair_axes(shape))


def trivial_bayes_log_likelihood(library: NormalGamma, stats: RewardStats, min_samples=1):
    r"""Trivial Bayes: every observed reward scored as normal under each library task.

    .. math::

        \log P(r \mid T_i) = \sum_j \log\mathcal N(r_j;\ \theta_i,\ v_i), \qquad
        v_i = E[S_i^2] = \frac{\beta_i}{\alpha_i - 1},

    computed per pair from the sufficient statistics as
    :math:`-\tfrac n2\log(2\pi v_i) - \frac{m_2 + n(\bar r - \theta_i)^2}{2 v_i}`.
    Wrong when rewards are not normal (slip), which is the paper's point.

    Parameters
    ----------
    library : NormalGamma
        Library posteriors, ``[n_tasks, *pair_shape]``, every :math:`\alpha_i > 1`.
    stats : RewardStats
        The target's reward statistics, broadcasting to ``pair_shape``.
    min_samples : int
        Pairs with fewer rewards are ignored (default 1).

    Returns
    -------
    array
        ``[n_tasks]`` log-likelihoods.

    Raises
    ------
    ValueError
        As :func:`btlt_log_likelihood`, or for invalid statistics.
    """
    shape = _check_library(library, need_variance=True)
    _check_stats(shape[1:], stats)
    _check_min_samples("min_samples", min_samples)
    term = _trivial_term(_tables(library), stats, min_samples)
    return jnp.sum(term, axis=_pair_axes(shape))


def generative_log_likelihood(library: NormalGamma, stats: RewardStats):
    r"""Exact log-likelihood of the target's rewards under each task of the generative task-identity model.

    The model (SPEC section 6): :math:`T \sim \mathrm{Categorical}(\pi)`; for
    every key, :math:`(M, \lambda) \sim \mathrm{NG}(\theta_T, \tau_T, \alpha_T,
    \beta_T)`, task :math:`T`'s library posterior; every reward
    :math:`r \sim \mathcal N(M, 1/\lambda)`. Integrating :math:`(M, \lambda)`
    out key by key gives the normal-gamma marginal likelihood
    (:func:`~btlt_ppl.normal_gamma.log_marginal_likelihood`),

    .. math::

        \log P(r \mid T_i) = \sum_{s,a} \Bigl[\log\Gamma(\alpha_i') - \log\Gamma(\alpha_i)
        + \alpha_i\log\beta_i - \alpha_i'\log\beta_i'
        + \tfrac12\log\frac{\tau_i}{\tau_i'} - \frac{n_k}{2}\log 2\pi\Bigr],

    with :math:`(\theta_i', \tau_i', \alpha_i', \beta_i')` task :math:`i`'s
    posterior updated by the target's statistics :math:`(n_k, \bar r_k,
    m_{2,k})`; unvisited keys add 0. :func:`task_posterior` of it is the exact
    posterior of :math:`T`. When the library is known exactly
    (:math:`\tau_i, \alpha_i \to \infty` at fixed :math:`\beta_i/\alpha_i`) it
    tends to :func:`trivial_bayes_log_likelihood`. With transition keys
    (:mod:`btlt_ppl.keys`) the grid world's rewards follow this model, so it
    is the exact posterior of the world given the library.

    Parameters
    ----------
    library : NormalGamma
        Library posteriors, ``[n_tasks, *pair_shape]``.
    stats : RewardStats
        The target's statistics, broadcasting to ``pair_shape``.

    Returns
    -------
    array
        ``[n_tasks]`` log-likelihoods.

    Raises
    ------
    ValueError
        On invalid parameters or statistics, or a shape mismatch.
    """
    shape = _check_library(library, need_variance=False)
    _check_stats(shape[1:], stats)
    term = _generative_term(_tables(library), stats)
    return jnp.sum(term, axis=_pair_axes(shape))


def mse_distance(library: NormalGamma, target: NormalGamma, count, min_samples=1):
    r"""Mean-squared-error distance of the target to each library task (the paper's baseline [5]).

    .. math::

        d_i = \sum_{s,a:\ n_k \ge m} (E[M_k] - E[M_i])^2 ;

    the answer is :math:`\arg\min_i d_i`. It is no probability and cannot say
    "not in the library".

    Parameters
    ----------
    library : NormalGamma
        Library posteriors, ``[n_tasks, *pair_shape]``.
    target : NormalGamma
        The target's posterior under its prior; only ``theta`` (:math:`E[M_k]`) is used.
    count : array
        :math:`n_k` per pair.
    min_samples : int
        :math:`m \ge 1`.

    Returns
    -------
    array
        ``[n_tasks]`` distances.

    Raises
    ------
    ValueError
        On a shape mismatch or ``min_samples`` not an integer >= 1.
    """
    shape = _check_library(library, need_variance=False)
    _check_pairs(shape[1:], **{"target.theta": target.theta, "count": count})
    _check_min_samples("min_samples", min_samples)
    theta = jnp.broadcast_to(library.theta, shape)
    term = jnp.where(count >= min_samples, (target.theta - theta) ** 2, 0.0)
    return jnp.sum(term, axis=_pair_axes(shape))


def novel_log_likelihood(
    novel_prior: NormalGamma, stats: RewardStats, min_samples=1, *, statistic="sample_mean", target_prior=None
):
    r"""Log-likelihood of the target's per-pair sample means under the novel task :math:`T_{n+1}`.

    A task outside the library has unknown per-pair means drawn from the
    across-library empirical prior :math:`(\theta_0, \tau_0, \alpha_0,
    \beta_0)` (:func:`novel_task_prior`). Integrating them out gives the prior
    predictive of the mean of :math:`n_k` rewards (SPEC section 2), a
    Student-t per visited pair:

    .. math::

        \log P(\bar r_k \mid T_{n+1}) = \sum_{s,a:\ n_k \ge m}
        \log t_{2\alpha_0}\!\left(\bar r_k;\ \theta_0,\
        \sqrt{\frac{\beta_0}{\alpha_0}\left(\frac1{\tau_0} + \frac1{n_k}\right)}\right).

    It scores the same datum as :func:`btlt_log_likelihood` (``statistic``
    as there), so the :math:`n + 1` hypotheses compete on one number per pair.

    Why it avoids the paper's self-match failure: the paper's naive extra
    task takes the target's own estimates :math:`E[M_k]` as its means, so it
    fits the data perfectly and wins whenever a pair has few samples. Here
    the means of :math:`T_{n+1}` are not fitted but integrated over the prior:
    the predictive is wider than a library task's law by the prior spread
    :math:`\beta_0/(\alpha_0\tau_0)` of the means, and its density at the
    data is lower by that width (an Occam factor).

    Parameters
    ----------
    novel_prior : NormalGamma
        The law of a new task's per-pair reward model (:func:`novel_task_prior`).
    stats : RewardStats
        The target's statistics, broadcasting to ``novel_prior``'s shape.
    min_samples : int
        :math:`m \ge 1`: pairs with fewer samples are ignored.
    statistic, target_prior
        As for :func:`btlt_log_likelihood`.

    Returns
    -------
    array
        The scalar log-likelihood.

    Raises
    ------
    ValueError
        On invalid prior parameters or statistics, a shape mismatch,
        ``min_samples`` not an integer >= 1, or a bad ``statistic``.
    """
    novel_prior.validate()
    shape = np.broadcast_shapes(*(np.shape(x) for x in novel_prior))
    _check_stats(shape, stats)
    _check_min_samples("min_samples", min_samples)
    _check_statistic(statistic, target_prior)
    scored = _scored(stats, statistic, target_prior)
    return jnp.sum(_novel_term(novel_prior, scored, stats.count, min_samples))


def novel_task_prior(library: NormalGamma, tau="moment") -> NormalGamma:
    r"""The law of a new task's per-pair reward model: across-library, with a moment-matched shape.

    :func:`~btlt_ppl.priors.across_library_prior` with :math:`\tau_0` as given
    and, per pair, the shape :math:`\alpha_0` matched to how much the
    library's reward variances :math:`v_i = E[S_i^2]` differ: an inverse-gamma
    variance with mean :math:`\bar v` and variance :math:`\mathrm{Var}_i(v_i)`
    has

    .. math::

        \alpha_0 = 2 + \bar v^2 / \mathrm{Var}_i(v_i),

    clipped to :math:`[2, \min_i \alpha_i]` (a new task's variance is never
    better known than a learned task's). Why not the target prior's
    :math:`\alpha_0 = 2`: the Student-t of 4 degrees of freedom with the same
    variance is *peakier* than a learned task's near-normal law, so on pairs
    where every task agrees (turns, walls) the novel task would gain about 0.3
    nats per visited pair and always win. With the variance as well known as
    the library knows it, such pairs carry no evidence either way.

    Parameters
    ----------
    library : NormalGamma
        ``[n_tasks, *pair_shape]`` posteriors, every :math:`\alpha_i > 1`.
    tau : "moment" or float
        :math:`\tau_0` of :func:`~btlt_ppl.priors.across_library_prior`.
    """
    _check_library(library, need_variance=True)
    variance = expected_variance(library)
    mean = jnp.mean(variance, axis=0)
    spread = jnp.var(variance, axis=0)
    ceiling = jnp.min(jnp.broadcast_to(library.alpha, variance.shape), axis=0)
    ratio = mean**2 / jnp.maximum(spread, jnp.finfo(mean.dtype).tiny)
    alpha0 = jnp.clip(2 + ratio, 2.0, jnp.maximum(ceiling, 2.0))
    return across_library_prior(library, tau=tau, alpha=alpha0)


def log_task_posterior(log_likelihood, log_prior=None):
    r"""Log posterior over tasks, normalised by log-sum-exp.

    .. math::

        \log P(T_i \mid \mathrm{data}) = \ell_i + \log P(T_i)
        - \operatorname{logsumexp}_j(\ell_j + \log P(T_j)).

    Subtracting the maximum before log-sum-exp keeps it finite for any
    log-likelihoods with a finite entry (e.g. :math:`-10^{300}` against 0), so
    the probabilities sum to 1 and are never NaN.

    Parameters
    ----------
    log_likelihood : array
        ``[..., n_tasks]``; normalised over the last axis. No NaN or +inf,
        and some finite entry along the task axis.
    log_prior : array, optional
        ``[n_tasks]`` log prior (need not be normalised); uniform by default.

    Raises
    ------
    ValueError
        When ``log_likelihood`` holds NaN or +inf or is -inf for every task,
        or ``log_prior`` has the
        wrong length or is not normalisable (NaN, +inf, or all -inf).
    """
    value = concrete(log_likelihood)
    if value is not None:
        if value.ndim == 0 or value.shape[-1] == 0:
            raise ValueError(
                f"log_likelihood must have a non-empty task axis (last); got shape {value.shape}"
            )
        if (
            np.isnan(value).any()
            or np.isposinf(value).any()
            or np.isneginf(value).all(axis=-1).any()
        ):
            raise ValueError(
                "log_likelihood must hold no NaN or +inf and a finite entry for some task"
            )
    log_joint = jnp.asarray(log_likelihood)
    if log_prior is not None:
        _check_log_prior(log_prior, log_joint.shape[-1])
        log_joint = log_joint + log_prior
    # Shifting by the maximum first keeps log(number of near-ties) from being
    # rounded away when the log-likelihoods are huge (-1e300 + log 2 == -1e300).
    shifted = log_joint - jax.lax.stop_gradient(jnp.max(log_joint, axis=-1, keepdims=True))
    return shifted - logsumexp(shifted, axis=-1, keepdims=True)


def task_posterior(log_likelihood, log_prior=None):
    r"""Posterior task probabilities :math:`P(T_i \mid \mathrm{data}) \propto P(T_i)\,e^{\ell_i}`.

    ``exp`` of :func:`log_task_posterior`; see there for the arguments.
    """
    return jnp.exp(log_task_posterior(log_likelihood, log_prior))


def _with_novel_prior(log_prior, num_tasks: int, prior_novel, dtype):
    r"""``[n + 1]`` log prior: :math:`(1-\rho) P(T_i)` for the library, :math:`\rho` for :math:`T_{n+1}`."""
    rho = jnp.asarray(1 / (num_tasks + 1) if prior_novel is None else prior_novel, dtype)
    library = jnp.zeros(num_tasks, dtype) if log_prior is None else jnp.asarray(log_prior, dtype)
    library = log_task_posterior(library)
    return jnp.concatenate([library + jnp.log1p(-rho), jnp.log(rho)[None]])


def novelty_posterior(
    library: NormalGamma,
    novel_prior: NormalGamma,
    stats: RewardStats,
    log_prior=None,
    prior_novel=None,
    min_samples=1,
    *,
    statistic="sample_mean",
    target_prior=None,
):
    r"""Posterior over the library tasks and the novel task :math:`T_{n+1}` (the last entry).

    .. math::

        P(T_i \mid \mathrm{data}) \propto P(T_i)\, P(\bar r_k \mid T_i), \qquad
        i = 1..n+1,

    with the BTLT likelihood (:func:`btlt_log_likelihood`) for the library
    tasks and the prior predictive (:func:`novel_log_likelihood`) for
    :math:`T_{n+1}`; the prior is :math:`(1 - \rho) P(T_i)` for the library
    and :math:`\rho` for novelty.

    Parameters
    ----------
    library, stats, min_samples, statistic, target_prior
        As for :func:`btlt_log_likelihood`.
    novel_prior : NormalGamma
        The law of a new task's reward model (:func:`novel_task_prior`).
    log_prior : array, optional
        ``[n_tasks]`` log prior over the library tasks; uniform by default.
    prior_novel : float, optional
        :math:`\rho \in (0, 1)`; default :math:`1/(n + 1)`, uniform over the
        :math:`n + 1` hypotheses when ``log_prior`` is uniform.

    Returns
    -------
    array
        ``[n_tasks + 1]`` probabilities, summing to 1.

    Raises
    ------
    ValueError
        As :func:`btlt_log_likelihood` and :func:`novel_log_likelihood`, or
        ``prior_novel`` outside (0, 1).
    """
    options = {"statistic": statistic, "target_prior": target_prior}
    log_lik = btlt_log_likelihood(library, stats, min_samples, **options)
    log_lik_novel = novel_log_likelihood(novel_prior, stats, min_samples, **options)
    _check_prior_novel(prior_novel)
    if log_prior is not None:
        _check_log_prior(log_prior, log_lik.shape[0])
    prior = _with_novel_prior(log_prior, log_lik.shape[0], prior_novel, log_lik.dtype)
    return task_posterior(jnp.append(log_lik, log_lik_novel), prior)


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


def _novelty(contrast: _Contrast, count, confidence, min_samples, correction):
    """The novelty test of one task's ``contrast``, without argument checks (jittable)."""
    tested = count >= min_samples
    num_tested = jnp.sum(tested)
    z = jnp.where(tested, _z_score(contrast), 0.0)
    critical_value = _critical_value(confidence, 1 if correction == "none" else num_tested)
    level = 1 - jnp.asarray(confidence, dtype=z.dtype)
    if correction == "none":
        p_value = jnp.where(tested, 2 * norm.cdf(-jnp.abs(z)), 1.0)
        rejected = tested & _exceeds(contrast, critical_value)
    else:
        p_value = jnp.where(tested, _t_p_value(contrast), 1.0)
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
      :math:`2\alpha_k` degrees of freedom (``_contrast``); the family-wise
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
    shape = _check_library(as_library, need_variance=True)
    _check_stats(shape[1:], stats)
    check_in_open_interval("confidence", confidence, 0.0, 1.0)
    _check_min_samples("min_samples", min_samples)
    _check_correction(correction)
    _check_statistic(statistic, target_prior, needs_prior=True)
    target_prior.validate()
    _check_pairs(shape[1:], **{f"target_prior.{k}": v for k, v in target_prior._asdict().items()})
    pair_shape = shape[1:]
    tables = LibraryTables(*(jnp.broadcast_to(x, pair_shape) for x in _tables(library_task)))
    stats = RewardStats(*(jnp.broadcast_to(jnp.asarray(x), pair_shape) for x in stats))
    target = posterior(target_prior, stats)
    contrast = _contrast(tables, stats, target, statistic)
    return _novelty(contrast, stats.count, confidence, min_samples, correction)


# --------------------------------------------------------------------------- anytime localizer


class LocalizerState(NamedTuple):
    r"""Running sums of the anytime localizer (BlackJAX-style state).

    Parameters
    ----------
    stats : RewardStats
        The target's statistics per flat pair, ``[P]``.
    log_lik_btlt : array
        ``[n_tasks]`` :func:`btlt_log_likelihood`.
    log_lik_trivial : array
        ``[n_tasks]`` :func:`trivial_bayes_log_likelihood`.
    log_lik_generative : array
        ``[n_tasks]`` :func:`generative_log_likelihood`, accumulated as the sum
        of one-step predictives (the chain rule of the same number).
    sq_dist_mse : array
        ``[n_tasks]`` :func:`mse_distance`.
    num_exceed : int array
        ``[n_tasks]``: for task :math:`i`, the number of tested pairs rejected
        against task :math:`i`, so the target is novel against :math:`g` iff
        ``num_exceed[g] > 0``. Integer, hence exact under any update order.
    log_lik_novel : array
        Scalar :func:`novel_log_likelihood` of the novel task :math:`T_{n+1}`.
    num_steps : int array
        Rewards seen so far.
    """

    stats: RewardStats
    log_lik_btlt: jnp.ndarray
    log_lik_trivial: jnp.ndarray
    log_lik_generative: jnp.ndarray
    sq_dist_mse: jnp.ndarray
    num_exceed: jnp.ndarray
    log_lik_novel: jnp.ndarray
    num_steps: jnp.ndarray


class _PairTerms(NamedTuple):
    btlt: jnp.ndarray
    trivial: jnp.ndarray
    sq_dist: jnp.ndarray
    exceed: jnp.ndarray
    novel: jnp.ndarray


_STATIC_FIELDS = ("statistic", "correction")


@dataclasses.dataclass(frozen=True)
class Localizer:
    r"""The anytime BTLT localizer: ``O(n_tasks)`` per reward (SPEC section 3).

    One reward changes the statistics of one pair, so each running sum in
    :class:`LocalizerState` is updated by removing that pair's old term and
    adding its new one, at the cost of one gather of ``n_tasks`` numbers; a
    full recompute costs :math:`O(n_{\mathrm{tasks}} P)`. The generative
    model's log-likelihood grows by the log predictive of the new reward, the
    chain rule of its closed form.

    Removing and re-adding terms accumulates rounding error of order
    :math:`\epsilon \cdot` (number of updates) :math:`\cdot` (the size of a
    term). In float64 this stays orders of magnitude below 1e-9 relative to the
    sums over thousands of steps (tested); in float32 long runs should call
    :meth:`recompute` now and then.

    Multiplicity corrections (``correction`` of :meth:`build`): the running
    count needs one fixed level, so ``"bonferroni"`` and ``"holm"`` count
    pairs with Student-t :math:`p_t \le (1-c)/m` (:func:`novelty_test`) at a
    fixed :math:`m` = ``num_comparisons`` (default :math:`P`, an upper bound
    on the number of tested pairs, so the family-wise error over pairs stays at
    most :math:`1 - c` at every step but is conservative early on). Holm's
    global decision equals Bonferroni's at the same :math:`m`; the exact test
    with :math:`m` = the pairs tested so far, and Holm's per-pair rejections,
    are the ``O(P)`` recompute-on-demand :meth:`novelty`.

    The Bayesian novelty hypothesis :math:`T_{n+1}` (:func:`novel_log_likelihood`)
    is a running sum like the others, ``O(1)`` per reward, with
    :func:`novel_task_prior` as the law of a new task; :meth:`novelty_posterior`
    gives the ``[n_tasks + 1]`` posterior.

    The localizer is a pytree: build it with :meth:`build`, close over it or
    pass it through ``jit``; ``init``, ``update`` and ``posterior`` are pure
    and ``update`` may be used inside ``lax.scan`` and ``vmap``. Its numbers
    are leaves (so settings can be vmapped with :meth:`replace`); the static
    choices ``statistic`` and ``correction`` are part of its tree structure.

    Parameters
    ----------
    tables : LibraryTables
        The library's quantities, **pair-major** ``[P, n_tasks]`` so that an
        update gathers one contiguous row.
    target_prior : NormalGamma
        The target's prior per flat pair, ``[P]``.
    log_prior : array
        Normalised ``[n_tasks]`` log prior over tasks.
    min_samples : int array
        Likelihood threshold (default 1).
    critical_value : array
        :math:`\Phi^{-1}((1+c)/2)` of the uncorrected novelty test.
    novelty_min_samples : int array
        Novelty-test threshold (default 7).
    confidence : array
        :math:`c`, for the on-demand :meth:`novelty`.
    log_prior_novel : array
        ``[n_tasks + 1]`` log prior of the library tasks and :math:`T_{n+1}` (last).
    novel_prior : NormalGamma
        The law of a new task per flat pair, ``[P]``.
    pair_level : array
        :math:`(1 - c)/m`, the per-pair level of the Student-t :math:`p_t`
        of a corrected test (unused when ``correction="none"``).
    statistic : {"sample_mean", "posterior_mean"}
        What BTLT, :math:`T_{n+1}` and the novelty test score (static).
    correction : {"none", "bonferroni", "holm"}
        The running novelty test (static).
    """

    tables: LibraryTables
    target_prior: NormalGamma
    log_prior: jnp.ndarray
    min_samples: jnp.ndarray
    critical_value: jnp.ndarray
    novelty_min_samples: jnp.ndarray
    confidence: jnp.ndarray
    log_prior_novel: jnp.ndarray
    novel_prior: NormalGamma
    pair_level: jnp.ndarray
    statistic: str = "sample_mean"
    correction: str = "none"

    @classmethod
    def build(
        cls,
        library: NormalGamma,
        target_prior: NormalGamma,
        log_prior=None,
        min_samples=1,
        confidence=0.95,
        novelty_min_samples=7,
        correction="none",
        num_comparisons=None,
        prior_novel=None,
        novel_prior=None,
        statistic="sample_mean",
    ) -> Localizer:
        r"""Check the arguments and precompute the library tables.

        Parameters
        ----------
        library : NormalGamma
            ``[n_tasks, *pair_shape]`` posteriors, every :math:`\alpha_i > 1`.
            Pairs are flattened in ``np.ravel_multi_index`` order: for a
            ``[n, S, A]`` library, pair ``s * A + a``.
        target_prior : NormalGamma
            The target's prior, broadcasting to ``pair_shape`` (e.g.
            :func:`~btlt_ppl.across_library_prior` or a scalar
            :func:`~btlt_ppl.subjective_prior`): it gives :math:`E[M_k]` for
            MSE, and is what ``statistic="posterior_mean"`` scores under.
        log_prior : array, optional
            ``[n_tasks]`` log prior (e.g. :func:`~btlt_ppl.task_frequency_log_prior`);
            uniform by default.
        min_samples : int
            Pairs with fewer samples are left out of the likelihoods.
        confidence : float
            The novelty test's :math:`c \in (0, 1)`.
        novelty_min_samples : int
            Pairs with fewer samples are not tested for novelty.
        correction : {"none", "bonferroni", "holm"}
            Multiplicity correction of the running novelty count (class docstring).
        num_comparisons : int, optional
            The fixed :math:`m` of a correction; default :math:`P`, the number of pairs.
        prior_novel : float, optional
            :math:`\rho = P(T_{n+1}) \in (0, 1)`; default :math:`1/(n_{\mathrm{tasks}} + 1)`.
        novel_prior : NormalGamma, optional
            The law of a new task, broadcasting to ``pair_shape``; default
            :func:`novel_task_prior` of ``library``.
        statistic : {"sample_mean", "posterior_mean"}
            What is scored (module docstring); the sample mean by default.

        Raises
        ------
        ValueError
            On a shape mismatch, a library :math:`\alpha \le 1` (named), a bad
            ``log_prior``, ``confidence`` or ``prior_novel`` outside (0, 1), an
            unknown ``correction`` or ``statistic``, or a threshold or
            ``num_comparisons`` that is not an integer >= 1.
        """
        shape = _check_library(library, need_variance=True)
        target_prior.validate()
        _check_pairs(
            shape[1:], **{f"target_prior.{k}": v for k, v in target_prior._asdict().items()}
        )
        check_in_open_interval("confidence", confidence, 0.0, 1.0)
        _check_min_samples("min_samples", min_samples)
        _check_min_samples("novelty_min_samples", novelty_min_samples)
        _check_correction(correction)
        _check_statistic(statistic, target_prior)
        _check_prior_novel(prior_novel)
        num_tasks, num_pairs = shape[0], math.prod(shape[1:])
        if num_comparisons is None:
            num_comparisons = num_pairs
        _check_min_samples("num_comparisons", num_comparisons)
        dtype = jnp.result_type(float, *library)
        if log_prior is None:
            log_prior = jnp.zeros(num_tasks, dtype)
        _check_log_prior(log_prior, num_tasks)
        flat = NormalGamma(
            *(jnp.broadcast_to(x, shape).reshape(num_tasks, num_pairs) for x in library)
        )
        tables = LibraryTables(*(x.T for x in _tables(flat)))
        if novel_prior is None:
            novel_prior = novel_task_prior(library)
        novel_prior.validate()
        _check_pairs(
            shape[1:], **{f"novel_prior.{k}": v for k, v in novel_prior._asdict().items()}
        )

        def flat_pairs(ng):
            return NormalGamma(
                *(jnp.broadcast_to(jnp.asarray(x, dtype), shape[1:]).reshape(num_pairs) for x in ng)
            )

        corrected = correction != "none"
        return cls(
            tables=tables,
            target_prior=flat_pairs(target_prior),
            log_prior=log_task_posterior(jnp.asarray(log_prior, dtype)),
            min_samples=jnp.asarray(min_samples),
            critical_value=_critical_value(confidence, num_comparisons if corrected else 1),
            novelty_min_samples=jnp.asarray(novelty_min_samples),
            confidence=jnp.asarray(confidence, dtype),
            log_prior_novel=_with_novel_prior(log_prior, num_tasks, prior_novel, dtype),
            novel_prior=flat_pairs(novel_prior),
            pair_level=jnp.asarray((1 - confidence) / num_comparisons if corrected else 0.0, dtype),
            statistic=statistic,
            correction=correction,
        )

    def replace(self, **changes) -> Localizer:
        """A copy with some fields replaced (:func:`dataclasses.replace`), e.g. to stack settings for ``vmap``."""
        return dataclasses.replace(self, **changes)

    @property
    def num_pairs(self) -> int:
        """``P``, the number of flat pairs."""
        return self.tables.theta.shape[0]

    @property
    def num_tasks(self) -> int:
        """The number of library tasks."""
        return self.tables.theta.shape[1]

    def _rejected(self, contrast: _Contrast):
        if self.correction == "none":
            return _exceeds(contrast, self.critical_value)
        return _t_p_value(contrast) <= self.pair_level

    def _terms(
        self, tables: LibraryTables, prior: NormalGamma, novel: NormalGamma, stats: RewardStats
    ) -> _PairTerms:
        # Broadcasting rule: ``tables`` is [..., n_tasks], prior and stats [...].
        stats_b = RewardStats(*(x[..., None] for x in stats))
        target = posterior(NormalGamma(*(x[..., None] for x in prior)), stats_b)
        scored = stats_b.mean if self.statistic == "sample_mean" else target.theta
        contrast = _contrast(tables, stats_b, target, self.statistic)
        tested = stats_b.count >= self.novelty_min_samples
        return _PairTerms(
            btlt=_btlt_term(tables, scored, stats_b.count, self.min_samples),
            trivial=_trivial_term(tables, stats_b, self.min_samples),
            sq_dist=_sq_dist_term(tables, target.theta, stats_b.count, self.min_samples),
            exceed=(tested & self._rejected(contrast)).astype(jnp.int32),
            novel=_novel_term(novel, scored[..., 0], stats.count, self.min_samples),
        )

    def init(self) -> LocalizerState:
        """The state before any reward: empty statistics, all sums 0."""
        dtype = self.tables.theta.dtype
        zeros = jnp.zeros(self.num_tasks, dtype)
        return LocalizerState(
            stats=empty_stats(self.num_pairs, dtype),
            log_lik_btlt=zeros,
            log_lik_trivial=zeros,
            log_lik_generative=zeros,
            sq_dist_mse=zeros,
            num_exceed=jnp.zeros(self.num_tasks, jnp.int32),
            log_lik_novel=jnp.zeros((), dtype),
            num_steps=jnp.zeros((), jnp.int32),
        )

    def update(self, state: LocalizerState, pair, reward) -> LocalizerState:
        r"""Add one reward at flat ``pair``: every sum :math:`\leftarrow` sum :math:`-` old term :math:`+` new term.

        ``O(n_tasks)``; pure and jittable.

        Raises
        ------
        ValueError
            When a concrete ``pair`` is not an integer in ``[0, P)``.
        """
        value = concrete(pair)
        if value is not None and (
            value.ndim != 0
            or not np.issubdtype(value.dtype, np.integer)
            or not 0 <= value < self.num_pairs
        ):
            raise ValueError(f"pair must be an integer in [0, {self.num_pairs}); got {pair!r}")
        row = LibraryTables(*(x[pair] for x in self.tables))
        prior = NormalGamma(*(x[pair] for x in self.target_prior))
        novel = NormalGamma(*(x[pair] for x in self.novel_prior))
        old_stats = RewardStats(*(x[pair] for x in state.stats))
        new_stats = add_reward(old_stats, reward)
        old = self._terms(row, prior, novel, old_stats)
        new = self._terms(row, prior, novel, new_stats)
        return LocalizerState(
            stats=RewardStats(*(x.at[pair].set(v) for x, v in zip(state.stats, new_stats))),
            log_lik_btlt=state.log_lik_btlt + (new.btlt - old.btlt),
            log_lik_trivial=state.log_lik_trivial + (new.trivial - old.trivial),
            log_lik_generative=state.log_lik_generative + _generative_increment(row, old_stats, reward),
            sq_dist_mse=state.sq_dist_mse + (new.sq_dist - old.sq_dist),
            num_exceed=state.num_exceed + (new.exceed - old.exceed),
            log_lik_novel=state.log_lik_novel + (new.novel - old.novel),
            num_steps=state.num_steps + 1,
        )

    def recompute(self, state: LocalizerState) -> LocalizerState:
        """Every sum recomputed from ``state.stats`` over all pairs, ``O(n_tasks P)``."""
        terms = self._terms(self.tables, self.target_prior, self.novel_prior, state.stats)
        btlt, trivial, sq_dist, exceed, novel = (jnp.sum(x, axis=0, dtype=x.dtype) for x in terms)
        stats_b = RewardStats(*(x[:, None] for x in state.stats))
        generative = jnp.sum(_generative_term(self.tables, stats_b), axis=0)
        return state._replace(
            log_lik_btlt=btlt,
            log_lik_trivial=trivial,
            log_lik_generative=generative,
            sq_dist_mse=sq_dist,
            num_exceed=exceed,
            log_lik_novel=novel,
        )

    def _log_likelihood(self, state: LocalizerState, method: str):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}; got {method!r}")
        return {
            "btlt": state.log_lik_btlt,
            "trivial_bayes": state.log_lik_trivial,
            "generative": state.log_lik_generative,
        }[method]

    def posterior(self, state: LocalizerState, method: str = "btlt"):
        r""":math:`P(T_i \mid \mathrm{data})` by ``"btlt"``, ``"trivial_bayes"`` or ``"generative"``, ``[n_tasks]``."""
        return task_posterior(self._log_likelihood(state, method), self.log_prior)

    def best_task(self, state: LocalizerState, method: str = "btlt"):
        r""":math:`g = \arg\max_i P(T_i)` by a method of :data:`METHODS`, or ``"mse"``'s :math:`\arg\min_i d_i`."""
        if method == "mse":
            return jnp.argmin(state.sq_dist_mse)
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS + ('mse',)}; got {method!r}")
        return jnp.argmax(self._log_likelihood(state, method) + self.log_prior)

    def is_novel(self, state: LocalizerState):
        """The running novelty test against BTLT's most probable task: ``num_exceed[g] > 0``."""
        return state.num_exceed[self.best_task(state)] > 0

    def novelty(self, state: LocalizerState, correction: str = "holm") -> NoveltyResult:
        r"""The exact novelty test against :math:`g` from ``state.stats``, ``O(P)`` (recompute on demand).

        :func:`novelty_test` with :math:`m` = the pairs tested so far (flat
        ``[P]`` fields), where the running :meth:`is_novel` uses the build's
        fixed critical value. With ``correction="none"`` the two agree.

        Raises
        ------
        ValueError
            On an unknown ``correction``.
        """
        _check_correction(correction)
        g = self.best_task(state)
        tables = LibraryTables(*(x[:, g] for x in self.tables))
        target = posterior(self.target_prior, state.stats)
        contrast = _contrast(tables, state.stats, target, self.statistic)
        return _novelty(contrast, state.stats.count, self.confidence, self.novelty_min_samples, correction)

    def novelty_posterior(self, state: LocalizerState):
        r"""``[n_tasks + 1]`` :math:`P(T_i \mid \mathrm{data})`: BTLT's library tasks and :math:`T_{n+1}` last (:func:`novelty_posterior`)."""
        log_lik = jnp.append(state.log_lik_btlt, state.log_lik_novel)
        return task_posterior(log_lik, self.log_prior_novel)

    def prob_novel(self, state: LocalizerState):
        r""":math:`P(T_{n+1} \mid \mathrm{data})`, the Bayesian probability that the target is novel."""
        return self.novelty_posterior(state)[-1]


jax.tree_util.register_dataclass(
    Localizer,
    data_fields=[f.name for f in dataclasses.fields(Localizer) if f.name not in _STATIC_FIELDS],
    meta_fields=list(_STATIC_FIELDS),
)
