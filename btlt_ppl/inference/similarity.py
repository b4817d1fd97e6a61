r"""Similarity discovery: a BTLT-based distance between tasks and a clustering of a library (SPEC section 7).

BTLT separates task :math:`i` from task :math:`j` at pair :math:`p` through the
law of the pair's mean, near-normal with variance :math:`v/n` (SPEC section 3).
The expected log-likelihood ratio that one visit adds, symmetrised over which
task is true, is (normal approximation of the Student-t mean marginals)

.. math::

    \rho_p(i, j) = \tfrac12\left[\mathrm{KL}(i \| j) + \mathrm{KL}(j \| i)\right]_{\text{means}}
    = \frac{(\theta_{ip} - \theta_{jp})^2}{4}\left(\frac1{v_{ip}} + \frac1{v_{jp}}\right),
    \qquad v = E[S^2] = \frac{\beta}{\alpha - 1},

the mean-difference part of the Jeffreys divergence of the two reward laws,
in nats per visit. The task distance is its weighted average over pairs,
:math:`D(i, j) = \sum_p w_p \rho_p / \sum_p w_p`: the evidence per visit BTLT
gathers against the wrong task when pairs are visited with frequencies
:math:`w`. It needs no fully learned task: the variances :math:`v` are reward
variances (they do not shrink with samples, unlike :math:`\mathrm{Var}[M]`,
which is why a Hellinger distance between a partly and a fully learned mean
marginal is large even for equal means), and a partly learned task's pairs are
down-weighted by :func:`informativeness`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.inference.checks import check_nonnegative, concrete
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, mean_variance, posterior, variance_mean

__all__ = ["distance_matrix", "evidence_rate", "informativeness", "target_distances", "task_distance"]


def evidence_rate(library_i: NormalGamma, library_j: NormalGamma):
    r"""Per-pair symmetrised expected log-likelihood ratio per visit, :math:`\rho_p(i, j)` (module docstring).

    Both arguments have every :math:`\alpha > 1`; the result has their broadcast shape.
    """
    delta2 = (library_i.theta - library_j.theta) ** 2
    return delta2 / 4 * (1 / variance_mean(library_i) + 1 / variance_mean(library_j))


def informativeness(post: NormalGamma, prior: NormalGamma):
    r"""How much of a pair's prior uncertainty the data removed: :math:`1 - \mathrm{Var}[M \mid \mathrm{data}] / \mathrm{Var}[M]`, in [0, 1].

    About :math:`n/(\tau_0 + n)` after :math:`n` rewards that agree with the
    prior's variance (less when they surprise it, which raises
    :math:`\beta`): 0 for an unvisited pair, near 1 for a thoroughly learned one. Use it as (a factor of) the
    weights of :func:`task_distance` for a partly learned task.
    """
    ratio = mean_variance(post) / mean_variance(prior)
    return jnp.clip(1 - ratio, 0.0, 1.0)


def task_distance(library_i: NormalGamma, library_j: NormalGamma, weights=None):
    r"""BTLT distance between two tasks: :math:`D(i, j) = \sum_p w_p \rho_p(i, j) / \sum_p w_p`.

    Parameters
    ----------
    library_i, library_j : NormalGamma
        Per-pair posteriors of the two tasks (any common pair shape, e.g.
        ``[S, A]``); a partly learned target's posterior is allowed.
    weights : array, optional
        Non-negative per-pair weights, e.g. visit frequencies times
        :func:`informativeness`; uniform by default.

    Returns
    -------
    array
        The scalar distance in nats per visit; 0 when all weights are 0.

    Raises
    ------
    ValueError
        On a library :math:`\alpha \le 1`, negative weights or shapes that do
        not broadcast.
    """
    for name, ng in (("library_i", library_i), ("library_j", library_j)):
        ng.validate()
        alpha = concrete(ng.alpha)
        if alpha is not None and (alpha <= 1).any():
            raise ValueError(f"{name}.alpha must be > 1, where E[S^2] is defined")
    rate = evidence_rate(library_i, library_j)
    if weights is None:
        return jnp.mean(rate)
    check_nonnegative("weights", weights)
    try:
        weights = jnp.broadcast_to(weights, rate.shape)
    except ValueError:
        raise ValueError(
            f"weights of shape {np.shape(weights)} do not broadcast to the pair shape {rate.shape}"
        ) from None
    total = jnp.sum(weights)
    return jnp.sum(weights * rate) / jnp.where(total > 0, total, 1)


def distance_matrix(library: NormalGamma, weights=None):
    """``[n, n]`` :func:`task_distance` between every two tasks of a ``[n, *pair_shape]`` library."""
    one = lambda a: jax.vmap(lambda b: task_distance(a, b, weights))(library)  # noqa: E731
    return jax.vmap(one)(library)


def target_distances(library: NormalGamma, target_prior: NormalGamma, stats: RewardStats):
    r"""BTLT distance of a partly learned target to every library task, ``[n_tasks]``.

    .. math::

        D(k, i) = \frac{\sum_p w_p\, \rho_p(k, i)}{\sum_p w_p}, \qquad
        w_p = 1 - \frac{\mathrm{Var}[M_{kp} \mid \mathrm{data}]}{\mathrm{Var}[M_{kp}]},

    with :math:`\rho_p` the evidence per visit
    (:func:`evidence_rate`) between the target's
    posterior and task :math:`i`, and :math:`w_p` its
    :func:`informativeness` (0 on unvisited pairs, about
    :math:`n_p/(\tau_0 + n_p)` after :math:`n_p` visits), so only what the
    target has shown counts.

    Parameters
    ----------
    library : NormalGamma
        ``[n_tasks, P]`` posteriors (flat pairs), every :math:`\alpha > 1`.
    target_prior : NormalGamma
        The target's prior per flat pair, ``[P]``, :math:`\alpha > 1`.
    stats : RewardStats
        The target's statistics per flat pair, ``[P]``.
    """
    target = posterior(target_prior, stats)
    weights = informativeness(target, target_prior)
    return jax.vmap(lambda task: task_distance(target, task, weights))(library)
