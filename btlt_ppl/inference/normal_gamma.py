r"""The normal-gamma reward model of one task, state and action (SPEC section 2).

The reward :math:`R(s, a)` has unknown mean :math:`M` and precision
:math:`\lambda = 1/S^2`:

.. math::

    \lambda \sim \mathrm{Gamma}(\alpha, \mathrm{rate}=\beta), \qquad
    M \mid \lambda \sim \mathcal N\!\left(\theta, \frac{1}{\tau\lambda}\right), \qquad
    r_j \mid M, \lambda \sim \mathcal N\!\left(M, \frac{1}{\lambda}\right).

Everything here is a pure function over NamedTuple pytrees whose fields are
arrays of any common (broadcastable) shape, e.g. ``[tasks, states, actions]``;
``jit``, ``vmap`` and ``scan`` apply directly. Functions respect the caller's
floating-point precision. Public entry points check concrete arguments eagerly
(:mod:`btlt_ppl.inference.checks`); under tracing the checks are skipped.

References
----------
M. H. DeGroot, *Optimal Statistical Decisions*, McGraw-Hill, 1970, section 9.6.
J. Carroll and K. Seppi, "A Bayesian Technique for Task Localization in
Multiple Goal Markov Decision Processes", ICMLA 2004.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from jax.scipy.special import gammaln

from btlt_ppl.inference.checks import (
    check_broadcastable,
    check_finite,
    check_nonnegative,
    check_positive,
    check_weight,
)

__all__ = [
    "NormalGamma",
    "RewardStats",
    "add_reward",
    "empty_stats",
    "variance_mean",
    "log_gamma_half_ratio",
    "log_marginal_likelihood",
    "log_predictive_density",
    "mean_marginal",
    "mean_variance",
    "merge_stats",
    "posterior",
    "precision_mean",
    "precision_variance",
    "predictive",
    "reward_stats",
    "sample_reward_stats",
]


class NormalGamma(NamedTuple):
    r"""Parameters of a normal-gamma law (DeGroot's parameterisation).

    Parameters
    ----------
    theta : array
        :math:`\theta`, the location of the mean :math:`M`.
    tau : array
        :math:`\tau > 0`, the precision multiplier of :math:`M` (pseudo-count).
    alpha : array
        :math:`\alpha > 0`, the shape of the precision :math:`\lambda`.
    beta : array
        :math:`\beta > 0`, the rate of the precision :math:`\lambda`.
    """

    theta: jnp.ndarray
    tau: jnp.ndarray
    alpha: jnp.ndarray
    beta: jnp.ndarray

    def validate(self) -> "NormalGamma":
        """Check concrete parameters and return ``self``.

        Raises
        ------
        ValueError
            When ``theta`` is not finite, ``tau``, ``alpha`` or ``beta`` is not
            finite and positive, or the four shapes do not broadcast.
        """
        check_finite("theta", self.theta)
        check_positive("tau", self.tau)
        check_positive("alpha", self.alpha)
        check_positive("beta", self.beta)
        check_broadcastable(("theta", "tau", "alpha", "beta"), *self)
        return self


class RewardStats(NamedTuple):
    r"""Sufficient statistics of a set of rewards.

    Parameters
    ----------
    count : array
        :math:`n`, the number of rewards.
    mean : array
        :math:`\bar r`, their mean (0 when ``count`` is 0).
    m2 : array
        :math:`m_2 = \sum_j (r_j - \bar r)^2`, the sum of squared deviations.
    """

    count: jnp.ndarray
    mean: jnp.ndarray
    m2: jnp.ndarray

    def validate(self) -> "RewardStats":
        """Check concrete statistics and return ``self``.

        Raises
        ------
        ValueError
            When ``count`` or ``m2`` is negative or not finite, ``mean`` is not
            finite, or the shapes do not broadcast.
        """
        check_nonnegative("count", self.count)
        check_finite("mean", self.mean)
        check_nonnegative("m2", self.m2)
        check_broadcastable(("count", "mean", "m2"), *self)
        return self


def _float_dtype(*xs):
    return jnp.result_type(float, *xs)


def empty_stats(shape=(), dtype=None) -> RewardStats:
    """Statistics of no rewards: ``count = mean = m2 = 0`` of the given shape."""
    dtype = dtype or jnp.result_type(float)
    zeros = jnp.zeros(shape, dtype)
    return RewardStats(zeros, zeros, zeros)


def reward_stats(rewards, axis: int = -1) -> RewardStats:
    r"""Sufficient statistics of ``rewards`` along ``axis``.

    .. math::

        n = \#\{r_j\}, \qquad \bar r = \frac1n \sum_j r_j, \qquad
        m_2 = \sum_j (r_j - \bar r)^2 .

    The two-pass form (mean first, then deviations) is used because it is as
    accurate as Welford's recursion for a batch held in memory.

    Parameters
    ----------
    rewards : array
        Finite rewards; the reduction runs over ``axis``.
    axis : int
        The axis holding the samples.

    Returns
    -------
    RewardStats
        With the shape of ``rewards`` less ``axis``.

    Raises
    ------
    ValueError
        When ``rewards`` holds a non-finite value or ``axis`` is out of range.
    """
    check_finite("rewards", rewards)
    rewards = jnp.asarray(rewards)
    rewards = rewards.astype(_float_dtype(rewards))
    if rewards.ndim == 0:
        raise ValueError("rewards must have at least one dimension (the sample axis)")
    if not -rewards.ndim <= axis < rewards.ndim:
        raise ValueError(f"axis must lie in [{-rewards.ndim}, {rewards.ndim}); got {axis}")
    count = jnp.full(
        rewards.shape[:axis % rewards.ndim] + rewards.shape[axis % rewards.ndim + 1:],
        rewards.shape[axis],
        rewards.dtype,
    )
    if rewards.shape[axis] == 0:
        zeros = jnp.zeros_like(count)
        return RewardStats(count, zeros, zeros)
    mean = jnp.mean(rewards, axis=axis)
    m2 = jnp.sum((rewards - jnp.expand_dims(mean, axis)) ** 2, axis=axis)
    return RewardStats(count, mean, m2)


def add_reward(stats: RewardStats, reward, weight=1) -> RewardStats:
    r"""Add one reward to ``stats`` by Welford's recursion, elementwise.

    .. math::

        n' = n + 1, \qquad \bar r' = \bar r + \frac{r - \bar r}{n'}, \qquad
        m_2' = m_2 + (r - \bar r)(r - \bar r').

    Parameters
    ----------
    stats : RewardStats
        The statistics so far.
    reward : array
        The new reward, broadcast against ``stats``.
    weight : array of {0, 1}, optional
        Where 0 the statistics are left unchanged (a masked update, so one
        pair of a ``[states, actions]`` table can be updated without
        indexing). Default 1.

    Returns
    -------
    RewardStats

    Raises
    ------
    TypeError
        When ``stats`` is not a :class:`RewardStats`.
    ValueError
        When concrete ``stats`` are invalid (:meth:`RewardStats.validate`),
        ``reward`` is not finite or ``weight`` is not 0 or 1.
    """
    if not isinstance(stats, RewardStats):
        raise TypeError(f"stats must be RewardStats (count, mean, m2); got {type(stats).__name__}")
    stats.validate()
    check_finite("reward", reward)
    check_weight("weight", weight)
    count, mean, m2 = stats
    weight = jnp.asarray(weight, dtype=_float_dtype(mean))
    new_count = count + weight
    delta = reward - mean
    # A masked entry keeps count 0 -> avoid 0/0 by dividing by max(n', 1).
    new_mean = mean + weight * delta / jnp.maximum(new_count, 1)
    new_m2 = m2 + weight * delta * (reward - new_mean)
    return RewardStats(new_count, new_mean, new_m2)


def merge_stats(a: RewardStats, b: RewardStats) -> RewardStats:
    r"""Merge the statistics of two disjoint sets of rewards (Chan et al. 1979).

    .. math::

        n = n_a + n_b, \qquad \delta = \bar r_b - \bar r_a, \qquad
        \bar r = \bar r_a + \delta \frac{n_b}{n}, \qquad
        m_2 = m_{2,a} + m_{2,b} + \delta^2 \frac{n_a n_b}{n}.

    The merge is exact: merging then adding equals adding everything at once.
    """
    count = a.count + b.count
    delta = b.mean - a.mean
    safe = jnp.maximum(count, 1)
    mean = jnp.where(count > 0, a.mean + delta * (b.count / safe), 0.0)
    m2 = a.m2 + b.m2 + delta**2 * (a.count * b.count / safe)
    return RewardStats(count, mean, m2)


def posterior(prior: NormalGamma, stats: RewardStats) -> NormalGamma:
    r"""Conjugate normal-gamma update (DeGroot 1970, section 9.6).

    .. math::

        \theta' = \frac{\tau\theta + n\bar r}{\tau + n}, \quad
        \tau' = \tau + n, \quad
        \alpha' = \alpha + \frac n2, \quad
        \beta' = \beta + \frac{m_2}{2} + \frac{\tau n (\bar r - \theta)^2}{2(\tau + n)}.

    Parameters
    ----------
    prior : NormalGamma
        Prior parameters, broadcast against ``stats``.
    stats : RewardStats
        Sufficient statistics of the observed rewards.

    Returns
    -------
    NormalGamma
        The posterior, of the broadcast shape.

    Raises
    ------
    ValueError
        When concrete prior parameters or statistics are invalid (see
        :meth:`NormalGamma.validate` and :meth:`RewardStats.validate`), or the
        prior and the statistics do not broadcast.
    """
    prior.validate()
    stats.validate()
    check_broadcastable(
        ("prior.theta", "prior.tau", "prior.alpha", "prior.beta", "stats.count", "stats.mean", "stats.m2"),
        *prior,
        *stats,
    )
    return _posterior(prior, stats)


@jax.jit
def _posterior(prior: NormalGamma, stats: RewardStats) -> NormalGamma:
    """:func:`posterior` of checked arguments, one compiled program per shape."""
    theta, tau, alpha, beta = prior
    n, rbar, m2 = stats
    tau_post = tau + n
    theta_post = (tau * theta + n * rbar) / tau_post
    alpha_post = alpha + n / 2
    beta_post = beta + m2 / 2 + tau * n * (rbar - theta) ** 2 / (2 * tau_post)
    return NormalGamma(theta_post, tau_post, alpha_post, beta_post)


def mean_marginal(ng: NormalGamma) -> dist.StudentT:
    r"""Marginal law of the mean :math:`M`.

    .. math::

        M \sim t_{2\alpha}\!\left(\theta, \sqrt{\beta / (\alpha\tau)}\right).
    """
    ng.validate()
    theta, tau, alpha, beta = ng
    return dist.StudentT(2 * alpha, theta, jnp.sqrt(beta / (alpha * tau)))


def predictive(ng: NormalGamma, num=1) -> dist.StudentT:
    r"""Posterior predictive of the mean of ``num`` new rewards.

    .. math::

        \bar r_{\mathrm{new}} \sim t_{2\alpha}\!\left(\theta,
        \sqrt{\frac{\beta}{\alpha}\left(\frac1\tau + \frac1{\mathrm{num}}\right)}\right);

    with ``num = 1`` the scale is :math:`\sqrt{\beta(\tau+1)/(\alpha\tau)}`, the
    predictive of one new reward.

    Raises
    ------
    ValueError
        When a concrete ``num`` is not positive.
    """
    ng.validate()
    check_positive("num", num)
    theta, tau, alpha, beta = ng
    return dist.StudentT(2 * alpha, theta, jnp.sqrt(beta / alpha * (1 / tau + 1 / num)))


@jax.jit
def mean_variance(ng: NormalGamma):
    r"""Posterior variance of the mean, :math:`\mathrm{Var}[M] = \beta / (\tau(\alpha - 1))`.

    Infinite where :math:`\alpha \le 1`.
    """
    _, tau, alpha, beta = ng
    return jnp.where(alpha > 1, beta / (tau * jnp.where(alpha > 1, alpha - 1, 1)), jnp.inf)


@jax.jit
def variance_mean(ng: NormalGamma):
    r"""Posterior mean of the reward variance, :math:`E[\sigma^2] = E[1/\lambda] = \beta / (\alpha - 1)`.

    Infinite where :math:`\alpha \le 1`.
    """
    _, _, alpha, beta = ng
    return jnp.where(alpha > 1, beta / jnp.where(alpha > 1, alpha - 1, 1), jnp.inf)


def precision_mean(ng: NormalGamma):
    r""":math:`E[\lambda] = \alpha / \beta`."""
    return ng.alpha / ng.beta


def precision_variance(ng: NormalGamma):
    r""":math:`\mathrm{Var}[\lambda] = \alpha / \beta^2`."""
    return ng.alpha / ng.beta**2



#: Above this shape the asymptotic series of :func:`log_gamma_half_ratio` is
#: exact to rounding in float64 (its first omitted term is below 2e-15 there).
SERIES_FROM = 20.0


def log_gamma_half_ratio(a, *, series_only: bool = False):
    r""":math:`\log\Gamma(a + \tfrac12) - \log\Gamma(a)`, the normaliser of a Student-t of :math:`2a` degrees of freedom.

    For :math:`a \ge 20` it is the asymptotic series (Abramowitz and Stegun 6.1.47)

    .. math::

        \tfrac12\log a - \frac1{8a} + \frac1{192a^3} - \frac1{640a^5} + \frac{17}{14336a^7},

    because the difference of two log-gamma values of order :math:`a\log a`
    loses :math:`\log_{10}(a \log a)` digits: in float32 a library shape of
    5,000 would carry an error of 0.005 nats into every term. Below 20 the
    log-gamma functions are used directly.

    ``series_only=True`` (static) is for a caller that knows every
    :math:`a \ge 20`: it returns the same values without evaluating the
    log-gamma branch, which an elementwise choice computes everywhere (two
    log-gamma calls per element, about a seventh of a localization step).
    """
    return _log_gamma_half_ratio(jnp.asarray(a, dtype=_float_dtype(a)), series_only)


@partial(jax.jit, static_argnums=1)
def _log_gamma_half_ratio(a, series_only):
    """:func:`log_gamma_half_ratio` of a float array, one compiled program per shape (not one per operation when eager)."""
    large = jnp.maximum(a, SERIES_FROM)
    inv = 1 / large
    inv2 = inv * inv
    series = 0.5 * jnp.log(large) - inv * (1 / 8 - inv2 * (1 / 192 - inv2 * (1 / 640 - inv2 * 17 / 14336)))
    if series_only:
        return series
    small = jnp.minimum(a, SERIES_FROM)
    direct = gammaln(small + 0.5) - gammaln(small)
    return jnp.where(a >= SERIES_FROM, series, direct)


def log_marginal_likelihood(prior: NormalGamma, stats: RewardStats):
    r"""Log marginal likelihood of rewards under the normal-gamma model: the ratio of its normalising constants.

    Integrating :math:`(M, \lambda) \sim \mathrm{NG}(\theta, \tau, \alpha, \beta)`
    out of :math:`n` rewards :math:`r_j \sim \mathcal N(M, 1/\lambda)` with
    statistics :math:`(n, \bar r, m_2)` and posterior
    :math:`(\theta', \tau', \alpha', \beta')` (:func:`posterior`) gives

    .. math::

        \log p(r_1, \dots, r_n) = \log\Gamma(\alpha') - \log\Gamma(\alpha)
        + \alpha\log\beta - \alpha'\log\beta'
        + \tfrac12\log\frac{\tau}{\tau'} - \frac n2 \log(2\pi)

    (DeGroot 1970, section 9.6; it is 0 for :math:`n = 0`). It depends on the
    rewards only through their statistics, and equals the product of the
    one-step predictives :func:`log_predictive_density` in any order.

    Raises
    ------
    ValueError
        As :func:`posterior`.
    """
    post = posterior(prior, stats)
    theta, tau, alpha, beta = prior
    return (
        gammaln(post.alpha)
        - gammaln(alpha)
        + alpha * jnp.log(beta)
        - post.alpha * jnp.log(post.beta)
        + 0.5 * (jnp.log(tau) - jnp.log(post.tau))
        - 0.5 * stats.count * jnp.log(2 * jnp.pi)
    )


def log_predictive_density(ng: NormalGamma, reward, *, series_only: bool = False, log_ratio=None):
    r"""Log density of one new reward under the predictive of ``ng``.

    .. math::

        \log t_{2\alpha}\!\left(r;\ \theta,\ \sqrt{\beta(\tau + 1)/(\alpha\tau)}\right)
        = \log\frac{\Gamma(\alpha + \frac12)}{\Gamma(\alpha)}
        - \frac12\log\frac{2\pi\beta(\tau + 1)}{\tau}
        - \left(\alpha + \frac12\right)\log\!\left(1 + \frac{\tau (r - \theta)^2}{2\beta(\tau + 1)}\right),

    with the normaliser from :func:`log_gamma_half_ratio` (``series_only``: every
    :math:`\alpha \ge 20`, passed on), or ``log_ratio`` where the caller has
    it already (the tracking filter looks it up by count).
    """
    theta, tau, alpha, beta = ng
    spread = 2 * beta * (tau + 1) / tau
    if log_ratio is None:
        log_ratio = log_gamma_half_ratio(alpha, series_only=series_only)
    return (
        log_ratio
        - 0.5 * jnp.log(jnp.pi * spread)
        - (alpha + 0.5) * jnp.log1p((reward - theta) ** 2 / spread)
    )


def sample_reward_stats(key, ng: NormalGamma, count):
    r"""Draw :math:`(M, \lambda)` from ``ng`` and the statistics of ``count`` rewards from them, elementwise.

    .. math::

        \lambda \sim \mathrm{Gamma}(\alpha, \beta), \quad
        M \mid \lambda \sim \mathcal N(\theta, 1/(\tau\lambda)), \quad
        \bar r \sim \mathcal N(M, 1/(n\lambda)), \quad
        m_2 \sim \chi^2_{n-1} / \lambda,

    independent given :math:`(M, \lambda)` (Cochran's theorem): exactly the law
    of :func:`reward_stats` of :math:`n` rewards :math:`r_j \sim \mathcal N(M,
    1/\lambda)`, drawn in ``O(1)`` per element whatever :math:`n`. Where
    :math:`n = 0` the statistics are 0.

    Parameters
    ----------
    key : jax.random key
    ng : NormalGamma
        The law of :math:`(M, \lambda)`, broadcasting against ``count``.
    count : array
        :math:`n \ge 0` rewards per element (integer-valued).

    Returns
    -------
    (mean, precision, stats) : (array, array, RewardStats)
        The drawn :math:`M`, :math:`\lambda` and the statistics.
    """
    theta, tau, alpha, beta = ng
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in (theta, tau, alpha, beta, count)))
    dtype = _float_dtype(theta, count)
    key_lambda, key_mean, key_rbar, key_m2 = jax.random.split(key, 4)
    precision = jax.random.gamma(key_lambda, jnp.broadcast_to(alpha, shape), shape, dtype) / beta
    mean = theta + jax.random.normal(key_mean, shape, dtype) * jax.lax.rsqrt(tau * precision)
    n = jnp.broadcast_to(jnp.asarray(count, dtype), shape)
    safe = jnp.maximum(n, 1)
    rbar = mean + jax.random.normal(key_rbar, shape, dtype) * jax.lax.rsqrt(safe * precision)
    chi2 = jax.random.chisquare(key_m2, jnp.maximum(n - 1, 1), shape, dtype)
    m2 = jnp.where(n >= 2, chi2 / precision, 0.0)
    return mean, precision, RewardStats(n, jnp.where(n > 0, rbar, 0.0), m2)


def __getattr__(name):
    # Renamed to follow the quantity_moment pattern of mean_variance and precision_mean.
    if name == "expected_variance":
        import warnings

        warnings.warn(
            "expected_variance is deprecated; use variance_mean (the same function)", DeprecationWarning, stacklevel=2
        )
        return variance_mean
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
