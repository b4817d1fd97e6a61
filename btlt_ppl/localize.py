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

References
----------
J. Carroll and K. Seppi, "A Bayesian Technique for Task Localization in
Multiple Goal Markov Decision Processes", ICMLA 2004, sections 3-4.
M. H. DeGroot, *Optimal Statistical Decisions*, McGraw-Hill, 1970, section 9.6.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import gammaln, logsumexp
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

__all__ = [
    "LibraryTables",
    "Localizer",
    "LocalizerState",
    "NoveltyResult",
    "btlt_log_likelihood",
    "log_task_posterior",
    "mse_distance",
    "novelty_test",
    "task_posterior",
    "trivial_bayes_log_likelihood",
]

METHODS = ("btlt", "trivial_bayes")


# --------------------------------------------------------------------------- checks


def _check_min_samples(name: str, min_samples) -> None:
    value = concrete(min_samples)
    if value is None:
        return
    if value.ndim != 0 or not np.issubdtype(value.dtype, np.integer) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1; got {min_samples!r}")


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


def _critical_value(confidence):
    return norm.ppf((1 + jnp.asarray(confidence, dtype=jnp.result_type(float))) / 2)


def _exceeds(tables: LibraryTables, target: NormalGamma, critical_value):
    r""":math:`|z| > c^*`, compared as :math:`d^2 > c^{*2}(\mathrm{Var}[M_k] + \mathrm{Var}[M_i])`.

    The squared form needs no square root or division, which matters in the
    localizer's per-step work; it is also false, not NaN, where a variance is
    infinite.
    """
    total_var = mean_variance(target) + tables.var_mean
    return (target.theta - tables.theta) ** 2 > critical_value**2 * total_var


def _exceed_term(tables: LibraryTables, target: NormalGamma, count, critical_value, min_samples):
    return ((count >= min_samples) & _exceeds(tables, target, critical_value)).astype(jnp.int32)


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


class NoveltyResult(NamedTuple):
    r"""Outcome of the novelty test of the target against one library task :math:`g`.

    Parameters
    ----------
    is_novel : bool array
        True when some tested pair has :math:`|z| >` ``critical_value``.
    z : array
        Per-pair :math:`z`, 0 where the pair is not tested (never NaN).
    tested : bool array
        Per pair, :math:`n_k \ge` ``min_samples``.
    critical_value : array
        :math:`\Phi^{-1}((1 + c)/2)`.
    num_tested : int array
        The number of tested pairs.
    """

    is_novel: jnp.ndarray
    z: jnp.ndarray
    tested: jnp.ndarray
    critical_value: jnp.ndarray
    num_tested: jnp.ndarray


def novelty_test(
    library_task: NormalGamma, target: NormalGamma, count, confidence=0.95, min_samples=7
) -> NoveltyResult:
    r"""Test :math:`H_0: k = g` pair by pair (Carroll & Seppi, section 4).

    For every pair with :math:`n_k \ge` ``min_samples``,

    .. math::

        z = \frac{E[M_k] - E[M_g]}{\sqrt{\mathrm{Var}[M_k] + \mathrm{Var}[M_g]}},
        \qquad \mathrm{Var}[M] = \frac{\beta}{\tau(\alpha - 1)},

    and the target is novel iff some :math:`|z| > \Phi^{-1}((1 + c)/2)`. The
    caller picks :math:`g = \arg\max_i P(T_i)`. The paper's defaults are
    :math:`c = 0.95` and ignoring pairs with 6 or fewer samples. A target pair
    with :math:`\alpha_k \le 1` has infinite variance, hence :math:`z = 0`.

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

    Raises
    ------
    ValueError
        On a shape mismatch, ``confidence`` outside (0, 1), ``min_samples``
        not an integer >= 1, or a library :math:`\alpha \le 1` (named).
    """
    as_library = NormalGamma(*(jnp.asarray(x)[None] for x in library_task))
    shape = _check_library(as_library, need_variance=True)
    target.validate()
    _check_pairs(shape[1:], **{f"target.{k}": v for k, v in target._asdict().items()}, count=count)
    check_in_open_interval("confidence", confidence, 0.0, 1.0)
    _check_min_samples("min_samples", min_samples)
    tables = _tables(library_task)
    critical_value = _critical_value(confidence)
    tested = jnp.broadcast_to(count >= min_samples, shape[1:])
    z = jnp.where(tested, _z_score(tables, target.theta, mean_variance(target)), 0.0)
    return NoveltyResult(
        is_novel=jnp.any(tested & _exceeds(tables, target, critical_value)),
        z=z,
        tested=tested,
        critical_value=critical_value,
        num_tested=jnp.sum(tested),
    )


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
    num_steps : int array
        Rewards seen so far.
    """

    stats: RewardStats
    log_lik_btlt: jnp.ndarray
    log_lik_trivial: jnp.ndarray
    sq_dist_mse: jnp.ndarray
    num_exceed: jnp.ndarray
    num_steps: jnp.ndarray


class _PairTerms(NamedTuple):
    btlt: jnp.ndarray
    trivial: jnp.ndarray
    sq_dist: jnp.ndarray
    exceed: jnp.ndarray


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
    """

    tables: LibraryTables
    target_prior: NormalGamma
    log_prior: jnp.ndarray
    min_samples: jnp.ndarray
    critical_value: jnp.ndarray
    novelty_min_samples: jnp.ndarray

    @classmethod
    def build(
        cls,
        library: NormalGamma,
        target_prior: NormalGamma,
        log_prior=None,
        min_samples=1,
        confidence=0.95,
        novelty_min_samples=7,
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

        Raises
        ------
        ValueError
            On a shape mismatch, a library :math:`\alpha \le 1` (named), a bad
            ``log_prior``, ``confidence`` outside (0, 1), or a threshold that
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
        num_tasks, num_pairs = shape[0], math.prod(shape[1:])
        dtype = jnp.result_type(float, *library)
        if log_prior is None:
            log_prior = jnp.zeros(num_tasks, dtype)
        _check_log_prior(log_prior, num_tasks)
        flat = NormalGamma(
            *(jnp.broadcast_to(x, shape).reshape(num_tasks, num_pairs) for x in library)
        )
        tables = LibraryTables(*(x.T for x in _tables(flat)))
        prior = NormalGamma(
            *(jnp.broadcast_to(x, shape[1:]).reshape(num_pairs) for x in target_prior)
        )
        return cls(
            tables=tables,
            target_prior=prior,
            log_prior=log_task_posterior(jnp.asarray(log_prior, dtype)),
            min_samples=jnp.asarray(min_samples),
            critical_value=_critical_value(confidence),
            novelty_min_samples=jnp.asarray(novelty_min_samples),
        )

    @property
    def num_pairs(self) -> int:
        """``P``, the number of flat pairs."""
        return self.tables.theta.shape[0]

    @property
    def num_tasks(self) -> int:
        """The number of library tasks."""
        return self.tables.theta.shape[1]

    def _terms(self, tables: LibraryTables, prior: NormalGamma, stats: RewardStats) -> _PairTerms:
        # Broadcasting rule: ``tables`` is [..., n_tasks], prior and stats [...].
        stats_b = RewardStats(*(x[..., None] for x in stats))
        target = posterior(NormalGamma(*(x[..., None] for x in prior)), stats_b)
        return _PairTerms(
            btlt=_btlt_term(tables, target.theta, stats_b.count, self.min_samples),
            trivial=_trivial_term(tables, stats_b, self.min_samples),
            sq_dist=_sq_dist_term(tables, target.theta, stats_b.count, self.min_samples),
            exceed=_exceed_term(
                tables, target, stats_b.count, self.critical_value, self.novelty_min_samples
            ),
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
        old_stats = RewardStats(*(x[pair] for x in state.stats))
        new_stats = add_reward(old_stats, reward)
        old = self._terms(row, prior, old_stats)
        new = self._terms(row, prior, new_stats)
        return LocalizerState(
            stats=RewardStats(*(x.at[pair].set(v) for x, v in zip(state.stats, new_stats))),
            log_lik_btlt=state.log_lik_btlt + (new.btlt - old.btlt),
            log_lik_trivial=state.log_lik_trivial + (new.trivial - old.trivial),
            sq_dist_mse=state.sq_dist_mse + (new.sq_dist - old.sq_dist),
            num_exceed=state.num_exceed + (new.exceed - old.exceed),
            num_steps=state.num_steps + 1,
        )

    def recompute(self, state: LocalizerState) -> LocalizerState:
        """Every sum recomputed from ``state.stats`` over all pairs, ``O(n_tasks P)``."""
        terms = self._terms(self.tables, self.target_prior, state.stats)
        btlt, trivial, sq_dist, exceed = (jnp.sum(x, axis=0, dtype=x.dtype) for x in terms)
        return state._replace(
            log_lik_btlt=btlt, log_lik_trivial=trivial, sq_dist_mse=sq_dist, num_exceed=exceed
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
