r"""The anytime localizer: every method's evidence, updated in ``O(n_tasks)`` per reward (SPEC section 3).

One reward changes the statistics of one key, so each running sum in
:class:`LocalizerState` (BTLT, Trivial Bayes, the generative model, MSE, the
novelty test's rejections, the novel task :math:`T_{n+1}`) is updated by
removing that key's old term and adding its new one, with the per-key terms of
:mod:`btlt_ppl.inference.likelihoods` and :mod:`btlt_ppl.inference.novelty`;
:meth:`Localizer.recompute` sums the same terms over all keys.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import checkify

from btlt_ppl.inference.checks import check_count, check_finite, check_in_open_interval, check_index, concrete
from btlt_ppl.inference.likelihoods import (
    LibraryTables,
    btlt_term,
    check_library,
    check_pairs,
    check_statistic,
    generative_increment,
    generative_term,
    library_tables,
    novel_term,
    sq_dist_term,
    trivial_term,
)
from btlt_ppl.inference.normal_gamma import (
    SERIES_FROM,
    NormalGamma,
    RewardStats,
    add_reward,
    empty_stats,
    posterior,
)
from btlt_ppl.inference.novelty import (
    Contrast,
    NoveltyResult,
    check_correction,
    critical_z,
    exceeds,
    novelty_decision,
    null_contrast,
    t_p_value,
)
from btlt_ppl.inference.priors import novel_task_prior
from btlt_ppl.inference.task_posterior import (
    check_log_prior,
    check_prior_novel,
    log_task_posterior,
    with_novel_prior,
)

__all__ = ["METHODS", "POSTERIOR_METHODS", "Localizer", "LocalizerState", "RunningCompensation"]

#: Methods that give task probabilities.
POSTERIOR_METHODS = ("btlt", "trivial_bayes", "generative")
#: Every method that ranks the library tasks: the posterior methods and the
#: paper's MSE distance (which gives only an argmin).
METHODS = POSTERIOR_METHODS + ("mse",)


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
    compensation : RunningCompensation
        Kahan's compensation of each floating-point sum (all 0 when the
        localizer is built with ``compensated=False``).
    """

    stats: RewardStats
    log_lik_btlt: jnp.ndarray
    log_lik_trivial: jnp.ndarray
    log_lik_generative: jnp.ndarray
    sq_dist_mse: jnp.ndarray
    num_exceed: jnp.ndarray
    log_lik_novel: jnp.ndarray
    num_steps: jnp.ndarray
    compensation: RunningCompensation


def _all_at_least(values, bound) -> bool:
    """Whether concrete ``values`` are all at least ``bound``; False for tracers."""
    values = concrete(values)
    return values is not None and bool(np.all(values >= bound))


def _unpack_priors(priors) -> tuple[NormalGamma, NormalGamma]:
    """The target prior and the new-task law from :attr:`Localizer.pair_priors` (``[..., 8]``)."""
    fields = jnp.unstack(priors, axis=-1)
    return NormalGamma(*fields[:4]), NormalGamma(*fields[4:])


def _first_extreme(x, extreme):
    """The index of the first ``extreme(x)`` over the last axis, a NaN counting as the extreme (NumPy's rule)."""
    x = jnp.asarray(x)
    hit = (x == extreme(x, axis=-1, keepdims=True)) | jnp.isnan(x)
    return jnp.min(jnp.where(hit, jnp.arange(x.shape[-1]), x.shape[-1]), axis=-1)


def first_argmax(x):
    """``jnp.argmax(x, axis=-1)``, by one maximum and one minimum of indices: the first maximum, a NaN counting as the maximum.

    The same index as ``jnp.argmax`` (NumPy's rule), from two plain
    reductions: XLA lowers ``argmax`` to a reduction over (value, index)
    pairs, which its CPU backend does not vectorise; on ``[seeds, 14]``
    the four per-step answers of a rollout cost it 124 ns per agent-step,
    a fifth of the step.
    """
    return _first_extreme(x, jnp.max)


def first_argmin(x):
    """``jnp.argmin(x, axis=-1)`` as :func:`first_argmax` computes ``argmax``: the first minimum, a NaN counting as the minimum."""
    return _first_extreme(x, jnp.min)


def _kahan_add(total, compensation, value):
    r"""Add :math:`x` to a Kahan sum :math:`(s, c)`, :math:`c` the amount :math:`s` holds beyond the exact sum.

    .. math::

        y = x \ominus c, \quad t = s \oplus y, \quad
        c' = (t \ominus s) \ominus y, \quad s' = t.

    The error after :math:`N` additions is at most
    :math:`2\epsilon|S| + O(N\epsilon^2)\sum_j|x_j|` (Higham, *Accuracy and
    Stability of Numerical Algorithms*, section 4.3), against
    :math:`O(N\epsilon)\sum_j|x_j|` for the plain running sum.
    """
    addend = value - compensation
    new_total = total + addend
    return new_total, (new_total - total) - addend


def _offsets(total, compensation, extreme=jnp.max):
    r"""Kahan sums :math:`(s_i, c_i)` as offsets from their maximum: :math:`(s_i - m) - c_i`, :math:`m = \max_j s_j`.

    The exact sum is :math:`S_i = s_i - c_i` to within Kahan's small second
    term, and :math:`s_i - m` is exact for every :math:`s_i` within a factor of
    2 of :math:`m` (Sterbenz's lemma), which holds for every task whose
    posterior is not negligible. So the offsets :math:`S_i - m`, all that a
    posterior or an argmax needs, carry the sums' low parts: in float32 they
    stay within about :math:`\epsilon |S_i - m|` of the exact offsets, where
    :math:`s_i` alone is half an ulp of :math:`|S_i|` off (0.031 nats at
    :math:`|S| = 10^6`). A distance, whose smallest entries matter, is
    anchored at its minimum instead (``extreme=jnp.min``).
    """
    anchor = jax.lax.stop_gradient(extreme(total, axis=-1, keepdims=True))
    return (total - anchor) - compensation


class RunningCompensation(NamedTuple):
    r"""Kahan compensation of the localizer's floating-point running sums, each shaped like its sum.

    Parameters
    ----------
    btlt, trivial, generative, sq_dist : array
        ``[n_tasks]``, for ``log_lik_btlt``, ``log_lik_trivial``,
        ``log_lik_generative`` and ``sq_dist_mse``.
    novel : array
        Scalar, for ``log_lik_novel``.
    """

    btlt: jnp.ndarray
    trivial: jnp.ndarray
    generative: jnp.ndarray
    sq_dist: jnp.ndarray
    novel: jnp.ndarray


class _PairTerms(NamedTuple):
    btlt: jnp.ndarray
    trivial: jnp.ndarray
    sq_dist: jnp.ndarray
    exceed: jnp.ndarray
    novel: jnp.ndarray


#: The task axis of :attr:`Localizer.rows` is padded to a multiple of this
#: (8 float32 or float64 lanes cover AVX2 and AVX-512 vectors), so that an
#: update's per-task terms fill whole vectors (:meth:`Localizer.update`).
TASK_PAD = 8
_STATIC_FIELDS = ("statistic", "correction", "compensated", "large_shapes")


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
    term) in a plain running sum. In float64 this stays orders of magnitude
    below 1e-9 relative to the sums over thousands of steps (tested). With
    ``compensated=True`` (the default below float64) each sum is a Kahan sum
    of the differences :math:`t_{\mathrm{new}} - t_{\mathrm{old}}`, so the
    error of the accumulation stays :math:`2\epsilon|S| + O(N\epsilon^2)\sum|x|`
    instead of growing with the number of updates :math:`N`. The posteriors,
    :meth:`best_task` and :meth:`distance_offsets` then read each sum with its
    low part, as an offset from the largest (:func:`_offsets`): a float32 sum
    of :math:`10^6` rewards is itself only good to half an ulp of :math:`|S|`
    (0.031 nats at :math:`10^6`), its offsets to about :math:`10^{-4}` nats.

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
    rows : array
        ``[P, len(LibraryTables._fields), n_padded]``: the library's
        :class:`LibraryTables`, packed **pair-major** so that an update reads
        one contiguous block per reward (one gather instead of one per field:
        with a million keys ten separate rows cost about 2.6 times as much,
        measured), with the task axis padded to a multiple of
        :data:`TASK_PAD` by repeating the last task (the padding is computed
        and cut away, never summed). The :attr:`tables` property unpacks them.
    pair_priors : array
        ``[P, 8]``: the target's prior per flat pair (:attr:`target_prior`),
        then the law of a new task (:attr:`novel_prior`), packed the same way.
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
    pair_level : array
        :math:`(1 - c)/m`, the per-pair level of the Student-t :math:`p_t`
        of a corrected test (unused when ``correction="none"``).
    statistic : {"sample_mean", "posterior_mean"}
        What BTLT, :math:`T_{n+1}` and the novelty test score (static).
    correction : {"none", "bonferroni", "holm"}
        The running novelty test (static).
    compensated : bool
        Whether the running sums are Kahan sums (static).
    large_shapes : bool
        Whether every library shape :math:`\alpha_i` is at least
        :data:`~btlt_ppl.inference.normal_gamma.SERIES_FROM` (static, found by
        :meth:`build` from a concrete library), so that the generative
        increment's normalisers skip the log-gamma branch: the same values,
        about a seventh less work per step.
    """

    rows: jnp.ndarray
    pair_priors: jnp.ndarray
    log_prior: jnp.ndarray
    min_samples: jnp.ndarray
    critical_value: jnp.ndarray
    novelty_min_samples: jnp.ndarray
    confidence: jnp.ndarray
    log_prior_novel: jnp.ndarray
    pair_level: jnp.ndarray
    statistic: str = "sample_mean"
    correction: str = "none"
    compensated: bool = False
    large_shapes: bool = False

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
        compensated=None,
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
        compensated : bool, optional
            Keep the running sums as Kahan sums (class docstring); default
            True below float64 and False in float64, where the plain sums
            already agree with :meth:`recompute` to about 1e-9.

        Raises
        ------
        ValueError
            On a shape mismatch, a library :math:`\alpha \le 1` (named), a bad
            ``log_prior``, ``confidence`` or ``prior_novel`` outside (0, 1), an
            unknown ``correction`` or ``statistic``, or a threshold or
            ``num_comparisons`` that is not an integer >= 1.
        TypeError
            When ``compensated`` is not a bool or None.
        """
        shape = check_library(library, need_variance=True)
        target_prior.validate()
        check_pairs(
            shape[1:], **{f"target_prior.{k}": v for k, v in target_prior._asdict().items()}
        )
        check_in_open_interval("confidence", confidence, 0.0, 1.0)
        check_count("min_samples", min_samples)
        check_count("novelty_min_samples", novelty_min_samples)
        check_correction(correction)
        check_statistic(statistic, target_prior)
        check_prior_novel(prior_novel)
        if compensated is not None and not isinstance(compensated, bool):
            raise TypeError(f"compensated must be a bool or None; got {compensated!r}")
        num_tasks, num_pairs = shape[0], math.prod(shape[1:])
        if num_comparisons is None:
            num_comparisons = num_pairs
        check_count("num_comparisons", num_comparisons)
        dtype = jnp.result_type(float, *library)
        if compensated is None:
            compensated = jnp.finfo(dtype).bits < 64
        if log_prior is None:
            log_prior = jnp.zeros(num_tasks, dtype)
        check_log_prior(log_prior, num_tasks)
        flat = NormalGamma(
            *(jnp.broadcast_to(x, shape).reshape(num_tasks, num_pairs) for x in library)
        )
        rows = jnp.stack([x.T for x in library_tables(flat)], axis=1)
        rows = jnp.pad(rows, ((0, 0), (0, 0), (0, -num_tasks % TASK_PAD)), mode="edge")
        if novel_prior is None:
            novel_prior = novel_task_prior(library)
        novel_prior.validate()
        check_pairs(
            shape[1:], **{f"novel_prior.{k}": v for k, v in novel_prior._asdict().items()}
        )

        def flat_pairs(ng):
            return NormalGamma(
                *(jnp.broadcast_to(jnp.asarray(x, dtype), shape[1:]).reshape(num_pairs) for x in ng)
            )

        corrected = correction != "none"
        return cls(
            rows=rows,
            pair_priors=jnp.stack([*flat_pairs(target_prior), *flat_pairs(novel_prior)], axis=1),
            log_prior=log_task_posterior(jnp.asarray(log_prior, dtype)),
            min_samples=jnp.asarray(min_samples),
            critical_value=critical_z(confidence, num_comparisons if corrected else 1),
            novelty_min_samples=jnp.asarray(novelty_min_samples),
            confidence=jnp.asarray(confidence, dtype),
            log_prior_novel=with_novel_prior(log_prior, num_tasks, prior_novel, dtype),
            pair_level=jnp.asarray((1 - confidence) / num_comparisons if corrected else 0.0, dtype),
            statistic=statistic,
            correction=correction,
            compensated=compensated,
            large_shapes=_all_at_least(library.alpha, SERIES_FROM),
        )

    def replace(self, **changes) -> Localizer:
        """A copy with some fields replaced (:func:`dataclasses.replace`), e.g. to stack settings for ``vmap``."""
        return dataclasses.replace(self, **changes)

    @property
    def tables(self) -> LibraryTables:
        """The library's quantities, ``[P, n_tasks]`` each (unpacked from :attr:`rows`)."""
        return LibraryTables(*jnp.unstack(self.rows[..., : self.num_tasks], axis=1))

    @property
    def target_prior(self) -> NormalGamma:
        """The target's prior per flat pair, ``[P]`` each."""
        return _unpack_priors(self.pair_priors)[0]

    @property
    def novel_prior(self) -> NormalGamma:
        """The law of a new task per flat pair, ``[P]`` each."""
        return _unpack_priors(self.pair_priors)[1]

    def _pair(self, pair):
        """Key ``pair``'s library row (padded, ``[n_padded]``), target prior and new-task law (scalars): two gathers."""
        # Materialised once: fused into each consumer, the gather would be
        # repeated per use and keep those fusions from vectorising.
        block, priors = jax.lax.optimization_barrier((self.rows[pair], self.pair_priors[pair]))
        return LibraryTables(*jnp.unstack(block, axis=-2)), *_unpack_priors(priors)

    @property
    def num_pairs(self) -> int:
        """``P``, the number of flat pairs."""
        return self.rows.shape[0]

    @property
    def num_tasks(self) -> int:
        """The number of library tasks."""
        return self.log_prior.shape[-1]

    def _rejected(self, contrast: Contrast):
        if self.correction == "none":
            return exceeds(contrast, self.critical_value)
        return t_p_value(contrast) <= self.pair_level

    def _terms(
        self, tables: LibraryTables, prior: NormalGamma, novel: NormalGamma, stats: RewardStats
    ) -> _PairTerms:
        # Broadcasting rule: ``tables`` is [..., n_tasks], prior and stats [...].
        stats_b = RewardStats(*(x[..., None] for x in stats))
        target = posterior(NormalGamma(*(x[..., None] for x in prior)), stats_b)
        scored = stats_b.mean if self.statistic == "sample_mean" else target.theta
        return _PairTerms(
            btlt=btlt_term(tables, scored, stats_b.count, self.min_samples),
            trivial=trivial_term(tables, stats_b, self.min_samples),
            sq_dist=sq_dist_term(tables, target.theta, stats_b.count, self.min_samples),
            exceed=self._exceed(tables, stats_b, target),
            novel=novel_term(novel, scored[..., 0], stats.count, self.min_samples),
        )

    def _unpad(self, terms: _PairTerms) -> _PairTerms:
        """The per-task terms of the real tasks (``novel`` has no task axis)."""
        n = self.num_tasks
        return terms._replace(**{k: getattr(terms, k)[..., :n] for k in ("btlt", "trivial", "sq_dist", "exceed")})

    def _exceed(self, tables: LibraryTables, stats_b: RewardStats, target: NormalGamma):
        contrast = null_contrast(tables, stats_b, target, self.statistic)
        tested = stats_b.count >= self.novelty_min_samples
        return (tested & self._rejected(contrast)).astype(jnp.int32)

    def rejections(self, pair, stats: RewardStats):
        r"""``[n_tasks]`` int32: 1 where the running novelty test rejects key ``pair``'s statistics ``stats`` against task :math:`i`.

        The term of ``pair`` in :attr:`LocalizerState.num_exceed`: the key is
        tested (:math:`n_k \ge` ``novelty_min_samples``) and its contrast
        with task :math:`i` is rejected at this localizer's level. ``stats``
        are one key's scalar :class:`RewardStats`. It depends only on the
        novelty-test fields (``critical_value``, ``novelty_min_samples``,
        ``pair_level``, ``correction``) beside the key's statistics, so a
        ``vmap`` over settings made with :meth:`replace` shares the contrast
        (see :func:`~btlt_ppl.learning.rollout.replay_novelty`). Unchecked
        (jittable).
        """
        row, prior, _ = self._pair(pair)
        prior = NormalGamma(*(x[..., None] for x in prior))
        stats_b = RewardStats(*(jnp.asarray(x)[..., None] for x in stats))
        return self._exceed(row, stats_b, posterior(prior, stats_b))[..., : self.num_tasks]

    def init(self) -> LocalizerState:
        """The state before any reward: empty statistics, all sums 0."""
        dtype = self.rows.dtype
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
            compensation=RunningCompensation(zeros, zeros, zeros, zeros, jnp.zeros((), dtype)),
        )

    def update(self, state: LocalizerState, pair, reward) -> LocalizerState:
        r"""Add one reward at flat ``pair``: every sum :math:`\leftarrow` sum :math:`-` old term :math:`+` new term.

        ``O(n_tasks)``; pure and jittable. Concrete arguments are checked
        before tracing; inside a caller's own ``jit`` they are tracers and
        unchecked (JAX indexing then clamps or drops an out-of-range ``pair``
        and a NaN ``reward`` propagates): use :meth:`checked_update` there.

        Raises
        ------
        ValueError
            When a concrete ``pair`` is not an integer in ``[0, P)`` or a
            concrete ``reward`` is not one finite number.
        """
        self.check_inputs(pair, reward, scalar=True)
        row, prior, novel = self._pair(pair)
        # The barrier materialises the key's old statistics before the
        # in-place write below: without it XLA re-reads them from the [P]
        # buffers inside several fusions and copies those buffers every step
        # to keep the old values alive, which costs O(P) per reward.
        old_stats = jax.lax.optimization_barrier(RewardStats(*(x[pair] for x in state.stats)))
        new_stats = add_reward(old_stats, reward)
        old = self._terms(row, prior, novel, old_stats)
        new = self._terms(row, prior, novel, new_stats)
        increment = generative_increment(row, old_stats, reward, series_only=self.large_shapes)
        # The terms are computed over the padded task axis, materialised, then
        # cut to the real tasks: fused with the cut, XLA would compute them on
        # the [..., n_tasks] layout, which a vector unit cannot fill when
        # n_tasks is not a multiple of its width (7 times slower at 14 tasks).
        old, new, increment = jax.lax.optimization_barrier((old, new, increment))
        old, new, increment = self._unpad(old), self._unpad(new), increment[..., : self.num_tasks]
        comp = state.compensation
        btlt, comp_btlt = self._accumulate(state.log_lik_btlt, comp.btlt, new.btlt, old.btlt)
        trivial, comp_trivial = self._accumulate(state.log_lik_trivial, comp.trivial, new.trivial, old.trivial)
        sq_dist, comp_sq_dist = self._accumulate(state.sq_dist_mse, comp.sq_dist, new.sq_dist, old.sq_dist)
        novel_sum, comp_novel = self._accumulate(state.log_lik_novel, comp.novel, new.novel, old.novel)
        if self.compensated:
            generative, comp_generative = _kahan_add(state.log_lik_generative, comp.generative, increment)
        else:
            generative, comp_generative = state.log_lik_generative + increment, comp.generative
        return LocalizerState(
            stats=RewardStats(*(x.at[pair].set(v) for x, v in zip(state.stats, new_stats))),
            log_lik_btlt=btlt,
            log_lik_trivial=trivial,
            log_lik_generative=generative,
            sq_dist_mse=sq_dist,
            num_exceed=state.num_exceed + (new.exceed - old.exceed),
            log_lik_novel=novel_sum,
            num_steps=state.num_steps + 1,
            compensation=RunningCompensation(comp_btlt, comp_trivial, comp_generative, comp_sq_dist, comp_novel),
        )

    def check_inputs(self, keys, rewards, *, scalar: bool = False) -> None:
        """Raise unless concrete ``keys`` are flat keys in ``[0, P)`` and ``rewards`` finite numbers of their shape.

        Parameters
        ----------
        keys : int array
            Flat reward keys (``[steps]``, or a scalar when ``scalar``).
        rewards : float array
            One reward per key.
        scalar : bool
            Require one key and one reward.

        Raises
        ------
        ValueError
            Naming ``keys`` (or ``pair``) or ``rewards`` (or ``reward``), the
            allowed range and the first bad entry, or the shapes that differ.
        """
        key_name, reward_name = ("pair", "reward") if scalar else ("keys", "rewards")
        key_value, reward_value = concrete(keys), concrete(rewards)
        if key_value is not None:
            if scalar and (
                key_value.ndim != 0
                or not np.issubdtype(key_value.dtype, np.integer)
                or not 0 <= key_value < self.num_pairs
            ):
                raise ValueError(f"{key_name} must be an integer in [0, {self.num_pairs}); got {keys!r}")
            check_index(key_name, key_value, self.num_pairs)
        if reward_value is not None:
            if reward_value.dtype.kind not in "iuf":
                raise ValueError(f"{reward_name} must be real numbers; got dtype {reward_value.dtype}")
            if scalar and reward_value.ndim != 0:
                raise ValueError(f"{reward_name} must be one number; got shape {reward_value.shape}")
            check_finite(reward_name, reward_value)
        if not scalar and np.shape(keys) != np.shape(rewards):
            raise ValueError(
                f"keys and rewards must have one shape; got keys{np.shape(keys)}, rewards{np.shape(rewards)}"
            )

    def checked_update(self, state: LocalizerState, pair, reward):
        r""":meth:`update` with its argument checks staged into the computation by ``jax.experimental.checkify``.

        Use it inside your own ``jit``, ``vmap`` or ``scan``, where :meth:`update`
        cannot see concrete values. It returns ``(error, state)``; call
        ``error.throw()`` outside the transformation::

            step = jax.jit(localizer.checked_update)
            error, state = step(state, pair, reward)
            error.throw()  # ValueError when pair is outside [0, P) or reward not finite

        Returns
        -------
        error : jax.experimental.checkify.Error
            Raises, on ``throw()``, when ``pair`` is outside ``[0, P)`` or
            ``reward`` is not finite; ``state`` is then not to be used.
        state : LocalizerState
            The updated state.
        """
        return checkify.checkify(self._checked_update)(state, pair, reward)

    def _checked_update(self, state: LocalizerState, pair, reward):
        self.check_inputs(pair, reward, scalar=True)
        pair = jnp.asarray(pair)
        checkify.check(
            (pair >= 0) & (pair < self.num_pairs),
            f"pair must lie in [0, {self.num_pairs}); got {{pair}}",
            pair=pair,
        )
        checkify.check(jnp.isfinite(reward), "reward must be finite; got {reward}", reward=jnp.asarray(reward))
        return self.update(state, pair, reward)

    def _accumulate(self, total, compensation, new, old):
        if not self.compensated:
            return total + (new - old), compensation
        return _kahan_add(total, compensation, new - old)

    def recompute(self, state: LocalizerState) -> LocalizerState:
        """Every sum recomputed from ``state.stats`` over all pairs, ``O(n_tasks P)``."""
        terms = self._terms(self.tables, self.target_prior, self.novel_prior, state.stats)
        btlt, trivial, sq_dist, exceed, novel = (jnp.sum(x, axis=0, dtype=x.dtype) for x in terms)
        stats_b = RewardStats(*(x[:, None] for x in state.stats))
        generative = jnp.sum(generative_term(self.tables, stats_b), axis=0)
        return state._replace(
            log_lik_btlt=btlt,
            log_lik_trivial=trivial,
            log_lik_generative=generative,
            sq_dist_mse=sq_dist,
            num_exceed=exceed,
            log_lik_novel=novel,
            compensation=jax.tree.map(jnp.zeros_like, state.compensation),
        )

    def _exact(self, total, compensation, extreme=jnp.max):
        """A sum as its posterior or argmax reads it: :func:`_offsets` when compensated, else ``total``."""
        return _offsets(total, compensation, extreme) if self.compensated else total

    def _log_likelihood(self, state: LocalizerState, method: str):
        if method not in POSTERIOR_METHODS:
            raise ValueError(f"method must be one of {POSTERIOR_METHODS}; got {method!r}")
        comp = state.compensation
        return self._exact(*{
            "btlt": (state.log_lik_btlt, comp.btlt),
            "trivial_bayes": (state.log_lik_trivial, comp.trivial),
            "generative": (state.log_lik_generative, comp.generative),
        }[method])

    def log_posterior(self, state: LocalizerState, method: str = "btlt"):
        r""":math:`\log P(T_i \mid \mathrm{data})` by ``"btlt"``, ``"trivial_bayes"`` or ``"generative"``, ``[n_tasks]``.

        A compensated localizer (float32 by default) reads its Kahan sums
        as offsets from their maximum, low parts included (:func:`_offsets`),
        so its posterior stays accurate after millions of rewards, where the
        sums themselves hold only float32's half-ulp of :math:`|S|` (0.031
        nats at :math:`10^6`; ``benchmarks/bench_drift.py``).
        """
        return log_task_posterior(self._log_likelihood(state, method), self.log_prior)

    def posterior(self, state: LocalizerState, method: str = "btlt"):
        r""":math:`P(T_i \mid \mathrm{data})`, ``exp`` of :meth:`log_posterior`, ``[n_tasks]``."""
        return jnp.exp(self.log_posterior(state, method))

    def distance_offsets(self, state: LocalizerState):
        r"""MSE's distances less their minimum, :math:`d_i - \min_j d_j`, ``[n_tasks]``: 0 at MSE's best task.

        The distances are read as :meth:`best_task` reads them
        (:meth:`_exact`); compensated, that is :math:`o_i = (s_i - m) - c_i`
        from the rounded minimum :math:`m` (:func:`_offsets`), whose minimum
        is the smallest distance's own :math:`-c_j`, not 0. Taking them once
        more from their minimum, :math:`o_i - \min_j o_j`, rounds only to half
        an ulp of each offset itself, however large the distances have grown.
        """
        distances = self._exact(state.sq_dist_mse, state.compensation.sq_dist, jnp.min)
        return distances - jnp.min(distances)

    def best_task(self, state: LocalizerState, method: str = "btlt"):
        r""":math:`g = \arg\max_i P(T_i)` by a method of :data:`POSTERIOR_METHODS`, or ``"mse"``'s :math:`\arg\min_i d_i`."""
        if method == "mse":
            return first_argmin(self._exact(state.sq_dist_mse, state.compensation.sq_dist, jnp.min))
        if method not in POSTERIOR_METHODS:
            raise ValueError(f"method must be one of {METHODS}; got {method!r}")
        return first_argmax(self._log_likelihood(state, method) + self.log_prior)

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
        check_correction(correction)
        g = self.best_task(state)
        tables = LibraryTables(*self.rows[:, :, g].T)
        target = posterior(self.target_prior, state.stats)
        contrast = null_contrast(tables, state.stats, target, self.statistic)
        return novelty_decision(contrast, state.stats.count, self.confidence, self.novelty_min_samples, correction)

    def novelty_posterior(self, state: LocalizerState):
        r"""``[n_tasks + 1]`` :math:`P(T_i \mid \mathrm{data})`: BTLT's library tasks and :math:`T_{n+1}` last (:func:`novelty_posterior`)."""
        return jnp.exp(self.log_novelty_posterior(state))

    def log_novelty_posterior(self, state: LocalizerState):
        r"""The log of :meth:`novelty_posterior`, read from the sums as :meth:`log_posterior` reads them, ``[n_tasks + 1]``."""
        log_lik = jnp.append(state.log_lik_btlt, state.log_lik_novel)
        if self.compensated:
            log_lik = _offsets(log_lik, jnp.append(state.compensation.btlt, state.compensation.novel))
        return log_task_posterior(log_lik, self.log_prior_novel)

    def prob_novel(self, state: LocalizerState):
        r""":math:`P(T_{n+1} \mid \mathrm{data})`, the Bayesian probability that the target is novel."""
        return self.novelty_posterior(state)[-1]


jax.tree_util.register_dataclass(
    Localizer,
    data_fields=[f.name for f in dataclasses.fields(Localizer) if f.name not in _STATIC_FIELDS],
    meta_fields=list(_STATIC_FIELDS),
)
