"""The bad-input table of the README, case by case: each bad value gets an error that names its argument.

``CASES`` is the table: (case, call, error type, the message it must match).
Every call is a public function given one bad value and otherwise valid
arguments; before this table, each of them returned NaN, a wrong answer, or a
raw NumPy/JAX error.
"""

from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from btlt_ppl.envs.exact import reward_outcomes
from btlt_ppl.envs.grid import GridWorld
from btlt_ppl.envs.gym_env import GridWorldEnv
from btlt_ppl.envs.suites import TaskSuite
from btlt_ppl.inference import Localizer, across_library_prior
from btlt_ppl.inference.checks import check_count
from btlt_ppl.inference.likelihoods import btlt_log_likelihood, mse_distance
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, add_reward
from btlt_ppl.inference.novelty import novelty_test
from btlt_ppl.learning.clustering import cluster_tasks
from btlt_ppl.learning.library import TaskLibrary, build_library
from btlt_ppl.learning.rollout import replay, replay_state, run_localization

P = 3
LIBRARY = NormalGamma(
    theta=jnp.array([[0.0, 1.0, -3.0], [0.5, 1.0, -3.0]]),
    tau=jnp.full((2, P), 50.0),
    alpha=jnp.full((2, P), 20.0),
    beta=jnp.full((2, P), 10.0),
)
PRIOR = across_library_prior(LIBRARY)
LOCALIZER = Localizer.build(LIBRARY, PRIOR)
TASK = NormalGamma(*(x[0] for x in LIBRARY))
WORLD = GridWorld(2, 3, goals=((0, 0),))
PARAMS = WORLD.make_params(0.1, 5.0, 1.0)


def stats(count=(3.0, 3.0, 3.0), mean=(0.0, 1.0, -3.0), m2=(1.0, 1.0, 1.0)):
    return RewardStats(np.array(count), np.array(mean), np.array(m2))


@cache
def library() -> TaskLibrary:
    """Two tasks of WORLD with flat posteriors: built directly, the checks under test need no learning."""
    tasks = jax.tree.map(lambda x: np.stack([x, x]), PARAMS)
    shape = (2, WORLD.num_states, WORLD.num_actions)
    post = NormalGamma(np.zeros(shape), np.ones(shape), np.full(shape, 2.0), np.ones(shape))
    return TaskLibrary(WORLD, tasks, post, np.zeros(shape), ("a", "b"), samples_per_pair=4)


def library_with(**changes) -> TaskLibrary:
    lib = library()
    fields = {
        "world": lib.world, "tasks": lib.tasks, "posterior": lib.posterior, "q_values": lib.q_values,
        "names": lib.names, "counts": lib.counts, "samples_per_pair": lib.samples_per_pair,
        "reward_key": lib.reward_key,
    }
    return TaskLibrary(**{**fields, **changes})


def other_world_target():
    world = GridWorld(3, 3, goals=((0, 0),))
    return TaskSuite(world, jax.tree.map(lambda x: x[None], world.make_params(0.1, 5.0, 1.0)), ("far",))


CASES = [
    # add_reward
    ("add_reward: NaN reward", lambda: add_reward(stats(), np.nan), ValueError, "reward must be finite"),
    ("add_reward: infinite reward", lambda: add_reward(stats(), np.inf), ValueError, "reward must be finite"),
    ("add_reward: weight -1", lambda: add_reward(stats(), 1.0, -1), ValueError, "weight must be 0 or 1"),
    ("add_reward: weight 0.5", lambda: add_reward(stats(), 1.0, 0.5), ValueError, "weight must be 0 or 1"),
    ("add_reward: count -1", lambda: add_reward(stats(count=(-1.0, 0, 0)), 1.0), ValueError, "count must be finite and >= 0"),
    ("add_reward: m2 -2", lambda: add_reward(stats(m2=(-2.0, 0, 0)), 1.0), ValueError, "m2 must be finite and >= 0"),
    ("add_reward: a tuple for stats", lambda: add_reward((1.0, 0.0, 0.0), 1.0), TypeError, "stats must be RewardStats"),
    # btlt_log_likelihood
    ("btlt_log_likelihood: count -5", lambda: btlt_log_likelihood(LIBRARY, stats(count=(-5.0, 3, 3))), ValueError, "count must be finite and >= 0"),
    ("btlt_log_likelihood: count NaN", lambda: btlt_log_likelihood(LIBRARY, stats(count=(np.nan, 3, 3))), ValueError, "count must be finite and >= 0"),
    ("btlt_log_likelihood: count inf", lambda: btlt_log_likelihood(LIBRARY, stats(count=(np.inf, 3, 3))), ValueError, "count must be finite and >= 0"),
    ("btlt_log_likelihood: mean NaN", lambda: btlt_log_likelihood(LIBRARY, stats(mean=(np.nan, 0, 0))), ValueError, "mean must be finite"),
    ("btlt_log_likelihood: min_samples 0", lambda: btlt_log_likelihood(LIBRARY, stats(), 0), ValueError, r"min_samples must be an integer >= 1"),
    ("btlt_log_likelihood: min_samples 2.0", lambda: btlt_log_likelihood(LIBRARY, stats(), 2.0), ValueError, r"min_samples must be an integer >= 1"),
    ("btlt_log_likelihood: statistic 'median'", lambda: btlt_log_likelihood(LIBRARY, stats(), statistic="median"), ValueError, "statistic must be one of"),
    ("btlt_log_likelihood: 4 pairs for a 3-pair library", lambda: btlt_log_likelihood(LIBRARY, RewardStats(*(np.ones(4),) * 3)), ValueError, "shape mismatch"),
    # mse_distance
    ("mse_distance: count -5", lambda: mse_distance(LIBRARY, PRIOR, np.array([-5.0, 1, 1])), ValueError, "count must be finite and >= 0"),
    ("mse_distance: count NaN", lambda: mse_distance(LIBRARY, PRIOR, np.array([np.nan, 1, 1])), ValueError, "count must be finite and >= 0"),
    ("mse_distance: target.theta NaN", lambda: mse_distance(LIBRARY, PRIOR._replace(theta=np.array([np.nan, 0, 0])), np.ones(P)), ValueError, "target.theta must be finite"),
    # novelty_test
    ("novelty_test: confidence as a vector", lambda: novelty_test(TASK, stats(), np.array([0.9, 0.95]), target_prior=PRIOR), TypeError, "confidence must be a real number"),
    ("novelty_test: confidence as a string", lambda: novelty_test(TASK, stats(), "0.95", target_prior=PRIOR), TypeError, "confidence must be a real number"),
    ("novelty_test: confidence 1.5", lambda: novelty_test(TASK, stats(), 1.5, target_prior=PRIOR), ValueError, r"confidence must lie in \(0.0, 1.0\)"),
    ("novelty_test: count -5", lambda: novelty_test(TASK, stats(count=(-5.0, 3, 3)), target_prior=PRIOR), ValueError, "count must be finite and >= 0"),
    ("novelty_test: correction 'fdr'", lambda: novelty_test(TASK, stats(), correction="fdr", target_prior=PRIOR), ValueError, "correction must be one of"),
    # Localizer
    ("Localizer.update: pair P", lambda: LOCALIZER.update(LOCALIZER.init(), P, 1.0), ValueError, r"pair must be an integer in \[0, 3\)"),
    ("Localizer.update: pair -1", lambda: LOCALIZER.update(LOCALIZER.init(), -1, 1.0), ValueError, r"pair must be an integer in \[0, 3\)"),
    ("Localizer.update: NaN reward", lambda: LOCALIZER.update(LOCALIZER.init(), 0, np.nan), ValueError, "reward must be finite"),
    ("Localizer.update: reward as a vector", lambda: LOCALIZER.update(LOCALIZER.init(), 0, np.ones(2)), ValueError, "reward must be one number"),
    ("Localizer.build: confidence as a vector", lambda: Localizer.build(LIBRARY, PRIOR, confidence=[0.9, 0.95]), TypeError, "confidence must be a real number"),
    ("Localizer.build: min_samples 'seven'", lambda: Localizer.build(LIBRARY, PRIOR, novelty_min_samples="seven"), ValueError, "novelty_min_samples must be an integer >= 1"),
    # replay and replay_state (jitted entry points)
    ("replay: a key out of range", lambda: replay(LOCALIZER, np.array([0, 7]), np.zeros(2)), ValueError, r"keys must lie in \[0, 3\)"),
    ("replay: a NaN reward", lambda: replay(LOCALIZER, np.array([0, 1]), np.array([0.0, np.nan])), ValueError, "rewards must be finite"),
    ("replay: float keys", lambda: replay(LOCALIZER, np.array([0.0, 1.0]), np.zeros(2)), ValueError, "keys must hold integers"),
    ("replay: keys and rewards of two lengths", lambda: replay(LOCALIZER, np.array([0, 1]), np.zeros(3)), ValueError, "keys and rewards must have one shape"),
    ("replay_state: a key out of range", lambda: replay_state(LOCALIZER, np.array([-1]), np.zeros(1)), ValueError, r"keys must lie in \[0, 3\)"),
    ("replay_state: an infinite reward", lambda: replay_state(LOCALIZER, np.array([1]), np.array([np.inf])), ValueError, "rewards must be finite"),
    # the world
    ("GridWorld: width 1", lambda: GridWorld(1, 4), ValueError, "width must be an integer >= 2"),
    ("GridWorld: height 4.0", lambda: GridWorld(4, 4.0), ValueError, "height must be an integer >= 2"),
    ("EnvParams slip 1.5 in the exact model", lambda: reward_outcomes(WORLD, PARAMS._replace(slip=jnp.asarray(1.5))), ValueError, r"slip must lie in \[0, 1\]"),
    ("EnvParams goal_std -1 in the exact model", lambda: reward_outcomes(WORLD, PARAMS._replace(goal_std=-jnp.ones(1))), ValueError, "goal_std must be finite and > 0"),
    ("EnvParams goal_mean NaN in the exact model", lambda: reward_outcomes(WORLD, PARAMS._replace(goal_mean=jnp.full(1, jnp.nan))), ValueError, "goal_mean must be finite"),
    ("EnvParams of 2 goals for a 1-goal world", lambda: reward_outcomes(WORLD, PARAMS._replace(goal_mean=jnp.ones(2))), ValueError, r"goal_mean must have shape \(1,\)"),
    ("GridWorldEnv: slip -0.1", lambda: GridWorldEnv(WORLD, PARAMS._replace(slip=jnp.asarray(-0.1))), ValueError, r"slip must lie in \[0, 1\]"),
    ("GridWorldEnv: goal_active as floats", lambda: GridWorldEnv(WORLD, PARAMS._replace(goal_active=jnp.ones(1))), TypeError, "goal_active must be boolean"),
    ("make_params: goal_std 0", lambda: WORLD.make_params(0.1, 5.0, 0.0), ValueError, "goal_std must be finite and > 0"),
    # the library
    ("TaskLibrary.subset([])", lambda: library().subset([]), ValueError, "indices must be a non-empty"),
    ("TaskLibrary.subset([5])", lambda: library().subset([5]), ValueError, r"indices must lie in \[-2, 2\)"),
    ("TaskLibrary.subset([0.5])", lambda: library().subset([0.5]), TypeError, "indices must be integers"),
    ("TaskLibrary with no task", lambda: library().subset([0]).__class__(WORLD, jax.tree.map(lambda x: x[:0], library().tasks), NormalGamma(*(x[:0] for x in library().posterior)), library().q_values[:0], ()), ValueError, "at least one task"),
    ("TaskLibrary with slip 1.7", lambda: library_with(tasks=library().tasks._replace(slip=np.full(2, 1.7))), ValueError, r"slip must lie in \[0, 1\]"),
    ("TaskLibrary with goal std -1", lambda: library_with(tasks=library().tasks._replace(goal_std=-np.ones((2, 1)))), ValueError, "goal_std must be finite and > 0"),
    ("TaskLibrary with a NaN Q-value", lambda: library_with(q_values=np.where(np.arange(library().q_values.size).reshape(library().q_values.shape) == 0, np.nan, library().q_values)), ValueError, "q_values must be finite"),
    ("TaskLibrary with two tasks of one name", lambda: library_with(names=("a", "a")), ValueError, "task names must be distinct"),
    ("build_library: samples_per_pair 1", lambda: build_library(library().tasks, WORLD, samples_per_pair=1, key=jax.random.key(0)), ValueError, "samples_per_pair must be an integer >= 2"),
    # localization and clustering
    ("run_localization: a target of another world", lambda: run_localization(library(), None, other_world_target(), 2, 1, key=jax.random.key(0)), ValueError, r"target comes from a 3 x 3 world"),
    ("run_localization: target index 9", lambda: run_localization(library(), None, 9, 2, 1, key=jax.random.key(0)), ValueError, r"target must be a task index in \[0, 2\)"),
    ("run_localization: a target of slip 1.5", lambda: run_localization(library(), None, PARAMS._replace(slip=jnp.asarray(1.5)), 2, 1, key=jax.random.key(0)), ValueError, r"slip must lie in \[0, 1\]"),
    ("run_localization: num_steps 0", lambda: run_localization(library(), None, 0, 0, 1, key=jax.random.key(0)), ValueError, "num_steps must be an integer >= 1"),
    ("run_localization: num_seeds 2.5", lambda: run_localization(library(), None, 0, 2, 2.5, key=jax.random.key(0)), ValueError, "num_seeds must be an integer >= 1"),
    ("cluster_tasks: 3 clusters of 2 tasks", lambda: cluster_tasks(np.array([[0.0, 1.0], [1.0, 0.0]]), 3), ValueError, r"num_clusters must be an integer in \[1, 2\]"),
    ("check_count: a string", lambda: check_count("num_seeds", "3"), ValueError, "num_seeds must be an integer >= 1"),
]


@pytest.mark.parametrize(("case", "call", "error", "match"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_an_error_that_names_its_argument(case, call, error, match):
    with pytest.raises(error, match=match):
        call()


def test_the_table_covers_at_least_forty_cases():
    assert len(CASES) >= 40
