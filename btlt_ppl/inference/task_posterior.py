r"""Posteriors over tasks: log-sum-exp normalisation, and the library tasks with the novel task :math:`T_{n+1}`.

SPEC sections 3 and 7. :math:`P(T_i \mid \mathrm{data}) \propto P(T_i)\,
P(\mathrm{data} \mid T_i)` from any method's per-task log-likelihoods
(:mod:`btlt_ppl.inference.likelihoods`), normalised in log space.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from btlt_ppl.inference.checks import check_in_open_interval, concrete
from btlt_ppl.inference.likelihoods import btlt_log_likelihood, novel_log_likelihood
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats

__all__ = [
    "check_log_prior",
    "check_prior_novel",
    "log_task_posterior",
    "novelty_posterior",
    "task_posterior",
    "with_novel_prior",
]


def check_prior_novel(prior_novel) -> None:
    """Raise unless ``prior_novel`` is ``None`` or a probability in (0, 1)."""
    if prior_novel is not None:
        check_in_open_interval("prior_novel", prior_novel, 0.0, 1.0)


def check_log_prior(log_prior, num_tasks: int) -> None:
    """Raise unless a concrete ``log_prior`` is ``[num_tasks]`` and normalisable."""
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
        check_log_prior(log_prior, log_joint.shape[-1])
    return _log_task_posterior(log_joint, log_prior)


@jax.jit
def _log_task_posterior(log_joint, log_prior):
    """:func:`log_task_posterior` of checked arguments, one compiled program per shape."""
    if log_prior is not None:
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


def with_novel_prior(log_prior, num_tasks: int, prior_novel, dtype):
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
    check_prior_novel(prior_novel)
    if log_prior is not None:
        check_log_prior(log_prior, log_lik.shape[0])
    prior = with_novel_prior(log_prior, log_lik.shape[0], prior_novel, log_lik.dtype)
    return task_posterior(jnp.append(log_lik, log_lik_novel), prior)
