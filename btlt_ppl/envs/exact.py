r"""The exact model of the grid world: transitions and the reward mixture per pair.

Each state-action pair has :math:`K = 3` outcomes (intended, slipped
counter-clockwise, slipped clockwise; a turn puts probability 1 on the first).
Outcome :math:`k` has probability :math:`p_k`, a next state and a reward that is
a constant (:math:`\sigma_k = 0`) or normal (a goal entry):

.. math::

    R(s, a) \sim \sum_k p_k\, \mathcal N(m_k, \sigma_k^2),

a mixture, hence *non-normal* wherever the outcomes' rewards differ, i.e. next
to a wall or a goal when ``slip > 0`` (SPEC section 4, the paper's figure 1).
The geometry comes from :meth:`btlt_ppl.envs.grid.GridWorld.outcome`, the one
the sampler uses.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from btlt_ppl.envs.grid import (
    BACKWARD_REWARD,
    FORWARD,
    NUM_ACTIONS,
    NUM_OUTCOMES,
    WALL_REWARD,
    EnvParams,
    GridWorld,
)

__all__ = [
    "RewardMoments",
    "RewardOutcomes",
    "expected_reward",
    "reward_moments",
    "reward_outcomes",
    "transition_probabilities",
]


class RewardOutcomes(NamedTuple):
    r"""The outcomes of every pair, each field ``[S, A, K]``.

    Parameters
    ----------
    prob : array
        :math:`p_k`, summing to 1 over ``K``.
    next_state : int32 array
        The state reached.
    reward_mean, reward_std : array
        :math:`m_k` and :math:`\sigma_k` of the outcome's reward.
    done : bool array
        Whether the outcome enters an absorbing goal.
    """

    prob: jnp.ndarray
    next_state: jnp.ndarray
    reward_mean: jnp.ndarray
    reward_std: jnp.ndarray
    done: jnp.ndarray


class RewardMoments(NamedTuple):
    """Exact moments of :math:`R(s, a)`, each field ``[S, A]``."""

    mean: jnp.ndarray
    variance: jnp.ndarray
    skewness: jnp.ndarray
    excess_kurtosis: jnp.ndarray


def reward_outcomes(world: GridWorld, params: EnvParams) -> RewardOutcomes:
    r"""Probability, next state and reward law of every (state, action, outcome).

    .. math::

        p = (1 - \mathrm{slip}, \mathrm{slip}/2, \mathrm{slip}/2)
        \text{ for moves}, \quad (1, 0, 0) \text{ for turns};\qquad
        m_k = -3[\text{wall}] - [\text{backward}] + \mu_g [\text{enter } g],
        \quad \sigma_k = \sigma_g [\text{enter } g].

    Parameters
    ----------
    world : GridWorld
    params : EnvParams
        Unbatched (``vmap`` over tasks).

    Raises
    ------
    TypeError, ValueError
        When concrete ``params`` are not one task of ``world``
        (:meth:`~btlt_ppl.envs.grid.GridWorld.check_params`).
    """
    world.check_params(params, batched=False)
    x, y, heading = world.decode(jnp.arange(world.num_states, dtype=jnp.int32))
    action = jnp.arange(NUM_ACTIONS, dtype=jnp.int32)[None, :, None]
    outcome = jnp.arange(NUM_OUTCOMES, dtype=jnp.int32)[None, None, :]
    x, y, heading = (v[:, None, None] for v in (x, y, heading))
    result = world.outcome(x, y, heading, action, outcome, params)
    slip = params.slip
    move_prob = jnp.stack([1 - slip, slip / 2, slip / 2])
    turn_prob = jnp.array([1, 0, 0], slip.dtype)
    prob = jnp.where(action >= FORWARD, move_prob, turn_prob)
    prob = jnp.broadcast_to(prob, result.hit_wall.shape)
    dtype = params.goal_mean.dtype
    reward_mean = (
        WALL_REWARD * result.hit_wall
        + BACKWARD_REWARD * result.is_backward
        + jnp.sum(jnp.where(result.goal_hit, params.goal_mean, 0.0), axis=-1)
    ).astype(dtype)
    reward_std = jnp.sum(jnp.where(result.goal_hit, params.goal_std, 0.0), axis=-1).astype(dtype)
    done = jnp.any(result.goal_hit & jnp.asarray(world.absorbing, bool), axis=-1)
    next_state = world.encode(result.x, result.y, result.heading).astype(jnp.int32)
    return RewardOutcomes(prob, next_state, reward_mean, reward_std, done)


def transition_probabilities(world: GridWorld, params: EnvParams) -> jnp.ndarray:
    r""":math:`P(s' \mid s, a)` as a dense ``[S, A, S]`` array.

    Outcomes that land on the same state (e.g. two wall hits) add up.
    """
    out = reward_outcomes(world, params)
    s = jnp.arange(world.num_states)[:, None, None]
    a = jnp.arange(NUM_ACTIONS)[None, :, None]
    shape = (world.num_states, NUM_ACTIONS, world.num_states)
    return jnp.zeros(shape, out.prob.dtype).at[s, a, out.next_state].add(out.prob)


def expected_reward(world: GridWorld, params: EnvParams) -> jnp.ndarray:
    r""":math:`E[R(s, a)] = \sum_k p_k m_k`, ``[S, A]``."""
    out = reward_outcomes(world, params)
    return jnp.sum(out.prob * out.reward_mean, axis=-1)


def reward_moments(world: GridWorld, params: EnvParams) -> RewardMoments:
    r"""Exact mean, variance, skewness and excess kurtosis of :math:`R(s, a)`.

    With :math:`\mu = \sum_k p_k m_k` and :math:`d_k = m_k - \mu`, the central
    moments of the normal mixture are

    .. math::

        \mu_2 = \sum_k p_k (d_k^2 + \sigma_k^2), \quad
        \mu_3 = \sum_k p_k (d_k^3 + 3 d_k \sigma_k^2), \quad
        \mu_4 = \sum_k p_k (d_k^4 + 6 d_k^2 \sigma_k^2 + 3 \sigma_k^4),

    skewness :math:`\mu_3 / \mu_2^{3/2}` and excess kurtosis
    :math:`\mu_4 / \mu_2^2 - 3`.

    Where every outcome of positive probability has the same :math:`m_k` and
    :math:`\sigma_k` the reward is exactly normal, or constant when
    :math:`\sigma_k = 0` (a degenerate normal): there the variance is
    :math:`\sigma_k^2` exactly and skewness and excess kurtosis are defined as 0,
    the values of a normal law, instead of rounding noise over a zero variance.
    """
    out = reward_outcomes(world, params)
    p, m, sd = out.prob, out.reward_mean, out.reward_std
    mean = jnp.sum(p * m, axis=-1)
    d = m - mean[..., None]
    v = sd**2
    mu2 = jnp.sum(p * (d**2 + v), axis=-1)
    mu3 = jnp.sum(p * (d**3 + 3 * d * v), axis=-1)
    mu4 = jnp.sum(p * (d**4 + 6 * d**2 * v + 3 * v**2), axis=-1)
    ref = jnp.argmax(p, axis=-1)[..., None]
    m_ref = jnp.take_along_axis(m, ref, axis=-1)
    sd_ref = jnp.take_along_axis(sd, ref, axis=-1)
    is_normal = jnp.all((p == 0) | ((m == m_ref) & (sd == sd_ref)), axis=-1)
    normal_var = sd_ref[..., 0] ** 2
    safe = jnp.where(is_normal, 1.0, mu2)
    return RewardMoments(
        mean=jnp.where(is_normal, m_ref[..., 0], mean),
        variance=jnp.where(is_normal, normal_var, mu2),
        skewness=jnp.where(is_normal, 0.0, mu3 / safe**1.5),
        excess_kurtosis=jnp.where(is_normal, 0.0, mu4 / safe**2 - 3),
    )
