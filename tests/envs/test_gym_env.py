"""The Gymnasium edge: API compliance and identity with the JAX environment."""

import gymnasium
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from btlt_ppl.envs import ENV_ID, GridWorld, GridWorldEnv
from btlt_ppl.envs.grid import BACKWARD, FORWARD, TURN_LEFT

SMALL = GridWorld(4, 3, goals=((0, 0), (3, 2)), absorbing=(True, False))


@pytest.mark.parametrize("render_mode", ["ansi", "rgb_array"])
def test_check_env_passes(render_mode):
    # Through make, so that the checker also renders the other mode from the spec.
    check_env(
        gymnasium.make(ENV_ID, world=SMALL, render_mode=render_mode).unwrapped,
        skip_render_check=False,
    )


def test_registered_id_makes_the_env():
    env = gymnasium.make(ENV_ID, world=SMALL)
    assert isinstance(env.unwrapped, GridWorldEnv)
    assert env.spec.max_episode_steps == 1000
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    # The module-qualified id imports the package on demand.
    assert gymnasium.make("btlt_ppl.envs:" + ENV_ID).unwrapped.world == GridWorld()


def test_trajectory_equals_the_jax_envs_for_the_same_seed_and_actions():
    params = SMALL.make_params(0.4, [5.0, 2.0], [1.0, 0.5])  # large slip: outcomes differ by key
    env = GridWorldEnv(SMALL, params)
    actions = np.random.default_rng(0).integers(0, 4, 60)
    obs, _ = env.reset(seed=11)
    gym_steps = [(obs, 0.0, False)]
    for a in actions:
        obs, reward, terminated, _, _ = env.step(int(a))
        gym_steps.append((obs, reward, terminated))
        if terminated:
            break
    # The documented key scheme: one split per reset and per step.
    key = jax.random.key(11)
    key, k = jax.random.split(key)
    obs, state = SMALL.reset(k, params)
    jax_steps = [(int(obs), 0.0, False)]
    for a in actions[: len(gym_steps) - 1]:
        key, k = jax.random.split(key)
        obs, state, reward, done, _ = SMALL.step(k, state, int(a), params)
        jax_steps.append((int(obs), float(reward), bool(done)))
    assert gym_steps == jax_steps
    assert len({s[0] for s in gym_steps}) > 5


def test_reset_options_place_the_agent_and_info_carries_the_outcome():
    env = GridWorldEnv(SMALL, SMALL.make_params(0.0, 5.0, 1.0))
    obs, _ = env.reset(seed=0, options={"state": (1, 0, 6)})
    assert env.decode(obs) == (1, 0, 6)
    obs, reward, terminated, truncated, info = env.step(FORWARD)
    assert env.decode(obs) == (0, 0, 6) and terminated and not truncated and reward != 0
    assert (
        info["goal"] == 0 and info["outcome"] == 0 and info["prob"] == 1.0 and not info["hit_wall"]
    )
    env.reset(options={"state": (3, 0, 0)})
    obs, reward, terminated, _, info = env.step(BACKWARD)
    assert env.decode(obs) == (3, 0, 0) and reward == -4.0 and not terminated
    assert info["hit_wall"] and info["goal"] == -1 and not info["slipped"]


def test_render_shows_the_agent_and_goals():
    env = GridWorldEnv(SMALL, render_mode="ansi")
    env.reset(seed=0, options={"state": (2, 1, 2)})
    assert env.render() == "...G\n..→.\nG...\n"
    env.step(TURN_LEFT)
    assert "↗" in env.render()
    image = GridWorldEnv(SMALL, render_mode="rgb_array")
    image.reset(seed=0)
    frame = image.render()
    assert frame.shape == (3 * 16, 4 * 16, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize(
    "placed",
    [(4, 0, 0), (0, 3, 0), (-1, 0, 0), (1, 1, 8), (0, 0, 2), ("a", 0, 0), (1, 1)],
)
def test_bad_reset_state_raises(placed):
    env = GridWorldEnv(SMALL)
    with pytest.raises(ValueError, match="options"):
        env.reset(seed=0, options={"state": placed})


@pytest.mark.parametrize("action", [4, -1, 1.5])
def test_bad_action_raises(action):
    env = GridWorldEnv(SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_bad_render_mode_raises():
    with pytest.raises(ValueError, match="render_mode"):
        GridWorldEnv(SMALL, render_mode="human")
