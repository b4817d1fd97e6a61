"""The pure JAX grid world: conventions, sampling against the exact model, bad input."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from btlt_ppl.envs.exact import reward_moments, transition_probabilities
from btlt_ppl.envs.grid import (
    BACKWARD,
    FORWARD,
    TURN_LEFT,
    TURN_RIGHT,
    EnvState,
    GridWorld,
)

WORLD = GridWorld()  # 10 x 10, absorbing goals in the four corners
NUM_KEYS = 20_000
# Overall false-alarm rate of each statistical test below, split evenly over the
# pairs it checks (Bonferroni); the seeds are fixed, so a pass is reproducible.
FALSE_ALARM = 1e-3


def state(x, y, heading):
    return EnvState(*(jnp.int32(v) for v in (x, y, heading)), jnp.bool_(False), jnp.int32(0))


@functools.cache
def batched_step(world):
    # One compiled kernel per world, shared by every test.
    return jax.jit(jax.vmap(world.step, (0, None, None, None)))


@functools.cache
def step_one(world):
    return jax.jit(world.step)


def step_many(world, params, s, action, seed, num=NUM_KEYS):
    return batched_step(world)(jax.random.split(jax.random.key(seed), num), s, action, params)


# States next to walls, goals and corners: (x, y, heading, action).
EDGE_PAIRS = [
    (1, 1, 4, FORWARD),  # south toward the wall, the corner goal (0, 0) one slip away
    (1, 1, 0, BACKWARD),  # the same cells, moving backward
    (8, 9, 2, FORWARD),  # straight into goal (9, 9); one slip hits the north wall
    (0, 5, 6, FORWARD),  # into the west wall; slips hit it too
    (0, 5, 0, FORWARD),  # north along the west wall: the ccw slip hits it
    (0, 5, 7, FORWARD),  # north-west along the west wall: only the clockwise slip lands
    (5, 5, 1, BACKWARD),  # interior
    (1, 8, 7, FORWARD),  # diagonal into goal (0, 9)
]


@pytest.mark.parametrize(
    "heading, dx, dy",
    [(0, 0, 1), (1, 1, 1), (2, 1, 0), (3, 1, -1), (4, 0, -1), (5, -1, -1), (6, -1, 0), (7, -1, 1)],
)
def test_forward_moves_along_the_heading_north_first_clockwise(heading, dx, dy):
    params = WORLD.make_params(0.0, 10.0, 1.0)
    _, nxt, reward, done, info = step_one(WORLD)(
        jax.random.key(0), state(5, 5, heading), FORWARD, params
    )
    assert (int(nxt.x), int(nxt.y), int(nxt.heading)) == (5 + dx, 5 + dy, heading)
    _, back, back_reward, _, _ = step_one(WORLD)(
        jax.random.key(0), state(5, 5, heading), BACKWARD, params
    )
    assert (int(back.x), int(back.y)) == (5 - dx, 5 - dy)
    assert float(reward) == 0.0 and float(back_reward) == -1.0 and not bool(done)
    assert int(info["outcome"]) == 0 and float(info["prob"]) == 1.0


def test_turns_are_free_deterministic_and_wrap():
    params = WORLD.make_params(1.0, 10.0, 1.0)  # slip 1 must not affect turns
    _, left, r_left, _, info = step_one(WORLD)(jax.random.key(0), state(0, 0, 0), TURN_LEFT, params)
    _, right, r_right, _, _ = step_one(WORLD)(jax.random.key(0), state(0, 0, 7), TURN_RIGHT, params)
    assert int(left.heading) == 7 and int(right.heading) == 0
    assert (int(left.x), int(left.y)) == (0, 0)
    assert float(r_left) == 0.0 == float(r_right)
    assert not bool(info["slipped"]) and int(info["goal"]) == -1


def test_backward_into_a_wall_costs_both_penalties_and_stays():
    params = WORLD.make_params(0.0, 10.0, 1.0)
    _, nxt, reward, _, info = step_one(WORLD)(jax.random.key(0), state(4, 9, 4), BACKWARD, params)
    assert (int(nxt.x), int(nxt.y)) == (4, 9)
    assert float(reward) == -4.0 and bool(info["hit_wall"])


def test_slip_rotates_the_displacement_45_degrees_each_way():
    params = WORLD.make_params(1.0, 10.0, 1.0)
    _, nxt, _, _, info = step_many(WORLD, params, state(5, 5, 0), FORWARD, seed=1, num=200)
    ccw = np.asarray(info["outcome"]) == 1
    assert ccw.any() and (~ccw).any()
    # Heading north: counter-clockwise is north-west, clockwise north-east.
    np.testing.assert_array_equal(np.asarray(nxt.x), np.where(ccw, 4, 6))
    np.testing.assert_array_equal(np.asarray(nxt.y), 6)
    np.testing.assert_array_equal(np.asarray(info["slip_direction"]), np.where(ccw, -1, 1))
    np.testing.assert_array_equal(np.asarray(info["prob"]), 0.5)


def test_a_wall_hit_inside_a_goal_cell_is_not_an_entry():
    world = GridWorld(3, 3, goals=((0, 0),), absorbing=False)
    params = world.make_params(0.0, 10.0, 1.0)
    _, _, reward, done, info = step_one(world)(jax.random.key(0), state(0, 0, 4), FORWARD, params)
    assert float(reward) == -3.0 and int(info["goal"]) == -1 and not bool(done)


def test_entering_a_goal_pays_its_normal_reward_and_absorbs():
    params = WORLD.make_params(
        0.0, jnp.array([1.0, 2.0, 3.0, 7.0]), jnp.array([1.0, 1.0, 1.0, 2.0])
    )
    _, _, reward, done, info = step_many(WORLD, params, state(8, 9, 2), FORWARD, seed=2, num=4000)
    assert np.all(np.asarray(done)) and np.all(np.asarray(info["goal"]) == 3)
    # Kolmogorov-Smirnov against Normal(7, 2^2) at the module's false-alarm rate.
    assert stats.kstest(np.asarray(reward), stats.norm(7.0, 2.0).cdf).pvalue > FALSE_ALARM


def test_an_inactive_goal_is_an_ordinary_cell():
    params = WORLD.make_params(0.0, 10.0, 1.0, goal_active=[True, True, True, False])
    _, _, reward, done, info = step_one(WORLD)(jax.random.key(0), state(8, 9, 2), FORWARD, params)
    assert float(reward) == 0.0 and not bool(done) and int(info["goal"]) == -1


def test_step_frequencies_match_transition_probabilities():
    params = WORLD.make_params(0.3, 10.0, 1.0)  # large slip: every outcome well sampled
    probs = transition_probabilities(WORLD, params)
    threshold = FALSE_ALARM / len(EDGE_PAIRS)
    for seed, (x, y, heading, action) in enumerate(EDGE_PAIRS):
        obs, *_ = step_many(WORLD, params, state(x, y, heading), action, seed)
        expected = np.asarray(probs[WORLD.encode(x, y, heading), action])
        counts = np.bincount(np.asarray(obs), minlength=WORLD.num_states)
        support = expected > 0
        assert counts[~support].sum() == 0, (
            "a sample landed where the exact model has probability 0"
        )
        if support.sum() > 1:
            pvalue = stats.chisquare(counts[support], NUM_KEYS * expected[support]).pvalue
            assert pvalue > threshold, (x, y, heading, action, pvalue)


@pytest.mark.parametrize("slip", [0.0, 0.05])
def test_sample_reward_moments_match_the_exact_mixture(slip):
    params = WORLD.make_params(
        slip, jnp.array([2.0, 4.0, 6.0, 8.0]), jnp.array([0.5, 1.0, 1.5, 2.0])
    )
    moments = reward_moments(WORLD, params)
    # Two two-sided z-tests per pair, Bonferroni over all of them.
    z = stats.norm.isf(FALSE_ALARM / (4 * len(EDGE_PAIRS)))
    for seed, (x, y, heading, action) in enumerate(EDGE_PAIRS):
        _, _, reward, _, _ = step_many(WORLD, params, state(x, y, heading), action, 100 + seed)
        s = WORLD.encode(x, y, heading)
        mean, var = float(moments.mean[s, action]), float(moments.variance[s, action])
        kurt = float(moments.excess_kurtosis[s, action])
        reward = np.asarray(reward)
        if var == 0:
            np.testing.assert_array_equal(reward, mean)
            continue
        assert abs(reward.mean() - mean) < z * np.sqrt(var / NUM_KEYS)
        # Standard error of the sample variance: sigma^2 sqrt((kappa + 2) / n).
        assert abs(reward.var(ddof=1) - var) < z * var * np.sqrt((kurt + 2) / NUM_KEYS)


def test_slip_makes_edge_rewards_non_normal_and_no_slip_keeps_them_normal():
    means, stds = jnp.array([2.0, 4.0, 6.0, 8.0]), jnp.array([0.5, 1.0, 1.5, 2.0])
    goal_pair = (8, 9, 2, FORWARD)  # enters goal 3 when it does not slip
    wall_pair = (0, 5, 0, FORWARD)  # north along the west wall: the ccw slip hits it
    slippery = WORLD.make_params(0.05, means, stds)
    exact = WORLD.make_params(0.0, means, stds)
    for x, y, heading, action in (goal_pair, wall_pair):
        s = WORLD.encode(x, y, heading)
        assert abs(float(reward_moments(WORLD, slippery).excess_kurtosis[s, action])) > 1
        _, _, reward, _, _ = step_many(WORLD, slippery, state(x, y, heading), action, seed=7)
        reward = np.asarray(reward)
        assert reward.std() > 0 and stats.normaltest(reward).pvalue < FALSE_ALARM
    s = WORLD.encode(*goal_pair[:3])
    m = reward_moments(WORLD, exact)
    assert float(m.skewness[s, FORWARD]) == 0.0 == float(m.excess_kurtosis[s, FORWARD])
    _, _, reward, _, _ = step_many(WORLD, exact, state(*goal_pair[:3]), FORWARD, seed=8)
    assert stats.normaltest(np.asarray(reward)).pvalue > FALSE_ALARM


def test_reset_is_uniform_over_non_goal_cells_and_headings():
    world = GridWorld(3, 3, goals=((0, 0), (2, 1), (1, 2)))
    params = world.make_params(0.0, 1.0, 1.0, goal_active=[True, True, False])
    obs, s = jax.vmap(world.reset, (0, None))(jax.random.split(jax.random.key(3), NUM_KEYS), params)
    counts = np.bincount(np.asarray(obs), minlength=world.num_states).reshape(9, 8)
    assert counts[0].sum() == 0 and counts[5].sum() == 0  # active goals (0, 0) and (2, 1)
    free = np.delete(counts, [0, 5], axis=0).ravel()  # the inactive goal (1, 2) is a start
    assert free.min() > 0
    assert stats.chisquare(free).pvalue > FALSE_ALARM
    np.testing.assert_array_equal(np.asarray(world.encode(s.x, s.y, s.heading)), np.asarray(obs))


def test_step_auto_reset_restarts_after_an_absorbing_goal():
    params = WORLD.make_params(0.0, 10.0, 1.0)
    obs, nxt, reward, done, info = jax.jit(WORLD.step_auto_reset)(
        jax.random.key(4), state(8, 9, 2), FORWARD, params
    )
    assert bool(done) and int(info["next_state"]) == WORLD.encode(9, 9, 2)
    assert int(obs) == int(WORLD.encode(nxt.x, nxt.y, nxt.heading)) and int(nxt.time) == 0
    assert (int(nxt.x), int(nxt.y)) not in WORLD.goals and float(reward) > 0


def test_step_vmaps_over_params():
    slips = jnp.array([0.0, 1.0])
    params = jax.vmap(lambda s: WORLD.make_params(0.0, 10.0, 1.0)._replace(slip=s))(slips)
    _, _, _, _, info = jax.jit(jax.vmap(WORLD.step, (None, None, None, 0)))(
        jax.random.key(5), state(5, 5, 0), FORWARD, params
    )
    np.testing.assert_array_equal(np.asarray(info["slipped"]), [False, True])


def test_encode_decode_round_trip():
    s = jnp.arange(WORLD.num_states)
    np.testing.assert_array_equal(np.asarray(WORLD.encode(*WORLD.decode(s))), np.asarray(s))
    assert WORLD.encode(3, 2, 5) == (2 * 10 + 3) * 8 + 5
    assert WORLD.decode(WORLD.encode(3, 2, 5)) == (3, 2, 5)


def test_params_follow_the_callers_precision():
    with jax.enable_x64(False):
        params = GridWorld(3, 3).make_params(0.1, 1.0, 1.0)
        _, _, reward, _, _ = step_one(GridWorld(3, 3))(
            jax.random.key(0), state(1, 1, 0), FORWARD, params
        )
        assert params.goal_mean.dtype == jnp.float32 and reward.dtype == jnp.float32
    assert WORLD.default_params().slip.dtype == jnp.float64


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"width": 1}, "width"),
        ({"height": 1, "goals": ()}, "height"),
        ({"goals": ((10, 0),)}, "off the grid"),
        ({"goals": ((0, -1),)}, "off the grid"),
        ({"goals": ((1, 1), (1, 1))}, "distinct"),
        ({"width": 2, "height": 2, "goals": ((0, 0), (0, 1), (1, 0), (1, 1))}, "start cell"),
        ({"goals": ((1, 1),), "absorbing": (True, False)}, "absorbing"),
    ],
)
def test_bad_world_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GridWorld(**kwargs)


@pytest.mark.parametrize(
    "args, match",
    [
        ((-0.1, 1.0, 1.0), "slip"),
        ((1.5, 1.0, 1.0), "slip"),
        ((0.1, 1.0, 0.0), "goal_std"),
        ((0.1, 1.0, -1.0), "goal_std"),
        ((0.1, [1.0, 2.0], 1.0), "goal_mean"),
        ((0.1, np.nan, 1.0), "goal_mean"),
    ],
)
def test_bad_params_raise(args, match):
    with pytest.raises(ValueError, match=match):
        WORLD.make_params(*args)


def test_bad_action_raises_before_tracing():
    with pytest.raises(ValueError, match="action"):
        WORLD.step(jax.random.key(0), state(1, 1, 0), 4, WORLD.default_params())
