"""The exact model: transitions and the reward mixture's moments, checked by independent routes."""

import jax.numpy as jnp
import numpy as np
import pytest

from btlt_ppl.envs.exact import (
    expected_reward,
    reward_moments,
    reward_outcomes,
    transition_probabilities,
)
from btlt_ppl.envs.grid import BACKWARD, FORWARD, TURN_LEFT, TURN_RIGHT, GridWorld

WORLD = GridWorld(5, 4, goals=((0, 0), (4, 3)), absorbing=(True, False))
MEANS, STDS = jnp.array([6.0, 2.0]), jnp.array([1.5, 0.5])
# float64 sums of three terms: agreement to a few ulps of the moments' scale.
RTOL = 1e-10


def params(slip):
    return WORLD.make_params(slip, MEANS, STDS)


def test_transition_rows_are_distributions():
    probs = transition_probabilities(WORLD, params(0.3))
    assert probs.shape == (WORLD.num_states, 4, WORLD.num_states)
    np.testing.assert_allclose(np.asarray(probs.sum(-1)), 1.0, rtol=RTOL)
    assert float(probs.min()) >= 0


def test_turns_are_deterministic_and_moves_spread_slip():
    probs = transition_probabilities(WORLD, params(0.3))
    s = WORLD.encode(2, 2, 0)
    assert float(probs[s, TURN_LEFT, WORLD.encode(2, 2, 7)]) == 1.0
    assert float(probs[s, TURN_RIGHT, WORLD.encode(2, 2, 1)]) == 1.0
    np.testing.assert_allclose(
        [float(probs[s, FORWARD, WORLD.encode(*c, 0)]) for c in ((2, 3), (1, 3), (3, 3))],
        [0.7, 0.15, 0.15],
        rtol=RTOL,
    )
    # In a corner facing the walls every outcome stays put.
    corner = WORLD.encode(4, 0, 3)
    assert float(probs[corner, FORWARD, corner]) == pytest.approx(1.0, rel=RTOL)


def test_wall_pair_is_the_papers_two_point_mixture():
    """Figure 1: reward 0 with probability 1 - slip/2 and -3 with slip/2."""
    slip = 0.1
    p = slip / 2
    s = WORLD.encode(0, 2, 0)  # north along the west wall: only the ccw slip hits it
    m = reward_moments(WORLD, params(slip))
    # Moments of -3 B with B ~ Bernoulli(p).
    np.testing.assert_allclose(float(m.mean[s, FORWARD]), -3 * p, rtol=RTOL)
    np.testing.assert_allclose(float(m.variance[s, FORWARD]), 9 * p * (1 - p), rtol=RTOL)
    np.testing.assert_allclose(
        float(m.skewness[s, FORWARD]), -(1 - 2 * p) / np.sqrt(p * (1 - p)), rtol=RTOL
    )
    np.testing.assert_allclose(
        float(m.excess_kurtosis[s, FORWARD]), (1 - 6 * p * (1 - p)) / (p * (1 - p)), rtol=RTOL
    )


def test_mixture_moments_match_the_raw_moment_route():
    """Central moments from raw normal moments E[X^k] must equal the direct formulas."""
    out = reward_outcomes(WORLD, params(0.2))
    p, mu, v = (np.asarray(a, np.float64) for a in (out.prob, out.reward_mean, out.reward_std**2))
    raw = [
        np.sum(p * r, -1)
        for r in (mu, mu**2 + v, mu**3 + 3 * mu * v, mu**4 + 6 * mu**2 * v + 3 * v**2)
    ]
    e1, e2, e3, e4 = raw
    var = e2 - e1**2
    moments = reward_moments(WORLD, params(0.2))
    np.testing.assert_allclose(np.asarray(moments.mean), e1, rtol=RTOL, atol=1e-12)
    # The raw route cancels: e2 - e1^2 loses ~1e-16 * e2 absolutely, hence an
    # absolute tolerance, and the shape moments are compared only where the
    # variance (at least 9 * 0.1 * 0.9, a wall hit with probability 0.1) dwarfs that loss.
    np.testing.assert_allclose(np.asarray(moments.variance), var, atol=1e-9)
    mixed = var > 1e-3
    e1, e2, e3, e4, var = (a[mixed] for a in (e1, e2, e3, e4, var))
    m3 = e3 - 3 * e1 * e2 + 2 * e1**3
    m4 = e4 - 4 * e1 * e3 + 6 * e1**2 * e2 - 3 * e1**4
    np.testing.assert_allclose(np.asarray(moments.skewness)[mixed], m3 / var**1.5, rtol=1e-8)
    np.testing.assert_allclose(
        np.asarray(moments.excess_kurtosis)[mixed], m4 / var**2 - 3, rtol=1e-8
    )


def test_without_slip_every_reward_is_normal():
    m = reward_moments(WORLD, params(0.0))
    np.testing.assert_array_equal(np.asarray(m.skewness), 0.0)
    np.testing.assert_array_equal(np.asarray(m.excess_kurtosis), 0.0)
    into_goal = WORLD.encode(3, 3, 2)
    assert (
        float(m.mean[into_goal, FORWARD]) == 2.0 and float(m.variance[into_goal, FORWARD]) == 0.25
    )


def test_with_slip_only_pairs_near_walls_and_goals_are_non_normal():
    m = reward_moments(WORLD, params(0.05))
    non_normal = np.asarray(m.excess_kurtosis) != 0
    x, y, _ = (np.asarray(v) for v in WORLD.decode(np.arange(WORLD.num_states)))
    near_edge = (x <= 1) | (x >= WORLD.width - 2) | (y <= 1) | (y >= WORLD.height - 2)
    assert non_normal.any()
    assert not non_normal[~near_edge].any()
    assert not non_normal[:, [TURN_LEFT, TURN_RIGHT]].any()
    assert non_normal[WORLD.encode(1, 1, 4), FORWARD]  # the clockwise slip enters goal (0, 0)
    assert not non_normal[WORLD.encode(1, 1, 4), BACKWARD]  # north to (0..2, 2): no wall, no goal


def test_expected_reward_is_the_mixture_mean_and_absorbing_outcomes_are_flagged():
    prm = params(0.2)
    np.testing.assert_allclose(
        np.asarray(expected_reward(WORLD, prm)),
        np.asarray(reward_moments(WORLD, prm).mean),
        rtol=RTOL,
        atol=1e-12,
    )
    out = reward_outcomes(WORLD, prm)
    s = WORLD.encode(1, 1, 4)
    # Heading south from (1, 1): the clockwise slip (south-west) enters absorbing goal (0, 0).
    np.testing.assert_array_equal(np.asarray(out.done[s, FORWARD]), [False, False, True])
    # Goal (4, 3) is not absorbing.
    assert not bool(out.done[WORLD.encode(3, 3, 2), FORWARD, 0])
