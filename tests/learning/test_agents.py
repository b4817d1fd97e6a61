"""Agents: value iteration, epsilon-greedy policies and Q-learning."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from btlt_ppl.envs.exact import expected_reward, transition_probabilities
from btlt_ppl.envs.grid import EnvState, GridWorld
from btlt_ppl.learning.agents import (
    evaluate_policy,
    greedy_action,
    q_learning,
    random_action,
    value_iteration,
)

GAMMA = 0.95
SMALL = GridWorld(4, 4, goals=((3, 3),))
SMALL_PARAMS = SMALL.make_params(0.05, 5.0, 1.0)


def test_value_iteration_solves_the_bellman_equation_of_the_dense_model():
    """Checked against P(s'|s,a) and E[R(s,a)], not the outcome table it iterates on."""
    world = GridWorld(5, 4, goals=((0, 0), (4, 3)), absorbing=True)
    params = world.make_params(0.2, [6.0, 2.0], 1.0)
    q = np.asarray(value_iteration(world, params, GAMMA))
    probs = np.asarray(transition_probabilities(world, params))
    x, y, _ = world.decode(np.arange(world.num_states))
    terminal = np.isin(y * world.width + x, [g[1] * world.width + g[0] for g in world.goals])
    target = np.asarray(expected_reward(world, params)) + GAMMA * probs @ np.where(
        terminal, 0.0, q.max(-1)
    )
    # Rows of goal cells are states no episode reaches (it ended on entry), where
    # a wall hit would "stay" in a terminal cell: compare the reachable rows.
    # 600 sweeps contract the error to 0.95^600 ~ 4e-14 of max|Q| ~ 6.
    np.testing.assert_allclose(q[~terminal], target[~terminal], atol=1e-10)


def test_greedy_on_q_star_reaches_the_best_goal_from_every_start():
    world = GridWorld(6, 6)  # four absorbing corners
    params = world.make_params(0.0, [1.0, 2.0, 8.0, 1.5], 0.5)
    q = value_iteration(world, params, GAMMA)
    starts = jnp.arange(world.num_states, dtype=jnp.int32)
    x, y, heading = world.decode(starts)
    on_goal = np.isin(
        np.asarray(y * world.width + x), [g[1] * world.width + g[0] for g in world.goals]
    )

    def goal_reached(x, y, heading):
        state = EnvState(x, y, heading, jnp.bool_(False), jnp.int32(0))

        def body(carry, key):
            state, goal = carry
            action = greedy_action(q, world.encode(state.x, state.y, state.heading), key)
            _, state, _, _, info = world.step(key, state, action, params)
            return (state, jnp.where(goal < 0, info["goal"], goal)), None

        (_, goal), _ = jax.lax.scan(
            body, (state, jnp.int32(-1)), jax.random.split(jax.random.key(0), 30)
        )
        return goal

    goals = np.asarray(jax.jit(jax.vmap(goal_reached))(x, y, heading))
    np.testing.assert_array_equal(goals[~on_goal], 2)  # goal 2, at (0, 5), has the best mean


def test_q_learning_average_reward_approaches_q_stars():
    num_steps, window = 20_000, 5_000
    q_star = value_iteration(SMALL, SMALL_PARAMS, GAMMA)
    learned = q_learning(jax.random.key(0), SMALL, SMALL_PARAMS, num_steps, 4, epsilon=0.1)
    optimal = evaluate_policy(
        jax.random.key(1), SMALL, SMALL_PARAMS, q_star, window, 4, epsilon=0.1
    )
    uniform = evaluate_policy(
        jax.random.key(2), SMALL, SMALL_PARAMS, jnp.zeros_like(q_star), window, 4, epsilon=1.0
    )
    late = float(learned.reward[:, -window:].mean())
    early = float(learned.reward[:, :window].mean())
    best, random = float(optimal.reward.mean()), float(uniform.reward.mean())
    assert random < early < late
    # Learning must have closed most of the gap between random and optimal play;
    # with these fixed seeds it closes 88 % at 20,000 steps.
    assert late - random > 0.7 * (best - random), (random, early, late, best)
    assert learned.q.shape == (4, SMALL.num_states, 4) and learned.done.dtype == jnp.bool_
    assert int(learned.done.sum()) > 100  # episodes restarted after the absorbing goal


def test_q_init_and_zero_learning_leave_q_unchanged():
    q0 = jnp.full((SMALL.num_states, 4), 0.5)
    result = evaluate_policy(jax.random.key(0), SMALL, SMALL_PARAMS, q0, 50, 2)
    np.testing.assert_array_equal(
        np.asarray(result.q), np.broadcast_to(np.asarray(q0), result.q.shape)
    )
    learned = q_learning(jax.random.key(0), SMALL, SMALL_PARAMS, 50, 2, q_init=q0)
    assert not np.array_equal(np.asarray(learned.q[0]), np.asarray(q0))


def test_greedy_action_takes_the_argmax_and_breaks_ties_uniformly():
    q = jnp.array([[0.0, 3.0, 1.0, 3.0]])
    keys = jax.random.split(jax.random.key(0), 4000)
    picks = np.asarray(jax.vmap(lambda k: greedy_action(q, 0, k, 0.0))(keys))
    assert set(picks) == {1, 3}
    # Binomial(4000, 1/2) two-sided test at false-alarm rate 1e-3.
    assert stats.binomtest(int((picks == 1).sum()), 4000, 0.5).pvalue > 1e-3
    explore = np.asarray(jax.vmap(lambda k: greedy_action(q, 0, k, 1.0))(keys))
    assert stats.chisquare(np.bincount(explore, minlength=4)).pvalue > 1e-3


def test_random_action_is_uniform_over_the_four_actions():
    actions = np.asarray(jax.vmap(random_action)(jax.random.split(jax.random.key(1), 4000)))
    counts = np.bincount(actions, minlength=4)
    assert counts.size == 4 and stats.chisquare(counts).pvalue > 1e-3


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"gamma": 1.0}, "gamma"),
        ({"epsilon": -0.1}, "epsilon"),
        ({"learning_rate": 2.0}, "learning_rate"),
        ({"num_steps": 0}, "num_steps"),
        ({"num_seeds": 1.5}, "num_seeds"),
        ({"q_init": jnp.zeros((3, 4))}, "q_init"),
    ],
)
def test_bad_q_learning_arguments_raise(kwargs, match):
    args = {"num_steps": 10, "num_seeds": 1, **kwargs}
    with pytest.raises(ValueError, match=match):
        q_learning(jax.random.key(0), SMALL, SMALL_PARAMS, **args)


def test_bad_value_iteration_arguments_raise():
    with pytest.raises(ValueError, match="gamma"):
        value_iteration(SMALL, SMALL_PARAMS, gamma=-0.1)
    with pytest.raises(ValueError, match="num_iters"):
        value_iteration(SMALL, SMALL_PARAMS, num_iters=0)
