"""The tracking suite and figure at the tiny profile, and the Gym env's task switch via reset options.

The suite and the figure compile a dozen programs (rollouts, filters over an h
grid, restarted localizers, SBC): minutes on a loaded 2-core machine, so they
run with ``-m slow``.
"""

import inspect

import jax
import numpy as np
import pytest

from btlt_ppl.envs.grid import GridWorld
from btlt_ppl.envs.gym_env import GridWorldEnv
from btlt_ppl.envs.suites import four_corner_suite
from btlt_ppl.inference.tracking import Tracker
from btlt_ppl.paper_figures import fig_tracking
from btlt_ppl.validation import tracking
from btlt_ppl.validation.results import load_result


@pytest.fixture(scope="module")
def result():
    return tracking.run("tiny", seed=0, progress=False)


@pytest.mark.slow
def test_tracking_suite_reports_every_method_at_every_slip_and_its_sbc_controls_fail(result):
    grid, sbc = result["grid"].to_dataset(), result["sbc"].to_dataset()
    assert {"filter", "novelty_restart", "window_100", "pelt_hindsight", "filter_pair_keys"} <= set(
        grid.technique.values)
    delay = grid.metric_value.sel(metric=["median_delay", "false_switches_per_10k"])
    assert np.isfinite(delay.sel(technique="filter").values).all()
    checks = dict(zip(sbc.check.values, sbc.check_passed.values))
    assert checks["sbc_ranks_uniform_for_the_exact_filter"]
    assert checks["sbc_fails_for_a_filter_with_4h"]
    assert checks["sbc_fails_for_a_filter_without_the_novel_task"]
    assert set(tracking.plot(result)) == {"methods", "against_h", "recovery_and_sbc"}
    assert "<p>" in tracking.describe(result)


def test_tracking_suite_rejects_bad_sizes():
    with pytest.raises(ValueError, match="switch_prob_grid"):
        tracking.run("tiny", switch_prob_grid=[0.1, 0.01])
    with pytest.raises(ValueError, match="slips"):
        tracking.run("tiny", slips=[1.5])


def test_tracker_default_keeps_the_runs_the_suite_validates():
    # The suite's check (`grid/{NUM_RUNS}_runs_agree_with_{REFERENCE_RUNS}`) validates
    # NUM_RUNS; a user who does not choose gets that setting, not an unchecked one.
    assert inspect.signature(Tracker.build).parameters["num_runs"].default == tracking.NUM_RUNS
    assert Tracker.num_runs == tracking.NUM_RUNS
    assert tracking.REFERENCE_RUNS > tracking.NUM_RUNS


@pytest.mark.slow
def test_fig_tracking_saves_its_variables_and_claims(tmp_path):
    nc = fig_tracking.compute("tiny", 0, tmp_path)
    png = fig_tracking.plot(nc, tmp_path)
    ds = load_result(nc)
    assert {"p_filtered", "p_smoothed", "true_task"} <= set(ds.data_vars)
    np.testing.assert_allclose(ds.p_filtered.sum("task"), 1.0, atol=1e-9)
    assert list(ds.check.values) == [c.key for c in fig_tracking.claims(ds)]
    assert png.stat().st_size > 10_000


def test_gym_reset_options_switch_the_task_and_keep_the_state():
    world = GridWorld(width=4, height=4)
    suite = four_corner_suite(2, 0.0, key=0, width=4, height=4)
    env = GridWorldEnv(world, jax.tree.map(lambda x: x[0], suite.params))
    obs, _ = env.reset(seed=0, options={"state": (1, 1, 0)})
    second = jax.tree.map(lambda x: x[1], suite.params)
    kept, _ = env.reset(options={"params": second, "keep_state": True})
    assert kept == obs and env.params is second
    with pytest.raises(TypeError, match="params"):
        env.reset(options={"params": {"slip": 0.1}})
    with pytest.raises(ValueError, match="keep_state"):
        GridWorldEnv(world).reset(options={"keep_state": True})


@pytest.mark.parametrize(
    ("num_steps", "dims", "segments", "penalty"),
    [(1000, 5, 3, 10.0), (1003, 1, 0, 30.0), (4000, 15, 12, 30.0), (4000, 15, 12, 100.0), (3000, 15, 40, 3.0)],
)
def test_pelt_breakpoints_are_ruptures_pelt_breakpoints(num_steps, dims, segments, penalty):
    # Reference: ruptures.Pelt with its own l2 cost (CostL2, a variance per
    # segment rather than prefix sums) on piecewise-constant signals clipped
    # like the suite's emissions. The ends must be the same list: both
    # minimise the same penalised cost with the same candidates and ties.
    # 1003 steps leaves a last end off the jump grid; penalty 3 gives many
    # short segments; one case has no change at all.
    ruptures = pytest.importorskip("ruptures")

    rng = np.random.default_rng(num_steps + segments)
    cuts = np.sort(rng.choice(np.arange(50, num_steps - 50), segments, replace=False))
    level = rng.normal(size=(segments + 1, dims)) * 2
    signal = np.maximum(level[np.searchsorted(cuts, np.arange(num_steps), side="right")]
                        + rng.normal(size=(num_steps, dims)) - 3, -tracking.CLIP)
    want = ruptures.Pelt(custom_cost=ruptures.costs.CostL2(), min_size=10, jump=20).fit(signal).predict(pen=penalty)
    assert tracking.pelt_breakpoints(signal, penalty) == want
    assert (segments == 0) == (want == [num_steps])


def test_pelt_breakpoints_rejects_bad_arguments():
    with pytest.raises(ValueError, match="signal must be 2-D"):
        tracking.pelt_breakpoints(np.zeros(100), 1.0)
    with pytest.raises(ValueError, match="jump must be an integer >= 1"):
        tracking.pelt_breakpoints(np.zeros((100, 2)), 1.0, jump=0)


def test_pelt_breakpoints_break_ties_to_the_earliest_start_as_ruptures_does():
    # A constant signal (the clipped floor of the emissions) at penalty 0:
    # every segmentation costs 0, and ruptures keeps the first candidate of
    # each tie, so one segment. Ties to the latest would cut at every 20th step.
    ruptures = pytest.importorskip("ruptures")
    signal = np.full((400, 3), -tracking.CLIP)
    want = ruptures.Pelt(custom_cost=ruptures.costs.CostL2(), min_size=10, jump=20).fit(signal).predict(pen=0.0)
    assert tracking.pelt_breakpoints(signal, 0.0) == want == [400]


def test_segment_scores_are_summed_student_t_predictives_and_sequential_novel_updates():
    # Reference, per segment and by scipy: a library task's score is its
    # Student-t predictive log density summed over the segment's rewards; the
    # novel task's is the product of its one-step predictives, updating the
    # key's normal-gamma posterior one reward at a time (tau+1,
    # theta <- (tau theta + r)/(tau + 1), alpha + 1/2,
    # beta + tau (r - theta)^2 / (2 (tau + 1))), which equals the marginal
    # likelihood the code takes from each cell's statistics.
    from scipy import stats

    from btlt_ppl.inference.normal_gamma import NormalGamma
    from btlt_ppl.inference.tracking import Tracker

    rng = np.random.default_rng(3)
    num_tasks, num_keys, num_steps = 3, 5, 120
    library = NormalGamma(rng.normal(size=(num_tasks, num_keys)), rng.uniform(1, 50, (num_tasks, num_keys)),
                          rng.uniform(2, 30, (num_tasks, num_keys)), rng.uniform(0.5, 5, (num_tasks, num_keys)))
    tracker = Tracker.build(library, 0.01)
    keys = rng.integers(0, num_keys, num_steps)
    rewards = rng.normal(size=num_steps) * 2
    ends = np.array([13, 40, 41, 100, num_steps])
    emissions = np.asarray(tracking._emissions(tracker, keys, rewards))
    got = tracking._segment_scores(tracker, emissions, keys, rewards, ends)

    theta, tau, alpha, beta = (np.broadcast_to(np.asarray(x, float), (num_keys,)) for x in tracker.novel_prior)
    want = np.zeros((len(ends), num_tasks + 1))
    for s, (a, b) in enumerate(zip(np.concatenate([[0], ends[:-1]]), ends)):
        post = [x.copy() for x in (theta, tau, alpha, beta)]
        for k, r in zip(keys[a:b], rewards[a:b]):
            for i in range(num_tasks):
                th, ta, al, be = (np.asarray(x)[i, k] for x in library)
                want[s, i] += stats.t.logpdf(r, 2 * al, th, np.sqrt(be * (ta + 1) / (al * ta)))
            th, ta, al, be = (x[k] for x in post)
            want[s, -1] += stats.t.logpdf(r, 2 * al, th, np.sqrt(be * (ta + 1) / (al * ta)))
            post[0][k], post[1][k] = (ta * th + r) / (ta + 1), ta + 1
            post[2][k], post[3][k] = al + 0.5, be + ta * (r - th) ** 2 / (2 * (ta + 1))
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("window", [0, 25, 60])
def test_restarted_localizer_labels_are_those_of_a_fresh_localizer_from_each_restart(window):
    # Reference: a Python loop that starts a new Localizer.init() at every restart (every
    # `window` steps, or after the step at which the novelty test fires), so every key's
    # statistics are those since the restart; the suite's epochs must label every step alike.
    from btlt_ppl.inference.localizer import Localizer
    from btlt_ppl.inference.normal_gamma import NormalGamma
    from btlt_ppl.inference.priors import across_library_prior

    rng = np.random.default_rng(11)
    num_tasks, num_keys, num_steps = 3, 4, 150
    means = rng.normal(0, 2, (num_tasks, num_keys))
    library = NormalGamma(means, np.full(means.shape, 200.0), np.full(means.shape, 100.0), np.full(means.shape, 100.0))
    localizer = Localizer.build(library, across_library_prior(library), novelty_min_samples=3)
    keys = rng.integers(0, num_keys, num_steps)
    # Task 0, then a task far from the library (the test fires), then task 2.
    truth = np.where(np.arange(num_steps) < 50, means[0, keys], np.where(np.arange(num_steps) < 100, 8.0, means[2, keys]))
    rewards = truth + rng.normal(0, 1, num_steps)
    update = jax.jit(localizer.update)
    state, want, restarts = localizer.init(), [], 0
    for t, (k, r) in enumerate(zip(keys, rewards)):
        if window and t % window == 0:
            state = localizer.init()
        state = update(state, k, r)
        want.append(int(np.argmax(localizer.novelty_posterior(state))))
        if not window and bool(localizer.is_novel(state)):
            state, restarts = localizer.init(), restarts + 1
    got = np.asarray(tracking._localizer_labels(localizer, keys, rewards, window))
    np.testing.assert_array_equal(got, want)
    assert window or restarts >= 2, "the novelty test must fire for the restarts to be tested"


def test_pelt_breakpoints_prune_no_candidate_that_ruptures_keeps():
    # A signal of many small shifts, found by search, on which pruning at half
    # the penalty (a candidate dropped too early) changes the segmentation;
    # PELT's rule keeps every start within one penalty of the best.
    ruptures = pytest.importorskip("ruptures")
    rng = np.random.default_rng(1)
    dims, segments = int(rng.integers(1, 4)), int(rng.integers(3, 30))
    cuts = np.sort(rng.choice(np.arange(20, 580), segments, replace=False))
    level = rng.normal(size=(segments + 1, dims)) * rng.uniform(0.3, 2)
    signal = level[np.searchsorted(cuts, np.arange(600), side="right")] + rng.normal(size=(600, dims))
    want = ruptures.Pelt(custom_cost=ruptures.costs.CostL2(), min_size=10, jump=20).fit(signal).predict(pen=5.0)
    assert tracking.pelt_breakpoints(signal, 5.0) == want
