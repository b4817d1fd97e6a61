r"""Information-directed localization: act to tell the library's tasks apart (SPEC section 7).

Every task of an MGMDP shares the outcome model :math:`p_k(s, a)` and next
states :math:`s'_k(s, a)` (:func:`~btlt_ppl.envs.exact.reward_outcomes`), and the
library gives each task's predictive law per reward key. Outcome :math:`k` of
:math:`(s, a)` feeds key :math:`\kappa(s, a, k)` (:mod:`btlt_ppl.envs.keys`: the
pair itself, or the pair and the canonical outcome), so the expected
information of one step about the task is

.. math::

    G_\pi(s, a) = \sum_k p_k(s, a)\; I_\pi\bigl(T; R \mid \kappa(s, a, k)\bigr)

under the task posterior :math:`\pi` (:mod:`btlt_ppl.inference.information`;
for pair keys the sum is the pair's own gain). The policies:

- ``"info_greedy"``: :math:`\arg\max_a G_\pi(s, a)`, ties at random.
- ``"info_planned"``: value iteration on the shared model with reward
  :math:`G_\pi`,

  .. math::

      Q(s, a) = \sum_k p_k \bigl[ r(s, a) + \gamma (1 - d_k) \max_{a'} Q(s'_k, a') \bigr],

  replanned when :math:`\tfrac12 \lVert \pi - \pi_{\mathrm{plan}} \rVert_1`
  exceeds ``replan_tv`` or every ``replan_every`` steps.
- ``"info_reward"``: the same with :math:`r = \lambda G_\pi + \sum_i \pi_i
  E_i[R(s, a)]`, information traded against the expected task reward.
- ``"oracle"``: knows the target :math:`t` and plans once on
  :math:`r(s, a) = \sum_k p_k \min_{j \ne t} \mathrm{KL}(f_{t\kappa} \,\|\, f_{j\kappa})`,
  the expected evidence of one reward against the closest rival: it walks to
  the most discriminating key and stays near it.

The posterior :math:`\pi` is the generative model's
(``Localizer.posterior(state, "generative")``), whose predictive the gain uses.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.envs.exact import expected_reward, reward_outcomes
from btlt_ppl.envs.grid import NUM_ACTIONS, NUM_OUTCOMES
from btlt_ppl.envs.keys import key_index
from btlt_ppl.inference.checks import check_count, check_in_open_interval, check_nonnegative, check_positive
from btlt_ppl.inference.information import (
    KeyGains,
    RewardLaws,
    all_key_gains,
    gains_at,
    key_divergences,
    key_gains,
    predictive_laws,
)
from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.learning.agents import greedy_action
from btlt_ppl.learning.library import TaskLibrary

__all__ = [
    "ACTIVE_POLICIES",
    "PLANNED_POLICIES",
    "REPLAN_SLOTS",
    "SEED_AXIS",
    "ActiveModel",
    "PlanState",
    "act",
    "action_gains",
    "build_active_model",
    "init_plan",
    "plan",
]

ACTIVE_POLICIES = ("info_greedy", "info_planned", "info_reward", "oracle")
#: The policies that act on a value-iteration plan.
PLANNED_POLICIES = ("info_planned", "info_reward", "oracle")
#: Sweeps of the planner: :math:`\gamma^{200}` is below :math:`10^{-4}` for :math:`\gamma \le 0.955`.
PLAN_SWEEPS = 200
#: How many seeds :func:`act` plans for at once inside a ``vmap`` over seeds.
REPLAN_SLOTS = 1
#: The name of :func:`~btlt_ppl.learning.rollout.run_localization`'s ``vmap`` over seeds.
SEED_AXIS = "seed"


class ActiveModel(NamedTuple):
    r"""What the information-directed policies know: the shared model, the library's laws, the settings.

    Parameters
    ----------
    gains : KeyGains
        The library's informative keys (:func:`~btlt_ppl.inference.information.key_gains`).
    key_of : int array ``[S, A, K]``
        :math:`\kappa(s, a, k)`, the flat key outcome :math:`k` feeds.
    prob : array ``[S, A, K]``
        :math:`p_k(s, a)`.
    next_state : int array ``[S, A, K]``
    done : bool array ``[S, A, K]``
        Whether the outcome ends the episode (an absorbing goal).
    task_reward : array ``[n_tasks, S, A]``
        :math:`E_i[R(s, a)]` of each library task.
    oracle_reward : array ``[S, A]``
        The oracle's reward map (zeros when no target is known).
    info_lambda, gamma, replan_tv : array
        :math:`\lambda \ge 0`, :math:`\gamma \in (0, 1)`, the replanning threshold in total variation.
    replan_every : int array
        Replan at least this often (steps).
    """

    gains: KeyGains
    key_of: jnp.ndarray
    prob: jnp.ndarray
    next_state: jnp.ndarray
    done: jnp.ndarray
    task_reward: jnp.ndarray
    oracle_reward: jnp.ndarray
    info_lambda: jnp.ndarray
    gamma: jnp.ndarray
    replan_tv: jnp.ndarray
    replan_every: jnp.ndarray


class PlanState(NamedTuple):
    """The current plan: Q-values ``[S, A]``, the posterior it was made for, steps since."""

    q: jnp.ndarray
    probs: jnp.ndarray
    age: jnp.ndarray


@functools.lru_cache(maxsize=8)
def _library_laws(library: TaskLibrary, x64: bool):
    """Flat predictive laws ``[P, n]``, their divergences ``[P, n, n]``, keys and key weights; cached per library object and precision."""
    laws = predictive_laws(NormalGamma(*(jnp.asarray(x) for x in library.posterior)))
    num_tasks = library.num_tasks
    flat = RewardLaws(*(x.reshape(-1, num_tasks) for x in laws))
    world = library.world
    out = reward_outcomes(world, library.task(0))
    pair = jnp.arange(world.num_states * NUM_ACTIONS).reshape(world.num_states, NUM_ACTIONS, 1)
    key_of = key_index(world, library.reward_key, pair, jnp.arange(NUM_OUTCOMES)[None, None, :])
    key_of = jnp.broadcast_to(key_of, out.prob.shape).astype(jnp.int32)
    weight = jnp.zeros(flat.loc.shape[0], out.prob.dtype).at[key_of.ravel()].add(out.prob.ravel())
    divergence = key_divergences(flat)
    return flat, divergence, out, key_of, np.clip(np.asarray(weight), 0.0, 1.0)


@functools.lru_cache(maxsize=4)
def _library_gains(library: TaskLibrary, tolerance: float, x64: bool):
    """The gain table of the informative keys and each task's expected reward map; cached per library object and precision.

    Neither depends on the target or the policy's settings, and the table is
    the costly part of a model (at 10 x 10 with 14 tasks about 3.7 s in
    float64, where the rest of :func:`build_active_model` takes milliseconds):
    a suite that localizes many targets of one library builds it once.
    """
    laws, divergence, _, _, weight = _library_laws(library, x64)
    gains = key_gains(laws, weight, tolerance, divergence=divergence)
    task_reward = jax.vmap(lambda p: expected_reward(library.world, p))(jax.tree.map(jnp.asarray, library.tasks))
    return gains, task_reward


def build_active_model(
    library: TaskLibrary,
    target_index: int = -1,
    info_lambda: float = 1.0,
    gamma: float = 0.9,
    replan_tv: float = 0.1,
    replan_every: int = 100,
    tolerance: float = 1e-4,
) -> ActiveModel:
    r"""The :class:`ActiveModel` of ``library`` (the oracle's map for ``target_index``, if >= 0).

    Raises
    ------
    ValueError
        On ``info_lambda`` < 0, ``gamma`` or ``replan_tv`` outside (0, 1), a
        ``replan_every`` that is not an integer >= 1, ``tolerance`` <= 0, or
        a ``target_index`` outside ``[-1, n_tasks)``.
    """
    check_nonnegative("info_lambda", info_lambda)
    check_in_open_interval("gamma", gamma, 0.0, 1.0)
    check_in_open_interval("replan_tv", replan_tv, 0.0, 1.0)
    check_count("replan_every", replan_every)
    if not -1 <= int(target_index) < library.num_tasks:
        raise ValueError(f"target_index must lie in [-1, {library.num_tasks}); got {target_index}")
    check_positive("tolerance", tolerance)
    x64 = bool(jax.config.jax_enable_x64)
    _, divergence, out, key_of, _ = _library_laws(library, x64)
    gains, task_reward = _library_gains(library, float(tolerance), x64)
    if target_index >= 0:
        rivals = jnp.where(jnp.arange(library.num_tasks) == target_index, jnp.inf, divergence[:, target_index, :])
        evidence = jnp.min(rivals, axis=-1)
        oracle = jnp.sum(out.prob * evidence[key_of], axis=-1)
    else:
        oracle = jnp.zeros(out.prob.shape[:2], out.prob.dtype)
    dtype = out.prob.dtype
    return ActiveModel(
        gains=gains,
        key_of=key_of,
        prob=out.prob,
        next_state=out.next_state,
        done=out.done,
        task_reward=task_reward,
        oracle_reward=oracle,
        info_lambda=jnp.asarray(info_lambda, dtype),
        gamma=jnp.asarray(gamma, dtype),
        replan_tv=jnp.asarray(replan_tv, dtype),
        replan_every=jnp.asarray(replan_every, jnp.int32),
    )


def action_gains(model: ActiveModel, probs, obs=None):
    r""":math:`G_\pi(s, a)`: ``[S, A]``, or ``[A]`` at state ``obs``; jittable."""
    if obs is None:
        gain = all_key_gains(model.gains, probs)[model.key_of]
        return jnp.sum(model.prob * gain, axis=-1)
    return jnp.sum(model.prob[obs] * gains_at(model.gains, probs, model.key_of[obs]), axis=-1)


def plan(model: ActiveModel, reward):
    r"""Value iteration (module docstring) on reward map ``reward`` ``[S, A]``, :data:`PLAN_SWEEPS` sweeps from 0."""
    continuation = model.gamma * model.prob * (1 - model.done)

    def sweep(_, q):
        return reward + jnp.sum(continuation * jnp.max(q, axis=-1)[model.next_state], axis=-1)

    return jax.lax.fori_loop(0, PLAN_SWEEPS, sweep, jnp.zeros_like(reward))


def _reward_map(model: ActiveModel, probs, policy: str):
    if policy == "oracle":
        return model.oracle_reward
    gain = action_gains(model, probs)
    if policy == "info_planned":
        return gain
    return model.info_lambda * gain + jnp.einsum("i,isa->sa", probs, model.task_reward)


def init_plan(model: ActiveModel, probs, policy: str) -> PlanState:
    """The first plan of ``policy`` under ``probs`` (an empty plan for ``"info_greedy"``)."""
    if policy not in PLANNED_POLICIES:
        return PlanState(jnp.zeros((0, NUM_ACTIONS)), probs, jnp.zeros((), jnp.int32))
    return PlanState(plan(model, _reward_map(model, probs, policy)), probs, jnp.zeros((), jnp.int32))


def _replan_across_seeds(model: ActiveModel, state: PlanState, probs, need, policy: str, axis_name, slots: int):
    r"""Replan the seeds of the ``vmap`` axis ``axis_name`` that ``need`` it, ``slots`` plans at a time.

    The flags and posteriors of all seeds are gathered (unbatched), so the
    loop over rounds is a real :func:`jax.lax.while_loop` and each round plans
    for ``slots`` waiting seeds only; each seed takes its own plan, so a seed's
    plan is the one :func:`init_plan` makes for its posterior.
    """
    pending = jax.lax.all_gather(need, axis_name)
    all_probs = jax.lax.all_gather(probs, axis_name)
    me = jax.lax.axis_index(axis_name)
    slots = min(slots, pending.shape[0])

    def one_round(carry):
        pending, q, plan_probs = carry
        chosen = jnp.argsort(~pending, stable=True)[:slots]
        valid = pending[chosen]
        plans = jax.vmap(lambda p: plan(model, _reward_map(model, p, policy)))(all_probs[chosen])
        hit = (chosen == me) & valid
        mine = jnp.any(hit)
        q = jnp.where(mine, plans[jnp.argmax(hit)], q)
        plan_probs = jnp.where(mine, probs, plan_probs)
        return pending.at[chosen].set(False), q, plan_probs

    _, q, plan_probs = jax.lax.while_loop(lambda c: jnp.any(c[0]), one_round, (pending, state.q, state.probs))
    return PlanState(q, plan_probs, jnp.where(need, 0, state.age))


def act(key, model: ActiveModel, state: PlanState, obs, probs, policy: str, axis_name=None, slots: int = REPLAN_SLOTS):
    """One action of ``policy`` at state ``obs`` under posterior ``probs``: ``(action, state)``; pure.

    A planned policy replans when the posterior has moved by more than
    ``replan_tv`` in total variation since its plan, or the plan is
    ``replan_every`` steps old. Alone, it replans inside :func:`jax.lax.cond`.
    Under ``jax.vmap(..., axis_name=axis_name)`` a batched condition would
    run the replanning at every step for every seed, so the seeds that need
    it are gathered and planned for, ``slots`` at a time, only when some do;
    each seed's actions are those it takes alone.
    """
    if policy == "info_greedy":
        return greedy_action(action_gains(model, probs, obs)[None], 0, key), state
    if policy != "oracle":
        moved = 0.5 * jnp.sum(jnp.abs(probs - state.probs)) > model.replan_tv
        need = moved | (state.age >= model.replan_every)
        if axis_name is None:
            state = jax.lax.cond(need, lambda: init_plan(model, probs, policy), lambda: state)
        else:
            state = _replan_across_seeds(model, state, probs, need, policy, axis_name, slots)
    action = greedy_action(state.q, obs, key)
    return action, state._replace(age=state.age + 1)
