"""``gymnasium.make`` keyword arguments and the ``make_vec`` entry point of btlt/GridWorld-v0."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from btlt_ppl.envs import ENV_ID, GridWorld, four_corner_suite
from btlt_ppl.envs.gym_env import GridWorldVectorEnv


def test_make_with_slip_passes_check_env():
    env = gymnasium.make(ENV_ID, slip=0.1)
    check_env(env.unwrapped)
    assert float(env.unwrapped.params.slip) == pytest.approx(0.1)


def test_make_kwargs_build_the_world_and_task():
    env = gymnasium.make(ENV_ID, slip=0.2, goal_mean=[1.0, 2.0, 3.0, 4.0], goal_std=0.5, width=5, height=4, absorbing=False)
    world, params = env.unwrapped.world, env.unwrapped.params
    assert world == GridWorld(5, 4, absorbing=False)
    np.testing.assert_array_equal(np.asarray(params.goal_mean), [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(np.asarray(params.goal_std), 0.5)
    assert env.observation_space.n == 5 * 4 * 8


def test_suite_and_task_pick_the_seeded_suites_task():
    env = gymnasium.make(ENV_ID, suite="four_corner", task=3, suite_seed=7, num_tasks=5, slip=0.05)
    expected = four_corner_suite(5, 0.05, 7).task(3)
    for got, want in zip(env.unwrapped.params, expected):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"slip": 1.5}, "slip must be a scalar in \\[0, 1\\]"),
        ({"goal_std": -1.0}, "goal_std"),
        ({"goal_mean": [1.0, 2.0]}, "goal_mean must be a scalar or have shape \\(4,\\)"),
        ({"width": 1}, "width must be an integer >= 2"),
        ({"height": 2.5}, "height must be an integer >= 2"),
        ({"suite": "nine_corner", "task": 0}, "suite must be one of"),
        ({"suite": "four_corner"}, "needs task="),
        ({"suite": "four_corner", "task": 14}, "task must be an integer in \\[0, 14\\)"),
        ({"task": 2}, "needs suite="),
        ({"suite": "four_corner", "task": 0, "goal_mean": 3.0}, "fixes \\['goal_mean'\\]"),
        ({"reward_key": "state"}, "reward_key must be one of"),
    ],
)
def test_bad_make_kwargs_raise_a_named_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gymnasium.make(ENV_ID, **kwargs)


def test_absorbing_must_be_a_bool():
    with pytest.raises(TypeError, match="absorbing must be True or False"):
        gymnasium.make(ENV_ID, absorbing="yes")


def test_make_vec_equals_single_envs_with_seed_plus_i():
    # Tiny absorbing world with heavy slip, so that episodes end (next-step
    # autoreset) and slips happen within the 60 steps compared.
    kwargs = {"width": 2, "height": 3, "slip": 0.5, "goal_mean": 2.0, "goal_std": 1.0}
    num_envs, seed, steps = 3, 11, 60
    vec = gymnasium.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    assert isinstance(vec.unwrapped, GridWorldVectorEnv)
    actions = np.random.default_rng(0).integers(0, 4, size=(steps, num_envs))
    obs, _ = vec.reset(seed=seed)
    vec_obs, vec_rew, vec_term = [obs], [], []
    for a in actions:
        obs, reward, terminated, _, _ = vec.step(a)
        vec_obs.append(obs), vec_rew.append(reward), vec_term.append(terminated)
    assert np.any(vec_term), "the comparison must cross an episode end"
    for i in range(num_envs):
        env = gymnasium.make(ENV_ID, **kwargs).unwrapped
        obs, _ = env.reset(seed=seed + i)
        assert obs == vec_obs[0][i]
        done = False
        for t, a in enumerate(actions[:, i]):
            if done:  # next-step autoreset: the vector env resets, reward 0, action ignored
                obs, _ = env.reset()
                reward, done = 0.0, False
            else:
                obs, reward, done, _, _ = env.step(int(a))
            assert obs == vec_obs[t + 1][i]
            assert reward == pytest.approx(vec_rew[t][i], abs=1e-12)
            assert done == vec_term[t][i]


def test_make_vec_truncates_at_max_episode_steps_and_validates():
    vec = GridWorldVectorEnv(num_envs=2, max_episode_steps=3, width=3, height=3, absorbing=False)
    vec.reset(seed=0)
    truncations = [vec.step(np.zeros(2, np.int64))[3] for _ in range(4)]
    np.testing.assert_array_equal(np.stack(truncations)[:, 0], [False, False, True, False])
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        GridWorldVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="actions must lie in"):
        vec.step(np.array([0, 7]))
    with pytest.raises(ValueError, match="slip must be"):
        GridWorldVectorEnv(num_envs=2, slip=-0.1)


def test_vector_reward_key_matches_the_single_env():
    kwargs = {"width": 3, "height": 3, "slip": 0.5, "reward_key": "transition", "absorbing": False}
    vec = GridWorldVectorEnv(num_envs=1, **kwargs)
    env = gymnasium.make(ENV_ID, **kwargs).unwrapped
    vec.reset(seed=4), env.reset(seed=4)
    for a in [2, 2, 3, 1, 2, 2, 0, 3]:
        _, _, _, _, vinfo = vec.step(np.array([a]))
        _, _, _, _, info = env.step(a)
        assert int(vinfo["reward_key"][0]) == info["reward_key"]
