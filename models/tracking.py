r"""The task-tracking model of :mod:`btlt_ppl.inference.tracking` as a NumPyro program over time, and a simulator.

The task :math:`T_t` is a sticky Markov chain over the :math:`n` library tasks
and the novel task (stay :math:`1 - h`, else uniform over the :math:`m` other
states); a library task's reward at key :math:`k_t` follows the library's
one-reward predictive; every entry into the novel task draws fresh per-key
:math:`(M, \lambda)` from the across-library prior, shared by that run's rewards.

:func:`tracking_model` writes the chain with
:func:`numpyro.contrib.control_flow.scan`, one enumerated site ``state`` per
step. Since a novel run's rewards share their means, the novel task's law at
step :math:`t` depends on when the run entered, so the enumerated state is the
library task or the novel task *with its entry step* :math:`e \le t`
(:math:`n + T` values; a run can only continue or leave for a library task).
With :math:`(M, \lambda)` integrated out, the run's reward at :math:`t` follows
the Student-t predictive of the prior updated by its earlier rewards at the
key, :math:`\{r_s : e \le s < t, k_s = k_t\}` (DeGroot's update, written out
here as in :func:`btlt_ppl.models.task_identity.task_identity_marginal_model`).
``numpyro.contrib.funsor`` sums the chain out exactly
(:func:`enumerated_log_evidence`): the check of the filter's log marginal
likelihood, a different computation of the same number (variable elimination
over the whole chain against the filter's recursion).

:func:`sample_tracking` simulates the model itself (the path, every run's
:math:`(M, \lambda)` and the rewards), for simulation-based calibration.

References
----------
F. Obermeyer et al., "Tensor variable elimination for plated factor graphs",
ICML 2019 (the enumeration behind ``numpyro.contrib.funsor``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from numpyro.contrib.control_flow import scan
from numpyro.contrib.funsor import config_enumerate, enum, log_density
from numpyro.ops.indexing import Vindex

from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.models.locks import HANDLER_LOCK

__all__ = ["TrackingDraw", "enumerated_log_evidence", "sample_tracking", "tracking_model"]


def _library_predictive(library: NormalGamma, key_index):
    r"""``(df, loc, scale)`` ``[T, n]`` of each library task's one-reward predictive at each step's key."""
    theta, tau, alpha, beta = (x[:, key_index].T for x in library)
    return 2 * alpha, theta, jnp.sqrt(beta * (tau + 1) / (alpha * tau))


def _run_predictive(novel_prior: NormalGamma, key_index, reward):
    r"""``(df, loc, scale)`` ``[T, T]``: at step :math:`t`, the predictive of a run that entered at :math:`e`.

    The run's earlier rewards at :math:`k_t` are those with :math:`e \le s < t`
    and :math:`k_s = k_t`; for :math:`e \ge t` there are none (the prior
    predictive).
    """
    steps = jnp.arange(key_index.shape[0])
    t, e, s = steps[:, None, None], steps[None, :, None], steps[None, None, :]
    mask = (s >= e) & (s < t) & (key_index[None, None, :] == key_index[:, None, None])
    n = jnp.sum(mask, axis=-1)
    rbar = jnp.sum(mask * reward, axis=-1) / jnp.maximum(n, 1)
    m2 = jnp.sum(mask * (reward - rbar[..., None]) ** 2, axis=-1)
    theta, tau, alpha, beta = (x[key_index][:, None] for x in novel_prior)
    tau_post = tau + n
    theta_post = (tau * theta + n * rbar) / tau_post
    alpha_post = alpha + n / 2
    beta_post = beta + m2 / 2 + tau * n * (rbar - theta) ** 2 / (2 * tau_post)
    return 2 * alpha_post, theta_post, jnp.sqrt(beta_post * (tau_post + 1) / (alpha_post * tau_post))


def _transition(step, num_tasks: int, num_steps: int, switch_prob, init_probs, has_novel: bool):
    r"""``[S + 1, S]`` transition probabilities into step ``step``; row :math:`S` is the start (the initial law).

    States: library tasks, then (with the novel task) the run that entered at
    :math:`e = 0..T-1`.
    """
    h = switch_prob
    n = num_tasks
    m = n - 1 + has_novel
    lib = (1 - h) * jnp.eye(n) + h / m * (1 - jnp.eye(n))
    if not has_novel:
        return jnp.concatenate([lib, init_probs[None]])
    enters_now = (jnp.arange(num_steps) == step).astype(lib.dtype)
    top = jnp.concatenate([lib, jnp.broadcast_to(h / m * enters_now, (n, num_steps))], axis=1)
    runs = jnp.concatenate([jnp.full((num_steps, n), h / m), (1 - h) * jnp.eye(num_steps)], axis=1)
    start = jnp.concatenate([init_probs[:n], init_probs[n] * (jnp.arange(num_steps) == 0)])
    return jnp.concatenate([top, runs, start[None]])


def tracking_model(library: NormalGamma, novel_prior, key_index, reward, switch_prob, log_init) -> None:
    r"""The task-tracking chain and its rewards, the (task, entry step) state enumerated per step.

    Sites: ``state`` (one per step inside the ``scan``; marked for parallel
    enumeration) and ``reward`` (observed). ``reward`` is required: a run's
    predictive conditions on its earlier rewards.

    Parameters
    ----------
    library : NormalGamma
        ``[n_tasks, K]`` library posteriors over ``K`` flat keys.
    novel_prior : NormalGamma or None
        ``[K]`` the novel task's prior; ``None`` leaves the novel task out.
    key_index : int array
        ``[T]`` the key of each step.
    reward : array
        ``[T]`` the rewards.
    switch_prob : float
        :math:`h`.
    log_init : array
        ``[n_tasks + 1]`` (``[n_tasks]`` without the novel task) log initial
        law: the library tasks, then the novel task.
    """
    num_tasks = jnp.shape(library.theta)[0]
    num_steps = jnp.shape(key_index)[0]
    has_novel = novel_prior is not None
    init_probs = jnp.exp(jnp.asarray(log_init))
    df, loc, scale = _library_predictive(library, key_index)
    if has_novel:
        run = _run_predictive(novel_prior, key_index, reward)
        df, loc, scale = (jnp.concatenate([a, b], axis=1) for a, b in zip((df, loc, scale), run))
    start = df.shape[1]

    def step(previous, xs):
        t, r, df_t, loc_t, scale_t = xs
        probs = _transition(t, num_tasks, num_steps, switch_prob, init_probs, has_novel)
        state = numpyro.sample(
            "state", dist.Categorical(probs=Vindex(probs)[previous]), infer={"enumerate": "parallel"}
        )
        numpyro.sample(
            "reward", dist.StudentT(Vindex(df_t)[state], Vindex(loc_t)[state], Vindex(scale_t)[state]), obs=r
        )
        return state, None

    scan(step, start, (jnp.arange(num_steps), jnp.asarray(reward), df, loc, scale))


def enumerated_log_evidence(library: NormalGamma, novel_prior, key_index, reward, switch_prob, log_init):
    r""":math:`\log p(r_{1:T})` of :func:`tracking_model` with every ``state`` summed out by ``funsor``."""
    model = enum(config_enumerate(tracking_model), first_available_dim=-1)
    args = (library, novel_prior, jnp.asarray(key_index), jnp.asarray(reward), switch_prob, log_init)
    with HANDLER_LOCK:
        log_evidence, _ = log_density(model, args, {}, {})
    return log_evidence


class TrackingDraw(NamedTuple):
    r"""One simulation of the tracking model.

    Parameters
    ----------
    task : int array
        ``[T]`` the task path, :math:`n` for the novel task.
    entry : int array
        ``[T]`` the entry step of the current novel run (-1 on library tasks).
    reward : array
        ``[T]`` the rewards.
    """

    task: jnp.ndarray
    entry: jnp.ndarray
    reward: jnp.ndarray


def sample_tracking(
    key, library: NormalGamma, novel_prior: NormalGamma, key_index, switch_prob, log_init, shared_library=False
) -> TrackingDraw:
    r"""Simulate the tracking model along the keys ``key_index`` ``[T]``; pure and jittable.

    The path from the chain (:math:`\pi`, then stay :math:`1 - h`, else a
    uniform other state); each reward from the active state's law: for a
    library task :math:`j` a draw of its one-reward predictive (a fresh
    :math:`(M, \lambda) \sim \mathrm{NG}_{jk}`, then :math:`\mathcal N(M, 1/\lambda)`),
    or with ``shared_library=True`` one :math:`(M, \lambda)` per task and key
    kept for every visit (SPEC section 6's model); for the novel task one
    :math:`(M, \lambda) \sim \mathrm{NG}_{0k}` per run and key, drawn for
    every possible entry step (a ``[T, K]`` table: this is a simulator for
    calibration-sized problems). All precisions come from one gamma draw,
    which keeps the program small to compile.
    """
    num_tasks, num_keys = jnp.shape(library.theta)
    steps = jnp.shape(key_index)[0]
    key_index = jnp.asarray(key_index)
    h = switch_prob
    key_init, key_moves, key_gamma, key_normal = jax.random.split(key, 4)

    def move(carry, k):
        state, entry, t = carry
        key_stay, key_other = jax.random.split(k)
        other = jax.random.randint(key_other, (), 0, num_tasks)
        other = other + (other >= state)
        new = jnp.where(jax.random.uniform(key_stay) < 1 - h, state, other)
        new_entry = jnp.where(new == num_tasks, jnp.where(state == num_tasks, entry, t), -1)
        return (new, new_entry, t + 1), (new, new_entry)

    first = jax.random.categorical(key_init, jnp.asarray(log_init))
    first_entry = jnp.where(first == num_tasks, 0, -1)
    _, (task, entry) = jax.lax.scan(move, (first, first_entry, 1), jax.random.split(key_moves, steps - 1))
    task = jnp.concatenate([first[None], task])
    entry = jnp.concatenate([first_entry[None], entry])

    # Which (M, lambda) each step uses: library draws per step (or per task
    # and key), then the runs' table [entry step, key].
    lib_task = jnp.minimum(task, num_tasks - 1)
    if shared_library:
        lib_law = NormalGamma(*(jnp.broadcast_to(x, (num_tasks, num_keys)).ravel() for x in library))
        lib_draw = lib_task * num_keys + key_index
    else:
        lib_law = NormalGamma(*(jnp.broadcast_to(x, (num_tasks, num_keys))[lib_task, key_index] for x in library))
        lib_draw = jnp.arange(steps)
    run_law = NormalGamma(*(jnp.broadcast_to(x, (steps, num_keys)).ravel() for x in novel_prior))
    law = NormalGamma(*(jnp.concatenate([a, b]) for a, b in zip(lib_law, run_law)))
    size = law.alpha.shape[0]
    precision = jax.random.gamma(key_gamma, law.alpha) / law.beta
    noise = jax.random.normal(key_normal, (size + steps,))
    mean = law.theta + noise[:size] * jax.lax.rsqrt(law.tau * precision)
    is_novel = task == num_tasks
    draw = jnp.where(is_novel, lib_law.alpha.shape[0] + jnp.maximum(entry, 0) * num_keys + key_index, lib_draw)
    reward = mean[draw] + noise[size:] * jax.lax.rsqrt(precision[draw])
    return TrackingDraw(task, entry, reward)
