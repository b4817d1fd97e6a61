"""The three counterexamples of the evidence audit hold the right way with default settings.

1. One reward of 0 on the move into task j's goal, where every other task
   predicts exactly 0, is evidence *against* j.
2. Data that match a library task exactly are never flagged novel.
3. With normal rewards (slip 0, pair keys) and with transition keys at slip
   0.01, default BTLT is right at the end of almost every run.

The paper-literal reading (``statistic="posterior_mean"``) is run beside each,
so that the failure the default fixes stays documented by a test.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from btlt_ppl import NormalGamma, RewardStats
from btlt_ppl.inference import across_library_prior, novelty_test
from btlt_ppl.learning.rollout import make_localizer, run_localization
from btlt_ppl.validation.libraries import four_corner_library, single_goal_library


def _goal_entry(library, task):
    """The flat pair into ``task``'s goal: only ``task`` pays there; every other task's mean is 0."""
    theta = np.asarray(library.posterior.theta).reshape(library.num_tasks, -1)
    others = np.delete(theta, task, axis=0)
    return int(np.argmax(np.where(np.abs(others).max(axis=0) < 1e-3, theta[task], -np.inf)))


@pytest.mark.parametrize("task", [3, 9])
def test_a_zero_where_only_task_j_pays_is_evidence_against_j(task):
    library = single_goal_library()
    pair = _goal_entry(library, task)
    localizer = make_localizer(library)
    state = localizer.update(localizer.init(), pair, 0.0)
    log_lik = np.asarray(state.log_lik_btlt)
    # Task j's goal reward has sd of order 1 around a mean of several units,
    # so a 0 costs it nats; the other tasks predict 0 exactly (measured: -12.5 nats for j = 3).
    assert log_lik[task] - np.delete(log_lik, task).max() < -5
    assert float(localizer.posterior(state)[task]) < 1e-3
    for method in ("trivial_bayes", "generative"):
        assert float(localizer.posterior(state, method)[task]) < 1e-3, method
    # The paper read literally scores the prior-shrunk mean, pulled off 0
    # toward the library average: impossible under the tasks that predict 0,
    # so the evidence points the wrong way.
    literal = make_localizer(library, statistic="posterior_mean")
    wrong = literal.update(literal.init(), pair, 0.0)
    assert float(literal.posterior(wrong)[task]) > 0.99


@pytest.mark.parametrize("count", [7.0, 30.0])
def test_data_that_match_a_task_exactly_are_never_flagged_novel(count):
    library = four_corner_library()
    post = NormalGamma(*(jnp.asarray(x) for x in library.posterior))
    prior = across_library_prior(post)
    literal_rejections = []
    for g in range(library.num_tasks):
        task = NormalGamma(*(x[g] for x in post))
        perfect = RewardStats(jnp.full(task.theta.shape, count), task.theta, count * task.beta / (task.alpha - 1))
        assert int(novelty_test(task, perfect, target_prior=prior).rejected.sum()) == 0
        literal = novelty_test(task, perfect, statistic="posterior_mean", target_prior=prior)
        literal_rejections.append(int(literal.rejected.sum()))
    # Measured for the literal reading: up to 12 pairs rejected for 9 or 10 of the 14 tasks.
    assert sum(r > 0 for r in literal_rejections) >= 5


#: 14 targets x 4 seeds x 6,000 random-exploration steps: the audit's setting.
NUM_SEEDS, NUM_STEPS = 4, 6000


@pytest.mark.parametrize(("slip", "reward_key"), [(0.0, "pair"), (0.01, "transition")])
def test_default_btlt_is_right_in_almost_every_run_where_the_rewards_are_normal(slip, reward_key):
    library = four_corner_library(slip=slip, reward_key=reward_key)
    right = []
    for target in range(library.num_tasks):
        ds = run_localization(
            library, None, target, NUM_STEPS, NUM_SEEDS, methods=("btlt",), key=jax.random.key(500 + target)
        )
        right.extend(ds.btlt.isel(step=-1).argmax("task").values == target)
    # "At least 0.97 of runs": at most 1 miss in 56. Measured: 56 of 56 in both
    # settings (other keys); a true rate of 0.999 fails this with probability 0.0015.
    assert len(right) == 56 and sum(right) >= 55, f"right in {sum(right)} of 56"
