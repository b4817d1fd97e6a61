"""Transfer: the source choice, the target distance and Q-learning from given Q-tables."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from btlt_ppl import NormalGamma, RewardStats, posterior
from btlt_ppl.envs.grid import GridWorld
from btlt_ppl.inference import Localizer, across_library_prior
from btlt_ppl.inference.similarity import informativeness, target_distances, task_distance
from btlt_ppl.learning.agents import q_learning
from btlt_ppl.learning.rollout import replay_state as localize
from btlt_ppl.learning.transfer import choose_source, q_learning_from

NUM_TASKS, NUM_PAIRS = 3, 12


def library():
    """Three tasks that agree on every pair but the last four, where their means are 0, 5 and 10."""
    theta = np.zeros((NUM_TASKS, NUM_PAIRS))
    theta[:, -4:] = np.array([0.0, 5.0, 10.0])[:, None]
    full = (NUM_TASKS, NUM_PAIRS)
    return NormalGamma(jnp.asarray(theta), jnp.full(full, 1e4), jnp.full(full, 5e3), jnp.full(full, 5e3))


def feed(localizer, means, visits=30):
    """Rewards ``means[p] +- 1`` alternating, ``visits`` per pair: the sample mean is ``means[p]``, sd 1."""
    pairs = np.repeat(np.arange(NUM_PAIRS), visits)
    rewards = np.asarray(means)[pairs] + np.tile([1.0, -1.0], pairs.size // 2)
    return localize(localizer, jnp.asarray(pairs), jnp.asarray(rewards))


@pytest.fixture(scope="module")
def setup():
    lib = library()
    return lib, Localizer.build(lib, across_library_prior(lib))


def test_a_library_task_is_not_novel_and_is_its_own_source(setup):
    lib, localizer = setup
    choice = choose_source(localizer, feed(localizer, lib.theta[1]), lib)
    assert not bool(choice.is_novel) and int(choice.source) == 1 == int(choice.best_task)
    assert int(jnp.argmin(choice.distance)) == 1


def test_a_novel_task_takes_the_nearest_library_task_as_source(setup):
    lib, localizer = setup
    means = np.asarray(lib.theta[2]).copy()
    means[-4:] = [7.0, 7.0, 40.0, 40.0]  # nearer to task 2 (mean 10) than to 1 (5) on average, far from all
    choice = choose_source(localizer, feed(localizer, means), lib)
    assert bool(choice.is_novel) and float(choice.prob_novel) > 0.99
    assert int(choice.source) == int(jnp.argmin(choice.distance)) == 2


def test_target_distance_is_the_informativeness_weighted_task_distance(setup):
    lib, localizer = setup
    state = feed(localizer, lib.theta[0], visits=4)
    target = posterior(localizer.target_prior, state.stats)
    weights = informativeness(target, localizer.target_prior)
    want = [task_distance(target, NormalGamma(*(x[i] for x in lib)), weights) for i in range(NUM_TASKS)]
    # The same float64 sums in another order: a few ulps.
    np.testing.assert_allclose(target_distances(lib, localizer.target_prior, state.stats), want, rtol=1e-12)
    # Nothing seen: every weight is 0, so no task is nearer than another.
    empty = RewardStats(*(jnp.zeros(NUM_PAIRS) for _ in range(3)))
    np.testing.assert_array_equal(target_distances(lib, localizer.target_prior, empty), 0.0)


def test_q_learning_from_rows_equal_single_seed_q_learning():
    world = GridWorld(4, 4)
    params = world.make_params(0.1, [5.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0])
    shape = (world.num_states, world.num_actions)
    starts = np.stack([np.zeros(shape), np.full(shape, 2.0)])
    got = q_learning_from(jax.random.key(3), world, params, starts, 200)
    for j, key in enumerate(jax.random.split(jax.random.key(3), 2)):
        want = q_learning(key, world, params, 200, 1, q_init=starts[j])
        np.testing.assert_array_equal(got.reward[j], want.reward[0])
        # vmap fuses the updates differently: the same float64 sums to a few ulps.
        np.testing.assert_allclose(got.q[j], want.q[0], rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="q_init must have shape"):
        q_learning_from(jax.random.key(0), world, params, np.zeros(shape), 10)
