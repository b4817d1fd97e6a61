r"""Tasks that change without warning: the exact online task-tracking filter (SPEC section 7).

The paper assumes that the agent knows when a new task begins. Here the task
may change at any step, unannounced. The generative task-identity model of
SPEC section 6, extended in time:

.. math::

    T_1 \sim \pi, \qquad
    P(T_t = j \mid T_{t-1} = i) = \begin{cases} 1 - h & j = i \\ h/m & j \ne i \end{cases}

over the :math:`n` library tasks and the novel task :math:`T_{n+1}`
(:math:`m = n` other states; :math:`m = n - 1` without the novel task), with
:math:`\pi_i = (1 - \rho) P(T_i)` for the library and :math:`\pi_{n+1} = \rho`.
Given :math:`T_t` the reward :math:`r_t` at key :math:`k_t` (a pair, or a
transition under transition keys, :mod:`btlt_ppl.envs.keys`) follows

- for a library task :math:`j`, the library's law of a reward at that key, the
  normal-gamma posterior predictive of :math:`\mathrm{NG}(\theta_{jk}, \tau_{jk},
  \alpha_{jk}, \beta_{jk})` (SPEC section 2),

  .. math::

      r_t \mid T_t = j \sim t_{2\alpha_{jk}}\!\left(\theta_{jk},\
      \sqrt{\beta_{jk}(\tau_{jk} + 1)/(\alpha_{jk}\tau_{jk})}\right);

- for the novel task, fresh per-key means drawn at every entry into
  :math:`T_{n+1}` from the across-library prior
  :math:`\mathrm{NG}(\theta_{0k}, \tau_{0k}, \alpha_{0k}, \beta_{0k})`
  (:func:`~btlt_ppl.inference.priors.novel_task_prior`), shared by the rewards of that
  visit (a *run*) at each key: with :math:`e` the step the run entered, the
  reward follows the predictive of the prior updated by the run's earlier
  rewards at the key, :math:`\{r_s : e \le s < t,\ k_s = k_t\}`.

The keys are covariates: in an MGMDP the transitions carry no task
information, so the model conditions on them.

**The library's law.** The library posterior is treated as each task's known
reward law: a library task's rewards are independent given the keys, and the
predictive is not updated by the target's own rewards. Under SPEC section 6's
model, where one :math:`(M, \lambda)` per task and key is shared by every
visit to the task, the target's rewards at a key would sharpen it; with a
thoroughly learned library (:math:`\tau_{jk}` thousands of samples) the
difference is of order (target rewards)/:math:`\tau_{jk}` per key, and
``tests/test_tracking.py`` measures it against brute-force enumeration of that
model. With transition keys the grid world's rewards given the task are then
exactly of this form; with pair keys a slip mixture is scored by the same
Student-t, which is misspecified there (``validation/tracking.py`` measures
the cost).

**The filter** is the forward recursion of this hidden Markov model. The novel
task's predictive depends on when its run entered, so its state carries the
entry time (the run length of Adams and MacKay's changepoint filter): the
states are the :math:`n` library tasks and up to ``num_runs`` novel runs, each
with its own per-key statistics since its entry. One step,

.. math::

    \bar p_t(j) &= (1 - h - h/m)\, p_{t-1}(j) + h/m, \\
    \bar p_t(e) &= (1 - h)\, p_{t-1}(e) \quad (e < t), \qquad
    \bar p_t(t) = \frac hm \sum_{i \le n} p_{t-1}(i), \\
    p(r_t \mid r_{<t}) &= \sum_s \bar p_t(s)\, f_s(r_t), \qquad
    p_t(s) = \bar p_t(s) f_s(r_t) / p(r_t \mid r_{<t}),

where :math:`f_s` is state :math:`s`'s predictive at :math:`k_t` (the first line
uses :math:`\sum_s p_{t-1}(s) = 1`). Its cost is :math:`O(n + R)` per reward
with :math:`R` = ``num_runs``: one gathered row of the library tables and one
predictive per run, whose log-gamma normaliser is read from a table over the
runs' counts at the key (the runs share the key's prior shape); no per-key
work. With ``num_runs`` at least the number of rewards it is exact: its
:math:`\sum_t \log p(r_t \mid r_{<t})` is the log marginal likelihood of the
model (checked against NumPyro's enumeration of
:func:`btlt_ppl.models.tracking.tracking_model` and against brute-force
enumeration of every task path). With fewer it keeps the ``num_runs`` most
probable runs: a new run replaces the least probable one when it is more
probable, and the dropped posterior mass (``TrackerInfo.log_pruned``) is the
approximation's error, measured against the exact filter in the tests.
``num_runs=0`` removes the novel task.

Offline (smoothing, Viterbi, posterior path draws) see
:mod:`btlt_ppl.inference.tracking_offline`, which reads the per-step record of
:func:`forward`.

References
----------
L. R. Rabiner, "A tutorial on hidden Markov models and selected applications in
speech recognition", *Proc. IEEE* 77, 257-286, 1989.
R. P. Adams and D. J. C. MacKay, "Bayesian online changepoint detection",
arXiv:0710.3742, 2007.
M. H. DeGroot, *Optimal Statistical Decisions*, McGraw-Hill, 1970, section 9.6.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from btlt_ppl.inference.checks import check_in_open_interval, concrete
from btlt_ppl.inference.normal_gamma import (
    SERIES_FROM,
    NormalGamma,
    RewardStats,
    add_reward,
    log_gamma_half_ratio,
    log_predictive_density,
    posterior,
)
from btlt_ppl.inference.priors import novel_task_prior
from btlt_ppl.inference.task_posterior import check_log_prior, check_prior_novel, log_task_posterior

__all__ = [
    "Forward",
    "Tracker",
    "TrackerInfo",
    "TrackerState",
    "TrackerTables",
    "forward",
    "switch_log_evidence",
]


class TrackerTables(NamedTuple):
    r"""The library's one-reward predictive per key and task, pair-major ``[P, n_tasks]``.

    :math:`\log t_{2\alpha}(r; \theta, s)` with :math:`\nu s^2 = 2\beta(\tau + 1)/\tau`
    is ``log_norm - power * log1p((r - loc)**2 * inv_spread)``.

    Parameters
    ----------
    loc : array
        :math:`\theta_{jk}`.
    log_norm : array
        :math:`\log\Gamma(\alpha + \tfrac12) - \log\Gamma(\alpha) - \tfrac12\log(\pi\nu s^2)`.
    inv_spread : array
        :math:`1/(\nu s^2) = \tau / (2\beta(\tau + 1))`.
    power : array
        :math:`\alpha + \tfrac12`.
    """

    loc: jnp.ndarray
    log_norm: jnp.ndarray
    inv_spread: jnp.ndarray
    power: jnp.ndarray


def _tables(library: NormalGamma) -> TrackerTables:
    theta, tau, alpha, beta = library
    spread = 2 * beta * (tau + 1) / tau
    return TrackerTables(
        loc=theta,
        log_norm=log_gamma_half_ratio(alpha) - 0.5 * jnp.log(jnp.pi * spread),
        inv_spread=1 / spread,
        power=alpha + 0.5,
    )


class TrackerState(NamedTuple):
    r"""The filter after :math:`t` rewards (BlackJAX-style state).

    Parameters
    ----------
    log_prob : array
        ``[n_tasks + R]`` filtered :math:`\log P(s \mid r_{1:t})`: the library
        tasks, then the novel runs (slots; an empty slot is :math:`-\infty`).
    run_entry : int array
        ``[R]`` the step (0-based) at which each slot's run entered the novel
        task, -1 for an empty slot.
    run_stats : RewardStats
        ``[P, R]`` (key-major, so one reward writes one row) each run's reward statistics per key, valid where
        ``stats_entry == run_entry`` (else the run has no rewards there): a
        new run in a slot needs no ``O(P)`` reset.
    stats_entry : int array
        ``[P, R]`` the ``run_entry`` of the run that last wrote each entry.
    log_evidence : array
        :math:`\log p(r_{1:t}) = \sum_{u \le t} \log p(r_u \mid r_{<u})`.
    num_steps : int array
        :math:`t`.
    """

    log_prob: jnp.ndarray
    run_entry: jnp.ndarray
    run_stats: RewardStats
    stats_entry: jnp.ndarray
    log_evidence: jnp.ndarray
    num_steps: jnp.ndarray


class TrackerInfo(NamedTuple):
    r"""What one update saw, for the offline passes (:mod:`btlt_ppl.inference.tracking_offline`).

    Parameters
    ----------
    log_emission : array
        ``[n_tasks + R]`` :math:`\log f_s(r_t)` of every state, the slots as
        arranged after this step.
    inserted : int array
        The slot the run entered at this step went into, -1 when it was not kept.
    log_increment : array
        :math:`\log p(r_t \mid r_{<t})`, over the predicted states and the new run.
    log_pruned : array
        Log of the posterior mass dropped at this step (a replaced run, or the
        new run when it was not kept); :math:`-\infty` when nothing was dropped.
    """

    log_emission: jnp.ndarray
    inserted: jnp.ndarray
    log_increment: jnp.ndarray
    log_pruned: jnp.ndarray


class Forward(NamedTuple):
    r"""The per-step record of :func:`forward`: every field gains a leading ``[T]`` axis.

    Parameters
    ----------
    log_prob : array
        ``[T, n_tasks + R]`` filtered log probabilities after each step.
    log_emission, inserted, log_increment, log_pruned : array
        :class:`TrackerInfo` of each step.
    """

    log_prob: jnp.ndarray
    log_emission: jnp.ndarray
    inserted: jnp.ndarray
    log_increment: jnp.ndarray
    log_pruned: jnp.ndarray


class _Transition(NamedTuple):
    r"""Log transition constants: stay :math:`1 - h`, move to one other state :math:`h/m`, and :math:`1 - h - h/m`."""

    log_stay: jnp.ndarray
    log_move: jnp.ndarray
    log_keep: jnp.ndarray


_STATIC_FIELDS = ("num_runs",)
#: The novel runs kept unless a caller chooses: the setting the tracking suite validates
#: (:meth:`Tracker.build`'s ``num_runs``).
NUM_RUNS = 512


@dataclasses.dataclass(frozen=True)
class Tracker:
    r"""The online task-tracking filter (module docstring): ``O(n_tasks + num_runs)`` per reward.

    A pytree like :class:`~btlt_ppl.inference.localizer.Localizer`: build it with
    :meth:`build`, pass it through ``jit``; ``init``, ``update`` and
    ``posterior`` are pure, ``update`` runs inside ``lax.scan`` and ``vmap``.
    The numbers are leaves (``tracker.replace(switch_prob=grid)`` vmaps over
    :math:`h`, as :func:`switch_log_evidence` does); ``num_runs`` fixes the
    state's shapes and is static.

    Parameters
    ----------
    tables : TrackerTables
        The library's predictive per key, pair-major ``[P, n_tasks]``.
    novel_prior : NormalGamma
        The novel task's per-key prior, ``[P]``.
    log_init : array
        ``[num_states]`` :math:`\log \pi`: the library tasks, then the novel task.
    switch_prob : array
        :math:`h`, the probability of leaving the current task at each step.
    num_runs : int
        :math:`R`, the novel runs kept (static); 0 removes the novel task.
    """

    tables: TrackerTables
    novel_prior: NormalGamma
    log_init: jnp.ndarray
    switch_prob: jnp.ndarray
    num_runs: int = NUM_RUNS

    @classmethod
    def build(
        cls,
        library: NormalGamma,
        switch_prob,
        novel_prior: NormalGamma | None = None,
        log_prior=None,
        prior_novel=None,
        num_runs: int = NUM_RUNS,
    ) -> Tracker:
        r"""Check the arguments and precompute the library's predictive tables.

        Parameters
        ----------
        library : NormalGamma
            ``[n_tasks, *key_shape]`` library posteriors; keys are flattened in
            ``np.ravel_multi_index`` order, as for the localizer.
        switch_prob : float
            :math:`h \in (0, 1)`, sticky: :math:`1 - h \ge h/m`, staying at least
            as likely as moving to any one other state.
        novel_prior : NormalGamma, optional
            The novel task's per-key prior, broadcasting to ``key_shape``;
            default :func:`~btlt_ppl.inference.priors.novel_task_prior` of ``library``.
        log_prior : array, optional
            ``[n_tasks]`` log prior over the library tasks; uniform by default.
        prior_novel : float, optional
            :math:`\rho = \pi_{n+1} \in (0, 1)`; default :math:`1/(n + 1)`.
        num_runs : int
            :math:`R \ge 0`, the novel runs kept; at least the number of rewards
            for the exact filter, 0 for no novel task. Default 512, the
            setting the tracking suite validates: in its grid world it labels
            at least 99.9 % of steps as 1,024 runs do in every run of the
            quick and paper profiles, where 256 runs fall to 98.1 % in one
            run of the paper profile's 108 and 32 runs lose the novel task
            for hundreds of steps of a visit (README, "Bounded runs").

        Raises
        ------
        ValueError
            On invalid library or prior parameters, shapes that disagree, a
            ``switch_prob`` outside :math:`(0, m/(m+1)]`, ``prior_novel``
            outside (0, 1), a bad ``log_prior``, ``num_runs`` not an integer
            >= 0, or fewer than two states.
        """
        library.validate()
        shape = np.broadcast_shapes(*(np.shape(x) for x in library))
        if len(shape) < 2 or shape[0] < 1:
            raise ValueError(
                f"library must have shape [n_tasks, *key_shape] with n_tasks >= 1; got {shape}"
            )
        if isinstance(num_runs, bool) or not isinstance(num_runs, (int, np.integer)) or num_runs < 0:
            raise ValueError(f"num_runs must be an integer >= 0; got {num_runs!r}")
        num_tasks, num_keys = shape[0], math.prod(shape[1:])
        num_states = num_tasks + (num_runs > 0)
        if num_states < 2:
            raise ValueError("a tracker needs at least two states: two library tasks, or num_runs >= 1")
        _check_switch_prob(switch_prob, num_states - 1)
        check_prior_novel(prior_novel)
        if log_prior is not None:
            check_log_prior(log_prior, num_tasks)
        dtype = jnp.result_type(float, *library)
        if novel_prior is None:
            novel_prior = novel_task_prior(library)
        novel_prior.validate()
        novel_shape = np.broadcast_shapes(*(np.shape(x) for x in novel_prior))
        try:
            joint = np.broadcast_shapes(shape[1:], novel_shape)
        except ValueError:
            joint = None
        if joint != tuple(shape[1:]):
            raise ValueError(
                f"novel_prior must broadcast to the library's key shape {tuple(shape[1:])}; got {novel_shape}"
            )
        log_library = jnp.zeros(num_tasks, dtype) if log_prior is None else jnp.asarray(log_prior, dtype)
        log_library = log_task_posterior(log_library)
        if num_runs > 0:
            rho = jnp.asarray(1 / (num_tasks + 1) if prior_novel is None else prior_novel, dtype)
            log_init = jnp.append(log_library + jnp.log1p(-rho), jnp.log(rho))
        else:
            log_init = log_library
        flat = NormalGamma(*(jnp.broadcast_to(jnp.asarray(x, dtype), shape).reshape(num_tasks, num_keys) for x in library))
        novel = NormalGamma(
            *(jnp.broadcast_to(jnp.asarray(x, dtype), shape[1:]).reshape(num_keys) for x in novel_prior)
        )
        return cls(
            tables=TrackerTables(*(x.T for x in _tables(flat))),
            novel_prior=novel,
            log_init=log_init,
            switch_prob=jnp.asarray(switch_prob, dtype),
            num_runs=int(num_runs),
        )

    def replace(self, **changes) -> Tracker:
        """A copy with some fields replaced (:func:`dataclasses.replace`), e.g. a stack of ``switch_prob`` for ``vmap``."""
        return dataclasses.replace(self, **changes)

    @property
    def num_tasks(self) -> int:
        """:math:`n`, the library tasks."""
        return self.tables.loc.shape[1]

    @property
    def num_keys(self) -> int:
        """``P``, the flat reward keys."""
        return self.tables.loc.shape[0]

    @property
    def num_states(self) -> int:
        """:math:`n + 1` with the novel task, :math:`n` without; the length of :meth:`posterior`."""
        return self.num_tasks + (self.num_runs > 0)

    def _transition(self) -> _Transition:
        h = self.switch_prob
        m = self.num_states - 1
        return _Transition(jnp.log1p(-h), jnp.log(h) - math.log(m), jnp.log1p(-h - h / m))

    def init(self) -> TrackerState:
        r"""The state before any reward; its next prediction is the initial law :math:`\pi`."""
        dtype = self.tables.loc.dtype
        runs, keys = self.num_runs, self.num_keys
        zeros = jnp.zeros((keys, runs), dtype)
        return TrackerState(
            log_prob=jnp.concatenate([self.log_init[: self.num_tasks], jnp.full(runs, -jnp.inf, dtype)]),
            run_entry=jnp.full(runs, -1, jnp.int32),
            run_stats=RewardStats(zeros, zeros, zeros),
            stats_entry=jnp.full((keys, runs), -1, jnp.int32),
            log_evidence=jnp.zeros((), dtype),
            num_steps=jnp.zeros((), jnp.int32),
        )

    def _predicted(self, state: TrackerState):
        r"""``(library [n], runs [R], new run)`` predicted log probabilities of the next step."""
        n = self.num_tasks
        lib, runs = state.log_prob[:n], state.log_prob[n:]
        first = state.num_steps == 0
        move = self._transition()
        pred_lib = jnp.where(first, self.log_init[:n], jnp.logaddexp(move.log_keep + lib, move.log_move))
        pred_runs = move.log_stay + runs
        if self.num_runs == 0:
            return pred_lib, pred_runs, None
        pred_new = jnp.where(first, self.log_init[n], move.log_move + logsumexp(lib))
        return pred_lib, pred_runs, pred_new

    @staticmethod
    def _key_rows(state: TrackerState, key) -> tuple[RewardStats, jnp.ndarray]:
        """Every run's statistics at ``key`` and the entries that wrote them (``[R]`` each), gathered once a step.

        Materialised before the in-place writes of :meth:`_advanced`: without
        the barrier XLA re-reads them from the ``[P, R]`` buffers after the
        write and copies those buffers at every step to keep the old values
        alive, ``O(P R)`` per reward (as ``Localizer.update`` once did).
        """
        return jax.lax.optimization_barrier((RewardStats(*(x[key] for x in state.run_stats)), state.stats_entry[key]))

    @staticmethod
    def _run_stats(rows: tuple[RewardStats, jnp.ndarray], run_entry) -> RewardStats:
        """The statistics of the runs ``run_entry`` in the key's ``rows``: zero where another run wrote them."""
        stats, entry = rows
        valid = entry == run_entry
        return RewardStats(*(jnp.where(valid, x, 0.0) for x in stats))

    def step(self, state: TrackerState, key, reward) -> tuple[TrackerState, TrackerInfo]:
        r"""One reward at flat ``key``: the forward recursion (module docstring), with what it saw.

        ``O(n_tasks + num_runs)``; pure and jittable.

        Raises
        ------
        ValueError
            When a concrete ``key`` is not an integer in ``[0, P)``.
        """
        self._check_key(key)
        row = TrackerTables(*(x[key] for x in self.tables))
        emit_lib = row.log_norm - row.power * jnp.log1p((reward - row.loc) ** 2 * row.inv_spread)
        pred_lib, pred_runs, pred_new = self._predicted(state)
        joint_lib = pred_lib + emit_lib
        if self.num_runs == 0:
            log_increment = logsumexp(joint_lib)
            nothing = jnp.full((), -jnp.inf, log_increment.dtype)
            info = TrackerInfo(emit_lib, jnp.full((), -1, jnp.int32), log_increment, nothing)
            return self._advanced(state, joint_lib - log_increment, state.run_entry, key, reward, log_increment), info
        prior = NormalGamma(*(x[key] for x in self.novel_prior))
        runs_prior = NormalGamma(*(jnp.broadcast_to(x, (self.num_runs,)) for x in prior))
        rows = self._key_rows(state, key)
        stats = self._run_stats(rows, state.run_entry)
        runs_post = posterior(runs_prior, stats)
        emit_runs = log_predictive_density(
            runs_post, reward, log_ratio=_log_ratio_by_count(prior.alpha, stats.count, runs_post.alpha)
        )
        emit_new = log_predictive_density(prior, reward)
        joint_runs = pred_runs + emit_runs
        joint_new = pred_new + emit_new
        log_increment = logsumexp(jnp.concatenate([joint_lib, joint_runs, joint_new[None]]))
        # Keep the R most probable runs: the new run replaces the least probable
        # slot (an empty one first) when it is more probable than that slot.
        slot = jnp.argmin(joint_runs)
        keep_new = joint_new > joint_runs[slot]
        log_pruned = jnp.where(keep_new, joint_runs[slot], joint_new) - log_increment
        joint_runs = joint_runs.at[slot].set(jnp.where(keep_new, joint_new, joint_runs[slot]))
        emit_runs = emit_runs.at[slot].set(jnp.where(keep_new, emit_new, emit_runs[slot]))
        run_entry = state.run_entry.at[slot].set(jnp.where(keep_new, state.num_steps, state.run_entry[slot]))
        joint = jnp.concatenate([joint_lib, joint_runs])
        log_prob = joint - logsumexp(joint)
        info = TrackerInfo(
            log_emission=jnp.concatenate([emit_lib, emit_runs]),
            inserted=jnp.where(keep_new, slot, -1).astype(jnp.int32),
            log_increment=log_increment,
            log_pruned=log_pruned,
        )
        return self._advanced(state, log_prob, run_entry, key, reward, log_increment, rows), info

    def _advanced(self, state, log_prob, run_entry, key, reward, log_increment, rows=None) -> TrackerState:
        """The state after the step: every run's statistics at ``key`` (their ``rows``) gain ``reward``."""
        run_stats, stats_entry = state.run_stats, state.stats_entry
        if self.num_runs > 0:
            new = add_reward(self._run_stats(rows, run_entry), reward)
            run_stats = RewardStats(*(x.at[key].set(v) for x, v in zip(run_stats, new)))
            stats_entry = stats_entry.at[key].set(run_entry)
        return TrackerState(
            log_prob=log_prob,
            run_entry=run_entry,
            run_stats=run_stats,
            stats_entry=stats_entry,
            log_evidence=state.log_evidence + log_increment,
            num_steps=state.num_steps + 1,
        )

    def update(self, state: TrackerState, key, reward) -> TrackerState:
        """:meth:`step` without its info: the filtered state after one more reward at flat ``key``."""
        return self.step(state, key, reward)[0]

    def _check_key(self, key) -> None:
        value = concrete(key)
        if value is not None and (
            value.ndim != 0 or not np.issubdtype(value.dtype, np.integer) or not 0 <= value < self.num_keys
        ):
            raise ValueError(f"key must be an integer in [0, {self.num_keys}); got {key!r}")

    def _aggregate(self, log_lib, log_runs):
        if self.num_runs == 0:
            return jnp.exp(log_lib)
        return jnp.exp(jnp.append(log_lib, logsumexp(log_runs)))

    def posterior(self, state: TrackerState):
        r"""Filtered :math:`P(T_t = j \mid r_{1:t})`, ``[num_states]``: the library tasks, then the novel task (its runs summed).

        Before any reward it is the initial law :math:`\pi`.
        """
        filtered = self._aggregate(state.log_prob[: self.num_tasks], state.log_prob[self.num_tasks :])
        return jnp.where(state.num_steps == 0, jnp.exp(self.log_init), filtered)

    def predict(self, state: TrackerState):
        r"""Predicted :math:`P(T_{t+1} = j \mid r_{1:t})`, ``[num_states]``; before any reward, :math:`\pi`."""
        pred_lib, pred_runs, pred_new = self._predicted(state)
        if self.num_runs == 0:
            return jnp.exp(pred_lib)
        return self._aggregate(pred_lib, jnp.append(pred_runs, pred_new))

    def log_predictive(self, state: TrackerState, key, reward):
        r"""The one-step predictive :math:`\log p(r_{t+1} = \text{reward} \mid k_{t+1} = \text{key}, r_{1:t})`.

        :math:`\log \sum_s \bar p_{t+1}(s) f_s(\text{reward})`, a mixture of the
        states' predictives weighted by :meth:`predict`; the increment of
        ``log_evidence`` that :meth:`update` would add.
        """
        return self.step(state, key, reward)[1].log_increment

    def best_task(self, state: TrackerState):
        r""":math:`\arg\max_j P(T_t = j \mid r_{1:t})`; :math:`n` (the last index) is the novel task."""
        return jnp.argmax(self.posterior(state))


#: Counts looked up in :func:`_log_ratio_by_count`'s table: from this count on every
#: shape :math:`\alpha_0 + n/2` of a prior with :math:`\alpha_0 > 0` is on the series.
_RATIO_COUNTS = int(2 * SERIES_FROM)


def _log_ratio_by_count(alpha0, count, alpha):
    r""":func:`~btlt_ppl.inference.normal_gamma.log_gamma_half_ratio` of the runs' shapes :math:`\alpha = \alpha_0 + n/2` at one key.

    Every run at a key shares the prior shape :math:`\alpha_0` and differs only
    in its count :math:`n`, so below :math:`n` = ``_RATIO_COUNTS`` the value is
    read from a table over the counts, one log-gamma pair per count instead of
    per run (two log-gamma functions per run were a fifth of a step at 256
    runs); from there on :math:`\alpha \ge 20` and the series alone applies.
    The table's shapes are computed as :func:`~btlt_ppl.inference.normal_gamma.posterior`
    computes ``alpha``, so the values are those of the direct call bit for bit
    (``tests/inference/test_tracking.py``).
    """
    table = log_gamma_half_ratio(alpha0 + jnp.arange(_RATIO_COUNTS, dtype=alpha.dtype) / 2)
    index = jnp.minimum(count, _RATIO_COUNTS - 1).astype(jnp.int32)
    return jnp.where(count < _RATIO_COUNTS, table[index], log_gamma_half_ratio(alpha, series_only=True))


jax.tree_util.register_dataclass(
    Tracker,
    data_fields=[f.name for f in dataclasses.fields(Tracker) if f.name not in _STATIC_FIELDS],
    meta_fields=list(_STATIC_FIELDS),
)


def _check_switch_prob(switch_prob, num_others: int, name: str = "switch_prob") -> None:
    value = concrete(switch_prob)
    check_in_open_interval(name, switch_prob, 0.0, 1.0, elementwise=True)
    ceiling = num_others / (num_others + 1)
    if value is not None and np.any(value > ceiling * (1 + 1e-12)):
        raise ValueError(
            f"{name} must be sticky, 1 - h >= h/m with m = {num_others} other states: "
            f"h <= {ceiling:.6g}; got {switch_prob!r}"
        )


def _check_sequence(tracker: Tracker, keys, rewards) -> None:
    k, r = concrete(keys), concrete(rewards)
    if k is None or r is None:
        return
    if k.ndim != 1 or r.shape != k.shape or k.size == 0:
        raise ValueError(f"keys and rewards must be 1-D of one length >= 1; got shapes {k.shape} and {r.shape}")
    if not np.issubdtype(k.dtype, np.integer) or k.min() < 0 or k.max() >= tracker.num_keys:
        raise ValueError(f"keys must be integers in [0, {tracker.num_keys})")
    if not np.all(np.isfinite(r)):
        raise ValueError("rewards must be finite")


@jax.jit
def _forward(tracker: Tracker, keys, rewards) -> tuple[TrackerState, Forward]:
    def body(state, xs):
        state, info = tracker.step(state, *xs)
        return state, Forward(state.log_prob, *info)

    return jax.lax.scan(body, tracker.init(), (keys, rewards))


def forward(tracker: Tracker, keys, rewards) -> tuple[TrackerState, Forward]:
    r"""Filter a whole sequence: ``(final state, per-step record)``, one jitted ``lax.scan``.

    ``keys`` and ``rewards`` are ``[T]``. The record holds what the offline
    passes of :mod:`btlt_ppl.inference.tracking_offline` need; ``final.log_evidence`` is
    :math:`\log p(r_{1:T})`.

    Raises
    ------
    ValueError
        When concrete ``keys`` and ``rewards`` are not 1-D of one length, a key
        is outside ``[0, P)`` or a reward is not finite.
    """
    _check_sequence(tracker, keys, rewards)
    return _forward(tracker, jnp.asarray(keys), jnp.asarray(rewards, tracker.tables.loc.dtype))


@jax.jit
def _grid_evidence(tracker: Tracker, keys, rewards, switch_probs):
    def one(h):
        def body(state, xs):
            return tracker.replace(switch_prob=h).update(state, *xs), None

        return jax.lax.scan(body, tracker.init(), (keys, rewards))[0].log_evidence

    return jax.vmap(one)(switch_probs)


def switch_log_evidence(tracker: Tracker, keys, rewards, switch_probs):
    r"""The log marginal likelihood :math:`\log p(r_{1:T} \mid h)` at every :math:`h` of ``switch_probs``.

    One filter per :math:`h`, vmapped. Normalised over a grid with a prior, it
    is the posterior of :math:`h`; its argmax chooses :math:`h` from the data.

    Raises
    ------
    ValueError
        As :func:`forward`, or for a grid value outside :meth:`Tracker.build`'s range.
    """
    _check_sequence(tracker, keys, rewards)
    grid = jnp.asarray(switch_probs, tracker.tables.loc.dtype)
    if grid.ndim != 1 or grid.size == 0:
        raise ValueError(f"switch_probs must be a non-empty 1-D grid; got shape {grid.shape}")
    _check_switch_prob(grid, tracker.num_states - 1, "switch_probs")
    return _grid_evidence(tracker, jnp.asarray(keys), jnp.asarray(rewards, grid.dtype), grid)
