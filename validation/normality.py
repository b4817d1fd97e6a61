r"""How far the grid world's rewards are from normal, per reward key, from its exact model.

Under slip a pair's reward is a mixture over the outcomes of the move
(:func:`~btlt_ppl.envs.exact.reward_outcomes`); keyed by transition it is
normal or constant given the outcome (:mod:`btlt_ppl.envs.keys`). For every
visitable key this module gives the exact skewness and excess kurtosis
(:func:`~btlt_ppl.envs.keys.key_reward_moments`) and, on the representative
pairs of :data:`PAIR_KINDS`, D'Agostino-Pearson tests
(:func:`scipy.stats.normaltest`) on rewards drawn from the exact law.
"""

from __future__ import annotations

from functools import partial

import jax
import numpy as np
from scipy import stats

from btlt_ppl.envs.exact import reward_outcomes
from btlt_ppl.envs.grid import FORWARD, NUM_ACTIONS, NUM_OUTCOMES, WALL_REWARD
from btlt_ppl.envs.keys import canonical_outcomes, key_reward_moments

__all__ = ["NORMALITY_LEVEL", "PAIR_KINDS", "QUANTILES", "non_normality"]

#: Representative pairs of the normality test: forward along a wall with a
#: slip into it; forward next to a goal with a slip into it; forward into a
#: goal with a slip past it.
PAIR_KINDS = ("wall", "goal_slip", "goal_entry")
#: Level of the normality tests: the false-alarm rate per test on normal
#: rewards (1e-4, since the gate on slip 0's normal pair should almost never
#: fail by chance; seed 0 of the tiny profile draws p = 0.00098 there). Slip
#: mixtures give p-values below 1e-15 already at slip 0.01 and 2,000 samples.
NORMALITY_LEVEL = 1e-4
def _visitable_states(world) -> np.ndarray:
    """States off the goal cells; a goal cell is absorbing, so its pairs are never scored."""
    x, y, _ = world.decode(np.arange(world.num_states))
    return ~np.any([(x == gx) & (y == gy) for gx, gy in world.goals], axis=0)


def _representative_pairs(world, outcomes) -> np.ndarray:
    """Flat pair indices of :data:`PAIR_KINDS` in one task (geometry only, so the same at every slip)."""
    mean, std = outcomes.reward_mean[:, FORWARD], outcomes.reward_std[:, FORWARD]
    visitable = _visitable_states(world)
    plain_intended = visitable & (mean[:, 0] == 0) & (std[:, 0] == 0)
    rules = {
        "wall": plain_intended & (mean[:, 1:] == WALL_REWARD).any(-1) & (std == 0).all(-1),
        "goal_slip": plain_intended & (std[:, 1:] > 0).any(-1),
        "goal_entry": visitable & (std[:, 0] > 0) & (std[:, 1:] == 0).any(-1),
    }
    return np.array([np.flatnonzero(rules[kind])[0] * NUM_ACTIONS + FORWARD for kind in PAIR_KINDS])


def _sample_key(
    rng: np.random.Generator, world, outcomes, pair: int, slot: int | None, num_samples: int
) -> np.ndarray:
    """Rewards of one flat pair drawn from its exact mixture, given key ``slot`` (``None``: the pair's).

    Given slot :math:`j` the law is the mixture of the outcomes with
    :math:`k^* = j`, weighted by :math:`p_k`; a slot of probability 0 has its
    outcome :math:`j`'s law, as in :func:`~btlt_ppl.envs.keys.key_reward_moments`.
    """
    prob, mean, std = (
        np.asarray(x).reshape(-1, NUM_OUTCOMES)[pair]
        for x in (outcomes.prob, outcomes.reward_mean, outcomes.reward_std)
    )
    if slot is not None:
        in_slot = canonical_outcomes(world).reshape(-1, NUM_OUTCOMES)[pair] == slot
        prob = np.where(in_slot, prob, 0.0)
        if prob.sum() == 0:
            prob = np.arange(NUM_OUTCOMES) == slot
    k = rng.choice(prob.size, num_samples, p=prob / prob.sum())
    return mean[k] + std[k] * rng.standard_normal(num_samples)


def _normaltest_pvalue(rewards: np.ndarray) -> float:
    # A constant sample (a degenerate normal: a wall pair at slip 0) has no
    # skewness or kurtosis to test; NaN records "not testable", not "normal".
    if np.ptp(rewards) == 0:
        return float("nan")
    return float(stats.normaltest(rewards).pvalue)


@partial(jax.jit, static_argnums=(0, 3))
def _exact_model(world, tasks, task0, reward_key):
    """Exact moments of every task's keys and task 0's outcomes, in one compiled call."""
    moments = jax.vmap(key_reward_moments, in_axes=(None, 0, None))(world, tasks, reward_key)
    return moments, reward_outcomes(world, task0)


def _visitable_keys(world, outcomes, reward_key: str) -> np.ndarray:
    """Flat indices of the keys that random exploration can visit: off the goal cells, and
    for ``"transition"`` canonical slots of positive probability.
    """
    pairs = np.repeat(_visitable_states(world), NUM_ACTIONS)
    if reward_key == "pair":
        return np.flatnonzero(pairs)
    slots = (canonical_outcomes(world) == np.arange(NUM_OUTCOMES)) & (np.asarray(outcomes.prob) > 0)
    return np.flatnonzero(pairs[:, None] & slots.reshape(pairs.size, NUM_OUTCOMES))


def _tested_slots(world, moments, pairs, reward_key: str) -> list:
    """The key of each representative pair whose rewards are tested: the pair itself under
    ``"pair"``; under ``"transition"`` its canonical slot of largest variance (a goal's
    normal where there is one), ties to the lowest slot.
    """
    if reward_key == "pair":
        return [None] * len(pairs)
    canonical = (canonical_outcomes(world) == np.arange(NUM_OUTCOMES)).reshape(-1, NUM_OUTCOMES)
    variance = np.where(canonical, moments.variance[0].reshape(-1, NUM_OUTCOMES), -np.inf)
    return [int(j) for j in np.argmax(variance[pairs], axis=-1)]


#: Quantiles of the shape moments among the non-normal keys (``quantile`` coordinate).
QUANTILES = (0.5, 0.9, 1.0)


def _quantiles_among(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """:data:`QUANTILES` of ``x[mask]``, NaN where no entry is selected."""
    return np.quantile(x[mask], QUANTILES) if mask.any() else np.full(len(QUANTILES), np.nan)


def non_normality(libraries: dict, rng: np.random.Generator, num_samples: int) -> dict:
    """Per keying: exact moments over every visitable key, and normality tests on the
    representative pairs of task 0 (their keys, :func:`_tested_slots`).
    """
    per_key = {}
    for reward_key, library in libraries.items():
        moments, outcomes = jax.device_get(
            _exact_model(library.world, library.tasks, library.task(0), reward_key)
        )
        pairs = _representative_pairs(library.world, outcomes)
        slots = _tested_slots(library.world, moments, pairs, reward_key)
        keys = pairs if slots[0] is None else pairs * NUM_OUTCOMES + np.asarray(slots)
        skew, kurt = (
            x.reshape(library.num_tasks, -1) for x in (moments.skewness, moments.excess_kurtosis)
        )
        visitable = _visitable_keys(library.world, outcomes, reward_key)
        # Rounding in the mixture formulas leaves shape moments of a normal
        # key near eps; the smallest slip mixture (slip 0.01) has
        # |kurtosis| > 1, so sqrt(eps) separates the two with room to spare.
        tol = np.sqrt(np.finfo(skew.dtype).eps)
        shape = np.maximum(np.abs(skew[:, visitable]), np.abs(kurt[:, visitable]))
        non_normal = shape > tol

        samples = [
            _sample_key(rng, library.world, outcomes, int(p), j, num_samples)
            for p, j in zip(pairs, slots)
        ]
        per_key[reward_key] = {
            "fraction_non_normal": non_normal.mean(),
            "max_abs_shape": shape.max(),
            "abs_skewness_quantile": _quantiles_among(np.abs(skew[:, visitable]), non_normal),
            "excess_kurtosis_quantile": _quantiles_among(kurt[:, visitable], non_normal),
            "kind_pair": pairs,
            "kind_skewness": skew[0, keys],
            "kind_excess_kurtosis": kurt[0, keys],
            "normaltest_pvalue": np.array([_normaltest_pvalue(x) for x in samples]),
        }
        if reward_key == "pair":
            per_key["pair"] |= {
                "visitable_pair": visitable,
                "pair_skewness": skew[0, visitable],
                "pair_excess_kurtosis": kurt[0, visitable],
            }
    return per_key
