"""Information-directed policies: gains against scipy quadrature, plans against a NumPy value iteration."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

# The scipy reference of the information gain lives with the math layer's tests.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "inference"))
from test_information import quad_mutual_information  # noqa: E402

from btlt_ppl.envs.exact import reward_outcomes
from btlt_ppl.learning.active import PLAN_SWEEPS, act, action_gains, build_active_model, init_plan, plan
from btlt_ppl.learning.rollout import localization_scan, make_localizer, run_localization
from btlt_ppl.validation.libraries import four_corner_library

PROBS = np.array([0.5, 0.3, 0.2])


@pytest.fixture(scope="module")
def library():
    return four_corner_library(slip=0.1, num_tasks=3, samples_per_pair=300, width=3, height=3, reward_key="transition")


def _goal_state(library):
    """A state facing into the goal at (0, 0) from (1, 1): heading south-west."""
    world = library.world
    return int(world.encode(jnp.int32(1), jnp.int32(1), jnp.int32(5)))


def test_action_gain_is_the_outcome_weighted_gain_of_the_library_predictive(library):
    model = build_active_model(library)
    s = _goal_state(library)
    gains = np.asarray(action_gains(model, jnp.asarray(PROBS), s))
    theta, tau, alpha, beta = (np.asarray(x) for x in library.posterior)
    out = reward_outcomes(library.world, library.task(0))
    key_of = np.asarray(model.key_of)[s]
    expected = np.zeros(4)
    for a in range(4):
        for k in range(3):
            idx = np.unravel_index(key_of[a, k], theta.shape[1:])
            loc, t, al, be = (x[(slice(None),) + idx] for x in (theta, tau, alpha, beta))
            # SPEC section 2: the predictive of one reward, t(2 alpha, theta, sqrt(beta (tau + 1) / (alpha tau))).
            scale = np.sqrt(be * (t + 1) / (al * t))
            expected[a] += float(out.prob[s, a, k]) * quad_mutual_information(loc, scale, al, PROBS)
    # Quadrature error (2.5e-4, test_information) plus K = 3 left-out keys of at most 1e-4 each.
    np.testing.assert_allclose(gains, expected, atol=5.5e-4)
    assert gains.max() > 0.1  # the forward move enters the goal: an informative key


def test_plan_is_value_iteration_on_the_shared_model(library):
    model = build_active_model(library, gamma=0.8)
    reward = np.asarray(action_gains(model, jnp.asarray(PROBS)))
    out = jax.tree.map(np.asarray, reward_outcomes(library.world, library.task(0)))
    q = np.zeros_like(reward)
    for _ in range(PLAN_SWEEPS):
        v = q.max(-1)
        q = reward + 0.8 * np.sum(out.prob * (1 - out.done) * v[out.next_state], axis=-1)
    np.testing.assert_allclose(np.asarray(plan(model, jnp.asarray(reward))), q, rtol=1e-10, atol=1e-12)


def test_greedy_takes_the_most_informative_action_and_breaks_ties_at_random(library):
    model = build_active_model(library)
    s = _goal_state(library)
    probs = jnp.asarray(PROBS)
    state = init_plan(model, probs, "info_greedy")
    keys = jax.random.split(jax.random.key(0), 64)
    chosen = jax.vmap(lambda k: act(k, model, state, s, probs, "info_greedy")[0])(keys)
    assert set(np.asarray(chosen)) == {int(np.argmax(np.asarray(action_gains(model, probs, s))))}
    # A posterior sure of one task: every gain is 0, so every action is a tie.
    sure = jnp.asarray([1.0, 0.0, 0.0])
    chosen = jax.vmap(lambda k: act(k, model, state, s, sure, "info_greedy")[0])(keys)
    assert set(np.asarray(chosen)) == {0, 1, 2, 3}


def test_planned_policy_runs_in_run_localization_and_replans(library):
    ds = run_localization(library, None, 1, 60, 2, policy="info_planned", key=jax.random.key(3), methods=("btlt",))
    assert ds.btlt.shape == (2, 60, 3) and ds.attrs["replan_tv"] == 0.1
    model = build_active_model(library, replan_tv=0.05)
    state = init_plan(model, jnp.asarray(PROBS), "info_planned")
    moved = jnp.asarray([0.1, 0.1, 0.8])
    _, after = act(jax.random.key(0), model, state, 0, moved, "info_planned")
    np.testing.assert_allclose(np.asarray(after.probs), np.asarray(moved))
    _, kept = act(jax.random.key(0), model, state, 0, jnp.asarray(PROBS), "info_planned")
    np.testing.assert_allclose(np.asarray(kept.probs), PROBS)
    assert int(kept.age) == 1


@pytest.mark.parametrize("slots", [1, 2, 5])
def test_replanning_across_vmapped_seeds_gives_each_seed_its_own_plan(library, slots):
    model = build_active_model(library, replan_tv=0.05)
    old = init_plan(model, jnp.asarray(PROBS), "info_planned")
    # Seeds 0, 2 and 3 moved past the threshold, 1 and 4 did not.
    probs = jnp.asarray([[0.1, 0.1, 0.8], [0.5, 0.3, 0.2], [0.8, 0.1, 0.1], [0.2, 0.6, 0.2], [0.48, 0.32, 0.2]])
    keys = jax.random.split(jax.random.key(1), 5)
    alone = [act(k, model, old, 4, p, "info_planned") for k, p in zip(keys, probs)]
    action, state = jax.vmap(
        lambda k, p: act(k, model, old, 4, p, "info_planned", axis_name="seed", slots=slots), axis_name="seed"
    )(keys, probs)
    np.testing.assert_array_equal(np.asarray(action), [int(a) for a, _ in alone])
    for j, (_, one) in enumerate(alone):
        # The same value iteration for the same posterior: equal to rounding of a batched sum.
        np.testing.assert_allclose(np.asarray(state.q[j]), np.asarray(one.q), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(state.probs[j]), np.asarray(one.probs))
        assert int(state.age[j]) == int(one.age)
    assert not np.allclose(np.asarray(state.q[0]), np.asarray(state.q[2]))


def test_vmapped_planned_runs_equal_each_seed_run_alone(library):
    ds = run_localization(library, None, 1, 80, 3, policy="info_planned", key=jax.random.key(5), methods=("btlt",))
    model = build_active_model(library)
    localizer = make_localizer(library)
    q_values = jnp.asarray(library.q_values)
    for j, key in enumerate(jax.random.split(jax.random.key(5), 3)):
        alone = jax.jit(
            lambda k: localization_scan(
                k, library.world, library.task(1), localizer, q_values, 80, "info_planned",
                reward_key="transition", active=model,
            )
        )(key)
        np.testing.assert_array_equal(ds.pair.values[j], np.asarray(alone.pair))
        np.testing.assert_allclose(ds.btlt.values[j], np.asarray(alone.probs_btlt), rtol=1e-12, atol=1e-14)


def test_bad_settings_are_rejected(library):
    with pytest.raises(ValueError, match="oracle"):
        run_localization(library, None, library.task(0), 10, 1, policy="oracle", key=jax.random.key(0))
    with pytest.raises(ValueError, match="replan_tv"):
        build_active_model(library, replan_tv=0.0)
    with pytest.raises(ValueError, match="info_lambda"):
        build_active_model(library, info_lambda=-1.0)
    with pytest.raises(ValueError, match="replan_every"):
        build_active_model(library, replan_every=0)
    with pytest.raises(ValueError, match="target_index"):
        build_active_model(library, target_index=3)
    with pytest.raises(ValueError, match="tolerance"):
        build_active_model(library, tolerance=0.0)


def test_models_of_one_library_share_its_gain_table_and_differ_in_the_target_only(library):
    # The gain table is built once per library, tolerance and precision; a
    # model for another target or other settings reuses it, and its values are
    # those of a table built for it alone (key_gains on the same laws).
    from btlt_ppl.inference.information import key_gains
    from btlt_ppl.learning import active

    first, second = build_active_model(library, 0), build_active_model(library, 2, info_lambda=0.5, gamma=0.7)
    assert second.gains is first.gains
    assert not np.array_equal(np.asarray(first.oracle_reward), np.asarray(second.oracle_reward))
    laws, divergence, _, _, weight = active._library_laws(library, bool(jax.config.jax_enable_x64))
    alone = key_gains(laws, weight, 1e-4, divergence=divergence)
    for x, y in zip(jax.tree.leaves(alone), jax.tree.leaves(first.gains)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    looser = build_active_model(library, tolerance=1e-2)
    assert looser.gains is not first.gains and looser.gains.kept.shape[0] <= first.gains.kept.shape[0]
    other = four_corner_library(slip=0.1, num_tasks=3, samples_per_pair=301, width=3, height=3, reward_key="transition")
    assert other is not library
    assert build_active_model(other).gains is not first.gains


def test_active_suite_rejects_bad_sizes():
    from btlt_ppl.validation import active

    with pytest.raises(ValueError, match="suites"):
        active.run("tiny", progress=False, suites=["nowhere"])
    with pytest.raises(ValueError, match="num_targets"):
        active.run("tiny", progress=False, num_targets=9)


@pytest.mark.slow
def test_active_suite_and_figure_run_at_the_tiny_profile(tmp_path):
    from btlt_ppl.paper_figures import fig_active
    from btlt_ppl.validation import active

    result = active.run("tiny", progress=False)
    assert set(result.policy.values) == set(active.POLICIES)
    assert result.localization_step.shape[-1] == 4 and "median localization step" in active.describe(result)
    assert set(active.plot(result)) == {"active_four_corner"}
    assert np.all(np.isnan(result.novel_decision_step.sel(policy="oracle")))
    nc = fig_active.compute("tiny", out_dir=tmp_path)
    assert fig_active.plot(nc).exists() and len(fig_active.claims(fig_active.load_result(nc))) == 1
