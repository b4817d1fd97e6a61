r"""Log-likelihoods of the target's reward statistics under each library task (SPEC sections 3 and 6).

``library`` is a :class:`~btlt_ppl.inference.normal_gamma.NormalGamma` whose
fields have shape ``[n_tasks, *pair_shape]`` (e.g. ``[tasks, states,
actions]``): the thoroughly learned posteriors :math:`(\theta_i, \tau_i,
\alpha_i, \beta_i)`. The target's data are its reward statistics per key, a
:class:`~btlt_ppl.inference.normal_gamma.RewardStats` :math:`(n_k, \bar r_k,
m_{2,k})` of shape ``pair_shape``. Only keys with :math:`n_k \ge`
``min_samples`` contribute to the BTLT and Trivial Bayes likelihoods (default 1,
the paper's formula). Every sum is taken in log space.

Which statistic BTLT scores (SPEC section 3). The BTLT Student-t is the
sampling law of the target's *sample mean* :math:`\bar r_k` of :math:`n_k`
rewards under task :math:`i`, so ``statistic="sample_mean"`` (the default)
scores :math:`\bar r_k`. The target's posterior mean under a prior,
:math:`\theta_k = w\bar r_k + (1 - w)\theta_0` with :math:`w = n_k/(\tau_0 + n_k)`,
does not follow that law; scoring it as if it did (``statistic="posterior_mean"``,
the paper read literally, with a ``target_prior``) makes the evidence depend on
:math:`\tau_0` and, where tasks predict a reward exactly, point the wrong way.
The option is kept to measure the paper beside the default.

The generative task-identity model (SPEC section 6,
:func:`generative_log_likelihood`) is what the task posterior claims to be the
posterior of; its exact likelihood is a normal-gamma marginal likelihood per
key. Trivial Bayes is its limit when the library is known exactly; BTLT its
central-limit approximation that keeps only :math:`\bar r_k`.

One function computes each method's per-key term (``*_term``); the batch
functions sum it over all keys and the anytime
:class:`~btlt_ppl.inference.localizer.Localizer` adds and removes it one key
at a time, so the two cannot drift apart by construction.

References
----------
J. Carroll and K. Seppi, "A Bayesian Technique for Task Localization in
Multiple Goal Markov Decision Processes", ICMLA 2004, sections 3-4.
M. H. DeGroot, *Optimal Statistical Decisions*, McGraw-Hill, 1970, section 9.6.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.inference.checks import check_choice, check_count, check_finite, check_nonnegative, concrete
from btlt_ppl.inference.normal_gamma import (
    NormalGamma,
    RewardStats,
    log_gamma_half_ratio,
    log_marginal_likelihood,
    log_predictive_density,
    mean_variance,
    posterior,
    variance_mean,
)

__all__ = [
    "STATISTICS",
    "LibraryTables",
    "btlt_log_likelihood",
    "btlt_term",
    "check_library",
    "check_pairs",
    "check_statistic",
    "check_stats",
    "generative_increment",
    "generative_log_likelihood",
    "generative_term",
    "library_tables",
    "mse_distance",
    "novel_log_likelihood",
    "novel_term",
    "scored_statistic",
    "sq_dist_term",
    "trivial_bayes_log_likelihood",
    "trivial_term",
]

#: What BTLT and the novelty test score: the target's sample mean (default) or,
#: the paper read literally, its posterior mean under a target prior.
STATISTICS = ("sample_mean", "posterior_mean")


def check_library(library: NormalGamma, *, need_variance: bool) -> tuple[int, ...]:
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


def check_pairs(pair_shape: tuple[int, ...], **arrays) -> None:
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


def check_statistic(statistic, target_prior, *, needs_prior=False) -> None:
    """Raise unless ``statistic`` is one of :data:`STATISTICS` and a ``target_prior`` is given where needed."""
    check_choice("statistic", statistic, STATISTICS)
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


def check_stats(pair_shape, stats: RewardStats) -> None:
    """Raise unless ``stats`` are valid :class:`RewardStats` broadcasting to exactly ``pair_shape``."""
    if not isinstance(stats, RewardStats):
        raise TypeError(
            f"stats must be the target's RewardStats (count, mean, m2); got {type(stats).__name__}"
        )
    stats.validate()
    check_pairs(pair_shape, **{f"stats.{k}": v for k, v in stats._asdict().items()})


def scored_statistic(stats: RewardStats, statistic: str, target_prior) -> jnp.ndarray:
    r"""The number BTLT scores per pair: :math:`\bar r_k`, or :math:`\theta_k` under ``target_prior``."""
    if statistic == "sample_mean":
        return stats.mean
    return posterior(target_prior, stats).theta


# --------------------------------------------------------------------------- per-key terms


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


def _log_norm_student(alpha, beta):
    r""":math:`\log\Gamma(\alpha + \tfrac12) - \log\Gamma(\alpha) - \tfrac12\log(2\pi\beta)`: the library's ``log_norm_btlt`` and the new task's alike.

    One expression for both, so that in float32 the rounding of :math:`2\pi`
    (the same at every key) enters the new task's terms as it enters every
    library task's, and cancels from the novelty posterior.
    """
    return log_gamma_half_ratio(alpha) - 0.5 * jnp.log(2 * jnp.pi * beta)


def _half_log_count(n):
    r""":math:`\tfrac12\log n_k`, the part of every Student-t log density of a mean that depends on the count alone.

    One expression for BTLT's terms and the new task's: float32 rounds
    :math:`\log n` the same way at every key with the count :math:`n`, and the
    same rounding in every hypothesis' term cancels from the posteriors.
    """
    return 0.5 * jnp.log(n)


@jax.jit
def library_tables(library: NormalGamma) -> LibraryTables:
    theta, tau, alpha, beta = jnp.broadcast_arrays(*library)
    var_reward = variance_mean(library)
    return LibraryTables(
        theta=theta,
        tau=tau,
        alpha=alpha,
        beta=beta,
        inv_two_beta=1 / (2 * beta),
        log_norm_btlt=_log_norm_student(alpha, beta),
        var_reward=var_reward,
        inv_two_var=1 / (2 * var_reward),
        log_norm_trivial=jnp.log(2 * jnp.pi * var_reward),
        var_mean=mean_variance(library),
    )


def _library_of(tables: LibraryTables) -> NormalGamma:
    return NormalGamma(tables.theta, tables.tau, tables.alpha, tables.beta)


def btlt_term(tables: LibraryTables, scored, count, min_samples):
    r""":math:`\log t_{2\alpha_i}(x; \theta_i, \sqrt{\beta_i/(\alpha_i n_k)})` of the scored ``x``, 0 below ``min_samples``.

    With :math:`\nu = 2\alpha` and :math:`s^2 = \beta/(\alpha n)` the Student-t
    kernel :math:`(z/s)^2/\nu` is :math:`n(x - \theta_i)^2/(2\beta)`, so the
    log-gamma terms are target-free and precomputed in ``log_norm_btlt``.
    """
    used = count >= min_samples
    n = jnp.where(used, count, 1)
    term = (
        tables.log_norm_btlt
        + _half_log_count(n)
        - (tables.alpha + 0.5) * jnp.log1p(n * (scored - tables.theta) ** 2 * tables.inv_two_beta)
    )
    return jnp.where(used, term, 0.0)


def trivial_term(tables: LibraryTables, stats: RewardStats, min_samples):
    r""":math:`\sum_j \log\mathcal N(r_j; \theta_i, v_i)` of one pair from its statistics, 0 below ``min_samples``."""
    count, mean, m2 = stats
    term = (
        -0.5 * count * tables.log_norm_trivial
        - (m2 + count * (mean - tables.theta) ** 2) * tables.inv_two_var
    )
    return jnp.where(count >= min_samples, term, 0.0)


def generative_term(tables: LibraryTables, stats: RewardStats):
    r"""The normal-gamma log marginal likelihood of one key's rewards under task :math:`i` (0 when unvisited)."""
    return log_marginal_likelihood(_library_of(tables), stats)


def generative_increment(tables: LibraryTables, stats: RewardStats, reward, *, series_only: bool = False):
    r"""The log predictive of one more reward given the key's earlier ones: the anytime step of :func:`generative_term`.

    ``series_only`` (static): every library :math:`\alpha_i` is at least
    :data:`~btlt_ppl.inference.normal_gamma.SERIES_FROM`, so the posterior's
    :math:`\alpha_i + n/2` is too (:func:`~btlt_ppl.inference.normal_gamma.log_gamma_half_ratio`).
    """
    return log_predictive_density(posterior(_library_of(tables), stats), reward, series_only=series_only)


def sq_dist_term(tables: LibraryTables, target_mean, count, min_samples):
    return jnp.where(count >= min_samples, (target_mean - tables.theta) ** 2, 0.0)


def novel_term(prior: NormalGamma, scored, count, min_samples):
    r"""The prior predictive :math:`\log t_{2\alpha_0}(x;\ \theta_0,\ \sqrt{\beta_0/\alpha_0\,(1/\tau_0 + 1/n_k)})`, 0 below ``min_samples``.

    With :math:`\nu s^2 = 2\beta_0(1/\tau_0 + 1/n) = (2\beta_0/n)(1 + n/\tau_0)`
    it is computed as

    .. math::

        \log\Gamma(\alpha_0 + \tfrac12) - \log\Gamma(\alpha_0) - \tfrac12\log(2\pi\beta_0)
        + \tfrac12\log n - \tfrac12\log(1 + n/\tau_0)
        - (\alpha_0 + \tfrac12)\log\!\left(1 + \frac{(x - \theta_0)^2}{\nu s^2}\right),

    which in exact arithmetic is :math:`\log\Gamma(\alpha_0 + \tfrac12) -
    \log\Gamma(\alpha_0) - \tfrac12\log(\pi\nu s^2) - \ldots`. The novelty
    posterior sets this sum over the keys against BTLT's (:func:`btlt_term`),
    so in float32 an error that is the same at every key with the same count,
    or at every key, adds up over the keys instead of cancelling: 2e-8 nats
    a key is 0.02 nats at :math:`10^6` keys. Three such errors are avoided:

    - :math:`1/n`, rounded alike at every key with the count :math:`n`:
      :math:`\nu s^2` is formed as :math:`(2\beta_0/n)(1 + n/\tau_0)`, whose
      roundings vary with :math:`\beta_0` and :math:`\tau_0`;
    - :math:`\tfrac12\log n` and the rounding of :math:`2\pi`: both are
      computed by the expressions of BTLT's terms (``_half_log_count``,
      ``_log_norm_student``), so they enter the new task and every library
      task alike and cancel from the posterior. The form
      :math:`-\tfrac12\log(\pi\nu s^2)` left BTLT's rounded
      :math:`\tfrac12\log n` and its own rounded :math:`\pi` apart:
      -1.9e-8 to -2.5e-8 nats a key between the two
      (``benchmarks/bench_drift.py``'s libraries, 10^6 rewards over 100,000
      keys).
    """
    theta0, tau0, alpha0, beta0 = prior
    used = count >= min_samples
    n = jnp.where(used, count, 1)
    nu_scale2 = 2 * beta0 / n * (1 + n / tau0)
    term = (
        _log_norm_student(alpha0, beta0)
        + _half_log_count(n)
        - 0.5 * jnp.log1p(n / tau0)
        - (alpha0 + 0.5) * jnp.log1p((scored - theta0) ** 2 / nu_scale2)
    )
    return jnp.where(used, term, 0.0)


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
    shape = check_library(library, need_variance=True)
    check_stats(shape[1:], stats)
    check_count("min_samples", min_samples)
    check_statistic(statistic, target_prior)
    scored = scored_statistic(stats, statistic, target_prior)
    term = btlt_term(library_tables(library), scored, stats.count, min_samples)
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
    shape = check_library(library, need_variance=True)
    check_stats(shape[1:], stats)
    check_count("min_samples", min_samples)
    term = trivial_term(library_tables(library), stats, min_samples)
    return jnp.sum(term, axis=_pair_axes(shape))


def generative_log_likelihood(library: NormalGamma, stats: RewardStats):
    r"""Exact log-likelihood of the target's rewards under each task of the generative task-identity model.

    The model (SPEC section 6): :math:`T \sim \mathrm{Categorical}(\pi)`; for
    every key, :math:`(M, \lambda) \sim \mathrm{NG}(\theta_T, \tau_T, \alpha_T,
    \beta_T)`, task :math:`T`'s library posterior; every reward
    :math:`r \sim \mathcal N(M, 1/\lambda)`. Integrating :math:`(M, \lambda)`
    out key by key gives the normal-gamma marginal likelihood
    (:func:`~btlt_ppl.inference.normal_gamma.log_marginal_likelihood`),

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
    (:mod:`btlt_ppl.envs.keys`) the grid world's rewards follow this model, so it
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
    shape = check_library(library, need_variance=False)
    check_stats(shape[1:], stats)
    term = generative_term(library_tables(library), stats)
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
    TypeError
        When ``target`` is not a :class:`NormalGamma`.
    ValueError
        On a shape mismatch, a non-finite ``target.theta``, a negative or
        non-finite ``count``, or ``min_samples`` not an integer >= 1.
    """
    shape = check_library(library, need_variance=False)
    if not isinstance(target, NormalGamma):
        raise TypeError(f"target must be the target's NormalGamma posterior; got {type(target).__name__}")
    check_pairs(shape[1:], **{"target.theta": target.theta, "count": count})
    check_finite("target.theta", target.theta)
    check_nonnegative("count", count)
    check_count("min_samples", min_samples)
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
    check_stats(shape, stats)
    check_count("min_samples", min_samples)
    check_statistic(statistic, target_prior)
    scored = scored_statistic(stats, statistic, target_prior)
    return jnp.sum(novel_term(novel_prior, scored, stats.count, min_samples))
