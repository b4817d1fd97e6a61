r"""Priors for the normal-gamma reward model and for the task identity (SPEC sections 2-3).

The paper draws the prior of :math:`M(s, a)` empirically, from the other pairs
of the same task (the first task) or from the same pair in the other library
tasks (better as the library grows). All empirical priors here are
*moment-matched*: the prior mean and the prior expected reward variance equal
empirical moments, and the strength is a documented pseudo-count.

Pseudo-counts. A normal-gamma prior with parameters :math:`(\theta, \tau,
\alpha, \beta)` is worth :math:`\tau` rewards for the mean and :math:`2\alpha`
rewards for the variance: after :math:`n` rewards the posterior mean is
:math:`(\tau\theta + n\bar r)/(\tau + n)`. The defaults, ``tau = 1`` and
``alpha = 2``, make the prior worth one reward for the mean (so a single
observation already moves :math:`E[M_k]` half-way) and give the smallest
integer shape for which :math:`E[S^2] = \beta/(\alpha - 1)` is finite.
"""

from __future__ import annotations

import jax.numpy as jnp

from btlt_ppl.inference.checks import check_nonnegative, check_positive, concrete
from btlt_ppl.inference.likelihoods import check_library
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, mean_variance, variance_mean

__all__ = [
    "across_library_prior",
    "novel_task_prior",
    "subjective_prior",
    "task_frequency_log_prior",
    "within_task_prior",
]

#: Floor of the empirical reward variance, so that a pair whose rewards are all
#: equal (a wall, a turn) still has a proper gamma prior on its precision
#: (beta > 0). It is the variance of a reward known to about 1e-3.
MIN_VARIANCE = 1e-6


def subjective_prior(theta=0.0, tau=1.0, alpha=2.0, beta=1.0, shape=()) -> NormalGamma:
    r"""A user-given normal-gamma prior, broadcast to ``shape``.

    .. math::

        \lambda \sim \mathrm{Gamma}(\alpha, \beta), \qquad
        M \mid \lambda \sim \mathcal N(\theta, 1/(\tau\lambda)).

    Raises
    ------
    ValueError
        When ``tau``, ``alpha`` or ``beta`` is not positive or ``theta`` not finite.
    """
    ng = NormalGamma(*(jnp.asarray(v, dtype=jnp.result_type(float)) for v in (theta, tau, alpha, beta)))
    ng.validate()
    return NormalGamma(*(jnp.broadcast_to(v, jnp.broadcast_shapes(jnp.shape(v), shape)) for v in ng))


def _moment_matched(mean, variance, tau, alpha) -> NormalGamma:
    r"""Normal-gamma with :math:`\theta` = ``mean`` and :math:`E[S^2]` = ``variance``."""
    check_positive("tau", tau)
    check_positive("alpha", alpha)
    a = concrete(alpha)
    if a is not None and (a <= 1).any():
        raise ValueError(f"alpha must be > 1 so that E[S^2] is finite; got {alpha!r}")
    variance = jnp.maximum(variance, MIN_VARIANCE)
    tau = jnp.broadcast_to(jnp.asarray(tau, mean.dtype), mean.shape)
    alpha = jnp.broadcast_to(jnp.asarray(alpha, mean.dtype), mean.shape)
    return NormalGamma(mean, tau, alpha, (alpha - 1) * variance)


def within_task_prior(stats: RewardStats, tau=1.0, alpha=2.0, axes=(-2, -1)) -> NormalGamma:
    r"""Leave-one-out empirical prior from the other pairs of the same task.

    For each pair :math:`p`, pool the rewards of every *other* pair of the task
    (the statistics over ``axes`` merged exactly, with pair :math:`p` removed by
    the inverse of Chan's merge) into :math:`(n_{-p}, \bar r_{-p}, m_{2,-p})`;
    then

    .. math::

        \theta_p = \bar r_{-p}, \qquad
        E[S_p^2] = \frac{\beta_p}{\alpha - 1} = \frac{m_{2,-p}}{n_{-p} - 1}, \qquad
        \tau_p = \tau .

    Parameters
    ----------
    stats : RewardStats
        The task's statistics, pairs over ``axes`` (default the last two,
        ``[..., states, actions]``).
    tau, alpha : float
        Pseudo-counts (module docstring).
    axes : tuple of int
        The axes that index pairs.
    """
    stats.validate()
    n, rbar, m2 = (jnp.asarray(x, dtype=jnp.result_type(float, x)) for x in stats)
    total_n = jnp.sum(n, axis=axes, keepdims=True)
    total_sum = jnp.sum(n * rbar, axis=axes, keepdims=True)
    total_mean = total_sum / jnp.maximum(total_n, 1)
    total_m2 = jnp.sum(m2 + n * (rbar - total_mean) ** 2, axis=axes, keepdims=True)
    loo_n = total_n - n
    safe = jnp.maximum(loo_n, 1)
    loo_mean = (total_sum - n * rbar) / safe
    # Inverse of Chan's merge: M2_total = M2_loo + m2_p + delta^2 n_loo n_p / N.
    delta = rbar - loo_mean
    loo_m2 = total_m2 - m2 - delta**2 * loo_n * n / jnp.maximum(total_n, 1)
    loo_var = jnp.maximum(loo_m2, 0) / jnp.maximum(loo_n - 1, 1)
    return _moment_matched(loo_mean, loo_var, tau, alpha)


def across_library_prior(
    library: NormalGamma, tau="moment", alpha=2.0, axis: int = 0, tau_range=(1e-2, 1e4)
) -> NormalGamma:
    r"""Empirical prior for a target pair from the same pair in every library task.

    With library posteriors :math:`(\theta_i, \tau_i, \alpha_i, \beta_i)` of
    tasks :math:`i = 1..n` for one pair,

    .. math::

        \theta_0 = \frac1n\sum_i \theta_i, \qquad
        E[S_0^2] = \frac1n\sum_i E[S_i^2], \qquad
        v_0 = \frac1n\sum_i(\theta_i - \theta_0)^2 + \frac1n\sum_i \mathrm{Var}[M_i],

    :math:`\alpha_0 = \alpha` and :math:`\beta_0 = (\alpha - 1) E[S_0^2]`, so
    the prior's expected reward variance is the library's average.

    The pseudo-count :math:`\tau_0`:

    - ``tau="moment"`` (default) moment-matches the spread of the means as
      well: the prior variance of the mean, :math:`\mathrm{Var}[M] =
      E[S^2]/\tau_0`, equals :math:`v_0`, the variance of a pair's mean across
      the library, so :math:`\tau_0 = E[S_0^2] / v_0`, clipped to
      ``tau_range``. Pairs on which the tasks agree (walls, backward moves,
      rare slips) get a large :math:`\tau_0`, a strong prior; goal pairs,
      whose means differ between tasks, a weak one: the paper's "strong priors
      on uniform payoffs, weaker priors on other states".
    - a number uses that pseudo-count everywhere (the validation suites sweep
      it as :math:`\tau_0`).

    Parameters
    ----------
    library : NormalGamma
        Library posteriors with the task axis at ``axis``; every ``alpha_i > 1``.
    tau : "moment" or float
        The pseudo-count rule.
    alpha : float
        Shape of the prior precision (> 1).
    tau_range : (float, float)
        Clip of the moment-matched pseudo-count.
    """
    library.validate()
    alpha_lib = concrete(library.alpha)
    if alpha_lib is not None and (alpha_lib <= 1).any():
        raise ValueError("library alpha must be > 1 everywhere, where E[S^2] is defined")
    theta0 = jnp.mean(library.theta, axis=axis)
    variance = jnp.mean(variance_mean(library), axis=axis)
    if isinstance(tau, str):
        if tau != "moment":
            raise ValueError(f"tau must be 'moment' or a positive number; got {tau!r}")
        low, high = tau_range
        check_positive("tau_range", jnp.asarray([low, high - low]))
        spread = jnp.mean((library.theta - jnp.expand_dims(theta0, axis)) ** 2, axis=axis)
        spread = spread + jnp.mean(mean_variance(library), axis=axis)
        tau = jnp.clip(jnp.maximum(variance, MIN_VARIANCE) / spread, low, high)
    return _moment_matched(theta0, variance, tau, alpha)


def task_frequency_log_prior(counts, concentration=1.0):
    r"""Log prior over library tasks from how often each has been met.

    The posterior predictive of a Dirichlet(:math:`c`) with the observed counts
    :math:`m_i` of each task:

    .. math::

        \log P(T_i) = \log\frac{m_i + c}{\sum_j (m_j + c)} .

    ``concentration = 1`` is Laplace's rule; with no counts the prior is uniform.

    Raises
    ------
    ValueError
        When a count is negative or the concentration is not positive.
    """
    check_nonnegative("counts", counts)
    check_positive("concentration", concentration)
    counts = jnp.asarray(counts, dtype=jnp.result_type(float))
    if counts.ndim != 1 or counts.shape[0] == 0:
        raise ValueError(f"counts must be a non-empty 1-D array of task counts; got shape {counts.shape}")
    weights = counts + concentration
    return jnp.log(weights) - jnp.log(jnp.sum(weights))


def novel_task_prior(library: NormalGamma, tau="moment") -> NormalGamma:
    r"""The law of a new task's per-pair reward model: across-library, with a moment-matched shape.

    :func:`across_library_prior` with :math:`\tau_0` as given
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
        :math:`\tau_0` of :func:`across_library_prior`.
    """
    check_library(library, need_variance=True)
    variance = variance_mean(library)
    mean = jnp.mean(variance, axis=0)
    spread = jnp.var(variance, axis=0)
    ceiling = jnp.min(jnp.broadcast_to(library.alpha, variance.shape), axis=0)
    ratio = mean**2 / jnp.maximum(spread, jnp.finfo(mean.dtype).tiny)
    alpha0 = jnp.clip(2 + ratio, 2.0, jnp.maximum(ceiling, 2.0))
    return across_library_prior(library, tau=tau, alpha=alpha0)
