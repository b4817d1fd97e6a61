r"""Agents for the grid world: value iteration, Q-learning and simple policies (SPEC section 5).

- :func:`value_iteration` computes :math:`Q^*` on the exact model, the policy of a
  thoroughly learned library task.
- :func:`q_learning` learns from scratch: epsilon-greedy tabular Q-learning,
  one jitted ``lax.scan`` over steps, ``vmap``-ped over seeds.
- :func:`greedy_action` (epsilon-greedy on given Q-values, used for task
  switching) and :func:`random_action` (random exploration).
- :func:`evaluate_policy` follows fixed Q-values, e.g. :math:`Q^*`, to give the
  reward that learning should approach.

Episodes restart at a random start after an absorbing goal
(:meth:`GridWorld.step_auto_reset`); rewards are counted per world step.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.envs.exact import reward_outcomes
from btlt_ppl.envs.grid import NUM_ACTIONS, EnvParams, GridWorld
from btlt_ppl.inference.checks import check_count, concrete

__all__ = [
    "QLearningResult",
    "evaluate_policy",
    "greedy_action",
    "q_learning",
    "random_action",
    "value_iteration",
]


class QLearningResult(NamedTuple):
    """Final Q-values ``[seeds, S, A]``; reward and episode end of every step ``[seeds, steps]``."""

    q: jnp.ndarray
    reward: jnp.ndarray
    done: jnp.ndarray


def _check_gamma(gamma):
    value = concrete(gamma)
    if value is not None and not np.all((value >= 0) & (value < 1)):
        raise ValueError(f"gamma must lie in [0, 1); got {gamma!r}")


def _check_probability(name, value):
    checked = concrete(value)
    if checked is not None and not np.all((checked >= 0) & (checked <= 1)):
        raise ValueError(f"{name} must lie in [0, 1]; got {value!r}")


def value_iteration(world: GridWorld, params: EnvParams, gamma=0.95, num_iters: int = 600):
    r"""Optimal Q-values on the exact model by value iteration.

    .. math::

        Q_{t+1}(s, a) = \sum_k p_k \left[ m_k + \gamma\, (1 - d_k)
            \max_{a'} Q_t(s'_k, a') \right],

    with outcome probabilities :math:`p_k`, mean rewards :math:`m_k`, next
    states :math:`s'_k` and absorbing flags :math:`d_k` from
    :func:`~btlt_ppl.envs.exact.reward_outcomes` (an absorbing outcome has no
    continuation). From :math:`Q_0 = 0` the error after :math:`t` sweeps is at
    most :math:`\gamma^t \max|Q^*|`: with the defaults :math:`0.95^{600} \approx
    4 \cdot 10^{-14}` relative, below float64 rounding of the sum.

    Parameters
    ----------
    world : GridWorld
    params : EnvParams
        Unbatched; ``vmap`` over tasks.
    gamma : float
        Discount in [0, 1).
    num_iters : int
        Number of sweeps.

    Returns
    -------
    array [S, A]
    """
    _check_gamma(gamma)
    check_count("num_iters", num_iters)
    out = reward_outcomes(world, params)
    immediate = jnp.sum(out.prob * out.reward_mean, axis=-1)
    continuation = gamma * out.prob * (1 - out.done)

    def sweep(_, q):
        return immediate + jnp.sum(continuation * jnp.max(q, axis=-1)[out.next_state], axis=-1)

    return jax.lax.fori_loop(0, num_iters, sweep, jnp.zeros_like(immediate))


def random_action(key):
    """A uniformly random action in ``{0, 1, 2, 3}`` (random exploration)."""
    # Materialised once: XLA would otherwise recompute the draw's hash in
    # every fusion that reads the action (btlt_ppl.envs.grid.GridWorld.reset).
    return jax.lax.optimization_barrier(jax.random.randint(key, (), 0, NUM_ACTIONS))


def greedy_action(q, obs, key, epsilon=0.0):
    r"""Epsilon-greedy action on Q-values.

    With probability :math:`\epsilon` a uniformly random action, otherwise
    :math:`\arg\max_a Q(s, a)` with ties broken uniformly at random (so that a
    table of zeros explores instead of always turning left).

    Parameters
    ----------
    q : array [S, A]
    obs : int
        The state index.
    key : PRNG key
    epsilon : float
        Exploration probability in [0, 1].
    """
    key_explore, key_random, key_tie = jax.random.split(key, 3)
    row = q[obs]
    tie_logits = jnp.where(row == jnp.max(row), 0.0, -jnp.inf)
    # Each draw is materialised once, as in random_action.
    greedy = jax.lax.optimization_barrier(jax.random.categorical(key_tie, tie_logits))
    explore = jax.lax.optimization_barrier(jax.random.uniform(key_explore)) < epsilon
    return jnp.where(explore, random_action(key_random), greedy).astype(jnp.int32)


@partial(jax.jit, static_argnames=("world", "num_steps", "num_seeds"))
def _run(key, world, params, q_init, num_steps, num_seeds, epsilon, learning_rate, gamma):
    def one_seed(key):
        key_reset, key_steps = jax.random.split(key)
        obs, state = world.reset(key_reset, params)

        def body(carry, key):
            q, obs, state = carry
            key_action, key_step = jax.random.split(key)
            action = greedy_action(q, obs, key_action, epsilon)
            next_obs, state, reward, done, info = world.step_auto_reset(
                key_step, state, action, params
            )
            # Bootstrap from the state the step reached, not the reset start.
            target = reward + gamma * jnp.where(done, 0.0, jnp.max(q[info["next_state"]]))
            q = q.at[obs, action].add(learning_rate * (target - q[obs, action]))
            return (q, next_obs, state), (reward, done)

        (q, _, _), (rewards, dones) = jax.lax.scan(
            body, (q_init, obs, state), jax.random.split(key_steps, num_steps)
        )
        return q, rewards, dones

    q, rewards, dones = jax.vmap(one_seed)(jax.random.split(key, num_seeds))
    return QLearningResult(q, rewards, dones)


def _q_init(world, params, q_init):
    shape = (world.num_states, world.num_actions)
    if q_init is None:
        return jnp.zeros(shape, params.goal_mean.dtype)
    q_init = jnp.asarray(q_init, params.goal_mean.dtype)
    if q_init.shape != shape:
        raise ValueError(f"q_init must have shape {shape}; got {q_init.shape}")
    return q_init


def q_learning(
    key,
    world: GridWorld,
    params: EnvParams,
    num_steps: int,
    num_seeds: int,
    epsilon=0.1,
    learning_rate=0.1,
    gamma=0.95,
    q_init=None,
) -> QLearningResult:
    r"""Epsilon-greedy tabular Q-learning from scratch (Watkins), over ``num_seeds`` seeds.

    .. math::

        Q(s, a) \leftarrow Q(s, a) + \eta \left[ r + \gamma (1 - d)
            \max_{a'} Q(s', a') - Q(s, a) \right],

    with learning rate :math:`\eta`, and :math:`d = 1` when the step entered an
    absorbing goal (the episode then restarts at a random start).

    Parameters
    ----------
    key : PRNG key
        Split into one key per seed.
    world, params : GridWorld, EnvParams
    num_steps, num_seeds : int
        World steps per seed and number of independent seeds.
    epsilon : float
        Exploration probability in [0, 1].
    learning_rate : float
        :math:`\eta` in [0, 1].
    gamma : float
        Discount in [0, 1).
    q_init : array [S, A], optional
        Initial Q-values (zeros by default), e.g. a library task's for transfer.

    Returns
    -------
    QLearningResult
    """
    check_count("num_steps", num_steps)
    check_count("num_seeds", num_seeds)
    _check_probability("epsilon", epsilon)
    _check_probability("learning_rate", learning_rate)
    _check_gamma(gamma)
    q0 = _q_init(world, params, q_init)
    return _run(key, world, params, q0, num_steps, num_seeds, epsilon, learning_rate, gamma)


def evaluate_policy(
    key, world: GridWorld, params: EnvParams, q, num_steps: int, num_seeds: int, epsilon=0.0
) -> QLearningResult:
    """Follow epsilon-greedy actions on fixed Q-values ``q`` (no learning).

    The same loop as :func:`q_learning` with learning rate 0, so the two are
    directly comparable step for step. Returns the (unchanged) ``q`` per seed
    and the rewards.
    """
    check_count("num_steps", num_steps)
    check_count("num_seeds", num_seeds)
    _check_probability("epsilon", epsilon)
    q0 = _q_init(world, params, q)
    return _run(key, world, params, q0, num_steps, num_seeds, epsilon, 0.0, 0.0)
