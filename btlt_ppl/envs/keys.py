r"""Reward keys: what the reward statistics are conditioned on.

The paper writes the reward density as :math:`f(r \mid s, a, s')` but models
:math:`R(s, a)`, which marginalises over the next state. With slip that
marginal is a mixture (:mod:`btlt_ppl.envs.exact`), non-normal next to walls
and goals: the reason Trivial Bayes fails and BTLT needs the central limit
theorem. In an MGMDP every task shares :math:`P(s' \mid s, a)`, so the next
state carries no task information by itself, but conditioning on it removes the
mixture: given :math:`(s, a, s')` the grid world's reward is exactly normal
(a goal's :math:`\mathcal N(\mu_g, \sigma_g^2)`) or a constant (0, a wall's
-3, a backward move's -1). The agent observes :math:`s'` at every step.

Two keyings, chosen by ``reward_key``:

- ``"pair"``: :math:`(s, a)`, the paper's, the default; statistics ``[S, A]``,
  flat key ``s * A + a``.
- ``"transition"``: :math:`(s, a, s')`, stored compactly through the exact
  model's :math:`K = 3` outcomes of each pair rather than a dense
  ``[S, A, S]`` array: statistics ``[S, A, K]``, flat key
  ``(s * A + a) * K + k^*`` where :math:`k^*` is the *canonical* outcome, the
  smallest outcome index with the same next state (two wall hits that both
  leave the agent in place share one key). Slots that are no canonical outcome,
  and outcomes of probability 0, are never visited and keep the prior.

Deterministic rewards. Given :math:`s'` a wall or a turn pays a constant, so
the sample variance of its key is 0 and the library posterior's :math:`\beta`
only grows by the prior-data conflict term of the conjugate update. A proper
gamma prior on the precision, :data:`btlt_ppl.learning.library.DEFAULT_LIBRARY_PRIOR`
(:math:`\alpha = 2`, :math:`\beta = 0.01`, an :math:`E[S^2]` floor), keeps it
proper. The BTLT Student-t of such a key then has scale
:math:`\sqrt{\beta_i / (\alpha_i n_k)}`, which shrinks like :math:`1/\sqrt{N n_k}`
with the library's :math:`N` samples: a tight t around the constant, under which a
target reward that differs from the library's constant is essentially
impossible. That is intended for constants shared by every task (walls,
backward moves, turns, the non-goal landing cell of a slip), where every task
scores the target alike and the key adds nothing to the comparison.
"""

from __future__ import annotations

from functools import cache

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.envs.exact import RewardMoments, reward_moments, reward_outcomes
from btlt_ppl.envs.grid import NUM_ACTIONS, NUM_OUTCOMES, EnvParams, GridWorld

__all__ = [
    "REWARD_KEYS",
    "canonical_outcomes",
    "check_reward_key",
    "key_index",
    "key_reward_moments",
    "key_shape",
]

REWARD_KEYS = ("pair", "transition")


def check_reward_key(reward_key) -> str:
    """Return ``reward_key`` or raise ``ValueError`` naming the allowed ones."""
    if reward_key not in REWARD_KEYS:
        raise ValueError(f"reward_key must be one of {REWARD_KEYS}; got {reward_key!r}")
    return reward_key


@cache
def canonical_outcomes(world: GridWorld) -> np.ndarray:
    r"""The canonical outcome :math:`k^*` of every (state, action, outcome), int32 ``[S, A, K]``.

    .. math::

        k^*(s, a, k) = \min\{k' : s'(s, a, k') = s'(s, a, k)\}.

    The next states come from the exact model and do not depend on the task
    (the MGMDP property), so one table serves every task of a world. Cached per
    world; the array is read-only.
    """
    # Eager even when first called while tracing: the table is a constant of the world.
    with jax.ensure_compile_time_eval():
        next_state = np.asarray(reward_outcomes(world, world.default_params()).next_state)
    same = next_state[..., :, None] == next_state[..., None, :]
    canon = np.argmax(same, axis=-1).astype(np.int32)
    canon.setflags(write=False)
    return canon


def key_shape(world: GridWorld, reward_key: str) -> tuple[int, ...]:
    """``(S, A)`` for ``"pair"``, ``(S, A, K)`` for ``"transition"``."""
    pairs = (world.num_states, NUM_ACTIONS)
    return pairs if check_reward_key(reward_key) == "pair" else pairs + (NUM_OUTCOMES,)


def key_index(world: GridWorld, reward_key: str, pair, outcome):
    r"""Flat key of the step from flat ``pair`` :math:`= sA + a` with realised ``outcome`` :math:`k`.

    ``pair`` for ``"pair"``; :math:`(sA + a) K + k^*(s, a, k)` for
    ``"transition"``. Works on NumPy arrays and inside ``jit`` alike, so a
    recorded trajectory (``pair``, ``outcome``) can be replayed under either
    keying.
    """
    if check_reward_key(reward_key) == "pair":
        return pair
    return _transition_key(pair, outcome, jnp.asarray(canonical_outcomes(world).reshape(-1, NUM_OUTCOMES)))


@jax.jit
def _transition_key(pair, outcome, canon):
    """:func:`key_index`'s transition key from the world's canonical outcomes, one compiled program per shape."""
    return pair * NUM_OUTCOMES + canon[pair, outcome]


def key_reward_moments(world: GridWorld, params: EnvParams, reward_key: str) -> RewardMoments:
    r"""Exact moments of the reward given each key, fields of shape :func:`key_shape`.

    ``"pair"`` is :func:`btlt_ppl.envs.exact.reward_moments`, the mixture over
    the :math:`K` outcomes. For ``"transition"`` the reward given slot
    :math:`j` is the normal mixture of the outcomes with :math:`k^* = j`,
    weighted by :math:`p_k / \sum_{k^* = j} p_k`, with the central moments of
    that function. Every key merges outcomes of one reward law, so its
    skewness and excess kurtosis come out 0 (a normal, or a constant); the
    mixture formula computes them rather than assuming it. Keys of
    probability 0 get the moments of outcome :math:`j`'s own law.
    """
    if check_reward_key(reward_key) == "pair":
        return reward_moments(world, params)
    out = reward_outcomes(world, params)
    canon = jnp.asarray(canonical_outcomes(world))
    m, v = out.reward_mean, out.reward_std**2
    slots = []
    for j in range(NUM_OUTCOMES):
        weight = jnp.where(canon == j, out.prob, 0.0)
        total = jnp.sum(weight, axis=-1, keepdims=True)
        p = jnp.where(
            total > 0, weight / jnp.where(total > 0, total, 1), jnp.arange(NUM_OUTCOMES) == j
        )
        # Centre on outcome j's mean first: equal means then give d = 0 exactly,
        # not rounding noise that a near-zero variance would blow up.
        m_j = m[..., j : j + 1]
        mean = m_j[..., 0] + jnp.sum(p * (m - m_j), axis=-1)
        d = m - mean[..., None]
        mu2 = jnp.sum(p * (d**2 + v), axis=-1)
        mu3 = jnp.sum(p * (d**3 + 3 * d * v), axis=-1)
        mu4 = jnp.sum(p * (d**4 + 6 * d**2 * v + 3 * v**2), axis=-1)
        # A constant (mu2 = 0) is a degenerate normal: shape moments 0, as in exact.py.
        safe = jnp.where(mu2 > 0, mu2, 1.0)
        slots.append(
            (
                mean,
                mu2,
                jnp.where(mu2 > 0, mu3 / safe**1.5, 0.0),
                jnp.where(mu2 > 0, mu4 / safe**2 - 3, 0.0),
            )
        )
    return RewardMoments(*(jnp.stack(x, axis=-1) for x in zip(*slots)))
