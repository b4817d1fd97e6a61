r"""Offline task tracking: smoothed marginals, the most probable task path, posterior path draws.

Each pass reads the per-step record :class:`~btlt_ppl.inference.tracking.Forward` of
:func:`~btlt_ppl.inference.tracking.forward`, whose states at step :math:`t` are the
:math:`n` library tasks and the ``num_runs`` novel-run slots as arranged after
the step. Between steps :math:`t - 1` and :math:`t` the transition of this
augmented chain is (:math:`\iota_t` = ``inserted[t]``, the slot of the run that
entered at :math:`t`)

.. math::

    A_t(i, j) &= (1 - h)[i = j] + \tfrac hm [i \ne j] \quad \text{(library } i, j), \\
    A_t(i, r) &= \tfrac hm [r = \iota_t], \qquad
    A_t(r, j) = \tfrac hm, \qquad
    A_t(r, r') = (1 - h)[r = r' \ne \iota_t]

(a slot that takes a new run ends its old one). Every pass is one
``lax.scan``, :math:`O(n + R)` per step, using
:math:`\sum_{i \ne j} x_i = \sum_i x_i - x_j` for the library block:

- :func:`smooth`, forward-backward: :math:`P(T_t \mid r_{1:T}) \propto
  p_t(s)\,\beta_t(s)` with :math:`\beta_{t-1}(s) = \sum_{s'} A_t(s, s')
  f_{s'}(r_t)\beta_t(s')`;
- :func:`viterbi`: :math:`\arg\max_{s_{1:T}} p(s_{1:T} \mid r_{1:T})` by
  max-product with back pointers;
- :func:`sample_paths`, forward filtering backward sampling:
  :math:`s_T \sim p_T`, :math:`s_{t-1} \mid s_t \propto p_{t-1}(s) A_t(s, s_t)`,
  exact draws of the task path for simulation-based calibration.

States map to task labels by :func:`task_labels`: a library task keeps its
index, every run is the novel task :math:`n`. Exact when the forward pass kept
every run (``num_runs`` at least the number of rewards); otherwise the
passes are those of the pruned chain.

References
----------
L. R. Rabiner, "A tutorial on hidden Markov models and selected applications in
speech recognition", *Proc. IEEE* 77, 257-286, 1989.
S. Frühwirth-Schnatter, "Data augmentation and dynamic linear models",
*Journal of Time Series Analysis* 15, 183-202, 1994 (forward filtering,
backward sampling).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from btlt_ppl.inference.tracking import Forward, Tracker

__all__ = ["sample_paths", "smooth", "switch_points", "task_labels", "viterbi"]


def _log_moves(tracker: Tracker):
    h = tracker.switch_prob
    m = tracker.num_states - 1
    return jnp.log1p(-h), jnp.log(h) - math.log(m), jnp.log1p(-h - h / m)


def task_labels(tracker: Tracker, states):
    """The task label of augmented states: a library index, or :math:`n` for any novel run."""
    return jnp.minimum(states, tracker.num_tasks)


def _aggregate(tracker: Tracker, log_prob):
    n = tracker.num_tasks
    if tracker.num_runs == 0:
        return jnp.exp(log_prob)
    return jnp.exp(jnp.concatenate([log_prob[..., :n], logsumexp(log_prob[..., n:], axis=-1, keepdims=True)], -1))


def _run_slots(tracker: Tracker):
    return jnp.arange(tracker.num_runs)


@jax.jit
def smooth(tracker: Tracker, record: Forward):
    r"""Smoothed :math:`P(T_t = j \mid r_{1:T})`, ``[T, num_states]`` (forward-backward, module docstring).

    The backward messages are renormalised at every step, which leaves the
    smoothed marginals unchanged and keeps them in range.
    """
    n = tracker.num_tasks
    log_stay, log_move, log_keep = _log_moves(tracker)

    def body(log_beta, xs):
        log_emission, inserted = xs
        b = log_emission + log_beta
        total_lib = logsumexp(b[:n])
        into_new = jnp.where(inserted >= 0, b[n + jnp.maximum(inserted, 0)], -jnp.inf) if tracker.num_runs else -jnp.inf
        beta_lib = jnp.logaddexp(log_keep + b[:n], log_move + jnp.logaddexp(total_lib, into_new))
        beta_runs = jnp.logaddexp(
            jnp.where(_run_slots(tracker) != inserted, log_stay + b[n:], -jnp.inf), log_move + total_lib
        )
        beta = jnp.concatenate([beta_lib, beta_runs])
        beta = beta - jnp.max(beta)
        return beta, beta

    last = jnp.zeros_like(record.log_prob[-1])
    _, betas = jax.lax.scan(body, last, (record.log_emission[1:], record.inserted[1:]), reverse=True)
    log_beta = jnp.concatenate([betas, last[None]])
    log_joint = record.log_prob + log_beta
    return _aggregate(tracker, log_joint - logsumexp(log_joint, axis=-1, keepdims=True))


@jax.jit
def viterbi(tracker: Tracker, record: Forward):
    r"""The most probable task path :math:`\arg\max_{s_{1:T}} p(s_{1:T} \mid r_{1:T})`, as task labels ``[T]``.

    Max-product over the augmented chain: into library task :math:`j` from its
    own state (:math:`1 - h`) or the best other state (:math:`h/m`, the larger
    of the two best scores); into the new run's slot from the best library
    task; a continuing run only from itself.
    """
    n = tracker.num_tasks
    log_stay, log_move, _ = _log_moves(tracker)
    num_states = record.log_prob.shape[-1]
    index = jnp.arange(num_states)

    def body(delta, xs):
        log_emission, inserted = xs
        order = jnp.argsort(-delta)
        best, second = order[0], order[1]
        best_other = jnp.where(index[:n] == best, second, best)
        from_self = log_stay + delta[:n]
        from_other = log_move + delta[best_other]
        lib = jnp.maximum(from_self, from_other)
        lib_ptr = jnp.where(from_self >= from_other, index[:n], best_other)
        best_lib = jnp.argmax(delta[:n])
        is_new = _run_slots(tracker) == inserted
        runs = jnp.where(is_new, log_move + delta[best_lib], log_stay + delta[n:])
        runs_ptr = jnp.where(is_new, best_lib, index[n:])
        score = jnp.concatenate([lib, runs]) + log_emission
        return score - jnp.max(score), jnp.concatenate([lib_ptr, runs_ptr])

    final, pointers = jax.lax.scan(body, record.log_prob[0], (record.log_emission[1:], record.inserted[1:]))
    last = jnp.argmax(final)

    def back(state, ptr):
        previous = ptr[state]
        return previous, previous

    _, path = jax.lax.scan(back, last, pointers, reverse=True)
    return task_labels(tracker, jnp.append(path, last))


def _backward_draw(tracker: Tracker, log_prob, inserted_next, state_next, key):
    n = tracker.num_tasks
    log_stay, log_move, _ = _log_moves(tracker)
    index = jnp.arange(log_prob.shape[-1])
    into_lib = jnp.where(index < n, jnp.where(index == state_next, log_stay, log_move), log_move)
    into_new = jnp.where(index < n, log_move, -jnp.inf)
    into_old_run = jnp.where(index == state_next, 0.0, -jnp.inf)
    slot_next = state_next - n
    log_a = jnp.where(state_next < n, into_lib, jnp.where(slot_next == inserted_next, into_new, into_old_run))
    return jax.random.categorical(key, log_prob + log_a)


@partial(jax.jit, static_argnames=("num_draws",))
def sample_paths(key, tracker: Tracker, record: Forward, num_draws: int):
    r"""``num_draws`` task paths from :math:`p(T_{1:T} \mid r_{1:T})`, task labels ``[num_draws, T]``.

    Forward filtering, backward sampling (module docstring); exact draws when
    the forward pass kept every run.
    """

    def one(key):
        key_last, key_steps = jax.random.split(key)
        last = jax.random.categorical(key_last, record.log_prob[-1])

        def body(state, xs):
            log_prob, inserted_next, k = xs
            previous = _backward_draw(tracker, log_prob, inserted_next, state, k)
            return previous, previous

        steps = record.log_prob.shape[0] - 1
        keys = jax.random.split(key_steps, steps)
        _, path = jax.lax.scan(body, last, (record.log_prob[:-1], record.inserted[1:], keys), reverse=True)
        return task_labels(tracker, jnp.append(path, last))

    return jax.vmap(one)(jax.random.split(key, num_draws))


def switch_points(labels):
    """The steps (0-based) at which a label path changes, as a boolean mask ``[..., T]`` (step 0 is never a switch)."""
    labels = jnp.asarray(labels)
    changed = labels[..., 1:] != labels[..., :-1]
    return jnp.concatenate([jnp.zeros(labels.shape[:-1] + (1,), bool), changed], axis=-1)
