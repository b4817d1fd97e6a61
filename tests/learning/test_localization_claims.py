"""The paper's four-corner experiment (14 tasks, random exploration, pair keys, target task 3).

Measured once at larger sizes (64 seeds = keys 2 and 3 x 32, 20,000 steps,
thorough libraries of 10,000 samples per pair), with default BTLT scoring each
pair's sample mean:

- slip 0.01: BTLT P(true) >= 0.95 for good in 3 % of seeds by step 2,000,
  27 % by 5,000, 48 % by 10,000, 55 % by 12,000 and 89 % by 20,000 (median
  10,800 steps); slip 0: 89 % by 5,000 and 100 % by 10,000. Under slip a pair
  seen a few times next to a wall or a goal is far from its CLT limit, and the
  small differences between the tasks' learned mixture variances then add
  noise to the evidence (the transition keys of validation/slip.py remove the
  mixtures);
- MSE's argmin is right for good from a median of 1,431-1,590 steps, so it
  settles *before* BTLT is confident: the paper's "fewer samples than MSE"
  does not reproduce with pair keys at slip 0.01;
- Trivial Bayes: right at the end in 100 % of seeds at slip 0, but only 44 %
  at slip 0.01 (12,000 steps), with 5 times as many swings;
- the novelty test (the sample mean against the task's mean, with the
  target's own variance estimate) flags the library target in none of 64
  seeds by 5,000 steps, 3 % by 12,000 and 28 % by 20,000 (repeated per-pair
  tests: validation/thresholds.py); the held-out target is flagged by 12,000
  steps in 20 % (pairs with fewer than 7 samples are not tested, and a goal
  pair rarely reaches 7 in 12,000 random steps).

Here 32 seeds (key 11); each bound is the measured rate moved by 2.5 (novelty:
3) binomial standard deviations of a 32-seed estimate (sd <= 0.088), toward
failing only a real regression.
"""

import jax
import numpy as np
import pytest

from btlt_ppl.learning.rollout import run_localization
from btlt_ppl.validation.libraries import four_corner_library

TARGET = 3
NUM_SEEDS = 32
NUM_STEPS = 12_000


def _binomial_margin(rate, n=NUM_SEEDS, z=2.5):
    return z * np.sqrt(max(rate * (1 - rate), 0.05 * 0.95) / n)


@pytest.fixture(scope="module")
def episodes():
    out = {}
    for slip in (0.0, 0.01):
        ds = run_localization(four_corner_library(slip=slip), None, TARGET, NUM_STEPS, NUM_SEEDS, key=jax.random.key(11))
        out[slip] = ds
    return out


def _confident_for_good(p_true, level=0.95):
    """First step from which P(true) >= level until the end (inf if never)."""
    ok = p_true >= level
    tail = np.flip(np.logical_and.accumulate(np.flip(ok, -1), -1), -1)
    return np.where(tail.any(-1), ok.shape[-1] - tail.sum(-1) + 1, np.inf)


def _right_for_good(best, target):
    ok = best == target
    tail = np.flip(np.logical_and.accumulate(np.flip(ok, -1), -1), -1)
    return np.where(tail.any(-1), ok.shape[-1] - tail.sum(-1) + 1, np.inf)


def test_btlt_becomes_confident_in_the_true_task_for_good(episodes):
    settle = _confident_for_good(episodes[0.01].btlt.values[..., TARGET])
    # Measured: 55 % by 12,000 steps at slip 0.01, 100 % at slip 0.
    assert np.mean(settle <= NUM_STEPS) >= 0.55 - _binomial_margin(0.55)
    settle0 = _confident_for_good(episodes[0.0].btlt.values[..., TARGET])
    assert np.mean(settle0 <= NUM_STEPS) >= 1.0 - _binomial_margin(1.0)


def test_mse_settles_before_btlt_is_confident_with_pair_keys_at_slip_one_percent(episodes):
    ds = episodes[0.01]
    btlt = _confident_for_good(ds.btlt.values[..., TARGET])
    mse = _right_for_good(ds.mse_best.values, TARGET)
    # The paper's claim is the reverse; the measured median gap is thousands of steps.
    assert np.median(mse) < np.median(btlt)


def test_trivial_bayes_settles_at_slip_zero_and_is_erratic_under_slip(episodes):
    def final_right(ds):
        return np.mean(ds.trivial_bayes.values[:, -1].argmax(-1) == TARGET)

    def swings(ds):
        best = ds.trivial_bayes.values.argmax(-1)
        return np.mean(np.sum(best[:, 1:] != best[:, :-1], axis=1))

    # Measured: 100 % at slip 0, 44 % at slip 0.01.
    assert final_right(episodes[0.0]) >= 1.0 - _binomial_margin(1.0)
    assert final_right(episodes[0.01]) <= 0.44 + _binomial_margin(0.44)
    assert swings(episodes[0.01]) > 2 * swings(episodes[0.0])


def test_novel_target_is_flagged_and_library_target_rarely_early(episodes):
    library = four_corner_library(slip=0.01)
    held_out = library.subset([i for i in range(library.num_tasks) if i != TARGET])
    novel = run_localization(held_out, None, library.task(TARGET), NUM_STEPS, NUM_SEEDS, key=jax.random.key(12))
    flagged_novel = novel.novel.values.any(-1).mean()
    early_false = episodes[0.01].novel.values[:, :5000].any(-1).mean()
    print(f"novel target flagged in {flagged_novel:.2f} of seeds; library target by 5,000 steps {early_false:.2f}")
    late_false = episodes[0.01].novel.values.any(-1).mean()
    # Measured: library target falsely flagged in 0 % of seeds by 5,000 steps
    # and 3 % by 12,000; the held-out target in 20 % by 12,000.
    assert early_false <= 0.0 + _binomial_margin(0.0, z=3.0)
    assert flagged_novel >= 1 / NUM_SEEDS
    assert flagged_novel > late_false


@pytest.mark.slow
def test_paper_scale_btlt_localizes_most_seeds_by_20000_steps_and_novelty_false_alarms_accumulate():
    # Measured once (64 seeds, keys 2 and 3): P(true) >= 0.95 for good in 89 % of
    # seeds by 20,000 steps, and the novelty test, repeated at every step, flags
    # the library target in none by 5,000 steps but 28 % by 20,000.
    ds = run_localization(four_corner_library(slip=0.01), None, TARGET, 20_000, 64, key=jax.random.key(21))
    settle = _confident_for_good(ds.btlt.values[..., TARGET])
    assert np.mean(settle <= 20_000) >= 0.89 - _binomial_margin(0.89, n=64)
    flagged = ds.novel.values
    assert np.mean(flagged.any(-1)) >= 0.28 - _binomial_margin(0.28, n=64)
    assert np.mean(flagged.any(-1)) > np.mean(flagged[:, :5000].any(-1))
