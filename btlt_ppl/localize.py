r"""Task localization: MSE, Trivial Bayes, BTLT, the novelty test and the anytime localizer.

SPEC section 3. ``library`` is a :class:`~btlt_ppl.NormalGamma` whose fields
have shape ``[n_tasks, *pair_shape]`` (e.g. ``[tasks, states, actions]``): the
thoroughly learned posteriors :math:`(\theta_i, \tau_i, \alpha_i, \beta_i)`.
``target`` is the target task's posterior under its prior, of shape
``pair_shape``, so ``target.theta`` is :math:`E[M_k]`; ``count`` is
:math:`n_k` per pair. Only pairs with :math:`n_k \ge` ``min_samples``
contribute (default 1, the paper's formula; the novelty test's default is 7).
Every sum is taken in log space and probabilities come from a log-sum-exp
normalisation.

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

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import betainc, gammaln, logsumexp
from jax.scipy.stats import norm

from btlt_ppl._checks import check_in_open_interval, concrete
from btlt_ppl.normal_gamma import (
    NormalGamma,
    RewardStats,
    add_reward,
    empty_stats,
    expected_variance,
    mean_variance,
    posterior,
)
from btlt_ppl.priors import across_library_prior

__all__ = [
    "LibraryTables",
    "Localizer",
    "LocalizerState",
    "NoveltyResult",
    "btlt_log_likelihood",
    "log_task_posterior",
    "mse_distance",
    "novel_log_likelihood",
    "novel_task_prior",
    "novelty_posterior",
    "novelty_test",
    "task_posterior",
    "trivial_bayes_log_likelihood",
]

METHODS = ("btlt", "trivial_bayes")
#: Multiplicity corrections of the novelty test across the tested pairs.
CORRECTIONS = ("none", "bonferroni", "holm")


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


# --------------------------------------------------------------------------- per-pair terms


class LibraryTables(NamedTuple):
    r"""Per task and pair quantities of a library, precomputed once.

    Reciprocals are stored because the localizer multiplies by them at every
    step, and a multiply is several times cheaper than a divide.

    Parameters
    ----------
    theta : array
        :math:`\theta_i = E[M_i]`.
    alpha : array
        :math:`\alpha_i`.
    inv_two_beta : array
        :math:`1 / (2\beta_i)`.
    log_norm_btlt : array
        :math:`\log\Gamma(\alpha_i + \tfrac12) - \log\Gamma(\alpha_i) - \tfrac12\log(2\pi\beta_i)`,
        the part of the BTLT log density that does not depend on the target.
    inv_two_var : array
        :math:`1 / (2 v_i)` with :math:`v_i = E[S_i^2] = \beta_i / (\alpha_i - 1)`,
        Trivial Bayes' reward variance.
    log_norm_trivial : array
        :math:`\log(2\pi v_i)`.
    var_mean : array
        :math:`\mathrm{Var}[M_i] = \beta_i / (\tau_i(\alpha_i - 1))`, for the novelty test.
    """

    theta: jnp.ndarray
    alpha: jnp.ndarray
    inv_two_beta: jnp.ndarray
    log_norm_btlt: jnp.ndarray
    inv_two_var: jnp.ndarray
    log_norm_trivial: jnp.ndarray
    var_mean: jnp.ndarray


def _tables(library: NormalGamma) -> LibraryTables:
    theta, _, alpha, beta = jnp.broadcast_arrays(*library)
    var_reward = expected_variance(library)
    return LibraryTables(
        theta=theta,
        alpha=alpha,
        inv_two_beta=1 / (2 * beta),
        log_norm_btlt=gammaln(alpha + 0.5) - gammaln(alpha) - 0.5 * jnp.log(2 * jnp.pi * beta),
        inv_two_var=1 / (2 * var_reward),
        log_norm_trivial=jnp.log(2 * jnp.pi * var_reward),
        var_mean=mean_variance(library),
    )


def _btlt_term(tables: LibraryTables, target_mean, count, min_samples):
    r""":math:`\log t_{2\alpha_i}(\theta_k; \theta_i, \sqrt{\beta_i/(\alpha_i n_k)})`, 0 below ``min_samples``.

    With :math:`\nu = 2\alpha` and :math:`s^2 = \beta/(\alpha n)` the Student-t
    kernel :math:`(z/s)^2/\nu` is :math:`n(\theta_k - \theta_i)^2/(2\beta)`, so the
    log-gamma terms are target-free and precomputed in ``log_norm_btlt``.
    """
    used = count >= min_samples
    n = jnp.where(used, count, 1)
    term = (
        tables.log_norm_btlt
        + 0.5 * jnp.log(n)
        - (tables.alpha + 0.5)
        * jnp.log1p(n * (target_mean - tables.theta) ** 2 * tables.inv_two_beta)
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


def _sq_dist_term(tables: LibraryTables, target_mean, count, min_samples):
    return jnp.where(count >= min_samples, (target_mean - tables.theta) ** 2, 0.0)


def _z_score(tables: LibraryTables, target_mean, target_var_mean):
    return (target_mean - tables.theta) / jnp.sqrt(target_var_mean + tables.var_mean)


def _critical_value(confidence, num_comparisons=1):
    r""":math:`\Phi^{-1}(1 - (1 - c)/(2m))`: the paper's :math:`\Phi^{-1}((1+c)/2)` at :math:`m = 1`, Bonferroni's beyond.

    Written through the lower tail, :math:`-\Phi^{-1}((1-c)/(2m))`, because
    :math:`1 - (1-c)/(2m)` rounds away the level when :math:`m` is large.
    """
    level = 1 - jnp.asarray(confidence, dtype=jnp.result_type(float))
    return -norm.ppf(level / (2 * jnp.maximum(num_comparisons, 1)))


def _novel_term(prior: NormalGamma, target_mean, count, min_samples):
    r"""The prior predictive :math:`\log t_{2\alpha_0}(x;\ \theta_0,\ \sqrt{\beta_0/\alpha_0\,(1/\tau_0 + 1/n_k)})`, 0 below ``min_samples``.

    With :math:`\nu s^2 = 2\beta_0(1/\tau_0 + 1/n)` the Student-t kernel is
    :math:`\log(1 + (x - \theta_0)^2 / (\nu s^2))`.
    """
    theta0, tau0, alpha0, beta0 = prior
    used = count >= min_samples
    n = jnp.where(used, count, 1)
    nu_scale2 = 2 * beta0 * (1 / tau0 + 1 / n)
    term = (
        gammaln(alpha0 + 0.5)
        - gammaln(alpha0)
        - 0.5 * jnp.log(jnp.pi * nu_scale2)
        - (alpha0 + 0.5) * jnp.log1p((target_mean - theta0) ** 2 / nu_scale2)
    )
    return jnp.where(used, term, 0.0)


def _exceeds(tables: LibraryTables, target: NormalGamma, critical_value):
    r""":math:`|z| > c^*`, compared as :math:`d^2 > c^{*2}(\mathrm{Var}[M_k] + \mathrm{Var}[M_i])`.

    The squared form needs no square root or division, which matters in the
    localizer's per-step work; it is also false, not NaN, where a variance is
    infinite.
    """
    total_var = mean_variance(target) + tables.var_mean
    return (target.theta - tables.theta) ** 2 > critical_value**2 * total_var


def _t_p_value(tables: LibraryTables, target: NormalGamma):
    r"""Two-sided Student-t :math:`p` of the difference, for the corrected tests.

    Given :math:`M_k` the target's posterior is :math:`t_{2\alpha_k}` with
    scale :math:`s_k^2 = \beta_k/(\alpha_k\tau_k)`, so
    :math:`t = (E[M_k] - E[M_g]) / \sqrt{s_k^2 + \mathrm{Var}[M_g]}` is
    referred to :math:`t_{2\alpha_k}` (exact when the library task is
    thoroughly learned and the target prior weak), with
    :math:`P(|T_\nu| > x) = I_{\nu/(\nu + x^2)}(\nu/2, 1/2)`. A multiplicity
    correction needs valid :math:`p` far in the tail, where :math:`\Phi`
    under-states a Student-t's: at the level :math:`0.05/40` the normal tail
    is too small by 1.6 times at 60 samples and 4.5 times at 7.
    """
    nu = 2 * target.alpha
    scale2 = target.beta / (target.alpha * target.tau) + tables.var_mean
    x2 = (target.theta - tables.theta) ** 2 / scale2
    return betainc(nu / 2, 0.5, nu / (nu + x2))


def _exceed_term(tables: LibraryTables, target: NormalGamma, count, critical_value, pair_level, min_samples):
    r"""1 where a tested pair is rejected: the paper's :math:`|z|` test, or :math:`p_t \le` ``pair_level`` when that is > 0."""
    # lax.cond, not jnp.where: the incomplete beta of the p-value costs far more
    # than the whole rest of a localizer update, so the paper's test must not pay for it.
    rejected = jax.lax.cond(
        jnp.asarray(pair_level).reshape(()) > 0,
        lambda: _t_p_value(tables, target) <= pair_level,
        lambda: _exceeds(tables, target, critical_value),
    )
    return ((count >= min_samples) & rejected).astype(jnp.int32)


def _pair_axes(shape) -> tuple[int, ...]:
    return tuple(range(1, len(shape)))


# --------------------------------------------------------------------------- batch functions


def btlt_log_likelihood(library: NormalGamma, target: NormalGamma, count, min_samples=1):
    r"""BTLT log-likelihood of the target's per-pair means under each library task.

    .. math::

        \log P(E[M_k] \mid T_i) = \sum_{s,a:\ n_k \ge m}
        \log t_{2\alpha_i}\!\left(\theta_k;\ \theta_i,\ \sqrt{\beta_i / (\alpha_i n_k)}\right),

    the Student-t law of the mean of :math:`n_k` rewards given task :math:`i`
    with its unknown precision integrated out; its variance is
    :math:`E[S_i^2]/n_k` (Carroll & Seppi, section 4).

    Parameters
    ----------
    library : NormalGamma
        Library posteriors, ``[n_tasks, *pair_shape]``, every :math:`\alpha_i > 1`.
    target : NormalGamma
        The target's posterior, broadcasting to ``pair_shape``; only ``theta`` is used.
    count : array
        :math:`n_k` per pair, broadcasting to ``pair_shape``.
    min_samples : int
        :math:`m \ge 1`: pairs with fewer samples are ignored.

    Returns
    -------
    array
        ``[n_tasks]`` log-likelihoods.

    Raises
    ------
    ValueError
        On a shape mismatch, ``min_samples`` not an integer >= 1, or a library
        :math:`\alpha \le 1` (the pair is named).
    """
    shape = _check_library(library, need_variance=True)
    _check_pairs(shape[1:], **{"target.theta": target.theta, "count": count})
    _check_min_samples("min_samples", min_samples)
    term = _btlt_term(_tables(library), target.theta, count, min_samples)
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
    stats.validate()
    _check_pairs(shape[1:], **{f"stats.{k}": v for k, v in stats._asdict().items()})
    _check_min_samples("min_samples", min_samples)
    term = _trivial_term(_tables(library), stats, min_samples)
    return jnp.sum(term, axis=_pair_axes(shape))


def mse_distance(library: NormalGamma, target: NormalGamma, count, min_samples=1):
    r"""Mean-squared-error distance of the target to each library task (the paper's baseline [5]).

    .. math::

        d_i = \sum_{s,a:\ n_k \ge m} (E[M_k] - E[M_i])^2 ;

    the answer is :math:`\arg\min_i d_i`. It is no probability and cannot say
    "not in the library".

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


def novel_log_likelihood(novel_prior: NormalGamma, target: NormalGamma, count, min_samples=1):
    r"""Log-likelihood of the target's per-pair means under the novel task :math:`T_{n+1}`.

    A task outside the library has unknown per-pair means drawn from the
    across-library empirical prior :math:`(\theta_0, \tau_0, \alpha_0,
    \beta_0)` (:func:`novel_task_prior`). Integrating
    them out gives the prior predictive of the mean of :math:`n_k` rewards
    (SPEC section 2), a Student-t per visited pair:

    .. math::

        \log P(E[M_k] \mid T_{n+1}) = \sum_{s,a:\ n_k \ge m}
        \log t_{2\alpha_0}\!\left(\theta_k;\ \theta_0,\
        \sqrt{\frac{\beta_0}{\alpha_0}\left(\frac1{\tau_0} + \frac1{n_k}\right)}\right).

    It is scored on the same datum as :func:`btlt_log_likelihood` (the
    target's ``theta``), so the :math:`n + 1` hypotheses compete on one
    number per pair. Given the sample mean as ``theta`` it is exactly the
    prior predictive of the observed mean.

    Why it avoids the paper's self-match failure: the paper's naive extra
    task takes the target's own estimates :math:`E[M_k]` as its means, so it
    fits the data perfectly and wins whenever a pair has few samples. Here
    the means of :math:`T_{n+1}` are not fitted but integrated over the prior:
    the predictive is wider than a library task's law by the prior spread
    :math:`\beta_0/(\alpha_0\tau_0)` of the means, and its density at the
    data is lower by that width (an Occam factor). The novel task therefore
    wins only when the data sit far from every library task, by more than the
    spread the library itself shows at those pairs.

    Parameters
    ----------
    novel_prior : NormalGamma
        The law of a new task's per-pair reward model (:func:`novel_task_prior`).
    target : NormalGamma
        The target's posterior, broadcasting to ``novel_prior``'s shape; only ``theta`` is used.
    count : array
        :math:`n_k` per pair.
    min_samples : int
        :math:`m \ge 1`: pairs with fewer samples are ignored.

    Returns
    -------
    array
        The scalar log-likelihood.

    Raises
    ------
    ValueError
        On invalid prior parameters, a shape mismatch or ``min_samples`` not an
        integer >= 1.
    """
    novel_prior.validate()
    shape = np.broadcast_shapes(*(np.shape(x) for x in novel_prior))
    _check_pairs(shape, **{"target.theta": target.theta, "count": count})
    _check_min_samples("min_samples", min_samples)
    return jnp.sum(_novel_term(novel_prior, target.theta, count, min_samples))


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
    target: NormalGamma,
    count,
    log_prior=None,
    prior_novel=None,
    min_samples=1,
):
    r"""Posterior over the library tasks and the novel task :math:`T_{n+1}` (the last entry).

    .. math::

        P(T_i \mid \mathrm{data}) \propto P(T_i)\, P(E[M_k] \mid T_i), \qquad
        i = 1..n+1,

    with the BTLT likelihood (:func:`btlt_log_likelihood`) for the library
    tasks and the prior predictive (:func:`novel_log_likelihood`) for
    :math:`T_{n+1}`; the prior is :math:`(1 - \rho) P(T_i)` for the library
    and :math:`\rho` for novelty. :math:`P(T_{n+1} \mid \mathrm{data})` is the
    probability that the target is novel, calibrated when the data follow
    this model (checked by simulation in ``validation/novelty.py``).

    Parameters
    ----------
    library, target, count, min_samples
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
    log_lik = btlt_log_likelihood(library, target, count, min_samples)
    log_lik_novel = novel_log_likelihood(novel_prior, target, count, min_samples)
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


def _novelty(tables: LibraryTables, target: NormalGamma, count, confidence, min_samples, correction):
    """The novelty test against one task's ``tables``, without argument checks (jittable)."""
    tested = count >= min_samples
    num_tested = jnp.sum(tested)
    z = jnp.where(tested, _z_score(tables, target.theta, mean_variance(target)), 0.0)
    critical_value = _critical_value(confidence, 1 if correction == "none" else num_tested)
    level = 1 - jnp.asarray(confidence, dtype=z.dtype)
    if correction == "none":
        p_value = jnp.where(tested, 2 * norm.cdf(-jnp.abs(z)), 1.0)
        rejected = tested & _exceeds(tables, target, critical_value)
    else:
        p_value = jnp.where(tested, _t_p_value(tables, target), 1.0)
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
    target: NormalGamma,
    count,
    confidence=0.95,
    min_samples=7,
    correction="none",
) -> NoveltyResult:
    r"""Test :math:`H_0: k = g` pair by pair (Carroll & Seppi, section 4), optionally corrected.

    For every pair with :math:`n_k \ge` ``min_samples``,

    .. math::

        z = \frac{E[M_k] - E[M_g]}{\sqrt{\mathrm{Var}[M_k] + \mathrm{Var}[M_g]}},
        \qquad \mathrm{Var}[M] = \frac{\beta}{\tau(\alpha - 1)},
        \qquad p = 2\Phi(-|z|).

    The caller picks :math:`g = \arg\max_i P(T_i)`. With :math:`a = 1 - c`
    and :math:`m` tested pairs:

    - ``"none"`` (the paper): novel iff some :math:`|z| > \Phi^{-1}(1 - a/2)`.
      Repeated over :math:`m` pairs its false-novelty rate grows towards
      :math:`1 - (1 - a)^m`.
    - ``"bonferroni"``: reject pairs with :math:`p_t \le a/m`; the
      family-wise error over the pairs is at most :math:`a`. The corrected
      tests use the Student-t :math:`p_t` of the target's posterior
      (``_t_p_value``): the normal tail is far too thin at the small
      per-pair levels a correction asks for.
    - ``"holm"``: step-down on the sorted :math:`p_{t(1)} \le .. \le p_{t(m)}`,
      rejecting :math:`p_{(j)}` while :math:`p_{(i)} \le a/(m - i + 1)` for
      all :math:`i \le j`. Same family-wise error bound, and never fewer
      rejected pairs than Bonferroni; but its first step *is* Bonferroni's, so
      the global decision ``is_novel`` is identical. Holm only adds which
      pairs are rejected.

    These bound the error of one test at one time given normal :math:`z`; the
    localizer tests at every step, which no per-step correction controls
    (``validation/novelty.py`` measures the per-test type-I error and, for the
    running fixed-:math:`m` Bonferroni, the error over time). A target pair with
    :math:`\alpha_k \le 1` has infinite variance, hence :math:`z = 0`.

    Parameters
    ----------
    library_task : NormalGamma
        Task :math:`g`'s posterior, of shape ``pair_shape``, every :math:`\alpha > 1`.
    target : NormalGamma
        The target's posterior, broadcasting to ``pair_shape``.
    count : array
        :math:`n_k` per pair.
    confidence : float
        :math:`c \in (0, 1)`.
    min_samples : int
        Pairs with fewer samples are not tested; >= 1.
    correction : {"none", "bonferroni", "holm"}
        The multiplicity correction across the tested pairs.

    Raises
    ------
    ValueError
        On a shape mismatch, ``confidence`` outside (0, 1), ``min_samples``
        not an integer >= 1, an unknown ``correction``, or a library
        :math:`\alpha \le 1` (named).
    """
    as_library = NormalGamma(*(jnp.asarray(x)[None] for x in library_task))
    shape = _check_library(as_library, need_variance=True)
    target.validate()
    _check_pairs(shape[1:], **{f"target.{k}": v for k, v in target._asdict().items()}, count=count)
    check_in_open_interval("confidence", confidence, 0.0, 1.0)
    _check_min_samples("min_samples", min_samples)
    _check_correction(correction)
    tables = LibraryTables(*(jnp.broadcast_to(x, shape[1:]) for x in _tables(library_task)))
    target = NormalGamma(*(jnp.broadcast_to(x, shape[1:]) for x in target))
    return _novelty(tables, target, jnp.broadcast_to(count, shape[1:]), confidence, min_samples, correction)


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
    sq_dist_mse : array
        ``[n_tasks]`` :func:`mse_distance`.
    num_exceed : int array
        ``[n_tasks]``: for task :math:`i`, the number of tested pairs with
        :math:`|z_i| >` critical, so the target is novel against :math:`g` iff
        ``num_exceed[g] > 0``. Integer, hence exact under any update order.
    log_lik_novel : array
        Scalar :func:`novel_log_likelihood` of the novel task :math:`T_{n+1}`.
    num_steps : int array
        Rewards seen so far.
    """

    stats: RewardStats
    log_lik_btlt: jnp.ndarray
    log_lik_trivial: jnp.ndarray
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


class Localizer(NamedTuple):
    r"""The anytime BTLT localizer: ``O(n_tasks)`` per reward (SPEC section 3).

    One reward changes the statistics of one pair, so each running sum in
    :class:`LocalizerState` is updated by removing that pair's old term and
    adding its new one, at the cost of one gather of ``n_tasks`` numbers; a
    full recompute costs :math:`O(n_{\mathrm{tasks}} P)`.

    Removing and re-adding terms accumulates rounding error of order
    :math:`\epsilon \cdot` (number of updates) :math:`\cdot` (the size of a
    term). In float64 this stays orders of magnitude below 1e-9 relative to the
    sums over thousands of steps (tested); in float32 long runs should call
    :meth:`recompute` now and then.

    Multiplicity corrections (``correction`` of :meth:`build`): the running
    exceedance count needs one fixed level, so ``"bonferroni"`` and
    ``"holm"`` count pairs with Student-t :math:`p_t \le (1-c)/m`
    (:func:`novelty_test`) at a fixed :math:`m` = ``num_comparisons`` (default :math:`P`, an upper bound on the
    number of tested pairs, so the family-wise error over pairs stays at most
    :math:`1 - c` at every step but is conservative early on). Holm's global
    decision equals Bonferroni's at the same :math:`m` (:func:`novelty_test`);
    the exact test with :math:`m` = the pairs tested so far, and Holm's
    per-pair rejections, are the ``O(P)`` recompute-on-demand
    :meth:`novelty`.

    The Bayesian novelty hypothesis :math:`T_{n+1}` (:func:`novel_log_likelihood`)
    is a running sum like the others, ``O(1)`` per reward, with
    :func:`novel_task_prior` as the law of a new task; :meth:`novelty_posterior` gives
    the ``[n_tasks + 1]`` posterior.

    The localizer is a pytree of arrays: build it with :meth:`build`, close
    over it or pass it through ``jit``; ``init``, ``update`` and ``posterior``
    are pure and ``update`` may be used inside ``lax.scan`` and ``vmap``.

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
        :math:`\Phi^{-1}((1+c)/2)` of the novelty test.
    novelty_min_samples : int array
        Novelty-test threshold (default 7).
    confidence : array
        :math:`c`, for the on-demand :meth:`novelty`.
    log_prior_novel : array
        ``[n_tasks + 1]`` log prior of the library tasks and :math:`T_{n+1}` (last).
    novel_prior : NormalGamma
        The law of a new task per flat pair, ``[P]``.
    pair_level : array
        0 for the paper's test; :math:`(1 - c)/m` when corrected, the per-pair
        level of the Student-t :math:`p_t`.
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
            :func:`~btlt_ppl.subjective_prior`).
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

        Raises
        ------
        ValueError
            On a shape mismatch, a library :math:`\alpha \le 1` (named), a bad
            ``log_prior``, ``confidence`` or ``prior_novel`` outside (0, 1), an
            unknown ``correction``, or a threshold or ``num_comparisons`` that
            is not an integer >= 1.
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
            return NormalGamma(*(jnp.broadcast_to(x, shape[1:]).reshape(num_pairs) for x in ng))

        return cls(
            tables=tables,
            target_prior=flat_pairs(target_prior),
            log_prior=log_task_posterior(jnp.asarray(log_prior, dtype)),
            min_samples=jnp.asarray(min_samples),
            critical_value=_critical_value(confidence, 1 if correction == "none" else num_comparisons),
            novelty_min_samples=jnp.asarray(novelty_min_samples),
            confidence=jnp.asarray(confidence, dtype),
            log_prior_novel=_with_novel_prior(log_prior, num_tasks, prior_novel, dtype),
            novel_prior=flat_pairs(novel_prior),
            pair_level=jnp.asarray(0.0 if correction == "none" else (1 - confidence) / num_comparisons, dtype),
        )

    @property
    def num_pairs(self) -> int:
        """``P``, the number of flat pairs."""
        return self.tables.theta.shape[0]

    @property
    def num_tasks(self) -> int:
        """The number of library tasks."""
        return self.tables.theta.shape[1]

    def _terms(
        self, tables: LibraryTables, prior: NormalGamma, novel: NormalGamma, stats: RewardStats
    ) -> _PairTerms:
        # Broadcasting rule: ``tables`` is [..., n_tasks], prior and stats [...].
        stats_b = RewardStats(*(x[..., None] for x in stats))
        target = posterior(NormalGamma(*(x[..., None] for x in prior)), stats_b)
        return _PairTerms(
            btlt=_btlt_term(tables, target.theta, stats_b.count, self.min_samples),
            trivial=_trivial_term(tables, stats_b, self.min_samples),
            sq_dist=_sq_dist_term(tables, target.theta, stats_b.count, self.min_samples),
            exceed=_exceed_term(
                tables,
                target,
                stats_b.count,
                self.critical_value,
                self.pair_level,
                self.novelty_min_samples,
            ),
            novel=_novel_term(novel, target.theta[..., 0], stats.count, self.min_samples),
        )

    def init(self) -> LocalizerState:
        """The state before any reward: empty statistics, all sums 0."""
        dtype = self.tables.theta.dtype
        zeros = jnp.zeros(self.num_tasks, dtype)
        return LocalizerState(
            stats=empty_stats(self.num_pairs, dtype),
            log_lik_btlt=zeros,
            log_lik_trivial=zeros,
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
            sq_dist_mse=state.sq_dist_mse + (new.sq_dist - old.sq_dist),
            num_exceed=state.num_exceed + (new.exceed - old.exceed),
            log_lik_novel=state.log_lik_novel + (new.novel - old.novel),
            num_steps=state.num_steps + 1,
        )

    def recompute(self, state: LocalizerState) -> LocalizerState:
        """Every sum recomputed from ``state.stats`` over all pairs, ``O(n_tasks P)``."""
        terms = self._terms(self.tables, self.target_prior, self.novel_prior, state.stats)
        btlt, trivial, sq_dist, exceed, novel = (jnp.sum(x, axis=0, dtype=x.dtype) for x in terms)
        return state._replace(
            log_lik_btlt=btlt,
            log_lik_trivial=trivial,
            sq_dist_mse=sq_dist,
            num_exceed=exceed,
            log_lik_novel=novel,
        )

    def posterior(self, state: LocalizerState, method: str = "btlt"):
        r""":math:`P(T_i \mid \mathrm{data})` by ``"btlt"`` or ``"trivial_bayes"``, ``[n_tasks]``."""
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}; got {method!r}")
        log_lik = state.log_lik_btlt if method == "btlt" else state.log_lik_trivial
        return task_posterior(log_lik, self.log_prior)

    def best_task(self, state: LocalizerState, method: str = "btlt"):
        r""":math:`g = \arg\max_i P(T_i)` by ``"btlt"`` or ``"trivial_bayes"``, or ``"mse"``'s :math:`\arg\min_i d_i`."""
        if method == "mse":
            return jnp.argmin(state.sq_dist_mse)
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS + ('mse',)}; got {method!r}")
        log_lik = state.log_lik_btlt if method == "btlt" else state.log_lik_trivial
        return jnp.argmax(log_lik + self.log_prior)

    def is_novel(self, state: LocalizerState):
        """The novelty test against BTLT's most probable task: ``num_exceed[g] > 0``."""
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
        return _novelty(
            tables, target, state.stats.count, self.confidence, self.novelty_min_samples, correction
        )

    def novelty_posterior(self, state: LocalizerState):
        r"""``[n_tasks + 1]`` :math:`P(T_i \mid \mathrm{data})`: BTLT's library tasks and :math:`T_{n+1}` last (:func:`novelty_posterior`)."""
        log_lik = jnp.append(state.log_lik_btlt, state.log_lik_novel)
        return task_posterior(log_lik, self.log_prior_novel)

    def prob_novel(self, state: LocalizerState):
        r""":math:`P(T_{n+1} \mid \mathrm{data})`, the Bayesian probability that the target is novel."""
        return self.novelty_posterior(state)[-1]
