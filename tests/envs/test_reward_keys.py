"""Transition-keyed reward statistics: the keys, their normality, their localization."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps

from btlt_ppl.envs.exact import reward_outcomes
from btlt_ppl.envs.grid import NUM_ACTIONS, NUM_OUTCOMES, TURN_LEFT, GridWorld
from btlt_ppl.envs.gym_env import GridWorldEnv
from btlt_ppl.envs.keys import (
    canonical_outcomes,
    key_index,
    key_reward_moments,
    key_shape,
)
from btlt_ppl.envs.suites import four_corner_suite
from btlt_ppl.inference.normal_gamma import RewardStats
from btlt_ppl.learning.library import (
    TaskLibrary,
    build_library,
    merge_outcomes,
    sample_outcome_stats,
    sample_pair_stats,
)
from btlt_ppl.learning.rollout import make_localizer, replay, run_localization

SLIPS = (0.0, 0.01, 0.05, 0.1, 0.2)


@pytest.fixture(scope="module")
def world():
    return GridWorld(4, 4)


def test_canonical_outcome_is_the_first_outcome_with_the_same_next_state(world):
    canon = canonical_outcomes(world)
    nxt = np.asarray(reward_outcomes(world, world.default_params()).next_state)
    assert canon.shape == (world.num_states, NUM_ACTIONS, NUM_OUTCOMES)
    assert np.all(canon <= np.arange(NUM_OUTCOMES))
    assert np.array_equal(np.take_along_axis(nxt, canon, -1), nxt)
    for k in range(NUM_OUTCOMES):
        for j in range(k):
            assert not np.any(
                (nxt[..., j] == nxt[..., k]) & (canon[..., k] != j) & (canon[..., j] == j)
            )
    # A turn has one next state; a move whose slips also hit the wall merges them.
    assert np.all(canon[:, TURN_LEFT] == 0)
    assert (canon[:, 2:, 1:] == 0).any()


def test_merged_outcomes_share_one_reward_law(world):
    out = reward_outcomes(world, world.make_params(0.1, 5.0, 2.0))
    canon = canonical_outcomes(world)
    for field in (out.reward_mean, out.reward_std):
        value = np.asarray(field)
        assert np.array_equal(np.take_along_axis(value, canon, -1), value)


def test_key_index_is_the_pair_or_its_canonical_transition(world):
    pair = np.arange(world.num_states * NUM_ACTIONS).repeat(NUM_OUTCOMES)
    outcome = np.tile(np.arange(NUM_OUTCOMES), world.num_states * NUM_ACTIONS)
    assert np.array_equal(key_index(world, "pair", pair, outcome), pair)
    flat = np.asarray(key_index(world, "transition", pair, outcome))
    assert np.array_equal(flat // NUM_OUTCOMES, pair)
    assert np.array_equal(flat % NUM_OUTCOMES, canonical_outcomes(world).reshape(-1))
    assert key_shape(world, "transition") == (world.num_states, NUM_ACTIONS, NUM_OUTCOMES)
    with pytest.raises(ValueError, match="reward_key must be one of"):
        key_shape(world, "state")


def test_transition_stats_merge_back_into_the_pair_stats_of_the_same_draws(world):
    params = world.make_params(0.2, 4.0, 1.5)
    key = jax.random.key(3)
    pair = sample_pair_stats(key, world, params, 500)
    transition = sample_pair_stats(key, world, params, 500, reward_key="transition")
    # Merging the K slots again, as K outcomes of their pair: Chan's merge is exact up to rounding (1e-12 in float64).
    again = merge_outcomes(transition, world, "pair")
    for a, b in zip(again, pair):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(transition.count.sum(-1), 500)
    # Slots that are no canonical outcome are never filled.
    unused = canonical_outcomes(world) != np.arange(NUM_OUTCOMES)
    assert np.all(np.asarray(transition.count)[unused] == 0)


@pytest.mark.parametrize("slip", SLIPS)
def test_rewards_given_the_transition_are_exactly_normal_and_given_the_pair_are_not(world, slip):
    params = world.make_params(slip, 6.0, 2.0)
    transition = key_reward_moments(world, params, "transition")
    pair = key_reward_moments(world, params, "pair")
    # The mixture formula over outcomes of one law: 0 up to rounding (1e-12).
    assert np.abs(np.asarray(transition.skewness)).max() < 1e-12
    assert np.abs(np.asarray(transition.excess_kurtosis)).max() < 1e-12
    if slip > 0:
        assert np.abs(np.asarray(pair.excess_kurtosis)).max() > 1.0
    else:
        assert np.abs(np.asarray(pair.excess_kurtosis)).max() < 1e-12


def test_sampled_rewards_given_the_transition_pass_a_normality_test_where_the_pair_fails():
    # A forward move from beside the goal at (0, 0): intended enters the goal,
    # slips land on a plain cell (0) or in the wall (-3), at slip 0.2.
    world = GridWorld(4, 4)
    params = world.make_params(0.2, 6.0, 2.0)
    state = jax.tree.map(jnp.asarray, world.reset(jax.random.key(0), params)[1])._replace(
        x=jnp.int32(0), y=jnp.int32(1), heading=jnp.int32(4)
    )
    pair = world.encode(0, 1, 4) * NUM_ACTIONS + 2
    keys = jax.random.split(jax.random.key(7), 4000)
    _, _, reward, _, info = jax.vmap(lambda k: world.step(k, state, 2, params))(keys)
    key = np.asarray(key_index(world, "transition", pair, info["outcome"]))
    reward = np.asarray(reward)
    # D'Agostino-Pearson at level 1e-3: the pair's mixture is rejected (its
    # kurtosis is far from 3); each transition key is a normal or a constant.
    assert sps.normaltest(reward).pvalue < 1e-3
    goal_key = key == pair * NUM_OUTCOMES
    assert sps.normaltest(reward[goal_key]).pvalue > 1e-3
    for other in np.unique(key[~goal_key]):
        assert np.ptp(reward[key == other]) == 0


# One design for every localization test, so that the libraries, the episodes
# and the replays share their compiled functions.
SUITE = {"num_tasks": 6, "key": 0, "width": 5, "height": 5}
SAMPLES_PER_PAIR = 2000
NUM_STEPS, NUM_SEEDS = 500, 32


def libraries(slip):
    suite = four_corner_suite(slip=slip, **SUITE)
    key = jax.random.key(1)
    return {
        k: build_library(suite, samples_per_pair=SAMPLES_PER_PAIR, key=key, reward_key=k)
        for k in ("pair", "transition")
    }


def replay_final(library, reward_key, ds):
    """Replay recorded episodes under ``reward_key``; the records of every step."""
    keys = key_index(library.world, reward_key, ds.pair.values, ds.outcome.values)
    return jax.vmap(replay, in_axes=(None, 0, 0))(make_localizer(library), keys, ds.reward.values)


def test_with_slip_0_both_keyings_give_the_same_posteriors():
    libs = libraries(0.0)
    for a, b in zip(libs["pair"].posterior, libs["transition"].posterior):
        np.testing.assert_array_equal(b[..., 0], a)
    ds = run_localization(libs["pair"], None, 1, NUM_STEPS, NUM_SEEDS, key=jax.random.key(6))
    assert np.all(ds.outcome.values == 0)
    rec = replay_final(libs["transition"], "transition", ds)
    # Identical terms on the visited keys, unvisited ones add 0: equal to rounding.
    np.testing.assert_allclose(rec.probs_btlt, ds.btlt.values, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(rec.probs_trivial, ds.trivial_bayes.values, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(rec.mse_best, ds.mse_best.values)


# --------------------------------------------------------------- localization at slip 0.1


@pytest.fixture(scope="module")
def slip_libraries():
    return libraries(0.1)


@pytest.fixture(scope="module")
def slip_episodes(slip_libraries):
    """Random exploration of every target, recorded once, replayed under both keyings."""
    library = slip_libraries["pair"]
    return [
        run_localization(
            library, None, t, NUM_STEPS, NUM_SEEDS, key=jax.random.fold_in(jax.random.key(10), t)
        )
        for t in range(library.num_tasks)
    ]


@pytest.fixture(scope="module")
def slip_rates(slip_libraries, slip_episodes):
    """Fraction of 6 targets x 32 seeds whose argmax after 500 random steps is the target."""
    hits = {}
    for target, ds in enumerate(slip_episodes):
        for reward_key, library in slip_libraries.items():
            rec = replay_final(library, reward_key, ds)
            for method, probs in (("btlt", rec.probs_btlt), ("trivial_bayes", rec.probs_trivial)):
                hits.setdefault((reward_key, method), []).append(
                    np.asarray(probs)[:, -1].argmax(-1) == target
                )
    return {k: np.mean(v) for k, v in hits.items()}


# Measured (4 independent replications of this design, each 192 episodes, BTLT
# on the sample means): transition TB 0.97 +- 0.005, pair TB 0.56 +- 0.04;
# transition BTLT 0.96 +- 0.01, pair BTLT 0.62 +- 0.015. One replication's
# binomial sd is <= 0.036, so each bound below sits >= 3.5 sd from the measured rate.
@pytest.mark.parametrize(
    "method, transition_above, pair_below",
    [("trivial_bayes", 0.90, 0.70), ("btlt", 0.90, 0.75)],
)
def test_transition_keys_localize_at_slip_0_1_where_pair_keys_do_not(
    slip_rates, method, transition_above, pair_below
):
    assert slip_rates[("transition", method)] > transition_above
    assert slip_rates[("pair", method)] < pair_below


def test_anytime_localizer_with_transition_keys_equals_its_full_recompute(
    slip_libraries, slip_episodes
):
    library = slip_libraries["transition"]
    localizer = make_localizer(library)
    ds = slip_episodes[2].isel(seed=[0])
    rec = replay_final(library, "transition", ds)
    keys = np.asarray(
        key_index(library.world, "transition", ds.pair.values[0], ds.outcome.values[0])
    )
    rewards = ds.reward.values[0]
    count = np.bincount(keys, minlength=localizer.num_pairs).astype(float)
    mean = np.bincount(keys, rewards, localizer.num_pairs) / np.maximum(count, 1)
    m2 = np.bincount(keys, (rewards - mean[keys]) ** 2, localizer.num_pairs)
    full = localizer.recompute(localizer.init()._replace(stats=RewardStats(count, mean, m2)))
    # Removing and re-adding terms over 500 steps: rounding ~1e-13 relative in float64.
    np.testing.assert_allclose(
        rec.probs_btlt[0, -1], localizer.posterior(full), rtol=1e-9, atol=1e-12
    )
    np.testing.assert_allclose(
        rec.probs_trivial[0, -1], localizer.posterior(full, "trivial_bayes"), rtol=1e-9, atol=1e-12
    )
    assert rec.mse_best[0, -1] == localizer.best_task(full, "mse")


def test_transition_library_round_trips_and_refuses_a_mismatched_key(slip_libraries, tmp_path):
    library = slip_libraries["transition"]
    loaded = TaskLibrary.load(library.save(tmp_path / "lib.nc"))
    assert loaded.equals(library) and loaded.reward_key == "transition"
    assert loaded.subset([0, 1]).reward_key == "transition"
    with pytest.raises(ValueError, match="reward_key"):
        run_localization(library, None, 0, 10, 1, key=jax.random.key(0), reward_key="pair")
    with pytest.raises(ValueError, match="reward_key must be one of"):
        build_library(library.tasks, library.world, 10, key=jax.random.key(0), reward_key="sas")
    with pytest.raises(ValueError, match="key_shape"):
        TaskLibrary(
            world=library.world,
            tasks=library.tasks,
            posterior=slip_libraries["pair"].posterior,
            q_values=library.q_values,
            names=library.names,
            reward_key="transition",
        )


def test_outcome_stats_counts_follow_the_outcome_probabilities(world):
    params = world.make_params(0.2, 4.0, 1.5)
    stats = sample_outcome_stats(jax.random.key(0), world, params, 20_000)
    prob = np.asarray(reward_outcomes(world, params).prob)
    # Multinomial counts: 6 binomial sd bounds every one of the 1,536 cells.
    sd = np.sqrt(20_000 * prob * (1 - prob))
    assert np.all(np.abs(np.asarray(stats.count) - 20_000 * prob) <= 6 * sd + 1e-9)


def test_gym_env_info_carries_the_reward_key():
    world = GridWorld(4, 4)
    env = GridWorldEnv(world, world.make_params(0.5, 5.0, 1.0), reward_key="transition")
    obs, _ = env.reset(seed=0)
    for action in (2, 3, 2, 0):
        next_obs, _, terminated, _, info = env.step(action)
        pair = obs * NUM_ACTIONS + action
        assert info["reward_key"] == int(key_index(world, "transition", pair, info["outcome"]))
        obs = env.reset()[0] if terminated else next_obs
    with pytest.raises(ValueError, match="reward_key"):
        GridWorldEnv(world, reward_key="next")
